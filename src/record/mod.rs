//! MCAP recording of a run, for Foxglove and for `softcut report` (the only code that knows MCAP).
//!
//! The control loop calls [`Recorder::send`], which never blocks: a bounded
//! `std::sync::mpsc::sync_channel` feeds a writer thread, and a message that does not fit is
//! dropped and counted per topic. The counts are written at the end as metadata `softcut.drops` and
//! as one `/softcut/drops` message. [`Recorder::flush_chunk`] closes the current chunk at a passage
//! boundary (and the writer closes any chunk open longer than [`FLUSH_INTERVAL`]), so a recording
//! cut short by a crash still holds every passage flushed before it.
//! The file is finished by [`Recorder::finish`] or, failing that, when the [`Recorder`] is dropped
//! (error paths, safety stops, Ctrl-C handled by the runner, and unwinding panics alike).
//!
//! A write that fails (full disk, file size limit, I/O error) stops the recording at once: nothing
//! more is written to the file, so it stays a readable prefix (every chunk closed before the
//! failure reads back; `softcut report` reads it as truncated), and [`Recorder::failure`] names the
//! file and the OS error from that moment on, for the loop to stop the run.
//!
//! Messages are JSON (`message_encoding = "json"`) with JSON Schemas (`schema_encoding =
//! "jsonschema"`): the official Foxglove schemas for the Foxglove types (embedded copies in
//! `src/record/schemas/`), and small schemas of softcut's own for joints, wrench, controller terms,
//! the planned curve and the drop counts. Times: `log_time = publish_time = start + t_s` in
//! nanoseconds since the Unix epoch, with `t_s` the run's time (simulated time in dry runs) and
//! `start` the wall-clock time the run started ([`RecordMeta::start_unix_ns`], metadata
//! `softcut.run` `start_unix_ns` and `start_time`); the messages' `timestamp` fields likewise.

pub mod fox;
pub mod live;
pub mod run_dir;

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TryRecvError, TrySendError};
use std::sync::{Arc, OnceLock};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Longest time (wall clock) a chunk with messages stays open between passage boundaries.
pub const FLUSH_INTERVAL: Duration = Duration::from_secs(5);

/// How long the writer sleeps (wall clock) when it finds the queue empty. It polls rather than
/// blocks, so that a send never has to wake it: a blocked receiver costs a futex wake-up per
/// message on both sides (in the image dry run, 3.5 % of the run's CPU time in the writer and
/// 2.4 % in the loop). The queue holds [`Recorder::create`]'s capacity meanwhile: 2 ms is 2
/// ticks of a 1 kHz loop in real time, 60 at 30x.
const POLL_INTERVAL: Duration = Duration::from_millis(2);

use serde_json::Value;

/// Frame names published on `/tf` (and used by the Foxglove layout in foxglove/).
pub mod frames {
    /// W, the cell.
    pub const WORLD: &str = "world";
    /// O, the object.
    pub const OBJECT: &str = "object";
    /// B1, the cutter's base.
    pub const CUTTER_BASE: &str = "cutter_base";
    /// B2, the puller's base.
    pub const PULLER_BASE: &str = "puller_base";
    /// T of the cutter (the blade's cutting point).
    pub const CUTTER_TOOL: &str = "cutter_tool";
    /// T of the puller.
    pub const PULLER_TOOL: &str = "puller_tool";
    /// C, the camera (OpenCV axes).
    pub const CAMERA: &str = "camera";
    /// The cutter's name, the prefix of its link frames.
    pub const CUTTER: &str = "cutter";
    /// The puller's name, the prefix of its link frames.
    pub const PULLER: &str = "puller";

    /// Link frame j of an arm (`cutter_link3`): 0 is the MDH frame 0 on its base, j the frame of
    /// joint j (`/tf` publishes each in the one before, and link 0 in `{arm}_base`).
    pub fn link(arm: &str, j: usize) -> String {
        format!("{arm}_link{j}")
    }

    /// An arm's flange frame F (`cutter_flange`), in its last link frame.
    pub fn flange(arm: &str) -> String {
        format!("{arm}_flange")
    }

    /// Every frame above but the link frames.
    pub const ALL: [&str; 7] = [
        WORLD,
        OBJECT,
        CUTTER_BASE,
        PULLER_BASE,
        CUTTER_TOOL,
        PULLER_TOOL,
        CAMERA,
    ];
}

/// Number of [`Topic`]s.
pub const TOPIC_COUNT: usize = 15;

/// A channel of a recording: its fixed topic name, schema name and JSON Schema.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Topic {
    /// `/tf`: foxglove.FrameTransforms (world, object, bases, tools, camera).
    Tf,
    /// `/scene`: foxglove.SceneUpdate (tool paths, planned and vision-extracted curves as lines).
    Scene,
    /// `/cutter/tool_pose`: foxglove.PoseInFrame, measured X_OT in frame "object".
    ToolPose,
    /// `/cutter/tool_pose_desired`: foxglove.PoseInFrame, desired X_OT^d in frame "object".
    ToolPoseDesired,
    /// `/cutter/joints`: softcut.JointState.
    CutterJoints,
    /// `/puller/joints`: softcut.JointState.
    PullerJoints,
    /// `/cutter/wrench`: softcut.Wrench (the wrench at the tool, in T).
    CutterWrench,
    /// `/control/terms`: softcut.ControlTerms (every controller term of a tick).
    ControlTerms,
    /// `/events`: foxglove.Log (passage events, supervisor reasons).
    Events,
    /// `/camera/image`: foxglove.CompressedImage.
    CameraImage,
    /// `/camera/annotations`: foxglove.ImageAnnotations (detected dots, fitted line).
    CameraAnnotations,
    /// `/camera/calibration`: foxglove.CameraCalibration.
    CameraCalibration,
    /// `/plan/curve`: softcut.Curve, written once at the start.
    PlanCurve,
    /// `/truth/cut_line`: softcut.Curve, the planned curve on the real block (placed and
    /// deformed) in the calibrated O, once a second; simulated cells only.
    TruthCutLine,
    /// `/softcut/drops`: softcut.Drops, written once by `finish`.
    Drops,
}

