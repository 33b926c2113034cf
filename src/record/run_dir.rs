//! The directory a run records into: one run at a time, and never mixed with another run's files.
//!
//! [`RunDir::open`] makes (or picks) the directory, locks it for this process and refuses a
//! directory that still holds another run's files unless `force` is given, in which case it
//! deletes those files first. `softcut dry-run` and `softcut run` both open their `--out` with it.
//!
//! The lock is the file [`LOCK_FILE`] in the directory: JSON naming the process that holds it
//! (pid, start time, command line, host). It is written under a temporary name, locked with
//! `flock` and then hard-linked into place, which fails when a lock already exists (the O_EXCL of
//! links), so the lock file is never seen half-written. The kernel drops the `flock` when its
//! process ends, however it ends: a lock file whose `flock` can be taken belongs to a run that
//! died without removing it (killed, power cut). Such a stale lock is removed (while holding its
//! `flock`, so two runs cannot both remove it) and reported; a lock whose process is alive is
//! never touched. The holder removes its lock when the [`RunDir`] is dropped.

use std::fs::{self, File, OpenOptions};
use std::io::{self, Read, Write};
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// Name of the lock file inside a run directory.
pub const LOCK_FILE: &str = ".softcut.lock";

/// The cell's URDF a recorded run writes beside run.mcap (`crate::urdf`).
pub const CELL_URDF: &str = "cell.urdf";

/// What a run writes into its directory; a directory holding any of them holds a run.
pub const RUN_FILES: [&str; 8] = [
    "run.mcap",
    "summary.json",
    CELL_URDF,
    "report",
    "tune.json",
    "tuned.yaml",
    "pareto.svg",
    "index.html",
];

/// Temporary name summary.json is written under before it is renamed into place.
pub const SUMMARY_TMP: &str = ".summary.json.tmp";

/// Highest suffix tried for a fresh directory name (`<stem>-2` ... `<stem>-MAX_SUFFIX`).
pub const MAX_SUFFIX: u32 = 1000;

/// Largest lock file read (a lock is a few hundred bytes).
const LOCK_READ_LIMIT: u64 = 64 << 10;

/// The run that holds (or held) a lock.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct LockHolder {
    pub pid: u32,
    /// UTC, `YYYYMMDDTHHMMSSZ`.
    pub started: String,
    pub started_unix_s: u64,
    pub command: Vec<String>,
    #[serde(default)]
    pub host: String,
    /// Linux boot id of the holder's machine (a pid means nothing after a reboot).
    #[serde(default)]
    pub boot_id: String,
    /// Start time of the holder's process in clock ticks since boot (tells a reused pid apart).
    #[serde(default)]
    pub proc_start_ticks: Option<u64>,
}

impl std::fmt::Display for LockHolder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "pid {}", self.pid)?;
        if !self.host.is_empty() {
            write!(f, " on {}", self.host)?;
        }
        write!(f, ", started {}", self.started)?;
        if !self.command.is_empty() {
            write!(f, ", command `{}`", self.command.join(" "))?;
        }
        Ok(())
    }
}

impl LockHolder {
    /// This process.
    pub fn this_process(command: &[String]) -> LockHolder {
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        LockHolder {
            pid: std::process::id(),
            started: utc_stamp(now),
            started_unix_s: now,
            command: command.to_vec(),
            host: hostname(),
            boot_id: boot_id(),
            proc_start_ticks: proc_start_ticks("self"),
        }
    }

    /// Whether the holder's process still runs, when this machine can tell: `None` for another
    /// host or without /proc.
    fn alive_here(&self) -> Option<bool> {
        if self.host != hostname() || !Path::new("/proc/self").exists() {
            return None;
        }
        let boot = boot_id();
        if !self.boot_id.is_empty() && !boot.is_empty() && self.boot_id != boot {
            return Some(false);
        }
        let pid = self.pid.to_string();
        if !Path::new("/proc").join(&pid).exists() {
            return Some(false);
        }
        match (self.proc_start_ticks, proc_start_ticks(&pid)) {
            (Some(a), Some(b)) => Some(a == b),
            _ => Some(true),
        }
    }
}

fn read_trimmed(path: &str) -> String {
    fs::read_to_string(path)
        .map(|s| s.trim().to_string())
        .unwrap_or_default()
}

