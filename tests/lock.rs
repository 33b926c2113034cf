//! Plan locks through the binary: `softcut plan PLAN --out LOCK` records what was reviewed, and
//! `dry-run LOCK`, `run LOCK --cell CELL` and `plan LOCK` run exactly that or refuse.

mod common;

use std::path::{Path, PathBuf};
use std::process::Output;

use common::{checkout, copy_dir, edit, in_dir, read_mcap};
use serde_json::Value;
use sha2::{Digest, Sha256};

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn sha256_of(path: &Path) -> String {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    Sha256::digest(&bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// Locks the paper's plan at `<dir>/locks/cut.lock` (a subdirectory: the lock's paths walk up).
fn lock_paper(dir: &Path) -> (PathBuf, Value) {
    std::fs::create_dir_all(dir.join("locks")).expect("mkdir");
    let o = in_dir(
        dir,
        &["plan", "tasks/foam-block.yaml", "--out", "locks/cut.lock"],
    );
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let path = dir.join("locks/cut.lock");
    let text = std::fs::read_to_string(&path).expect("the lock was written");
    (path, serde_json::from_str(&text).expect("the lock is JSON"))
}

#[test]
fn a_lock_records_every_file_read_by_its_sha256_the_binary_and_the_check() {
    let dir = checkout();
    let d = dir.path();
    let (_, lock) = lock_paper(d);
    assert_eq!(lock["softcut_lock"], 1);
    assert_eq!(lock["plan"]["file"], "../tasks/foam-block.yaml");
    assert_eq!(
        lock["plan"]["sha256"],
        sha256_of(&d.join("tasks/foam-block.yaml"))
    );
    // Exactly the calibration files the plan names, each hashed as it is on disk.
    let cals: Vec<&str> = lock["calibrations"]
        .as_array()
        .expect("calibrations")
        .iter()
        .map(|c| c["file"].as_str().expect("file"))
        .collect();
    let mut sorted = cals.clone();
    sorted.sort_unstable();
    assert_eq!(
        sorted,
        [
            "../calibrations/camera.yaml",
            "../calibrations/cell.yaml",
            "../calibrations/force-sensor.yaml",
            "../calibrations/kuka-lwr4plus.yaml"
        ]
    );
    for c in lock["calibrations"].as_array().expect("calibrations") {
        let file = c["file"].as_str().expect("file");
        assert_eq!(
            c["sha256"],
            sha256_of(&d.join("locks").join(file)),
            "{file}"
        );
    }
    // The binary, as --version names it.
    let version = String::from_utf8(in_dir(d, &["--version"]).stdout).expect("utf-8");
    let b = &lock["softcut"];
    for key in ["version", "commit", "profile"] {
        let v = b[key].as_str().expect("string");
        assert!(
            !v.is_empty() && version.contains(v),
            "{key} {v} in {version}"
        );
    }
    let dirty = match &b["dirty"] {
        Value::Bool(d) => d.to_string(),
        Value::Null => "unknown".into(),
        other => panic!("dirty is a bool or null: {other}"),
    };
    assert!(version.contains(&format!("dirty: {dirty}")), "{version}");
    // The check's results are `softcut plan`'s.
    let o = in_dir(d, &["plan", "tasks/foam-block.yaml", "--format", "json"]);
    let plan: Value = serde_json::from_slice(&o.stdout).expect("plan JSON");
    for key in [
        "feasible",
        "curve_length_m",
        "passages",
        "problems",
        "min_joint_margin_rad",
        "max_joint_speed_ratio",
        "min_manipulability",
    ] {
        assert_eq!(lock["check"][key], plan[key], "{key}");
    }
    assert_eq!(lock["check"]["feasible"], true);
    // `plan LOCK` verifies the lock and checks the plan again: the same output as the plan's.
    let again = in_dir(d, &["plan", "locks/cut.lock", "--format", "json"]);
    assert_eq!(again.status.code(), Some(0), "{}", stderr(&again));
    let again: Value = serde_json::from_slice(&again.stdout).expect("plan JSON");
    assert_eq!(again["curve_length_m"], plan["curve_length_m"]);
    assert_eq!(again["plan"]["sha256"], plan["plan"]["sha256"]);
}

#[test]
fn a_lock_rehearses_from_another_checkout_and_the_run_records_it() {
    let first = checkout();
    lock_paper(first.path());
    // The repository checked out elsewhere (CI): the lock's relative paths still resolve.
    let second = tempfile::tempdir().expect("tempdir");
    let d = second.path().join("checkout");
    copy_dir(first.path(), &d);
    drop(first);
    let out = second.path().join("run");
    let cwd = second.path();
    let o = in_dir(
        cwd,
        &[
            "-q",
            "dry-run",
            "checkout/locks/cut.lock",
            "--fault",
            "stop@1s",
            "--out",
            out.to_str().expect("utf-8"),
        ],
    );
    // An operator stop: exit 3, the blade withdrawn, and the summary names the lock.
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).expect("summary"))
            .expect("JSON");
    let lock_path = d.join("locks/cut.lock");
    assert_eq!(summary["lock"]["file"], "checkout/locks/cut.lock");
    assert_eq!(summary["lock"]["sha256"], sha256_of(&lock_path));
    assert_eq!(
        summary["plan"]["sha256"],
        sha256_of(&d.join("tasks/foam-block.yaml"))
    );
    assert!(
        summary["plan"]["file"]
            .as_str()
            .expect("file")
            .ends_with("foam-block.yaml"),
        "{}",
        summary["plan"]
    );
    assert_eq!(summary["end"], "withdrawn");
    assert_eq!(summary["blade_in_material_at_end"], false);
    // The recording carries the lock beside the plan and its calibrations.
    let (_, mcap) = read_mcap(&out.join("run.mcap"));
    let names: Vec<String> = mcap
        .attachment_indexes
        .iter()
        .map(|a| a.name.clone())
        .collect();
    assert!(names.iter().any(|n| n.ends_with("cut.lock")), "{names:?}");
    assert!(
        names.iter().any(|n| n.ends_with("foam-block.yaml")),
        "{names:?}"
    );
    // A plan given directly has no lock.
    let plain = common::dry_run(
        "lock-plain",
        "tasks/foam-block.yaml",
        &["--fault", "stop@1s"],
    );
    assert_eq!(plain.code, 3, "{}", plain.stderr);
    assert!(plain.summary["lock"].is_null(), "{}", plain.summary["lock"]);
}

