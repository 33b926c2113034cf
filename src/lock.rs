//! Plan locks: what was reviewed, so that exactly that runs (`softcut plan PLAN --out cut.lock`,
//! then `softcut dry-run cut.lock` / `softcut run cut.lock --cell CELL`).
//!
//! A lock records the SHA-256 of the plan file and of every calibration file its load read (the
//! bytes the load validated, each file read once), the binary that checked it (version, commit,
//! dirty flag, profile) and the kinematic check's results. Paths are relative to the lock's own
//! directory, so a lock committed next to the plan works from any checkout of the repository.
//!
//! Using a lock loads the plan again from the recorded path and compares: any file whose bytes
//! differ, any file the plan now reads that the lock does not name, any locked file the plan no
//! longer reads, or a binary built from another version or commit, refuses the lock before
//! anything moves. Pure apart from [`read`] (one bounded file read) and [`canonical`] (the
//! filesystem's view of a path); the clock and the terminal stay in `cli`.

use std::path::{Component, Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::feasibility::{Feasibility, PassagePlan, Problem};
use crate::plan::{Loaded, STDIN_NAME};

/// Version of the lock format (`softcut_lock` in the file).
pub const LOCK_FORMAT: u32 = 1;

/// Largest lock file read (64 KiB: a lock names a handful of files).
pub const MAX_LOCK_BYTES: u64 = 64 * 1024;

/// A plan lock, as written to and read from its JSON file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanLock {
    /// Format version: [`LOCK_FORMAT`].
    pub softcut_lock: u32,
    /// When the lock was written (UTC, RFC 3339), for people; never compared.
    pub created_utc: String,
    /// The binary that checked the plan.
    pub softcut: BuildRef,
    /// The plan file, relative to the lock's directory.
    pub plan: LockedFile,
    /// Every calibration file the plan's load read, in the order it read them.
    pub calibrations: Vec<LockedFile>,
    /// The kinematic check (`softcut plan`) as it was when the lock was written.
    pub check: LockedCheck,
}

/// Which binary: what `softcut --version` prints, field by field.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BuildRef {
    pub version: String,
    /// 40 hex digits, or `unknown` for a build without git.
    pub commit: String,
    /// Whether the binary's inputs differed from the commit; null when unknown (no git).
    pub dirty: Option<bool>,
    pub profile: String,
}

impl BuildRef {
    /// This binary.
    pub fn current() -> BuildRef {
        use crate::build_info as b;
        BuildRef {
            version: b::VERSION.into(),
            commit: b::GIT_COMMIT.into(),
            dirty: match b::GIT_DIRTY {
                "true" => Some(true),
                "false" => Some(false),
                _ => None,
            },
            profile: b::PROFILE.into(),
        }
    }
}

/// One locked file: its path relative to the lock's directory (`/`-separated) and the SHA-256
/// (lowercase hex) of its bytes.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct LockedFile {
    pub file: String,
    pub sha256: String,
}

/// The results of `softcut plan` that a reviewer read (the contract's fields without the sampled
/// joint configurations).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LockedCheck {
    pub feasible: bool,
    pub curve_length_m: f64,
    pub passages: Vec<PassagePlan>,
    pub min_joint_margin_rad: f64,
    pub max_joint_speed_ratio: f64,
    pub min_manipulability: f64,
    pub problems: Vec<Problem>,
}