fn hostname() -> String {
    let h = read_trimmed("/proc/sys/kernel/hostname");
    if h.is_empty() {
        read_trimmed("/etc/hostname")
    } else {
        h
    }
}

fn boot_id() -> String {
    read_trimmed("/proc/sys/kernel/random/boot_id")
}

/// Field 22 of /proc/<pid>/stat (starttime), read after the command name's closing parenthesis.
fn proc_start_ticks(pid: &str) -> Option<u64> {
    let s = fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let after = s.get(s.rfind(')')? + 1..)?;
    after.split_whitespace().nth(19)?.parse().ok()
}

/// `YYYYMMDDTHHMMSSZ` from seconds since the epoch (civil-from-days, proleptic Gregorian).
pub fn utc_stamp(secs: u64) -> String {
    let (y, m, d, hh, mm, ss) = civil(secs);
    format!("{y:04}{m:02}{d:02}T{hh:02}{mm:02}{ss:02}Z")
}

/// `YYYY-MM-DDTHH:MM:SSZ` (RFC 3339, UTC) from seconds since the epoch.
pub fn utc_rfc3339(secs: u64) -> String {
    let (y, m, d, hh, mm, ss) = civil(secs);
    format!("{y:04}-{m:02}-{d:02}T{hh:02}:{mm:02}:{ss:02}Z")
}

/// Year, month, day, hour, minute, second (UTC) of seconds since the epoch.
fn civil(secs: u64) -> (i64, i64, i64, u64, u64, u64) {
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    (y, m, d, rem / 3600, (rem / 60) % 60, rem % 60)
}

/// Where a run is to record.
#[derive(Debug, Clone, Copy)]
pub enum OutDir<'a> {
    /// This directory (`--out DIR`), created if missing; it may hold unrelated files.
    Given(&'a Path),
    /// A new directory `parent/stem`, or `parent/stem-2`, `-3` ... when taken, chosen atomically
    /// (`create_dir` fails on a name that exists, so two runs never get the same one).
    Fresh { parent: &'a Path, stem: &'a str },
}

/// Why a run directory cannot be used. Every message names the directory.
#[derive(Debug, thiserror::Error)]
pub enum RunDirError {
    #[error("cannot create the output directory {}: {source}", .path.display())]
    Create { path: PathBuf, source: io::Error },
    #[error("no free output directory name: {}-2 ... -{MAX_SUFFIX} all exist", .base.display())]
    NoFreeName { base: PathBuf },
    #[error(
        "{} is in use by another run: {holder} (lock file {}); wait for it to end, or choose another --out",
        .dir.display(), .lock.display()
    )]
    Locked {
        dir: PathBuf,
        lock: PathBuf,
        holder: Box<LockHolder>,
    },
    #[error(
        "{} is locked by {} but the lock cannot be read ({why}); if no softcut run is writing there, remove the lock file",
        .dir.display(), .lock.display()
    )]
    LockUnreadable {
        dir: PathBuf,
        lock: PathBuf,
        why: String,
    },
    #[error("cannot lock {} ({}): {source}", .dir.display(), .lock.display())]
    Lock {
        dir: PathBuf,
        lock: PathBuf,
        source: io::Error,
    },
    #[error(
        "{} holds another run ({}): choose another --out, or pass --force to delete these files and record there",
        .dir.display(), .found.join(", ")
    )]
    HoldsRun { dir: PathBuf, found: Vec<String> },
    #[error("--force: cannot remove {} of the previous run: {source}", .path.display())]
    Clear { path: PathBuf, source: io::Error },
}

/// A run directory locked by this process. Dropping it removes the lock.
#[derive(Debug)]
pub struct RunDir {
    path: PathBuf,
    lock: DirLock,
    stale: Option<LockHolder>,
    cleared: Vec<PathBuf>,
}

impl RunDir {
    /// [`RunDir::lock`] then [`RunDir::claim`]: the directory, locked, holding no other run.
    pub fn open(
        out: OutDir<'_>,
        force: bool,
        command_line: &[String],
    ) -> Result<RunDir, RunDirError> {
        let mut dir = RunDir::lock(out, command_line)?;
        dir.claim(force)?;
        Ok(dir)
    }

