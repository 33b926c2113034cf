//! The real cell's camera (issue 11): frames captured and their dots detected on a thread of
//! their own, the control loop reading the newest observation without ever waiting on a camera.
//!
//! Two [`VisionFeed`]s, both built by [`open_feed`] from the camera calibration's `source`
//! ([`CameraSource`]):
//! - [`CaptureFeed`]: OpenCV `VideoCapture` (a device index, a video file or image sequence, a
//!   stream URL); capture, conversion to grey and [`DotDetector::detect`] on its thread.
//! - [`SimCameraFeed`]: the simulated cell's camera stream (`softcut-sim://HOST:PORT`), a small
//!   TCP protocol on loopback served by [`SimCameraServer`] (layout in [`sim_stream`]).
//!
//! Both threads hand their newest result to the loop through one [`Slot`]: the thread puts
//! (replacing an observation the loop has not taken yet: only the newest matters to the vision
//! controller, eqs. 17-19), the loop takes it at most once. The loop only ever `try_lock`s the
//! slot, which the thread holds for a pointer swap: if it is busy at that instant the
//! observation is taken on the next cycle. A thread that ends (end of a video file, a lost
//! device, a protocol error, even a panic) marks the slot ended; the loop gets that reason once
//! as an `Err` observation and no observations after it, so the controller's vision supervisor
//! reacts to the missing corrections (`vision.max_age`).
//!
//! Time: the controller wants each observation's exposure time in the cell's clock. A capture
//! thread stamps each frame with its monotonic [`Instant`] when the grab returned; the loop maps
//! it when it takes it, at cell time `t_s`: `t_exposure = t_s - (now - t_grab) - latency_s`
//! (the calibration's `latency`). The simulated stream carries the exposure time in cell
//! seconds already.
//!
//! # Wiring
//! `softcut run` (the loop's side):
//! - [`open_plan_feed`]`(&Plan, Option<&CameraSource>, FeedOptions) -> Result<Box<dyn
//!   CameraFeed>, CameraError>`: the plan's camera calibration, its `source` or the one given
//!   (a connection file's camera, read by [`CameraSource::parse`]`(text, folder)`), a
//!   [`DotDetector`] for the plan's markers as the dry run builds it.
//!   [`FeedOptions::connect_timeout`] bounds reaching the simulated cell and opening a URL.
//! - A [`CameraFeed`] is a [`VisionFeed`]: `Box<dyn CameraFeed>` coerces to `Box<dyn
//!   VisionFeed>` (or lend `&mut *feed` as `&mut dyn VisionFeed`) and keeps `stats()` for the
//!   summary. [`open_feed`] is the same with an explicit capture, calibration and detector.
//!
//! `softcut sim-cell` (the server's side), [`SimCameraServer`]:
//! - `bind(addr) -> Result<SimCameraServer, CameraError>` once (the `HOST:PORT` of a
//!   [`CameraSource::SimCell`]);
//! - `send(t_exposure_s, &GrayImage) -> Result<Option<u64>, CameraError>` per frame: it takes
//!   a waiting client itself, `Ok(None)` when none is connected;
//! - `wait_ack(seq, timeout) -> Result<bool, CameraError>` in lock-step: `Ok(false)` when the
//!   ack did not come in time.
//!
//! [`CameraError`] converts into [`std::io::Error`] (`?` in an `io::Result` function) with a
//! kind that says what happened: `NotConnected`, `ConnectionAborted` (the client left),
//! `InvalidData` (not the protocol), an I/O error's own kind.
#![allow(non_snake_case)]

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, TryLockError};
use std::time::{Duration, Instant};

use crate::cell::GrayImage;
use crate::plan::model::{CameraCalibration, CameraCapture, CameraSource};
use crate::plan::Plan;
use crate::runner::camera::{Seen, VisionFeed};
use crate::vision::{self, DotDetector};

mod capture;
pub mod sim_stream;

pub use capture::CaptureFeed;
pub use sim_stream::{ProtocolError, SimCameraFeed, SimCameraServer};