/// Why a lock cannot be written or used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LockError {
    #[error("cannot read {path}: {reason}")]
    Unreadable { path: String, reason: String },
    #[error("{path} is {size} bytes, more than a lock's {MAX_LOCK_BYTES}")]
    TooLarge { path: String, size: u64 },
    #[error("{path}:{line}:{column}: not a plan lock: {reason}")]
    Malformed {
        path: String,
        line: usize,
        column: usize,
        reason: String,
    },
    #[error("{path}: lock format {found} is not supported (this softcut reads format {LOCK_FORMAT}); write the lock again with `softcut plan PLAN --out {path}`")]
    Format { path: String, found: u32 },
    #[error("{path} was written by softcut {locked}; this is softcut {current}: the plan was checked by another controller. Check it again with this binary (`softcut plan {plan} --out {path}`)")]
    OtherBuild {
        path: String,
        plan: String,
        locked: String,
        current: String,
    },
    #[error("a plan read from standard input cannot be locked: lock the plan's file")]
    FromStdin,
    #[error("{path}: {reason}")]
    Path { path: String, reason: String },
    #[error("{path}: not a usable plan lock: {reason}")]
    Invalid { path: String, reason: String },
    #[error("{path}: the lock's check results differ from this plan's check ({field}: {locked} locked, {now} now): the lock was edited, or the check changed. Check the plan again (`softcut plan {plan} --out {path}`)")]
    CheckDiffers {
        path: String,
        plan: String,
        field: String,
        locked: String,
        now: String,
    },
    #[error("the plan is infeasible ({problems} problem(s)): a lock records a plan that can run")]
    Infeasible { problems: usize },
}

/// How a file differs from its lock.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Change {
    /// The file's bytes differ.
    Modified {
        file: String,
        locked: String,
        now: String,
    },
    /// The plan reads a file the lock does not name.
    Added { file: String },
    /// The lock names a file the plan no longer reads.
    Removed { file: String },
}

impl std::fmt::Display for Change {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let short = |h: &str| h.get(..12).unwrap_or(h).to_string();
        match self {
            Change::Modified { file, locked, now } => write!(
                f,
                "{file} changed since the lock was written (sha256 {} now, {} locked)",
                short(now),
                short(locked)
            ),
            Change::Added { file } => {
                write!(f, "{file} is read by the plan now but is not in the lock")
            }
            Change::Removed { file } => {
                write!(f, "{file} is in the lock but the plan no longer reads it")
            }
        }
    }
}

impl Change {
    /// The file the change is about (relative to the lock's directory).
    pub fn file(&self) -> &str {
        match self {
            Change::Modified { file, .. } | Change::Added { file } | Change::Removed { file } => {
                file
            }
        }
    }
}

/// Whether a file's bytes are a plan lock rather than a cut plan: a JSON object naming
/// `softcut_lock` near its start (a YAML plan never is one).
pub fn looks_like_lock(bytes: &[u8]) -> bool {
    let head = &bytes[..bytes.len().min(4096)];
    let text = String::from_utf8_lossy(head);
    text.trim_start().starts_with('{') && text.contains("\"softcut_lock\"")
}

/// The lock of a loaded, checked plan, to be written at `lock_path`. Refused for an infeasible
/// plan and for a plan read from standard input.
pub fn lock_of(
    loaded: &Loaded,
    check: &Feasibility,
    lock_path: &Path,
    created_utc: String,
) -> Result<PlanLock, LockError> {
    if !check.feasible {
        return Err(LockError::Infeasible {
            problems: check.problems.len(),
        });
    }
    let dir = lock_dir(lock_path)?;
    let mut files: Vec<LockedFile> = Vec::with_capacity(loaded.files.len());
    for f in &loaded.files {
        if f.path == Path::new(STDIN_NAME) {
            return Err(LockError::FromStdin);
        }
        let file = relative_to(&dir, &canonical(&f.path)?);
        // One file reached by two paths (a symlink): locked once.
        if files.iter().any(|l| l.file == file) {
            continue;
        }
        files.push(LockedFile {
            file,
            sha256: f.sha256.clone(),
        });
    }
    let mut files = files.into_iter();
    let plan = files.next().ok_or_else(|| LockError::Path {
        path: lock_path.display().to_string(),
        reason: "the load read no file".into(),
    })?;
    Ok(PlanLock {
        softcut_lock: LOCK_FORMAT,
        created_utc,
        softcut: BuildRef::current(),
        plan,
        calibrations: files.collect(),
        check: LockedCheck::of(check),
    })
}