    /// Makes or picks the directory and locks it. A stale lock of a run that no longer exists is
    /// removed (see [`RunDir::stale_lock`]); a live one is an error naming its holder.
    /// `command_line` is recorded in the lock for whoever finds it held.
    pub fn lock(out: OutDir<'_>, command_line: &[String]) -> Result<RunDir, RunDirError> {
        let path = match out {
            OutDir::Given(p) => {
                fs::create_dir_all(p).map_err(|source| RunDirError::Create {
                    path: p.to_path_buf(),
                    source,
                })?;
                p.to_path_buf()
            }
            OutDir::Fresh { parent, stem } => fresh_dir(parent, stem)?,
        };
        let (lock, stale) = acquire(&path, command_line)?;
        Ok(RunDir {
            path,
            lock,
            stale,
            cleared: Vec::new(),
        })
    }

    /// Checks the locked directory holds no other run's files ([`RUN_FILES`]): with `force` they
    /// are deleted (see [`RunDir::cleared`]), without it the directory is refused.
    pub fn claim(&mut self, force: bool) -> Result<(), RunDirError> {
        let found = previous_run(&self.path);
        if !found.is_empty() {
            if !force {
                return Err(RunDirError::HoldsRun {
                    dir: self.path.clone(),
                    found: found
                        .iter()
                        .map(|(name, is_dir)| {
                            if *is_dir {
                                format!("{name}/")
                            } else {
                                name.clone()
                            }
                        })
                        .collect(),
                });
            }
            for (name, is_dir) in found {
                let p = self.path.join(&name);
                let r = if is_dir {
                    fs::remove_dir_all(&p)
                } else {
                    fs::remove_file(&p)
                };
                match r {
                    Ok(()) => self.cleared.push(p),
                    Err(e) if e.kind() == io::ErrorKind::NotFound => {}
                    Err(source) => return Err(RunDirError::Clear { path: p, source }),
                }
            }
        }
        // A summary.json.tmp left by an earlier failed write is no run, but not this run's either.
        let _ = fs::remove_file(self.path.join(SUMMARY_TMP));
        Ok(())
    }

    /// The directory.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The lock file this process holds.
    pub fn lock_file(&self) -> &Path {
        &self.lock.path
    }

    /// The run whose stale lock was removed to open the directory, if any.
    pub fn stale_lock(&self) -> Option<&LockHolder> {
        self.stale.as_ref()
    }

    /// Files and directories of a previous run deleted by `force`.
    pub fn cleared(&self) -> &[PathBuf] {
        &self.cleared
    }

    /// Writes `text` as `name` in the directory: under a temporary name first, then renamed into
    /// place, so a failed write (full disk) leaves no partial file. Errors name the final path.
    pub fn write_file_atomically(&self, name: &str, text: &[u8]) -> Result<PathBuf, WriteError> {
        let dest = self.path.join(name);
        let tmp = self.path.join(if name == "summary.json" {
            SUMMARY_TMP.to_string()
        } else {
            format!(".{name}.tmp")
        });
        let result = (|| {
            let mut f = File::create(&tmp)?;
            f.write_all(text)?;
            f.sync_all()?;
            fs::rename(&tmp, &dest)
        })();
        match result {
            Ok(()) => Ok(dest),
            Err(source) => {
                let _ = fs::remove_file(&tmp);
                Err(WriteError { path: dest, source })
            }
        }
    }
}

/// A file of the run directory could not be written.
#[derive(Debug, thiserror::Error)]
#[error("cannot write {}: {source}", .path.display())]
pub struct WriteError {
    pub path: PathBuf,
    pub source: io::Error,
}

/// Names of [`RUN_FILES`] present in `dir`, with whether each is a directory (a symlink is not:
/// only the link is removed).
fn previous_run(dir: &Path) -> Vec<(String, bool)> {
    RUN_FILES
        .iter()
        .filter_map(|name| {
            let m = fs::symlink_metadata(dir.join(name)).ok()?;
            Some((name.to_string(), m.is_dir()))
        })
        .collect()
}

fn fresh_dir(parent: &Path, stem: &str) -> Result<PathBuf, RunDirError> {
    fs::create_dir_all(parent).map_err(|source| RunDirError::Create {
        path: parent.to_path_buf(),
        source,
    })?;
    for k in 1..=MAX_SUFFIX {
        let p = if k == 1 {
            parent.join(stem)
        } else {
            parent.join(format!("{stem}-{k}"))
        };
        match fs::create_dir(&p) {
            Ok(()) => return Ok(p),
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists => continue,
            Err(source) => return Err(RunDirError::Create { path: p, source }),
        }
    }
    Err(RunDirError::NoFreeName {
        base: parent.join(stem),
    })
}

