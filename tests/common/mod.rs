//! What the integration tests share: running the real binary the way users do, and reading its
//! recordings back with the mcap crate.
#![allow(dead_code)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

pub fn softcut() -> Command {
    Command::new(env!("CARGO_BIN_EXE_softcut"))
}

/// A copy of the project's tasks/ and calibrations/ (the files users keep in version control) in
/// a fresh directory.
pub fn checkout() -> tempfile::TempDir {
    let dir = tempfile::tempdir().expect("tempdir");
    for sub in ["tasks", "calibrations"] {
        copy_dir(&root().join(sub), &dir.path().join(sub));
    }
    dir
}

/// A checkout with tasks/slab.yaml: the paper's plan on a 20 mm slab with a stiffer force law
/// (k_z 1.5 (mm/s)/N), which separates in ten passages without deforming the block on seeds 0
/// and 1 (at k_z 1, seed 1's foam, drawn 8.6 % softer than the plan's, deforms once), about 6 s
/// of wall time a dry run:
/// for tests of what a command does with dry runs rather than of the cut itself.
pub fn slab_checkout() -> tempfile::TempDir {
    let dir = checkout();
    let slab = dir.path().join("tasks/slab.yaml");
    std::fs::copy(dir.path().join("tasks/foam-block.yaml"), &slab).expect("copy plan");
    edit(
        &slab,
        r#"size: ["200 mm", "200 mm", "100 mm"]"#,
        r#"size: ["200 mm", "200 mm", "20 mm"]"#,
    );
    edit(&slab, r#"depths: ["100 mm"]"#, r#"depths: ["20 mm"]"#);
    edit(
        &slab,
        r#"grasp: { translation: ["100 mm", "170 mm", "100 mm"]"#,
        r#"grasp: { translation: ["100 mm", "170 mm", "20 mm"]"#,
    );
    edit(&slab, r#"k_z: "6 (mm/s)/N""#, r#"k_z: "1.5 (mm/s)/N""#);
    dir
}

/// Copies a directory tree.
pub fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("mkdir");
    for e in std::fs::read_dir(from).expect("read_dir") {
        let e = e.expect("entry");
        let target = to.join(e.file_name());
        if e.file_type().expect("type").is_dir() {
            copy_dir(&e.path(), &target);
        } else {
            std::fs::copy(e.path(), &target).expect("copy");
        }
    }
}

/// Replaces `from` by `to` in a file, which must hold `from`.
pub fn edit(path: &Path, from: &str, to: &str) {
    let text = std::fs::read_to_string(path).expect("read");
    let changed = text.replace(from, to);
    assert_ne!(changed, text, "{} holds {from}", path.display());
    std::fs::write(path, changed).expect("write");
}

/// `softcut ARGS` run in `cwd`.
pub fn in_dir(cwd: &Path, args: &[&str]) -> std::process::Output {
    softcut()
        .current_dir(cwd)
        .args(args)
        .output()
        .expect("run softcut")
}

/// One finished `softcut dry-run`.
pub struct Run {
    pub code: i32,
    pub summary: Value,
    pub dir: PathBuf,
    pub stdout: String,
    pub stderr: String,
}

/// `softcut dry-run PLAN --out <tmp>/softcut-test-<pid>-NAME EXTRA...`; the plan relative to the
/// project.
pub fn dry_run(name: &str, plan: &str, extra: &[&str]) -> Run {
    let dir = std::env::temp_dir().join(format!("softcut-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = softcut()
        .arg("dry-run")
        .arg(root().join(plan))
        .arg("--out")
        .arg(&dir)
        .args(extra)
        .output()
        .expect("run softcut");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    let text = std::fs::read_to_string(dir.join("summary.json"))
        .unwrap_or_else(|e| panic!("{name}: no summary.json ({e}); stderr: {stderr}"));
    Run {
        code: out.status.code().unwrap_or(-1),
        summary: serde_json::from_str(&text).expect("summary.json is JSON"),
        dir,
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr,
    }
}

/// A number of a JSON object, or a panic naming the key.
pub fn f(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("summary.{key} is not a number: {v}"))
}

/// Every message of a recording, by topic (schema name, count), read with the mcap crate's own
/// reader, and the file's summary section.
pub fn read_mcap(path: &Path) -> (BTreeMap<String, (String, usize)>, mcap::Summary) {
    let bytes = std::fs::read(path).expect("run.mcap");
    let mut by_topic: BTreeMap<String, (String, usize)> = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).expect("mcap") {
        let m = m.expect("message");
        let schema = m
            .channel
            .schema
            .as_ref()
            .map(|s| s.name.clone())
            .unwrap_or_default();
        by_topic
            .entry(m.channel.topic.clone())
            .or_insert((schema, 0))
            .1 += 1;
    }
    let summary = mcap::Summary::read(&bytes)
        .expect("summary section")
        .expect("the file was finished");
    (by_topic, summary)
}

/// The recording's wall-clock start (ns since the Unix epoch), from its `softcut.run` metadata.
pub fn start_unix_ns(bytes: &[u8]) -> u64 {
    let summary = mcap::Summary::read(bytes)
        .expect("summary section")
        .expect("the file was finished");
    let idx = summary
        .metadata_indexes
        .iter()
        .find(|m| m.name == "softcut.run")
        .expect("softcut.run metadata");
    let meta = mcap::read::metadata(bytes, idx).expect("metadata");
    meta.metadata["start_unix_ns"]
        .parse()
        .expect("start_unix_ns is a number")
}

/// The JSON messages of one topic, in log-time order, with their time since the run's start (s).
pub fn topic_messages(path: &Path, topic: &str) -> Vec<(f64, Value)> {
    let bytes = std::fs::read(path).expect("run.mcap");
    let start = start_unix_ns(&bytes);
    let mut out = Vec::new();
    for m in mcap::MessageStream::new(&bytes).expect("mcap") {
        let m = m.expect("message");
        if m.channel.topic == topic {
            let v: Value = serde_json::from_slice(&m.data).expect("JSON message");
            let t_ns = m
                .log_time
                .checked_sub(start)
                .expect("no message before the start");
            out.push((t_ns as f64 * 1e-9, v));
        }
    }
    out.sort_by(|a, b| a.0.total_cmp(&b.0));
    out
}

// ---- Guarded children: a timeout, an address-space limit, and the peak resident set measured.

/// How a guarded child is run.
#[derive(Debug, Clone, Copy)]
pub struct Guard {
    /// Kill the child after this long (a hang guard, not a performance assertion).
    pub timeout: std::time::Duration,
    /// `ulimit -v` in KiB: an allocation beyond it fails in the child (which then aborts) instead
    /// of eating the machine.
    pub address_space_kib: Option<u64>,
}

/// What a guarded child did.
#[derive(Debug)]
pub struct Guarded {
    /// Exit code; `None` when killed by a signal (an abort, or the timeout).
    pub code: Option<i32>,
    /// The signal that ended it (6: abort, e.g. a stack overflow or a refused allocation).
    pub signal: Option<i32>,
    pub timed_out: bool,
    pub stdout: String,
    pub stderr: String,
    /// Peak resident set of the child (VmHWM, KiB), polled from /proc/<pid>/status while it ran
    /// (so at most one poll interval of its last moments is missed).
    pub peak_rss_kib: u64,
}

impl Guarded {
    /// One line for assertion messages.
    pub fn describe(&self) -> String {
        format!(
            "code {:?}, signal {:?}, timed out {}, peak RSS {} KiB, stderr: {}",
            self.code, self.signal, self.timed_out, self.peak_rss_kib, self.stderr
        )
    }
}

/// VmHWM (KiB) of a live process, if it still has an address space.
pub fn vm_hwm_kib(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
}

/// Resident set of this process now (bytes), from /proc/self/statm.
pub fn self_resident_bytes() -> u64 {
    const PAGE: u64 = 4096;
    std::fs::read_to_string("/proc/self/statm")
        .ok()
        .and_then(|s| s.split_whitespace().nth(1).and_then(|v| v.parse().ok()))
        .map(|pages: u64| pages * PAGE)
        .unwrap_or(0)
}

/// Run `softcut ARGS...` in `cwd` under `guard`, stdin closed, output captured.
pub fn softcut_guarded<S: AsRef<std::ffi::OsStr>>(args: &[S], cwd: &Path, guard: Guard) -> Guarded {
    run_guarded(
        Path::new(env!("CARGO_BIN_EXE_softcut")),
        args,
        cwd,
        &[],
        guard,
    )
}

/// Run `PROGRAM ARGS...` in `cwd` with `envs` added, under `guard`, stdin closed, output
/// captured.
pub fn run_guarded<S: AsRef<std::ffi::OsStr>>(
    bin: &Path,
    args: &[S],
    cwd: &Path,
    envs: &[(&str, &str)],
    guard: Guard,
) -> Guarded {
    use std::io::Read;
    use std::process::Stdio;
    use std::time::{Duration, Instant};

    let mut cmd = match guard.address_space_kib {
        Some(kib) => {
            // `exec` keeps the pid, so the polling below sees softcut itself.
            let mut c = Command::new("/bin/sh");
            c.arg("-c")
                .arg(format!("ulimit -v {kib} && exec \"$0\" \"$@\""))
                .arg(bin);
            c
        }
        None => Command::new(bin),
    };
    cmd.args(args)
        .envs(envs.iter().copied())
        .current_dir(cwd)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let mut child = cmd
        .spawn()
        .unwrap_or_else(|e| panic!("spawn {}: {e}", bin.display()));
    let pid = child.id();
    let pipe = |r: Option<Box<dyn Read + Send>>| {
        std::thread::spawn(move || {
            let mut buf = Vec::new();
            if let Some(mut r) = r {
                let _ = r.read_to_end(&mut buf);
            }
            String::from_utf8_lossy(&buf).into_owned()
        })
    };
    let out = pipe(
        child
            .stdout
            .take()
            .map(|p| Box::new(p) as Box<dyn Read + Send>),
    );
    let err = pipe(
        child
            .stderr
            .take()
            .map(|p| Box::new(p) as Box<dyn Read + Send>),
    );
    let t0 = Instant::now();
    let mut peak = 0;
    let mut timed_out = false;
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait for softcut") {
            break s;
        }
        if let Some(k) = vm_hwm_kib(pid) {
            peak = peak.max(k);
        }
        if t0.elapsed() > guard.timeout {
            timed_out = true;
            let _ = child.kill();
            break child.wait().expect("wait for the killed softcut");
        }
        std::thread::sleep(Duration::from_millis(2));
    };
    Guarded {
        code: status.code(),
        signal: std::os::unix::process::ExitStatusExt::signal(&status),
        timed_out,
        stdout: out.join().unwrap_or_default(),
        stderr: err.join().unwrap_or_default(),
        peak_rss_kib: peak,
    }
}