impl LockedCheck {
    /// The reviewed part of a check.
    pub fn of(check: &Feasibility) -> LockedCheck {
        LockedCheck {
            feasible: check.feasible,
            curve_length_m: check.curve_length_m,
            passages: check.passages.clone(),
            min_joint_margin_rad: check.min_joint_margin_rad,
            max_joint_speed_ratio: check.max_joint_speed_ratio,
            min_manipulability: check.min_manipulability,
            problems: check.problems.clone(),
        }
    }
}

impl PlanLock {
    /// Parses a lock's bytes (`path` names it in errors) and checks its format version.
    pub fn parse(path: &Path, bytes: &[u8]) -> Result<PlanLock, LockError> {
        let name = path.display().to_string();
        let lock: PlanLock = serde_json::from_slice(bytes).map_err(|e| {
            // serde's text without its own position (reported as line:column) and type names.
            let text = e.to_string();
            let text = match text.rfind(" at line ") {
                Some(i) => text[..i].to_string(),
                None => text,
            };
            LockError::Malformed {
                path: name.clone(),
                line: e.line(),
                column: e.column(),
                reason: text
                    .replace("struct PlanLock", "a plan lock")
                    .replace("struct LockedFile", "a locked file {file, sha256}")
                    .replace(
                        "struct BuildRef",
                        "the binary {version, commit, dirty, profile}",
                    )
                    .replace("struct LockedCheck", "the check's results"),
            }
        })?;
        if lock.softcut_lock != LOCK_FORMAT {
            return Err(LockError::Format {
                path: name,
                found: lock.softcut_lock,
            });
        }
        let mut seen: Vec<&str> = Vec::new();
        for f in std::iter::once(&lock.plan).chain(&lock.calibrations) {
            let n = f.file.as_str();
            if n.is_empty() || n.contains('\0') {
                return Err(LockError::Invalid {
                    path: name,
                    reason: format!("a locked file has no usable path ({n:?})"),
                });
            }
            if seen.contains(&n) {
                return Err(LockError::Invalid {
                    path: name,
                    reason: format!("it names {n:?} twice"),
                });
            }
            seen.push(n);
        }
        Ok(lock)
    }

    /// The lock as its file holds it (pretty JSON and a final newline: it is reviewed in diffs).
    pub fn to_json(&self) -> String {
        let mut s = serde_json::to_string_pretty(self).unwrap_or_else(|_| "{}".into());
        s.push('\n');
        s
    }

    /// Where the locked plan is, for a lock read from `lock_path` (relative to the working
    /// directory when `lock_path` is).
    pub fn plan_path(&self, lock_path: &Path) -> PathBuf {
        // The folded path reads better, but `..` after a symlinked directory goes elsewhere than
        // it reads: take it only when it is the same file as beside the lock's real directory.
        let nice = shown(lock_path, &self.plan.file);
        match lock_dir(lock_path) {
            Ok(dir) => {
                let real = dir.join(&self.plan.file);
                match (canonical(&nice), canonical(&real)) {
                    (Ok(a), Ok(b)) if a == b => nice,
                    _ => real,
                }
            }
            Err(_) => nice,
        }
    }