/// The lock this process holds: the open lock file (holding its `flock`) and its identity.
#[derive(Debug)]
struct DirLock {
    path: PathBuf,
    file: File,
}

fn same_file(a: &fs::Metadata, b: &fs::Metadata) -> bool {
    a.dev() == b.dev() && a.ino() == b.ino()
}

impl Drop for DirLock {
    /// Removes the lock file, if it is still ours (not replaced by hand), before the `flock` goes.
    fn drop(&mut self) {
        if let (Ok(ours), Ok(there)) = (self.file.metadata(), fs::symlink_metadata(&self.path)) {
            if same_file(&ours, &there) {
                let _ = fs::remove_file(&self.path);
            }
        }
    }
}

enum Created {
    Ours(DirLock),
    Exists,
}

/// What an existing lock file says.
enum Found {
    /// It went away meanwhile: try again.
    Gone,
    Held(LockHolder),
    Unreadable(String),
    /// Nobody holds it; removed.
    Removed(LockHolder),
}

fn acquire(dir: &Path, command: &[String]) -> Result<(DirLock, Option<LockHolder>), RunDirError> {
    let lock_path = dir.join(LOCK_FILE);
    let lock_err = |source: io::Error| RunDirError::Lock {
        dir: dir.to_path_buf(),
        lock: lock_path.clone(),
        source,
    };
    let me = LockHolder::this_process(command);
    let mut text = serde_json::to_string_pretty(&me).map_err(|e| lock_err(io::Error::other(e)))?;
    text.push('\n');
    let mut stale = None;
    // A few rounds: each round either takes the lock, reports its holder, or removes a stale lock
    // (or sees one vanish) and tries again.
    for _ in 0..8 {
        match create_lock(dir, &lock_path, text.as_bytes()).map_err(lock_err)? {
            Created::Ours(lock) => return Ok((lock, stale)),
            Created::Exists => {}
        }
        match inspect(&lock_path) {
            Found::Gone => {}
            Found::Removed(h) => stale = Some(h),
            Found::Held(holder) => {
                return Err(RunDirError::Locked {
                    dir: dir.to_path_buf(),
                    lock: lock_path,
                    holder: Box::new(holder),
                })
            }
            Found::Unreadable(why) => {
                return Err(RunDirError::LockUnreadable {
                    dir: dir.to_path_buf(),
                    lock: lock_path,
                    why,
                })
            }
        }
    }
    Err(lock_err(io::Error::other(
        "the lock kept changing hands; try again",
    )))
}

/// Takes `flock` on a file of ours; an error if anything else holds it.
fn flock_own(f: &File) -> io::Result<()> {
    match f.try_lock() {
        Ok(()) => Ok(()),
        Err(fs::TryLockError::WouldBlock) => Err(io::Error::other("the new lock file is locked")),
        Err(fs::TryLockError::Error(e)) => Err(e),
    }
}

fn create_lock(dir: &Path, lock_path: &Path, text: &[u8]) -> io::Result<Created> {
    let tmp = dir.join(format!("{LOCK_FILE}.{}.tmp", std::process::id()));
    // A leftover of a process that had our pid before: it is not running (we are).
    let _ = fs::remove_file(&tmp);
    let mut f = OpenOptions::new().write(true).create_new(true).open(&tmp)?;
    let written = flock_own(&f)
        .and_then(|()| f.write_all(text))
        .and_then(|()| f.sync_all());
    if let Err(e) = written {
        let _ = fs::remove_file(&tmp);
        return Err(e);
    }
    let linked = fs::hard_link(&tmp, lock_path);
    let _ = fs::remove_file(&tmp);
    match linked {
        Ok(()) => Ok(Created::Ours(DirLock {
            path: lock_path.to_path_buf(),
            file: f,
        })),
        Err(e) if e.kind() == io::ErrorKind::AlreadyExists => Ok(Created::Exists),
        Err(_) => {
            // A file system without hard links: create the lock in place (O_EXCL) and lock it at
            // once. Someone looking between the two sees an unreadable lock and backs off.
            drop(f);
            let mut f = match OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(lock_path)
            {
                Ok(f) => f,
                Err(e) if e.kind() == io::ErrorKind::AlreadyExists => return Ok(Created::Exists),
                Err(e) => return Err(e),
            };
            let written = flock_own(&f).and_then(|()| f.write_all(text));
            if let Err(e) = written {
                let _ = fs::remove_file(lock_path);
                return Err(e);
            }
            Ok(Created::Ours(DirLock {
                path: lock_path.to_path_buf(),
                file: f,
            }))
        }
    }
}