/// Heap accounting for the test binaries that install it (`#[global_allocator] static A:
/// common::alloc::Counting = common::alloc::Counting;`): bytes live in the whole process, and per
/// thread the live bytes, their peak, and an optional hard cap beyond which an allocation fails
/// (the test binary then aborts with "memory allocation of N bytes failed" rather than let a
/// runaway allocation take the shared machine down).
pub mod alloc {
    use std::alloc::{GlobalAlloc, Layout, System};
    use std::cell::Cell;
    use std::sync::atomic::{AtomicI64, Ordering};

    pub struct Counting;

    static LIVE: AtomicI64 = AtomicI64::new(0);

    thread_local! {
        static THREAD_LIVE: Cell<i64> = const { Cell::new(0) };
        static THREAD_PEAK: Cell<i64> = const { Cell::new(0) };
        /// 0: no cap.
        static THREAD_CAP: Cell<i64> = const { Cell::new(0) };
    }

    /// Whether this thread may grow by `delta` bytes.
    fn admit(delta: i64) -> bool {
        THREAD_CAP
            .try_with(|cap| {
                let cap = cap.get();
                cap == 0
                    || THREAD_LIVE
                        .try_with(|l| l.get() + delta <= cap)
                        .unwrap_or(true)
            })
            .unwrap_or(true)
    }