impl Topic {
    /// Every topic, in channel order.
    pub const ALL: [Topic; TOPIC_COUNT] = [
        Topic::Tf,
        Topic::Scene,
        Topic::ToolPose,
        Topic::ToolPoseDesired,
        Topic::CutterJoints,
        Topic::PullerJoints,
        Topic::CutterWrench,
        Topic::ControlTerms,
        Topic::Events,
        Topic::CameraImage,
        Topic::CameraAnnotations,
        Topic::CameraCalibration,
        Topic::PlanCurve,
        Topic::TruthCutLine,
        Topic::Drops,
    ];

    /// Position of the topic in [`Topic::ALL`].
    pub fn index(self) -> usize {
        self as usize
    }

    /// The channel (topic) name.
    pub fn name(self) -> &'static str {
        match self {
            Topic::Tf => "/tf",
            Topic::Scene => "/scene",
            Topic::ToolPose => "/cutter/tool_pose",
            Topic::ToolPoseDesired => "/cutter/tool_pose_desired",
            Topic::CutterJoints => "/cutter/joints",
            Topic::PullerJoints => "/puller/joints",
            Topic::CutterWrench => "/cutter/wrench",
            Topic::ControlTerms => "/control/terms",
            Topic::Events => "/events",
            Topic::CameraImage => "/camera/image",
            Topic::CameraAnnotations => "/camera/annotations",
            Topic::CameraCalibration => "/camera/calibration",
            Topic::PlanCurve => "/plan/curve",
            Topic::TruthCutLine => "/truth/cut_line",
            Topic::Drops => "/softcut/drops",
        }
    }

    /// The topic with this channel name, if any.
    pub fn from_name(name: &str) -> Option<Topic> {
        Topic::ALL.into_iter().find(|t| t.name() == name)
    }

    /// The schema name (equal to the JSON Schema's title; Foxglove recognises the exact names).
    pub fn schema_name(self) -> &'static str {
        match self {
            Topic::Tf => "foxglove.FrameTransforms",
            Topic::Scene => "foxglove.SceneUpdate",
            Topic::ToolPose | Topic::ToolPoseDesired => "foxglove.PoseInFrame",
            Topic::CutterJoints | Topic::PullerJoints => "softcut.JointState",
            Topic::CutterWrench => "softcut.Wrench",
            Topic::ControlTerms => "softcut.ControlTerms",
            Topic::Events => "foxglove.Log",
            Topic::CameraImage => "foxglove.CompressedImage",
            Topic::CameraAnnotations => "foxglove.ImageAnnotations",
            Topic::CameraCalibration => "foxglove.CameraCalibration",
            Topic::PlanCurve | Topic::TruthCutLine => "softcut.Curve",
            Topic::Drops => "softcut.Drops",
        }
    }

    /// The JSON Schema text of the topic's messages (official Foxglove schema or softcut's own).
    pub fn schema_json(self) -> &'static str {
        match self {
            Topic::Tf => include_str!("schemas/FrameTransforms.json"),
            Topic::Scene => include_str!("schemas/SceneUpdate.json"),
            Topic::ToolPose | Topic::ToolPoseDesired => include_str!("schemas/PoseInFrame.json"),
            Topic::CutterJoints | Topic::PullerJoints => {
                include_str!("schemas/softcut.JointState.json")
            }
            Topic::CutterWrench => include_str!("schemas/softcut.Wrench.json"),
            Topic::ControlTerms => include_str!("schemas/softcut.ControlTerms.json"),
            Topic::Events => include_str!("schemas/Log.json"),
            Topic::CameraImage => include_str!("schemas/CompressedImage.json"),
            Topic::CameraAnnotations => include_str!("schemas/ImageAnnotations.json"),
            Topic::CameraCalibration => include_str!("schemas/CameraCalibration.json"),
            Topic::PlanCurve | Topic::TruthCutLine => include_str!("schemas/softcut.Curve.json"),
            Topic::Drops => include_str!("schemas/softcut.Drops.json"),
        }
    }

    /// True for the Foxglove well-known types (validated against the official schemas).
    pub fn is_foxglove(self) -> bool {
        self.schema_name().starts_with("foxglove.")
    }
}

/// What produced a recording; written as metadata `softcut.run` at the start of the file.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RecordMeta {
    pub softcut_version: String,
    pub plan_file: String,
    pub plan_sha256: String,
    pub seed: Option<u64>,
    pub command_line: Vec<String>,
    /// The wall-clock time the run's t = 0 is stamped at, in ns since the Unix epoch: every
    /// log time, publish time and message `timestamp` is this plus the run's time (so Foxglove
    /// shows when the run was made, not 1970). 0 stamps times since the start.
    pub start_unix_ns: u64,
}