fn inspect(lock_path: &Path) -> Found {
    let f = match File::open(lock_path) {
        Ok(f) => f,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Found::Gone,
        Err(e) => return Found::Unreadable(e.to_string()),
    };
    let mut text = String::new();
    let holder = match (&f).take(LOCK_READ_LIMIT).read_to_string(&mut text) {
        Ok(_) => serde_json::from_str::<LockHolder>(&text).ok(),
        Err(_) => None,
    };
    match f.try_lock() {
        Err(fs::TryLockError::WouldBlock) => match holder {
            Some(h) => Found::Held(h),
            None => Found::Unreadable("it is held but not readable as a softcut lock".into()),
        },
        Err(fs::TryLockError::Error(e)) => match holder {
            // No flock here: judge by the pid alone, and never remove.
            Some(h) if h.alive_here() != Some(false) => Found::Held(h),
            _ => Found::Unreadable(format!("cannot tell whether its run is alive: {e}")),
        },
        Ok(()) => {
            // Nobody holds the flock: its process ended without removing it. Still ours to judge
            // only if the name still points at this file (it was not removed and replaced).
            match (f.metadata(), fs::symlink_metadata(lock_path)) {
                (Ok(a), Ok(b)) if same_file(&a, &b) => {}
                _ => return Found::Gone,
            }
            let Some(h) = holder else {
                return Found::Unreadable(
                    "it is not a softcut lock, or it was left damaged".into(),
                );
            };
            // A file system that ignores flock: the pid, if this machine can tell, must agree.
            if h.alive_here() == Some(true) {
                return Found::Held(h);
            }
            // Removed while we hold its flock: nobody else can judge it stale meanwhile.
            match fs::remove_file(lock_path) {
                Ok(()) => Found::Removed(h),
                Err(e) if e.kind() == io::ErrorKind::NotFound => Found::Gone,
                Err(e) => {
                    Found::Unreadable(format!("its run has ended but it cannot be removed: {e}"))
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_stamp_matches_known_dates() {
        assert_eq!(utc_stamp(0), "19700101T000000Z");
        // 2026-12-14 13:35:38 UTC
        assert_eq!(utc_stamp(1_797_255_338), "20261214T133538Z");
        // 2000-02-29 23:59:59 UTC (leap day)
        assert_eq!(utc_stamp(951_868_799), "20000229T235959Z");
        assert_eq!(utc_rfc3339(951_868_799), "2000-02-29T23:59:59Z");
    }

    fn cmd(s: &str) -> Vec<String> {
        s.split(' ').map(String::from).collect()
    }

    #[test]
    fn a_second_open_names_the_holder_and_the_lock_goes_with_the_first() {
        let t = tempfile::tempdir().expect("tempdir");
        let dir = t.path().join("out");
        let first = RunDir::open(OutDir::Given(&dir), false, &cmd("softcut dry-run a.yaml"))
            .expect("first");
        assert!(dir.join(LOCK_FILE).is_file());
        let e = RunDir::open(OutDir::Given(&dir), true, &cmd("softcut dry-run b.yaml"))
            .expect_err("locked");
        let msg = e.to_string();
        assert!(matches!(e, RunDirError::Locked { .. }), "{msg}");
        assert!(
            msg.contains(&format!("pid {}", std::process::id())),
            "{msg}"
        );
        assert!(msg.contains("softcut dry-run a.yaml"), "{msg}");
        assert!(msg.contains(&dir.display().to_string()), "{msg}");
        drop(first);
        assert!(!dir.join(LOCK_FILE).exists(), "the lock goes with its run");
        let leftovers: Vec<_> = fs::read_dir(&dir).expect("dir").collect();
        assert!(leftovers.is_empty(), "{leftovers:?}");
        RunDir::open(OutDir::Given(&dir), false, &cmd("softcut")).expect("free again");
    }

    #[test]
    fn a_lock_nobody_holds_is_stale_and_removed() {
        let t = tempfile::tempdir().expect("tempdir");
        let dir = t.path();
        // A lock left by a killed run: the process is gone (pid beyond pid_max), so is its flock.
        let dead = LockHolder {
            pid: 99_999_999,
            started: "20260101T000000Z".into(),
            started_unix_s: 1_767_225_600,
            command: cmd("softcut dry-run old.yaml"),
            host: hostname(),
            boot_id: boot_id(),
            proc_start_ticks: Some(1),
        };
        fs::write(
            dir.join(LOCK_FILE),
            serde_json::to_string(&dead).expect("json"),
        )
        .expect("write");
        let rd = RunDir::open(OutDir::Given(dir), false, &cmd("softcut")).expect("stale");
        assert_eq!(rd.stale_lock(), Some(&dead));
        let now: LockHolder =
            serde_json::from_str(&fs::read_to_string(dir.join(LOCK_FILE)).expect("lock"))
                .expect("our lock");
        assert_eq!(now.pid, std::process::id());
    }

    #[test]
    fn a_damaged_lock_is_never_removed() {
        let t = tempfile::tempdir().expect("tempdir");
        fs::write(t.path().join(LOCK_FILE), b"{garbage").expect("write");
        let e = RunDir::open(OutDir::Given(t.path()), true, &[]).expect_err("unreadable");
        assert!(matches!(e, RunDirError::LockUnreadable { .. }), "{e}");
        assert!(t.path().join(LOCK_FILE).exists());
    }

    #[test]
    fn a_previous_run_is_refused_without_force_and_cleared_with_it() {
        let t = tempfile::tempdir().expect("tempdir");
        let dir = t.path();
        fs::write(dir.join("run.mcap"), b"old").expect("write");
        fs::write(dir.join("notes.txt"), b"mine").expect("write");
        fs::create_dir(dir.join("report")).expect("mkdir");
        fs::write(dir.join("report/index.html"), b"old").expect("write");
        let e = RunDir::open(OutDir::Given(dir), false, &[]).expect_err("holds a run");
        let msg = e.to_string();
        assert!(
            msg.contains("run.mcap, report/") && msg.contains("--force"),
            "{msg}"
        );
        assert!(
            !dir.join(LOCK_FILE).exists(),
            "a refused open leaves no lock"
        );
        assert!(dir.join("run.mcap").exists());
        let rd = RunDir::open(OutDir::Given(dir), true, &[]).expect("force");
        assert_eq!(rd.cleared(), [dir.join("run.mcap"), dir.join("report")]);
        assert!(!dir.join("run.mcap").exists() && !dir.join("report").exists());
        assert!(
            dir.join("notes.txt").exists(),
            "only a run's files are removed"
        );
    }

    #[test]
    fn fresh_names_take_the_next_free_suffix() {
        let t = tempfile::tempdir().expect("tempdir");
        let parent = t.path().join("runs");
        let a = RunDir::open(
            OutDir::Fresh {
                parent: &parent,
                stem: "p-1",
            },
            false,
            &[],
        )
        .expect("a");
        let b = RunDir::open(
            OutDir::Fresh {
                parent: &parent,
                stem: "p-1",
            },
            false,
            &[],
        )
        .expect("b");
        assert_eq!(a.path(), parent.join("p-1"));
        assert_eq!(b.path(), parent.join("p-1-2"));
        drop((a, b));
        // Even an empty directory of that name is taken: the next run never shares it.
        let c = RunDir::open(
            OutDir::Fresh {
                parent: &parent,
                stem: "p-1",
            },
            false,
            &[],
        )
        .expect("c");
        assert_eq!(c.path(), parent.join("p-1-3"));
    }

    #[test]
    fn summary_is_written_whole_or_not_at_all() {
        let t = tempfile::tempdir().expect("tempdir");
        let rd = RunDir::open(OutDir::Given(t.path()), false, &[]).expect("open");
        let p = rd
            .write_file_atomically("summary.json", b"{}\n")
            .expect("write");
        assert_eq!(fs::read(&p).expect("read"), b"{}\n");
        assert!(!t.path().join(SUMMARY_TMP).exists());
        // A directory where the file should go: the error names the file, nothing is left over.
        fs::create_dir(t.path().join("blocked")).expect("mkdir");
        fs::write(t.path().join("blocked/x"), b"x").expect("write");
        let e = rd
            .write_file_atomically("blocked", b"x")
            .expect_err("a non-empty directory is in the way");
        assert!(e.to_string().contains("blocked"), "{e}");
        assert!(!t.path().join(".blocked.tmp").exists());
    }
}