/// Errors opening or serving a camera feed. Reading failures after the feed is open arrive as
/// `Err` observations through [`VisionFeed::ready`].
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    /// OpenCV could not open the source.
    #[error("cannot open {what}: {reason}")]
    Open { what: String, reason: String },
    /// No simulated cell answered at the address before the deadline.
    #[error("cannot connect to the simulated cell's camera at {addr}: {reason}")]
    Connect { addr: String, reason: String },
    /// A socket operation failed.
    #[error("camera stream {context}: {error}")]
    Io {
        context: &'static str,
        error: std::io::Error,
    },
    /// The peer sent bytes that are not the protocol.
    #[error("camera stream: {0}")]
    Protocol(#[from] ProtocolError),
    /// [`SimCameraServer::send`] or `wait_ack` with no client connected.
    #[error("camera stream: no client is connected")]
    NotConnected,
    /// The client closed or reset the connection (between acks, or with frames unread).
    #[error("camera stream: the client closed the connection")]
    Disconnected,
    /// The feed's thread could not be started.
    #[error("cannot start the camera thread: {0}")]
    Thread(String),
    /// No dot detector for the plan's camera and markers.
    #[error("cannot detect the plan's dots: {0}")]
    Detector(String),
}

impl From<CameraError> for std::io::Error {
    fn from(e: CameraError) -> Self {
        use std::io::ErrorKind;
        let kind = match &e {
            CameraError::Io { error, .. } => error.kind(),
            CameraError::Protocol(_) => ErrorKind::InvalidData,
            CameraError::NotConnected => ErrorKind::NotConnected,
            CameraError::Disconnected => ErrorKind::ConnectionAborted,
            CameraError::Connect { .. } => ErrorKind::ConnectionRefused,
            CameraError::Open { .. } | CameraError::Thread(_) | CameraError::Detector(_) => {
                ErrorKind::Other
            }
        };
        std::io::Error::new(kind, e)
    }
}

/// What [`open_feed`] needs besides the source.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FeedOptions {
    /// How long to keep trying to reach the simulated cell's camera, and OpenCV's open and read
    /// timeouts for stream URLs.
    pub connect_timeout: Duration,
}

impl Default for FeedOptions {
    fn default() -> Self {
        FeedOptions {
            connect_timeout: Duration::from_secs(10),
        }
    }
}

/// A camera feed of the real cell: a [`VisionFeed`] the loop takes observations from (as
/// `&mut dyn VisionFeed`, by upcasting), whose counters go to the run's statistics.
pub trait CameraFeed: VisionFeed + Send {
    /// The feed's counters so far.
    fn stats(&self) -> FeedStats;
    /// True once the feed's thread has ended (its reason is the next `Err` of `ready`).
    fn ended(&self) -> bool;
}

/// Opens the camera feed of `capture.source` with its own thread. `camera` gives the frame size
/// the calibration (and `detector`) expect: the simulated stream refuses larger frames. The
/// latency is applied to captured frames; the simulated stream carries exposure times.
pub fn open_feed(
    capture: &CameraCapture,
    camera: &CameraCalibration,
    detector: DotDetector,
    options: FeedOptions,
) -> Result<Box<dyn CameraFeed>, CameraError> {
    match &capture.source {
        CameraSource::SimCell(addr) => Ok(Box::new(SimCameraFeed::connect(
            addr,
            detector,
            (camera.width, camera.height),
            options.connect_timeout,
        )?)),
        source => Ok(Box::new(CaptureFeed::open(
            source,
            detector,
            capture.latency_s,
            options.connect_timeout,
        )?)),
    }
}

/// Depths along the optical axis (m) the plan's dots are looked for at: the dry run's.
pub const DOT_DEPTH_RANGE_M: (f64, f64) = (0.05, 1.0);

/// The run's camera feed: [`open_feed`] of the plan's camera calibration and capture, its
/// `source` replaced by `source` when one is given (a connection file's camera), with a
/// [`DotDetector`] sized for the plan's markers at [`DOT_DEPTH_RANGE_M`].
/// The dot detector for the plan's camera and markers: the one the dry run's rendered images
/// and a real camera's frames both go through.
pub fn plan_detector(plan: &Plan) -> Result<DotDetector, CameraError> {
    let cal = &plan.calibration;
    vision::diameter_range_px(
        &cal.camera,
        plan.object.markers.diameter_m,
        DOT_DEPTH_RANGE_M,
    )
    .and_then(|range| DotDetector::new(&cal.camera, range))
    .map_err(|e| CameraError::Detector(e.to_string()))
}