/// A file stored whole in the recording (the plan, the calibration files it used).
#[derive(Debug, Clone, PartialEq)]
pub struct Attachment {
    pub name: String,
    pub media_type: String,
    pub data: Vec<u8>,
}

/// One message for the recording. `t_s`: seconds since the run's start (finite, >= 0).
#[derive(Debug, Clone, PartialEq)]
pub struct Record {
    pub topic: Topic,
    pub t_s: f64,
    pub payload: Value,
}

/// Totals of a finished recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RecordStats {
    /// Messages written (including the final `/softcut/drops` message).
    pub messages: u64,
    /// Messages dropped (queue full, writer gone, or invalid time).
    pub dropped: u64,
    /// Size of the finished file.
    pub bytes: u64,
}

/// Errors of the recorder.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("{path}: cannot create the recording: {source}")]
    Create {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: MCAP write failed: {message}")]
    Mcap { path: PathBuf, message: String },
    #[error("queue capacity must be at least 1 (got {0})")]
    Capacity(usize),
    #[error("{path}: the writer thread ended abnormally")]
    WriterPanicked { path: PathBuf },
    #[error("the recording was already finished")]
    Finished,
    /// The recording stopped at its first failed write; the text is [`Recorder::failure`].
    #[error("{0}")]
    Failed(String),
}

enum Msg {
    Record(Record),
    Flush,
    Finish {
        summary: Option<Value>,
        drops: DropCounts,
    },
}

#[derive(Debug, Clone)]
struct DropCounts {
    by_topic: [u64; TOPIC_COUNT],
    invalid_time: u64,
}

impl DropCounts {
    fn total(&self) -> u64 {
        self.by_topic.iter().sum::<u64>() + self.invalid_time
    }
}

struct Shared {
    dropped: [AtomicU64; TOPIC_COUNT],
    invalid_time: AtomicU64,
    flush_requested: AtomicBool,
    /// Set once, by the first failed write: the file and the OS error.
    failure: OnceLock<String>,
    /// Where the writer also serves each message it writes (`--live`).
    live: OnceLock<Arc<live::LiveServer>>,
}

impl Shared {
    fn new() -> Shared {
        Shared {
            dropped: std::array::from_fn(|_| AtomicU64::new(0)),
            invalid_time: AtomicU64::new(0),
            flush_requested: AtomicBool::new(false),
            failure: OnceLock::new(),
            live: OnceLock::new(),
        }
    }

    fn fail(&self, message: impl FnOnce() -> String) {
        let _ = self.failure.get_or_init(message);
    }

    fn snapshot(&self) -> DropCounts {
        let mut by_topic = [0u64; TOPIC_COUNT];
        for (d, a) in by_topic.iter_mut().zip(self.dropped.iter()) {
            *d = a.load(Ordering::Relaxed);
        }
        DropCounts {
            by_topic,
            invalid_time: self.invalid_time.load(Ordering::Relaxed),
        }
    }
}

struct WriterOutcome {
    messages: u64,
}

/// The recording of one run: a bounded queue to a writer thread that owns the MCAP file.
pub struct Recorder {
    path: PathBuf,
    tx: Option<SyncSender<Msg>>,
    handle: Option<JoinHandle<Result<WriterOutcome, RecordError>>>,
    shared: Arc<Shared>,
}

/// Nanoseconds since the run's start for `t_s` seconds; `None` if not finite, negative or too large.
pub fn t_ns(t_s: f64) -> Option<u64> {
    if !t_s.is_finite() || t_s < 0.0 {
        return None;
    }
    let ns = (t_s * 1e9).round();
    if ns >= u64::MAX as f64 {
        return None;
    }
    Some(ns as u64)
}

/// What a recording can be written to: a file, or (tests) anything that writes and seeks.
pub trait Sink: Write + Seek + Send {}
impl<T: Write + Seek + Send> Sink for T {}

/// The file under the MCAP writer. Its first failed write or seek is the recording's failure
/// (published at once in [`Shared::failure`]); after it every write and seek is refused, so
/// nothing lands after the failure point (not the rest of a chunk, nor the summary section that
/// finishing or dropping the MCAP writer would try): the file stays a readable prefix.
struct Guarded {
    inner: Box<dyn Sink>,
    shared: Arc<Shared>,
    path: PathBuf,
    failed: bool,
}

impl Guarded {
    fn check<T>(&mut self, r: std::io::Result<T>) -> std::io::Result<T> {
        if let Err(e) = &r {
            if e.kind() != std::io::ErrorKind::Interrupted {
                self.failed = true;
                let path = &self.path;
                self.shared
                    .fail(|| format!("{}: cannot write: {e}", path.display()));
            }
        }
        r
    }

    fn refused(&self) -> std::io::Error {
        std::io::Error::other("the recording stopped at an earlier write error")
    }
}

impl Write for Guarded {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if self.failed {
            return Err(self.refused());
        }
        let r = self.inner.write(buf);
        self.check(r)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        if self.failed {
            return Err(self.refused());
        }
        let r = self.inner.flush();
        self.check(r)
    }
}

impl Seek for Guarded {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        if self.failed {
            return Err(self.refused());
        }
        let r = self.inner.seek(pos);
        self.check(r)
    }
}

type McapWriter = mcap::Writer<BufWriter<Guarded>>;

