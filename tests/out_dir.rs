//! The output directory of `softcut dry-run`, through the real binary as users run it: one run at a
//! time per directory (a lock naming its holder; a killed run's lock is recognised as stale), no
//! directory shared with a previous run unless --force, and default names that never collide.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

const LOCK: &str = ".softcut.lock";

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_softcut")
}

fn plan() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tasks/foam-block.yaml")
}

/// A short dry run (an operator stop half a second into the simulation: exit 3).
fn short_run(out: Option<&Path>, extra: &[&str]) -> Output {
    let mut c = Command::new(bin());
    c.arg("dry-run").arg(plan()).args(["--fault", "stop@0.5s"]);
    if let Some(out) = out {
        c.arg("--out").arg(out);
    }
    c.args(extra).output().expect("run softcut")
}

/// A whole dry run in the background (tens of seconds): it is stopped, killed or signalled by the
/// test long before it could end.
fn long_run(out: &Path) -> Child {
    Command::new(bin())
        .arg("dry-run")
        .arg(plan())
        .arg("--out")
        .arg(out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn softcut")
}

/// Waits until `cond` holds while `child` runs. The deadline only keeps a broken binary from
/// hanging the suite; nothing is asserted about time.
fn wait_until(child: &mut Child, what: &str, cond: impl Fn() -> bool) {
    let give_up = Instant::now() + Duration::from_secs(300);
    while !cond() {
        if let Ok(Some(status)) = child.try_wait() {
            panic!("softcut ended ({status}) before {what}");
        }
        assert!(Instant::now() < give_up, "never saw {what}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn signal(child: &Child, sig: &str) {
    let ok = Command::new("kill")
        .arg(format!("-{sig}"))
        .arg(child.id().to_string())
        .status()
        .expect("kill")
        .success();
    assert!(ok, "kill -{sig}");
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn summary(dir: &Path) -> Value {
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary.json");
    serde_json::from_str(&text).expect("summary.json is JSON")
}

/// The recording is a finished MCAP (summary section present); returns its `softcut.run` metadata.
fn finished_run_metadata(path: &Path) -> std::collections::BTreeMap<String, String> {
    let bytes = std::fs::read(path).expect("run.mcap");
    let s = mcap::Summary::read(&bytes)
        .expect("readable")
        .unwrap_or_else(|| panic!("{} is not finished", path.display()));
    let idx = s
        .metadata_indexes
        .iter()
        .find(|m| m.name == "softcut.run")
        .expect("softcut.run metadata");
    mcap::read::metadata(&bytes, idx)
        .expect("metadata")
        .metadata
}

#[test]
fn a_second_run_into_a_locked_directory_exits_2_naming_the_holder() {
    let t = tempfile::tempdir().expect("tempdir");
    let dir = t.path().join("out");
    let mut a = long_run(&dir);
    wait_until(&mut a, "the first run's lock", || dir.join(LOCK).is_file());
    // Frozen, the first run holds its lock for as long as the test needs.
    signal(&a, "STOP");
    let b = short_run(Some(&dir), &["--force"]);
    let err = stderr(&b);
    assert_eq!(b.status.code(), Some(2), "{err}");
    assert!(
        err.contains(&format!("{} is in use by another run", dir.display())),
        "{err}"
    );
    assert!(err.contains(&format!("pid {}", a.id())), "{err}");
    // The holder's command line, not the second run's own.
    assert!(
        err.contains("command `") && err.contains("dry-run"),
        "{err}"
    );
    assert!(!err.contains("stop@0.5s"), "{err}");
    assert!(dir.join(LOCK).is_file(), "the holder's lock is left alone");
    signal(&a, "TERM");
    signal(&a, "CONT");
    let out = a.wait_with_output().expect("wait");
    assert_eq!(
        out.status.code(),
        Some(3),
        "operator stop: {}",
        stderr(&out)
    );
    assert!(!dir.join(LOCK).exists(), "the lock goes with its run");
    // The first run's recording and summary are whole: --force did not get past the lock.
    assert_eq!(
        summary(&dir)["stop_reason"],
        "operator stop (Ctrl-C / SIGTERM)"
    );
    let meta = finished_run_metadata(&dir.join("run.mcap"));
    assert!(!meta["command_line"].contains("stop@0.5s"));
}

#[test]
fn a_killed_runs_lock_is_stale_reported_and_removed() {
    let t = tempfile::tempdir().expect("tempdir");
    let dir = t.path().join("out");
    let mut a = long_run(&dir);
    wait_until(&mut a, "the lock and the recording", || {
        dir.join(LOCK).is_file() && dir.join("run.mcap").is_file()
    });
    let pid = a.id();
    a.kill().expect("SIGKILL");
    let _ = a.wait();
    assert!(dir.join(LOCK).is_file(), "a killed run leaves its lock");

    // Not held any more: the lock is removed and reported; the killed run's files still refuse
    // the directory without --force.
    let b = short_run(Some(&dir), &[]);
    let err = stderr(&b);
    assert_eq!(b.status.code(), Some(2), "{err}");
    assert!(
        err.contains("stale lock") && err.contains(&format!("pid {pid}")),
        "{err}"
    );
    assert!(
        err.contains("holds another run") && err.contains("--force"),
        "{err}"
    );
    assert!(!dir.join(LOCK).exists());

    let c = short_run(Some(&dir), &["--force"]);
    assert_eq!(c.status.code(), Some(3), "{}", stderr(&c));
    assert!(stderr(&c).contains("deleted the previous run's"));
    finished_run_metadata(&dir.join("run.mcap"));
    assert!(!dir.join(LOCK).exists());
}

#[test]
fn a_directory_holding_a_run_is_refused_without_force_and_cleared_with_it() {
    let t = tempfile::tempdir().expect("tempdir");
    let dir = t.path().join("out");
    let a = short_run(Some(&dir), &["--seed", "1"]);
    assert_eq!(a.status.code(), Some(3), "{}", stderr(&a));
    let report = Command::new(bin())
        .arg("report")
        .arg(dir.join("run.mcap"))
        .output()
        .expect("report");
    assert_eq!(report.status.code(), Some(0), "{}", stderr(&report));
    assert!(dir.join("report/index.html").is_file());
    std::fs::write(dir.join("notes.txt"), b"the operator's").expect("write");
    let mcap_before = std::fs::read(dir.join("run.mcap")).expect("read");
    let summary_before = std::fs::read(dir.join("summary.json")).expect("read");

    let b = short_run(Some(&dir), &["--seed", "2"]);
    let err = stderr(&b);
    assert_eq!(b.status.code(), Some(2), "{err}");
    assert!(
        err.contains(&format!(
            "{} holds another run (run.mcap, summary.json, cell.urdf, report/)",
            dir.display()
        )),
        "{err}"
    );
    assert!(err.contains("--force"), "{err}");
    assert_eq!(
        std::fs::read(dir.join("run.mcap")).expect("read"),
        mcap_before
    );
    assert_eq!(
        std::fs::read(dir.join("summary.json")).expect("read"),
        summary_before
    );
    assert!(dir.join("report/index.html").is_file());
    assert!(!dir.join(LOCK).exists());

    let c = short_run(Some(&dir), &["--seed", "2", "--force"]);
    assert_eq!(c.status.code(), Some(3), "{}", stderr(&c));
    assert!(!dir.join("report").exists(), "the old figures are gone");
    assert!(
        dir.join("notes.txt").is_file(),
        "only a run's files are deleted"
    );
    assert_eq!(summary(&dir)["seed"], 2);
    assert_eq!(finished_run_metadata(&dir.join("run.mcap"))["seed"], "2");
}

#[test]
fn default_directories_never_collide_within_a_second() {
    let t = tempfile::tempdir().expect("tempdir");
    let runs = t.path().join("runs");
    // Take the default name of every second the runs below could start in: they must pick -2, -3.
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .expect("clock")
        .as_secs();
    let taken: Vec<String> = (now.saturating_sub(1)..now + 120)
        .map(|s| format!("foam-block-{}", softcut::record::run_dir::utc_stamp(s)))
        .collect();
    for name in &taken {
        std::fs::create_dir_all(runs.join(name)).expect("mkdir");
    }
    let spawn = || {
        Command::new(bin())
            .current_dir(t.path())
            // The default directory is in the project: this temporary one.
            .env("SOFTCUT_PROJECT", t.path())
            .arg("dry-run")
            .arg(plan())
            .args(["--fault", "stop@0.5s"])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn")
    };
    // Two at once, as two scripts started together would.
    let (a, b) = (spawn(), spawn());
    for c in [a, b] {
        let o = c.wait_with_output().expect("wait");
        assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    }
    let mut new_dirs = Vec::new();
    for e in std::fs::read_dir(&runs).expect("runs") {
        let e = e.expect("entry");
        let name = e.file_name().to_string_lossy().into_owned();
        if taken.contains(&name) {
            let left: Vec<_> = std::fs::read_dir(e.path()).expect("dir").collect();
            assert!(left.is_empty(), "{name} was taken, yet written into");
        } else {
            new_dirs.push(name);
        }
    }
    new_dirs.sort();
    assert_eq!(new_dirs.len(), 2, "{new_dirs:?}");
    let mut recordings = Vec::new();
    for name in &new_dirs {
        let (base, n) = name.rsplit_once('-').expect("suffix");
        assert!(taken.iter().any(|t| t == base), "{name}");
        assert!(n.parse::<u32>().expect("number") >= 2, "{name}");
        let dir = runs.join(name);
        finished_run_metadata(&dir.join("run.mcap"));
        recordings.push(
            summary(&dir)["recording"]
                .as_str()
                .expect("recording")
                .to_string(),
        );
        assert!(!dir.join(LOCK).exists());
    }
    assert_ne!(recordings[0], recordings[1]);
}