/// Every command that takes a lock refuses it the same way: exit 1, each changed file named,
/// no run directory created.
fn assert_refused(d: &Path, lock: &str, names: &[&str]) {
    let out = d.join("refused-run");
    let o_str = out.to_str().expect("utf-8");
    let commands: [Vec<&str>; 3] = [
        vec!["dry-run", lock, "--out", o_str],
        vec![
            "run",
            lock,
            "--cell",
            "calibrations/sim-cell.yaml",
            "--confirm",
            "--out",
            o_str,
        ],
        vec!["plan", lock],
    ];
    for args in commands {
        let o = in_dir(d, &args);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{args:?}: {err}");
        for n in names {
            assert!(err.contains(n), "{args:?} names {n}: {err}");
        }
        assert!(err.contains("nothing moved"), "{args:?}: {err}");
        assert!(o.stdout.is_empty(), "{args:?} printed a result");
        assert!(!out.exists(), "{args:?} created its run directory");
    }
}

#[test]
fn a_changed_calibration_or_plan_refuses_the_lock_naming_each_file() {
    let dir = checkout();
    let d = dir.path();
    lock_paper(d);
    // A comment is a change too: the lock holds bytes, not meaning.
    let cam = d.join("calibrations/camera.yaml");
    let mut text = std::fs::read_to_string(&cam).expect("camera");
    text.push_str("# retouched\n");
    std::fs::write(&cam, text).expect("write");
    assert_refused(
        d,
        "locks/cut.lock",
        &["calibrations/camera.yaml changed since the lock was written"],
    );
    // The plan now reads another camera file: the plan changed, one file added, one removed.
    std::fs::copy(&cam, d.join("calibrations/camera-2.yaml")).expect("copy");
    let plan = d.join("tasks/foam-block.yaml");
    let text = std::fs::read_to_string(&plan).expect("plan");
    let moved = text.replace("camera.yaml", "camera-2.yaml");
    assert_ne!(moved, text, "the plan names camera.yaml");
    std::fs::write(&plan, moved).expect("write");
    assert_refused(
        d,
        "locks/cut.lock",
        &[
            "tasks/foam-block.yaml changed since the lock was written",
            "calibrations/camera-2.yaml is read by the plan now but is not in the lock",
            "calibrations/camera.yaml is in the lock but the plan no longer reads it",
            "3 file(s) differ",
        ],
    );
    // A locked file that is gone.
    std::fs::remove_file(&plan).expect("rm");
    assert_refused(d, "locks/cut.lock", &["foam-block.yaml"]);
}