    /// Refuses a lock whose check results are not what this plan's check gives (the files and
    /// the binary being the ones locked, only an edited lock differs).
    pub fn check_matches(&self, lock_path: &Path, check: &Feasibility) -> Result<(), LockError> {
        let now = LockedCheck::of(check);
        let l = &self.check;
        let same = |a: f64, b: f64| (a - b).abs() <= 1e-9 * a.abs().max(b.abs()).max(1e-12);
        let mut differs: Option<(String, String, String)> = None;
        let mut test = |field: &'static str, ok: bool, locked: String, now: String| {
            if !ok && differs.is_none() {
                differs = Some((field.to_string(), locked, now));
            }
        };
        test(
            "feasible",
            l.feasible == now.feasible,
            l.feasible.to_string(),
            now.feasible.to_string(),
        );
        for (field, locked, now) in [
            ("curve_length_m", l.curve_length_m, now.curve_length_m),
            (
                "min_joint_margin_rad",
                l.min_joint_margin_rad,
                now.min_joint_margin_rad,
            ),
            (
                "max_joint_speed_ratio",
                l.max_joint_speed_ratio,
                now.max_joint_speed_ratio,
            ),
            (
                "min_manipulability",
                l.min_manipulability,
                now.min_manipulability,
            ),
        ] {
            test(
                field,
                same(locked, now),
                locked.to_string(),
                now.to_string(),
            );
        }
        test(
            "problems",
            l.problems.len() == now.problems.len(),
            l.problems.len().to_string(),
            now.problems.len().to_string(),
        );
        test(
            "passages",
            l.passages.len() == now.passages.len(),
            format!("{} passage(s)", l.passages.len()),
            format!("{} passage(s)", now.passages.len()),
        );
        for (a, b) in l.passages.iter().zip(&now.passages) {
            for (field, x, y) in [
                ("depth_m", a.depth_m, b.depth_m),
                ("duration_s", a.duration_s, b.duration_s),
                (
                    "predicted_deviation_m",
                    a.predicted_deviation_m,
                    b.predicted_deviation_m,
                ),
            ] {
                if !same(x, y) && differs.is_none() {
                    differs = Some((
                        format!("passages[{}].{field}", a.index),
                        x.to_string(),
                        y.to_string(),
                    ));
                }
            }
        }
        match differs {
            None => Ok(()),
            Some((field, locked, now)) => Err(LockError::CheckDiffers {
                path: lock_path.display().to_string(),
                plan: self.plan_path(lock_path).display().to_string(),
                field,
                locked,
                now,
            }),
        }
    }

    /// Refuses a binary other than the one that checked the plan: another version, or another
    /// commit when both are known.
    pub fn check_build(&self, lock_path: &Path, current: &BuildRef) -> Result<(), LockError> {
        let l = &self.softcut;
        let known = |c: &str| c != "unknown" && !c.is_empty();
        let other_commit = known(&l.commit) && known(&current.commit) && l.commit != current.commit;
        if l.version != current.version || other_commit {
            let show = |b: &BuildRef| {
                format!(
                    "{} (commit {})",
                    b.version,
                    b.commit.get(..12).unwrap_or(&b.commit)
                )
            };
            return Err(LockError::OtherBuild {
                path: lock_path.display().to_string(),
                plan: self.plan.file.clone(),
                locked: show(l),
                current: show(current),
            });
        }
        Ok(())
    }

    /// Every difference between the files a fresh load read and the locked ones (empty: the load
    /// read exactly what was locked). Files are matched by where they are (canonical paths; a
    /// locked file that is gone by its path as written), and named relative to the working
    /// directory as the lock's path is.
    pub fn changes(&self, lock_path: &Path, loaded: &Loaded) -> Result<Vec<Change>, LockError> {
        let dir = lock_dir(lock_path)?;
        let locked: Vec<(PathBuf, &LockedFile)> = std::iter::once(&self.plan)
            .chain(self.calibrations.iter())
            .map(|l| {
                let p = dir.join(&l.file);
                (canonical(&p).unwrap_or_else(|_| lexical_normal(&p)), l)
            })
            .collect();
        let mut now: Vec<(PathBuf, &crate::plan::SourceFile)> = Vec::new();
        for f in &loaded.files {
            let p = canonical(&f.path)?;
            if !now.iter().any(|(q, _)| *q == p) {
                now.push((p, f));
            }
        }
        let name = |l: &LockedFile| shown(lock_path, &l.file).display().to_string();
        let mut changes = Vec::new();
        for (p, f) in &now {
            match locked.iter().find(|(q, _)| q == p) {
                Some((_, l)) if l.sha256 != f.sha256 => changes.push(Change::Modified {
                    file: name(l),
                    locked: l.sha256.clone(),
                    now: f.sha256.clone(),
                }),
                Some(_) => {}
                None => changes.push(Change::Added {
                    file: lexical_normal(&f.path).display().to_string(),
                }),
            }
        }
        for (q, l) in &locked {
            if !now.iter().any(|(p, _)| p == q) {
                changes.push(Change::Removed { file: name(l) });
            }
        }
        Ok(changes)
    }
}