pub fn open_plan_feed(
    plan: &Plan,
    source: Option<&CameraSource>,
    options: FeedOptions,
) -> Result<Box<dyn CameraFeed>, CameraError> {
    let cal = &plan.calibration;
    let detector = plan_detector(plan)?;
    let mut capture = cal.camera_capture.clone();
    if let Some(s) = source {
        capture.source = s.clone();
    }
    open_feed(&capture, &cal.camera, detector, options)
}

/// When a frame was exposed: in the thread's monotonic clock (mapped to cell time when the loop
/// takes it) or already in cell seconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Stamp {
    /// The grab returned at this instant; the exposure was `latency_s` before it.
    Grabbed(Instant),
    /// Exposure time in the cell's clock (s).
    Cell(f64),
}

/// One result of the pipeline, waiting for the loop.
#[derive(Debug)]
pub(crate) struct Detected {
    pub stamp: Stamp,
    pub points_px: Vec<[f64; 2]>,
    pub foot_px: Vec<[f64; 2]>,
    pub image: GrayImage,
}

/// Counters of a feed, for the run's protocol statistics.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FeedStats {
    /// Frames whose dots were detected.
    pub detected: u64,
    /// Frames or errors replaced by a newer one before the loop took them.
    pub replaced: u64,
    /// Frames the pipeline could not read or detect.
    pub errors: u64,
    /// Observations the loop took.
    pub taken: u64,
}

#[derive(Default)]
struct SlotState {
    latest: Option<Result<Detected, String>>,
    ended: Option<String>,
    ended_reported: bool,
    stats: FeedStats,
}

/// The one-observation hand-over between a feed's thread and the loop.
#[derive(Clone, Default)]
pub(crate) struct Slot(Arc<Mutex<SlotState>>);

impl Slot {
    fn lock(&self) -> std::sync::MutexGuard<'_, SlotState> {
        // A thread that panicked while holding the lock left plain data: keep using it.
        self.0.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The thread's newest result; replaces one the loop has not taken.
    pub fn put(&self, item: Result<Detected, String>) {
        let mut s = self.lock();
        match &item {
            Ok(_) => s.stats.detected += 1,
            Err(_) => s.stats.errors += 1,
        }
        if s.latest.replace(item).is_some() {
            s.stats.replaced += 1;
        }
    }

    /// The thread is gone, and why (the loop is told once).
    pub fn end(&self, reason: String) {
        let mut s = self.lock();
        if s.ended.is_none() {
            s.ended = Some(reason);
        }
    }

    pub fn ended(&self) -> bool {
        self.lock().ended.is_some()
    }

    pub fn stats(&self) -> FeedStats {
        self.lock().stats
    }

    /// What the loop takes at cell time `t_s`, never waiting: the newest observation (its stamp
    /// mapped to cell time), then, once, the reason the thread ended.
    pub fn take(&self, t_s: f64, latency_s: f64) -> Vec<Result<Seen, String>> {
        let mut s = match self.0.try_lock() {
            Ok(s) => s,
            Err(TryLockError::Poisoned(e)) => e.into_inner(),
            // The thread is swapping its result in: take it on the next cycle.
            Err(TryLockError::WouldBlock) => return Vec::new(),
        };
        let mut out = Vec::new();
        if let Some(item) = s.latest.take() {
            s.stats.taken += 1;
            out.push(item.map(|d| Seen {
                t_s: exposure_time(d.stamp, t_s, Instant::now(), latency_s),
                points_px: d.points_px,
                foot_px: d.foot_px,
                image: Some(d.image),
            }));
        }
        if !s.ended_reported {
            if let Some(reason) = &s.ended {
                out.push(Err(format!("camera feed ended: {reason}")));
                s.ended_reported = true;
            }
        }
        out
    }
}