#[test]
fn a_lock_written_by_another_build_is_refused() {
    let dir = checkout();
    let d = dir.path();
    let (path, lock) = lock_paper(d);
    for (key, value) in [
        ("commit", "0".repeat(40)),
        ("version", "99.0.0".to_string()),
    ] {
        let mut other = lock.clone();
        other["softcut"][key] = Value::String(value.clone());
        std::fs::write(&path, other.to_string()).expect("write");
        assert_refused(
            d,
            "locks/cut.lock",
            &["was written by softcut", &value[..12.min(value.len())]],
        );
    }
}

#[test]
fn an_infeasible_plan_is_not_locked_and_a_broken_lock_is_refused() {
    let dir = checkout();
    let d = dir.path();
    // The block moved out of the cutter's reach (as in tests/plan_cli.rs).
    let plan = d.join("tasks/foam-block.yaml");
    let text = std::fs::read_to_string(&plan).expect("plan");
    let far = text.replace(
        "translation: [\"450 mm\", \"100 mm\", 0]",
        "translation: [\"1400 mm\", \"100 mm\", 0]",
    );
    assert_ne!(far, text, "the test must change the plan");
    std::fs::write(d.join("tasks/far.yaml"), far).expect("write");
    let o = in_dir(d, &["plan", "tasks/far.yaml", "--out", "far.lock"]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("infeasible"), "{}", stderr(&o));
    assert!(!d.join("far.lock").exists());
    // A lock already at that path is left as it was, and the message says it no longer matches.
    let o = in_dir(d, &["plan", "tasks/foam-block.yaml", "--out", "kept.lock"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let kept = std::fs::read(d.join("kept.lock")).expect("lock");
    let o = in_dir(d, &["plan", "tasks/far.yaml", "--out", "kept.lock"]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("left as it was"), "{}", stderr(&o));
    assert_eq!(std::fs::read(d.join("kept.lock")).expect("lock"), kept);
    // A lock that is not one: located error, exit 1; a lock that is not there: exit 2.
    std::fs::write(
        d.join("bad.lock"),
        "{\n  \"softcut_lock\": 1,\n  \"plan\": 7\n}\n",
    )
    .expect("write");
    let o = in_dir(d, &["dry-run", "bad.lock"]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("bad.lock:3:"), "{}", stderr(&o));
    let o = in_dir(d, &["dry-run", "missing.lock"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("missing.lock"), "{}", stderr(&o));
}

#[test]
fn a_lock_is_never_written_over_the_plan_a_calibration_a_link_or_another_file() {
    let dir = checkout();
    let d = dir.path();
    let plan = d.join("tasks/foam-block.yaml");
    let before = std::fs::read(&plan).expect("plan");
    std::fs::write(d.join("notes.txt"), "mine").expect("write");
    std::os::unix::fs::symlink(d.join("notes.txt"), d.join("link.lock")).expect("symlink");
    for (target, why) in [
        ("tasks/foam-block.yaml", "which this plan reads"),
        ("calibrations/camera.yaml", "which this plan reads"),
        ("notes.txt", "is not a plan lock"),
        ("link.lock", "not a regular file"),
        ("tasks", "not a regular file"),
    ] {
        let o = in_dir(d, &["plan", "tasks/foam-block.yaml", "--out", target]);
        assert_eq!(o.status.code(), Some(2), "{target}: {}", stderr(&o));
        assert!(stderr(&o).contains(why), "{target}: {}", stderr(&o));
    }
    assert_eq!(std::fs::read(&plan).expect("plan"), before);
    assert_eq!(
        std::fs::read_to_string(d.join("notes.txt")).expect("notes"),
        "mine"
    );
    // A lock already there is replaced by the new one.
    lock_paper(d);
    lock_paper(d);
}

#[test]
fn an_edited_lock_or_a_symlinked_one_is_judged_by_what_it_says() {
    let dir = checkout();
    let d = dir.path();
    let (path, lock) = lock_paper(d);
    // Edited check results: refused (the files and the binary being the locked ones).
    let mut edited = lock.clone();
    edited["check"]["min_joint_margin_rad"] = Value::from(9.0);
    std::fs::write(&path, edited.to_string()).expect("write");
    assert_refused(
        d,
        "locks/cut.lock",
        &["min_joint_margin_rad", "check results differ"],
    );
    // A file named twice.
    let mut twice = lock.clone();
    let first = twice["calibrations"][0].clone();
    twice["calibrations"]
        .as_array_mut()
        .expect("calibrations")
        .push(first);
    std::fs::write(&path, twice.to_string()).expect("write");
    assert_refused(d, "locks/cut.lock", &["twice"]);
    // The same file spelled another way is the same file.
    let mut spelled = lock.clone();
    spelled["plan"]["file"] = Value::from("../tasks/./foam-block.yaml");
    std::fs::write(&path, spelled.to_string()).expect("write");
    let o = in_dir(d, &["plan", "locks/cut.lock"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    // A symlink to the lock resolves the lock's paths beside its target.
    std::fs::write(&path, lock.to_string()).expect("write");
    std::fs::create_dir_all(d.join("elsewhere")).expect("mkdir");
    std::os::unix::fs::symlink(&path, d.join("elsewhere/cut.lock")).expect("symlink");
    let o = in_dir(d, &["plan", "elsewhere/cut.lock", "--format", "json"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let v: Value = serde_json::from_slice(&o.stdout).expect("JSON");
    assert_eq!(v["lock"]["file"], "elsewhere/cut.lock");
    assert!(stderr(&o).contains("are as locked"), "{}", stderr(&o));
    // A YAML plan that happens to be named *.lock is a plan.
    std::fs::copy(d.join("tasks/foam-block.yaml"), d.join("tasks/plan.lock")).expect("copy");
    let o = in_dir(d, &["plan", "tasks/plan.lock"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
}

/// A calibration reached by two paths (a symlink) is locked once, and the lock is usable; a lock
/// reached through a symlinked directory resolves its paths beside its real directory.
#[test]
fn symlinked_calibrations_and_directories_give_usable_locks() {
    let dir = checkout();
    let d = dir.path();
    std::os::unix::fs::symlink(
        d.join("calibrations/kuka-lwr4plus.yaml"),
        d.join("calibrations/kuka-link.yaml"),
    )
    .expect("symlink");
    edit(
        &d.join("tasks/foam-block.yaml"),
        "puller: ../calibrations/kuka-lwr4plus.yaml",
        "puller: ../calibrations/kuka-link.yaml",
    );
    let (_, lock) = lock_paper(d);
    let files: Vec<&str> = lock["calibrations"]
        .as_array()
        .expect("calibrations")
        .iter()
        .map(|c| c["file"].as_str().expect("file"))
        .collect();
    assert_eq!(
        files
            .iter()
            .filter(|f| f.ends_with("kuka-lwr4plus.yaml"))
            .count(),
        1,
        "{files:?}"
    );
    let o = in_dir(d, &["plan", "locks/cut.lock"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    // locks/ moved two levels down and reached through a symlink at the top.
    std::fs::create_dir_all(d.join("deep/er")).expect("mkdir");
    let mut moved = lock.clone();
    moved["plan"]["file"] = Value::from("../../../tasks/foam-block.yaml");
    for c in moved["calibrations"].as_array_mut().expect("calibrations") {
        let f = c["file"]
            .as_str()
            .expect("file")
            .replacen("../", "../../../", 1);
        c["file"] = Value::from(f);
    }
    std::fs::create_dir_all(d.join("deep/er/locks")).expect("mkdir");
    std::fs::write(d.join("deep/er/locks/cut.lock"), moved.to_string()).expect("write");
    std::os::unix::fs::symlink(d.join("deep/er/locks"), d.join("L")).expect("symlink");
    let o = in_dir(d, &["plan", "L/cut.lock"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
}