/// Reads a lock file with a bound on its size.
pub fn read(path: &Path) -> Result<(PlanLock, Vec<u8>), LockError> {
    use std::io::Read;
    let name = path.display().to_string();
    let unreadable = |e: std::io::Error| LockError::Unreadable {
        path: name.clone(),
        reason: e.to_string(),
    };
    let meta = std::fs::metadata(path).map_err(unreadable)?;
    if !meta.is_file() {
        return Err(LockError::Unreadable {
            path: name,
            reason: "not a regular file".into(),
        });
    }
    if meta.len() > MAX_LOCK_BYTES {
        return Err(LockError::TooLarge {
            path: name,
            size: meta.len(),
        });
    }
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .map_err(unreadable)?
        .take(MAX_LOCK_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(unreadable)?;
    if bytes.len() as u64 > MAX_LOCK_BYTES {
        return Err(LockError::TooLarge {
            path: name,
            size: bytes.len() as u64,
        });
    }
    let lock = PlanLock::parse(path, &bytes)?;
    Ok((lock, bytes))
}

/// The absolute, symlink-free path of an existing file or directory.
pub fn canonical(path: &Path) -> Result<PathBuf, LockError> {
    std::fs::canonicalize(path).map_err(|e| LockError::Path {
        path: path.display().to_string(),
        reason: e.to_string(),
    })
}

/// The canonical directory a lock at `lock_path` lives in (its parent; `.` for a bare name).
fn lock_dir(lock_path: &Path) -> Result<PathBuf, LockError> {
    if let Ok(real) = canonical(lock_path) {
        if let Some(p) = real.parent() {
            return Ok(p.to_path_buf());
        }
    }
    let parent = match lock_path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    canonical(parent)
}

/// A locked file's path as people see it: beside the lock as given (relative to the working
/// directory when the lock's path is), or beside its target for a symlinked lock, `..` folded.
fn shown(lock_path: &Path, file: &str) -> PathBuf {
    let is_link = std::fs::symlink_metadata(lock_path).is_ok_and(|m| m.file_type().is_symlink());
    let base = if is_link {
        canonical(lock_path)
            .ok()
            .and_then(|p| p.parent().map(Path::to_path_buf))
    } else {
        lock_path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .map(Path::to_path_buf)
    };
    let joined = match base {
        Some(b) => b.join(file),
        None => PathBuf::from(file),
    };
    lexical_normal(&joined)
}

/// `a/b/../c` -> `a/c` and `./a` -> `a`, without the filesystem (a leading `..` stays).
pub fn lexical_normal(p: &Path) -> PathBuf {
    let mut out: Vec<Component> = Vec::new();
    for c in p.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => match out.last() {
                Some(Component::Normal(_)) => {
                    out.pop();
                }
                Some(Component::RootDir) | Some(Component::Prefix(_)) => {}
                _ => out.push(c),
            },
            other => out.push(other),
        }
    }
    if out.is_empty() {
        PathBuf::from(".")
    } else {
        out.iter().collect()
    }
}