fn mcap_err(path: &Path, e: impl std::fmt::Display) -> RecordError {
    RecordError::Mcap {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

impl Recorder {
    /// Creates the file, writes the header, schemas, channels, attachments and the `softcut.run`
    /// metadata, flushes them to disk, and spawns the writer thread.
    pub fn create(
        path: &Path,
        meta: RecordMeta,
        attachments: Vec<Attachment>,
        queue_capacity: usize,
    ) -> Result<Recorder, RecordError> {
        if queue_capacity == 0 {
            return Err(RecordError::Capacity(queue_capacity));
        }
        let file = File::create(path).map_err(|source| RecordError::Create {
            path: path.to_path_buf(),
            source,
        })?;
        Self::create_on(path, Box::new(file), meta, attachments, queue_capacity)
    }

    /// [`Recorder::create`] on `sink` instead of a file created at `path`; `path` only names the
    /// recording in messages. For sinks that are not plain files, and for tests of write failures.
    pub fn create_on(
        path: &Path,
        sink: Box<dyn Sink>,
        meta: RecordMeta,
        attachments: Vec<Attachment>,
        queue_capacity: usize,
    ) -> Result<Recorder, RecordError> {
        if queue_capacity == 0 {
            return Err(RecordError::Capacity(queue_capacity));
        }
        let shared = Arc::new(Shared::new());
        let guarded = Guarded {
            inner: sink,
            shared: Arc::clone(&shared),
            path: path.to_path_buf(),
            failed: false,
        };
        // A failed write while creating is reported by the error returned here.
        let fail = |e: mcap::McapError| match shared.failure.get() {
            Some(f) => RecordError::Failed(f.clone()),
            None => mcap_err(path, e),
        };
        let mut w = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            // zstd's fastest level, in the writer thread itself: the loop and the camera already
            // fill the cores (2.4 % less wall time for the image dry run, a 1 % larger file).
            .compression_level(1)
            .compression_threads(0)
            .chunk_size(Some(1 << 20))
            .profile("")
            .library(format!("softcut {}", crate::build_info::short()))
            .create(BufWriter::new(guarded))
            .map_err(fail)?;
        let mut channels = [0u16; TOPIC_COUNT];
        let mut schema_ids: BTreeMap<&'static str, u16> = BTreeMap::new();
        for topic in Topic::ALL {
            let schema_id = match schema_ids.get(topic.schema_name()) {
                Some(id) => *id,
                None => {
                    let id = w
                        .add_schema(
                            topic.schema_name(),
                            "jsonschema",
                            topic.schema_json().as_bytes(),
                        )
                        .map_err(fail)?;
                    schema_ids.insert(topic.schema_name(), id);
                    id
                }
            };
            let id = w
                .add_channel(schema_id, topic.name(), "json", &BTreeMap::new())
                .map_err(fail)?;
            if let Some(slot) = channels.get_mut(topic.index()) {
                *slot = id;
            }
        }
        // Channels live in the first chunk: close it so a truncated file can still be decoded.
        w.flush().map_err(fail)?;
        for a in &attachments {
            w.attach(&mcap::Attachment {
                log_time: meta.start_unix_ns,
                create_time: meta.start_unix_ns,
                name: a.name.clone(),
                media_type: a.media_type.clone(),
                data: std::borrow::Cow::Borrowed(&a.data),
            })
            .map_err(fail)?;
        }
        w.write_metadata(&mcap::records::Metadata {
            name: "softcut.run".into(),
            metadata: run_metadata(&meta),
        })
        .map_err(fail)?;
        w.flush().map_err(fail)?;

        let (tx, rx) = sync_channel(queue_capacity);
        let epoch_ns = meta.start_unix_ns;
        let thread_shared = Arc::clone(&shared);
        let thread_path = path.to_path_buf();
        let handle = std::thread::Builder::new()
            .name("softcut-record".into())
            .spawn(move || {
                // A panic in the writer is a failure the loop must see too.
                let _guard = PanicGuard {
                    shared: Arc::clone(&thread_shared),
                    path: thread_path.clone(),
                };
                writer_loop(w, channels, rx, thread_shared, thread_path, epoch_ns)
            })
            .map_err(|source| RecordError::Create {
                path: path.to_path_buf(),
                source,
            })?;
        Ok(Recorder {
            path: path.to_path_buf(),
            tx: Some(tx),
            handle: Some(handle),
            shared,
        })
    }

    /// Serves every message written from now on to `live`'s clients too, with the bytes and
    /// the log time written to the file (the first server given stays).
    pub fn serve_live(&self, live: Arc<live::LiveServer>) {
        let _ = self.shared.live.set(live);
    }

    /// Queues a message for the writer. Never blocks: when the queue is full (or the writer has
    /// stopped, or the recording has failed) the message is dropped and counted for its topic; a
    /// time that is not finite and non-negative is dropped and counted as `invalid_time`.
    pub fn send(&self, msg: Record) {
        if t_ns(msg.t_s).is_none() {
            self.shared.invalid_time.fetch_add(1, Ordering::Relaxed);
            return;
        }
        let topic = msg.topic;
        let full = match &self.tx {
            Some(_) if self.failed() => true,
            Some(tx) => match tx.try_send(Msg::Record(msg)) {
                Ok(()) => false,
                Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => true,
            },
            None => true,
        };
        if full {
            if let Some(c) = self.shared.dropped.get(topic.index()) {
                c.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// The first write error of the recording, naming the file and the OS error (e.g.
    /// `runs/x/run.mcap: cannot write: File too large (os error 27)`), from the moment the writer
    /// met it; `None` while the recording is healthy. Once set it stays set, nothing more is
    /// written to the file, and later messages are dropped. Cheap (one atomic load while healthy):
    /// call it every tick, and stop the run when it is `Some`.
    pub fn failure(&self) -> Option<String> {
        self.shared.failure.get().cloned()
    }

    /// Whether [`Recorder::failure`] is set (one atomic load, no allocation).
    pub fn failed(&self) -> bool {
        self.shared.failure.get().is_some()
    }

    /// Messages dropped so far (all topics, and invalid times).
    pub fn dropped(&self) -> u64 {
        self.shared.snapshot().total()
    }

    /// Messages dropped so far on one topic.
    pub fn dropped_on(&self, topic: Topic) -> u64 {
        self.shared
            .dropped
            .get(topic.index())
            .map(|c| c.load(Ordering::Relaxed))
            .unwrap_or(0)
    }

    /// Closes the current chunk (call at each passage boundary). Never blocks: if the queue is
    /// full, the writer closes the chunk after the next message it takes instead.
    pub fn flush_chunk(&self) {
        if let Some(tx) = &self.tx {
            if tx.try_send(Msg::Flush).is_err() {
                self.shared.flush_requested.store(true, Ordering::Release);
            }
        }
    }

    /// Writes the summary (metadata `softcut.summary`, key `json`, plus its top-level scalars),
    /// the drop counts (metadata `softcut.drops` and one `/softcut/drops` message), and finishes
    /// the file. Waits for the writer to drain the queue. After a failure, writes nothing and
    /// returns [`RecordError::Failed`] with the text of [`Recorder::failure`].
    pub fn finish(mut self, summary: &Value) -> Result<RecordStats, RecordError> {
        self.finish_inner(Some(summary.clone()))
    }

    fn finish_inner(&mut self, summary: Option<Value>) -> Result<RecordStats, RecordError> {
        let tx = self.tx.take().ok_or(RecordError::Finished)?;
        let drops = self.shared.snapshot();
        let total_dropped = drops.total();
        // A blocking send is fine here: the run is over. If the writer is gone, join reports why.
        let _ = tx.send(Msg::Finish { summary, drops });
        drop(tx);
        let handle = self.handle.take().ok_or(RecordError::Finished)?;
        let joined = handle.join();
        if let Some(f) = self.shared.failure.get() {
            return Err(RecordError::Failed(f.clone()));
        }
        let outcome = joined.map_err(|_| RecordError::WriterPanicked {
            path: self.path.clone(),
        })??;
        let bytes = std::fs::metadata(&self.path).map(|m| m.len()).unwrap_or(0);
        Ok(RecordStats {
            messages: outcome.messages,
            dropped: total_dropped,
            bytes,
        })
    }
}

impl Drop for Recorder {
    /// Finishes the file (without a `softcut.summary`) if [`Recorder::finish`] was not called.
    fn drop(&mut self) {
        if self.tx.is_some() {
            let _ = self.finish_inner(None);
        }
    }
}

/// Marks the recording failed if the writer thread unwinds.
struct PanicGuard {
    shared: Arc<Shared>,
    path: PathBuf,
}

impl Drop for PanicGuard {
    fn drop(&mut self) {
        if std::thread::panicking() {
            let path = &self.path;
            self.shared
                .fail(|| format!("{}: the recording's writer thread failed", path.display()));
        }
    }
}

fn run_metadata(meta: &RecordMeta) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    m.insert("softcut_version".into(), meta.softcut_version.clone());
    // Which binary wrote the file (the recorder is always this binary).
    m.insert("git_commit".into(), crate::build_info::GIT_COMMIT.into());
    m.insert("git_dirty".into(), crate::build_info::GIT_DIRTY.into());
    m.insert("build_profile".into(), crate::build_info::PROFILE.into());
    m.insert("plan_file".into(), meta.plan_file.clone());
    m.insert("plan_sha256".into(), meta.plan_sha256.clone());
    m.insert(
        "seed".into(),
        meta.seed.map(|s| s.to_string()).unwrap_or_default(),
    );
    m.insert(
        "command_line".into(),
        serde_json::to_string(&meta.command_line).unwrap_or_default(),
    );
    // Where the run's t = 0 sits on the wall clock: message times minus this are the run's.
    m.insert("start_unix_ns".into(), meta.start_unix_ns.to_string());
    m.insert(
        "start_time".into(),
        run_dir::utc_rfc3339(meta.start_unix_ns / 1_000_000_000),
    );
    m
}

/// Adds `epoch_ns` to every `{sec, nsec}` object held under a `timestamp` key, at any depth (the
/// Foxglove messages nest them: a FrameTransforms' transforms, a SceneUpdate's entities).
fn stamp(v: &mut Value, epoch_ns: u64) {
    match v {
        Value::Object(map) => {
            for (k, child) in map.iter_mut() {
                if k == "timestamp" {
                    if let (Some(sec), Some(nsec)) = (
                        child.get("sec").and_then(Value::as_u64),
                        child.get("nsec").and_then(Value::as_u64),
                    ) {
                        let ns = sec
                            .saturating_mul(1_000_000_000)
                            .saturating_add(nsec)
                            .saturating_add(epoch_ns);
                        *child = serde_json::json!({
                            "sec": ns / 1_000_000_000,
                            "nsec": ns % 1_000_000_000,
                        });
                        continue;
                    }
                }
                stamp(child, epoch_ns);
            }
        }
        Value::Array(items) => items.iter_mut().for_each(|c| stamp(c, epoch_ns)),
        _ => {}
    }
}

/// Metadata map of the run summary: `json` holds the whole document, the top-level scalars are
/// repeated as their own keys so they read directly in Foxglove's metadata view.
fn summary_metadata(summary: &Value) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    m.insert("json".into(), summary.to_string());
    if let Value::Object(obj) = summary {
        for (k, v) in obj {
            match v {
                Value::String(s) => {
                    m.insert(k.clone(), s.clone());
                }
                Value::Number(_) | Value::Bool(_) | Value::Null => {
                    m.insert(k.clone(), v.to_string());
                }
                _ => {}
            }
        }
    }
    m
}

struct WriterState {
    w: McapWriter,
    channels: [u16; TOPIC_COUNT],
    sequence: u32,
    messages: u64,
    /// The latest message time, since the run's start (ns).
    last_ns: u64,
    path: PathBuf,
    /// [`RecordMeta::start_unix_ns`].
    epoch_ns: u64,
    shared: Arc<Shared>,
}

impl WriterState {
    /// Writes `payload` at `t_ns` since the run's start: log time, publish time and the
    /// payload's timestamps stamped with the run's wall-clock start.
    fn write(&mut self, topic: Topic, t_ns: u64, mut payload: Value) -> Result<(), RecordError> {
        if self.epoch_ns > 0 {
            stamp(&mut payload, self.epoch_ns);
        }
        let log_time = t_ns.saturating_add(self.epoch_ns);
        let data = serde_json::to_vec(&payload).map_err(|e| mcap_err(&self.path, e))?;
        let channel_id = self.channels.get(topic.index()).copied().unwrap_or(0);
        self.sequence = self.sequence.wrapping_add(1);
        self.w
            .write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id,
                    sequence: self.sequence,
                    log_time,
                    publish_time: log_time,
                },
                &data,
            )
            .map_err(|e| mcap_err(&self.path, e))?;
        if let Some(live) = self.shared.live.get() {
            live.publish(topic, log_time, &data);
        }
        self.messages += 1;
        self.last_ns = self.last_ns.max(t_ns);
        Ok(())
    }

    fn finish(
        &mut self,
        summary: Option<Value>,
        drops: &DropCounts,
    ) -> Result<WriterOutcome, RecordError> {
        let mut by_topic = serde_json::Map::new();
        for (t, n) in Topic::ALL.iter().zip(drops.by_topic.iter()) {
            by_topic.insert(t.name().into(), Value::from(*n));
        }
        let drops_msg = serde_json::json!({
            "timestamp": fox::time(self.last_ns as f64 * 1e-9),
            "total": drops.total(),
            "by_topic": Value::Object(by_topic.clone()),
            "invalid_time": drops.invalid_time,
        });
        self.write(Topic::Drops, self.last_ns, drops_msg)?;
        let mut dm = BTreeMap::new();
        dm.insert("total".to_string(), drops.total().to_string());
        dm.insert("invalid_time".to_string(), drops.invalid_time.to_string());
        for (k, v) in by_topic {
            dm.insert(k, v.to_string());
        }
        self.w
            .write_metadata(&mcap::records::Metadata {
                name: "softcut.drops".into(),
                metadata: dm,
            })
            .map_err(|e| mcap_err(&self.path, e))?;
        if let Some(summary) = summary {
            self.w
                .write_metadata(&mcap::records::Metadata {
                    name: "softcut.summary".into(),
                    metadata: summary_metadata(&summary),
                })
                .map_err(|e| mcap_err(&self.path, e))?;
        }
        self.w.finish().map_err(|e| mcap_err(&self.path, e))?;
        Ok(WriterOutcome {
            messages: self.messages,
        })
    }
}

fn writer_loop(
    w: McapWriter,
    channels: [u16; TOPIC_COUNT],
    rx: Receiver<Msg>,
    shared: Arc<Shared>,
    path: PathBuf,
    epoch_ns: u64,
) -> Result<WriterOutcome, RecordError> {
    let mut st = WriterState {
        w,
        channels,
        sequence: 0,
        messages: 0,
        last_ns: 0,
        path,
        epoch_ns,
        shared: Arc::clone(&shared),
    };
    let mut last_flush = Instant::now();
    let mut dirty = false;
    // The first error ends the recording: the file keeps what was written before it (a readable
    // prefix; the writer refuses every later byte), the failure is published for the loop, and
    // the thread ends, so later messages are dropped and counted by `send`.
    let stop = |e: RecordError| -> RecordError {
        shared.fail(|| e.to_string());
        RecordError::Failed(shared.failure.get().cloned().unwrap_or_default())
    };
    loop {
        // A chunk open longer than FLUSH_INTERVAL is closed even inside a long passage, so a crash
        // loses at most that much.
        if dirty && last_flush.elapsed() >= FLUSH_INTERVAL {
            st.w.flush().map_err(|e| stop(mcap_err(&st.path, e)))?;
            dirty = false;
            last_flush = Instant::now();
        }
        let msg = match rx.try_recv() {
            Ok(m) => m,
            Err(TryRecvError::Empty) => {
                std::thread::sleep(POLL_INTERVAL);
                continue;
            }
            Err(TryRecvError::Disconnected) => break,
        };
        match msg {
            Msg::Record(r) => {
                let ns = t_ns(r.t_s).unwrap_or(0);
                st.write(r.topic, ns, r.payload).map_err(stop)?;
                dirty = true;
                if shared.flush_requested.swap(false, Ordering::AcqRel) {
                    st.w.flush().map_err(|e| stop(mcap_err(&st.path, e)))?;
                    dirty = false;
                    last_flush = Instant::now();
                }
            }
            Msg::Flush => {
                st.w.flush().map_err(|e| stop(mcap_err(&st.path, e)))?;
                dirty = false;
                last_flush = Instant::now();
            }
            Msg::Finish { summary, drops } => return st.finish(summary, &drops).map_err(stop),
        }
    }
    // Every sender is gone without a Finish (cannot happen through Recorder, kept for safety).
    let drops = shared.snapshot();
    st.finish(None, &drops).map_err(stop)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn times_convert_to_nanoseconds_or_are_rejected() {
        assert_eq!(t_ns(0.0), Some(0));
        assert_eq!(t_ns(1.5), Some(1_500_000_000));
        assert_eq!(t_ns(2e-9), Some(2));
        assert_eq!(t_ns(-1e-3), None);
        assert_eq!(t_ns(f64::NAN), None);
        assert_eq!(t_ns(f64::INFINITY), None);
        assert_eq!(t_ns(1e12), None, "beyond u64 nanoseconds");
    }

    #[test]
    fn topics_are_distinct_and_round_trip_by_name() {
        for (k, t) in Topic::ALL.iter().enumerate() {
            assert_eq!(t.index(), k);
            assert_eq!(Topic::from_name(t.name()), Some(*t));
        }
        let mut names: Vec<&str> = Topic::ALL.iter().map(|t| t.name()).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), TOPIC_COUNT);
        assert_eq!(Topic::from_name("/nope"), None);
        fn send_sync<T: Send + Sync>() {}
        send_sync::<Recorder>();
    }

    /// A file that cannot grow past `limit` bytes, as under `ulimit -f` with SIGXFSZ ignored: a
    /// write is cut at the limit, and a write at the limit fails with EFBIG ("File too large").
    struct Limited {
        file: File,
        limit: u64,
    }

    impl Write for Limited {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            let pos = self.file.stream_position()?;
            let room = self.limit.saturating_sub(pos);
            if room == 0 && !buf.is_empty() {
                return Err(std::io::Error::from_raw_os_error(27));
            }
            let n = buf.len().min(usize::try_from(room).unwrap_or(usize::MAX));
            self.file.write(&buf[..n])
        }
        fn flush(&mut self) -> std::io::Result<()> {
            self.file.flush()
        }
    }

    impl Seek for Limited {
        fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
            self.file.seek(pos)
        }
    }

    fn meta() -> RecordMeta {
        RecordMeta {
            softcut_version: "0.1.0".into(),
            plan_file: "plan.yaml".into(),
            seed: Some(7),
            ..RecordMeta::default()
        }
    }

    const PASSAGES: u64 = 4;
    const TICKS: u64 = 200;

    /// A deterministic run: PASSAGES passages of TICKS `/control/terms` messages, a chunk each.
    fn send_passage(rec: &Recorder, p: u64) {
        for i in 0..TICKS {
            let t = (p * TICKS + i) as f64 * 0.01;
            let noise: Vec<f64> = (0..40)
                .map(|k| ((p * 7919 + i * 31 + k) % 1000) as f64 * 1e-3)
                .collect();
            rec.send(Record {
                topic: Topic::ControlTerms,
                t_s: t,
                payload: serde_json::json!({"t_s": t, "passage": p, "phase": "cut",
                    "s_m": 0.001 * i as f64, "p_OT": [0.01, 0.02, 0.03], "noise": noise}),
            });
        }
        rec.flush_chunk();
    }

    /// Chunk (start, end) offsets of the complete run written to a plain file.
    fn reference_chunks(dir: &Path) -> Vec<(u64, u64)> {
        let path = dir.join("reference.mcap");
        let rec = Recorder::create(&path, meta(), vec![], 100_000).expect("create");
        for p in 0..PASSAGES {
            send_passage(&rec, p);
        }
        rec.finish(&serde_json::json!({})).expect("finish");
        let bytes = std::fs::read(&path).expect("read");
        let summary = mcap::Summary::read(&bytes)
            .expect("summary")
            .expect("present");
        let mut c: Vec<(u64, u64)> = summary
            .chunk_indexes
            .iter()
            .map(|c| (c.chunk_start_offset, c.chunk_start_offset + c.chunk_length))
            .collect();
        c.sort_unstable();
        c
    }

    /// Waits (without a time bound on the result: the bound only keeps a broken writer from
    /// hanging the suite) until the writer thread has met the failure.
    fn wait_for_failure(rec: &Recorder) -> String {
        let give_up = Instant::now() + Duration::from_secs(120);
        loop {
            if let Some(f) = rec.failure() {
                return f;
            }
            assert!(Instant::now() < give_up, "the write error never surfaced");
            std::thread::yield_now();
        }
    }

    #[test]
    fn every_time_is_stamped_with_the_runs_wall_clock_start() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("run.mcap");
        // 2026-12-17T09:20:00Z and 123 ms.
        let epoch: u64 = 1_797_499_200_123_000_000;
        let rec = Recorder::create(
            &path,
            RecordMeta {
                start_unix_ns: epoch,
                ..meta()
            },
            vec![Attachment {
                name: "plan.yaml".into(),
                media_type: "application/yaml".into(),
                data: b"a: 1".to_vec(),
            }],
            100,
        )
        .expect("create");
        let tool = nalgebra::Isometry3::translation(0.1, 0.2, 0.3);
        rec.send(Record {
            topic: Topic::Tf,
            t_s: 1.25,
            payload: fox::frame_transforms(1.25, &[("world", "tool", &tool)]),
        });
        rec.send(Record {
            topic: Topic::ControlTerms,
            t_s: 2.0,
            payload: serde_json::json!({"t_s": 2.0, "timestamp": fox::time(2.0), "nested": [{"timestamp": "not a time"}]}),
        });
        rec.finish(&serde_json::json!({})).expect("finish");
        let bytes = std::fs::read(&path).expect("read");
        let mut seen = 0;
        for m in mcap::MessageStream::new(&bytes).expect("mcap") {
            let m = m.expect("message");
            assert_eq!(m.log_time, m.publish_time);
            assert!(m.log_time >= epoch, "{}", m.log_time);
            let v: Value = serde_json::from_slice(&m.data).expect("JSON");
            let ns = |ts: &Value| {
                ts["sec"].as_u64().expect("sec") * 1_000_000_000
                    + ts["nsec"].as_u64().expect("nsec")
            };
            match m.channel.topic.as_str() {
                "/tf" => {
                    assert_eq!(m.log_time, epoch + 1_250_000_000);
                    assert_eq!(ns(&v["transforms"][0]["timestamp"]), m.log_time);
                    seen += 1;
                }
                "/control/terms" => {
                    assert_eq!(m.log_time, epoch + 2_000_000_000);
                    assert_eq!(ns(&v["timestamp"]), m.log_time);
                    // The run's own time and what is not a {sec, nsec} stay as they were.
                    assert_eq!(v["t_s"], 2.0);
                    assert_eq!(v["nested"][0]["timestamp"], "not a time");
                    seen += 1;
                }
                "/softcut/drops" => {
                    assert_eq!(m.log_time, epoch + 2_000_000_000);
                    assert_eq!(ns(&v["timestamp"]), m.log_time);
                    seen += 1;
                }
                other => panic!("unexpected topic {other}"),
            }
        }
        assert_eq!(seen, 3);
        let summary = mcap::Summary::read(&bytes)
            .expect("summary")
            .expect("present");
        let run = summary
            .metadata_indexes
            .iter()
            .find(|i| i.name == "softcut.run")
            .expect("softcut.run");
        let meta = mcap::read::metadata(&bytes, run).expect("metadata");
        assert_eq!(meta.metadata["start_unix_ns"], epoch.to_string());
        assert_eq!(meta.metadata["start_time"], "2026-12-17T09:20:00Z");
        for a in &summary.attachment_indexes {
            assert_eq!((a.log_time, a.create_time), (epoch, epoch));
        }
    }

    #[test]
    fn the_first_write_error_stops_the_recording_names_the_file_and_keeps_it_readable() {
        let dir = tempfile::tempdir().expect("tempdir");
        let chunks = reference_chunks(dir.path());
        // Channels, metadata, one chunk per passage, the drops message.
        assert_eq!(chunks.len(), PASSAGES as usize + 2, "{chunks:?}");
        // The file may not grow past the middle of passage 2's chunk.
        let (start, end) = chunks[3];
        let limit = (start + end) / 2;
        let path = dir.path().join("run.mcap");
        let file = File::create(&path).expect("create");
        let rec = Recorder::create_on(
            &path,
            Box::new(Limited { file, limit }),
            meta(),
            vec![],
            100_000,
        )
        .expect("the header fits");
        assert_eq!(rec.failure(), None);
        assert!(!rec.failed());
        for p in 0..3 {
            send_passage(&rec, p);
        }
        let failure = wait_for_failure(&rec);
        assert!(rec.failed());
        assert!(failure.contains(&path.display().to_string()), "{failure}");
        assert!(
            failure.contains("File too large (os error 27)"),
            "{failure}"
        );
        // Messages after the failure are dropped and counted, never queued.
        let before = rec.dropped();
        send_passage(&rec, 3);
        assert_eq!(rec.dropped(), before + TICKS);
        assert_eq!(rec.failure().as_deref(), Some(failure.as_str()), "set once");
        let e = rec.finish(&serde_json::json!({})).expect_err("failed");
        assert_eq!(e.to_string(), failure);
        // Nothing was written past the failure: not the rest of the chunk, nor a summary section
        // (finishing and dropping the MCAP writer would try both).
        assert_eq!(std::fs::metadata(&path).expect("stat").len(), limit);
        // What was written reads back: every passage before the failed chunk, whole.
        let run = crate::report::read_run(&path).expect("read_run");
        assert!(run.truncated);
        assert_eq!(run.passages(), vec![0, 1]);
        assert_eq!(run.terms.len(), 2 * TICKS as usize);
        assert_eq!(run.metadata["softcut.run"]["seed"], "7");
        let bytes = std::fs::read(&path).expect("read");
        let stream = mcap::MessageStream::new_with_options(
            &bytes,
            mcap::read::Options::IgnoreEndMagic.into(),
        )
        .expect("stream");
        let read: Vec<_> = stream.take_while(|m| m.is_ok()).collect();
        assert_eq!(read.len(), 2 * TICKS as usize);
    }

    #[test]
    fn a_recording_that_cannot_be_started_says_which_file() {
        let path = Path::new("/dev/full");
        if !path.exists() {
            return;
        }
        let e = Recorder::create(path, meta(), vec![], 8)
            .err()
            .expect("no space on /dev/full");
        let msg = e.to_string();
        assert!(
            msg.contains("/dev/full") && msg.contains("No space left"),
            "{msg}"
        );
    }
}