/// The exposure time in cell seconds of a frame with `stamp`, taken by the loop at cell time
/// `t_s` and local instant `now`: `t_s - (now - t_grab) - latency_s` for a grabbed frame.
pub(crate) fn exposure_time(stamp: Stamp, t_s: f64, now: Instant, latency_s: f64) -> f64 {
    match stamp {
        Stamp::Cell(t) => t,
        Stamp::Grabbed(t_grab) => {
            t_s - now.saturating_duration_since(t_grab).as_secs_f64() - latency_s
        }
    }
}

/// Marks the slot ended when the thread leaves its body, however it leaves (a panic too).
pub(crate) struct EndGuard {
    pub slot: Slot,
    pub reason: String,
}

impl Drop for EndGuard {
    fn drop(&mut self) {
        let reason = if std::thread::panicking() {
            format!("the camera thread panicked ({})", self.reason)
        } else {
            std::mem::take(&mut self.reason)
        };
        self.slot.end(reason);
    }
}

/// Asks a feed's thread to stop; dropping the feed sets it (the thread is not joined, so that
/// a blocked read cannot hold the loop: it ends at its next timeout).
#[derive(Clone, Default)]
pub(crate) struct StopFlag(Arc<AtomicBool>);

impl StopFlag {
    pub fn stop(&self) {
        self.0.store(true, Ordering::SeqCst);
    }
    pub fn is_set(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn detected(stamp: Stamp) -> Detected {
        Detected {
            stamp,
            points_px: vec![[1.0, 2.0]],
            foot_px: Vec::new(),
            image: GrayImage {
                width: 1,
                height: 1,
                data: vec![7],
            },
        }
    }

    #[test]
    fn the_newest_observation_is_taken_once_then_the_end_once() {
        let slot = Slot::default();
        assert!(slot.take(0.0, 0.0).is_empty());
        slot.put(Ok(detected(Stamp::Cell(1.0))));
        slot.put(Err("bad frame".into()));
        slot.put(Ok(detected(Stamp::Cell(2.0))));
        let got = slot.take(5.0, 0.03);
        assert_eq!(got.len(), 1);
        let seen = got[0].as_ref().expect("an observation");
        assert_eq!(seen.t_s, 2.0, "cell stamps are not shifted by the latency");
        assert_eq!(seen.points_px, vec![[1.0, 2.0]]);
        assert!(slot.take(5.1, 0.03).is_empty(), "taken once");
        slot.end("end of video file".into());
        slot.end("a second reason is ignored".into());
        let got = slot.take(5.2, 0.03);
        assert_eq!(
            got,
            vec![Err("camera feed ended: end of video file".into())]
        );
        assert!(slot.take(5.3, 0.03).is_empty(), "the end is reported once");
        assert_eq!(
            slot.stats(),
            FeedStats {
                detected: 2,
                replaced: 2,
                errors: 1,
                taken: 1
            }
        );
    }

    #[test]
    fn grabbed_frames_map_to_the_cell_clock() {
        let t_grab = Instant::now();
        let now = t_grab + Duration::from_millis(12);
        // taken at cell time 10 s, 12 ms after the grab, 30 ms latency: exposed at 9.958 s
        let t = exposure_time(Stamp::Grabbed(t_grab), 10.0, now, 0.03);
        assert!((t - 9.958).abs() < 1e-9, "{t}");
        // a clock that went backwards counts as no time since the grab
        let t = exposure_time(Stamp::Grabbed(now), 10.0, t_grab, 0.03);
        assert!((t - 9.97).abs() < 1e-12, "{t}");
        assert_eq!(exposure_time(Stamp::Cell(3.5), 10.0, now, 0.03), 3.5);
    }

    #[test]
    fn a_panicking_thread_ends_the_slot() {
        let slot = Slot::default();
        let s2 = slot.clone();
        let h = std::thread::spawn(move || {
            let _guard = EndGuard {
                slot: s2,
                reason: "capture loop".into(),
            };
            panic!("boom");
        });
        assert!(h.join().is_err());
        assert!(slot.ended());
        let got = slot.take(0.0, 0.0);
        assert_eq!(got.len(), 1);
        let e = got[0].as_ref().expect_err("the end");
        assert!(e.contains("panicked"), "{e}");
    }
}