/// `target` relative to `base` (both absolute and canonical), `/`-separated: `../x/y.yaml`.
/// Falls back to the absolute path when they share no root.
pub fn relative_to(base: &Path, target: &Path) -> String {
    let b: Vec<Component> = base.components().collect();
    let t: Vec<Component> = target.components().collect();
    if b.first() != t.first() {
        return target.display().to_string();
    }
    let common = b.iter().zip(&t).take_while(|(x, y)| x == y).count();
    let mut parts: Vec<String> = Vec::new();
    parts.extend(std::iter::repeat_n("..".to_string(), b.len() - common));
    parts.extend(
        t[common..]
            .iter()
            .map(|c| c.as_os_str().to_string_lossy().into_owned()),
    );
    if parts.is_empty() {
        ".".into()
    } else {
        parts.join("/")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relative_paths_walk_up_and_down_from_the_lock() {
        let r = |b: &str, t: &str| relative_to(Path::new(b), Path::new(t));
        assert_eq!(r("/p", "/p/tasks/a.yaml"), "tasks/a.yaml");
        assert_eq!(r("/p/locks", "/p/tasks/a.yaml"), "../tasks/a.yaml");
        assert_eq!(r("/p/a/b", "/q/c.yaml"), "../../../q/c.yaml");
        assert_eq!(r("/p", "/p"), ".");
    }

    #[test]
    fn a_plan_is_never_taken_for_a_lock() {
        let plan = std::fs::read(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tasks/foam-block.yaml"
        ))
        .expect("plan");
        assert!(!looks_like_lock(&plan));
        assert!(looks_like_lock(b"  {\n  \"softcut_lock\": 1 }"));
        assert!(!looks_like_lock(b"{\"plan\": 1}"));
    }

    fn sample() -> PlanLock {
        PlanLock {
            softcut_lock: LOCK_FORMAT,
            created_utc: "2026-12-16T22:00:00Z".into(),
            softcut: BuildRef {
                version: "0.1.0".into(),
                commit: "a".repeat(40),
                dirty: Some(false),
                profile: "release".into(),
            },
            plan: LockedFile {
                file: "tasks/p.yaml".into(),
                sha256: "1".repeat(64),
            },
            calibrations: vec![LockedFile {
                file: "calibrations/c.yaml".into(),
                sha256: "2".repeat(64),
            }],
            check: LockedCheck {
                feasible: true,
                curve_length_m: 0.2,
                passages: vec![PassagePlan {
                    index: 0,
                    depth_m: 0.05,
                    duration_s: 30.0,
                    predicted_deviation_m: 1e-4,
                }],
                min_joint_margin_rad: 0.3,
                max_joint_speed_ratio: 0.2,
                min_manipulability: 0.01,
                problems: vec![],
            },
        }
    }

    #[test]
    fn a_lock_reads_back_as_written_and_its_format_is_checked() {
        let l = sample();
        let p = Path::new("cut.lock");
        assert_eq!(PlanLock::parse(p, l.to_json().as_bytes()), Ok(l.clone()));
        let mut v: serde_json::Value = serde_json::from_str(&l.to_json()).expect("json");
        v["softcut_lock"] = 2.into();
        assert!(matches!(
            PlanLock::parse(p, v.to_string().as_bytes()),
            Err(LockError::Format { found: 2, .. })
        ));
        let e = PlanLock::parse(p, b"{\n  \"softcut_lock\": 1,\n  \"plan\": 3\n}");
        assert!(
            matches!(e, Err(LockError::Malformed { line: 3, .. })),
            "{e:?}"
        );
    }

    #[test]
    fn another_version_or_commit_is_refused_an_unknown_commit_is_not() {
        let l = sample();
        let p = Path::new("cut.lock");
        let mut b = l.softcut.clone();
        assert_eq!(l.check_build(p, &b), Ok(()));
        b.commit = "b".repeat(40);
        assert!(matches!(
            l.check_build(p, &b),
            Err(LockError::OtherBuild { .. })
        ));
        b.commit = "unknown".into();
        assert_eq!(l.check_build(p, &b), Ok(()));
        b.version = "0.2.0".into();
        assert!(matches!(
            l.check_build(p, &b),
            Err(LockError::OtherBuild { .. })
        ));
    }
}