    fn note(delta: i64) {
        LIVE.fetch_add(delta, Ordering::Relaxed);
        let _ = THREAD_LIVE.try_with(|l| {
            let v = l.get() + delta;
            l.set(v);
            let _ = THREAD_PEAK.try_with(|p| {
                if v > p.get() {
                    p.set(v)
                }
            });
        });
    }

    unsafe impl GlobalAlloc for Counting {
        unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
            if !admit(layout.size() as i64) {
                return std::ptr::null_mut();
            }
            let p = unsafe { System.alloc(layout) };
            if !p.is_null() {
                note(layout.size() as i64);
            }
            p
        }
        unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
            if !admit(layout.size() as i64) {
                return std::ptr::null_mut();
            }
            let p = unsafe { System.alloc_zeroed(layout) };
            if !p.is_null() {
                note(layout.size() as i64);
            }
            p
        }
        unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
            unsafe { System.dealloc(ptr, layout) };
            note(-(layout.size() as i64));
        }
        unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
            let delta = new_size as i64 - layout.size() as i64;
            if !admit(delta) {
                return std::ptr::null_mut();
            }
            let p = unsafe { System.realloc(ptr, layout, new_size) };
            if !p.is_null() {
                note(delta);
            }
            p
        }
    }

    /// Bytes allocated through the Rust allocator and not yet freed, in the whole process (C and
    /// C++ allocations, e.g. OpenCV's, are not seen: use the resident set for those).
    pub fn live_bytes() -> i64 {
        LIVE.load(Ordering::Relaxed)
    }

    /// Run `f` on this thread with at most `cap` more bytes live (an allocation beyond fails), and
    /// return its result with the peak of live bytes above the start it reached.
    pub fn measure<T>(cap: i64, f: impl FnOnce() -> T) -> (T, i64) {
        let start = THREAD_LIVE.with(Cell::get);
        THREAD_PEAK.with(|p| p.set(start));
        THREAD_CAP.with(|c| c.set(start + cap));
        /// Lifts the cap however `f` ends (a panic unwinds through here too).
        struct Uncap;
        impl Drop for Uncap {
            fn drop(&mut self) {
                let _ = THREAD_CAP.try_with(|c| c.set(0));
            }
        }
        let uncap = Uncap;
        let out = f();
        drop(uncap);
        let peak = THREAD_PEAK.with(Cell::get) - start;
        (out, peak)
    }
}
