//! `softcut diff OLD NEW` through the binary: changed fields compared in SI with their units,
//! the consequences from `softcut plan`, git difftool's temporary copies, and --dry-run.

mod common;

use std::process::{Command, Output};

use common::{checkout, edit, in_dir};
use serde_json::Value;

fn json_of(o: &Output) -> Value {
    json_with(o, 0)
}

/// The one JSON document on stdout of a command that exited `code`.
fn json_with(o: &Output, code: i32) -> Value {
    assert_eq!(
        o.status.code(),
        Some(code),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).expect("one JSON document on stdout")
}

/// `softcut diff OLD NEW --format json` in `cwd`, which must exit 0.
fn diff_json(cwd: &std::path::Path, old: &str, new: &str) -> Value {
    json_of(&in_dir(cwd, &["diff", old, new, "--format", "json"]))
}

fn paths_of(file: &Value) -> Vec<String> {
    file["fields"]
        .as_array()
        .expect("fields")
        .iter()
        .map(|f| f["path"].as_str().expect("path").to_string())
        .collect()
}

#[test]
fn a_plan_change_shows_its_fields_in_si_and_what_it_does_to_the_cut() {
    let dir = checkout();
    let d = dir.path();
    let new = d.join("tasks/new.yaml");
    std::fs::copy(d.join("tasks/foam-block.yaml"), &new).expect("copy");
    edit(&new, "force: [0, \"8 N\", 0]", "force: [0, \"12 N\", 0]");
    edit(&new, "feed: \"10 mm/s\"", "feed: \"0.0125 m/s\"");
    // The same length in other units, and a comment: no change in meaning.
    edit(&new, "size: [\"200 mm\"", "size: [\"0.2 m\"");
    edit(&new, "# eq. 16:", "# the force law, eq. 16:");
    let o = in_dir(
        d,
        &[
            "diff",
            "tasks/foam-block.yaml",
            "tasks/new.yaml",
            "--format",
            "json",
        ],
    );
    let v = json_of(&o);
    let plan = &v["files"][0];
    assert_eq!(plan["kind"], "plan");
    assert_eq!(plan["changed"], true);
    assert_eq!(paths_of(plan), ["passages.feed", "pull.force[1]"], "{plan}");
    let feed = &plan["fields"][0];
    // As each file writes it; compared and given in SI.
    assert_eq!(feed["old"], "10 mm/s");
    assert_eq!(feed["new"], "0.0125 m/s");
    assert_eq!(feed["si_unit"], "m/s");
    assert!((feed["old_si"].as_f64().expect("si") - 0.010).abs() < 1e-15);
    assert!((feed["new_si"].as_f64().expect("si") - 0.0125).abs() < 1e-15);
    let force = &plan["fields"][1];
    assert_eq!(
        (force["old_si"].as_f64(), force["new_si"].as_f64()),
        (Some(8.0), Some(12.0))
    );
    // The line is where the field is in the new file.
    let line = force["line"].as_u64().expect("line") as usize;
    let text = std::fs::read_to_string(&new).expect("read");
    assert!(
        text.lines()
            .nth(line - 1)
            .expect("line")
            .contains("\"12 N\""),
        "line {line}"
    );
    // The calibration files are the same bytes: listed, unchanged.
    for f in v["files"].as_array().expect("files").iter().skip(1) {
        assert_eq!(f["changed"], false, "{f}");
        assert_eq!(f["old_sha256"], f["new_sha256"]);
    }
    // The consequences are each side's `softcut plan`: a faster feed shortens the passage.
    for (side, file) in [("old", "tasks/foam-block.yaml"), ("new", "tasks/new.yaml")] {
        let p = json_of(&in_dir(d, &["plan", file, "--format", "json"]));
        let c = &v[side];
        let time: f64 = p["passages"]
            .as_array()
            .expect("passages")
            .iter()
            .map(|x| x["duration_s"].as_f64().expect("duration"))
            .sum();
        assert!(
            (c["scheduled_time_s"].as_f64().expect("time") - time).abs() < 1e-9,
            "{side}"
        );
        assert_eq!(c["curve_length_m"], p["curve_length_m"], "{side}");
        assert_eq!(
            c["min_joint_margin_rad"], p["min_joint_margin_rad"],
            "{side}"
        );
        assert_eq!(c["feasible"], true);
    }
    let (t_old, t_new) = (
        v["old"]["scheduled_time_s"].as_f64().expect("time"),
        v["new"]["scheduled_time_s"].as_f64().expect("time"),
    );
    assert!(
        t_new < 0.9 * t_old,
        "{t_old} s -> {t_new} s at 1.25x the feed"
    );
    assert!(v["dry_run"].is_null());
    // Text: the field, both values in its unit and the relative change.
    let o = in_dir(d, &["diff", "tasks/foam-block.yaml", "tasks/new.yaml"]);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains("pull.force[1]  8 N -> 12 N  (+50.0 %)"),
        "{text}"
    );
    assert!(text.contains("2 field(s) changed"), "{text}");
}

#[test]
fn git_difftool_compares_a_plan_and_a_calibration_from_their_temporary_copies() {
    if Command::new("git").arg("--version").output().is_err() {
        eprintln!("git is not installed: skipped");
        return;
    }
    let dir = checkout();
    let d = dir.path();
    let git = |args: &[&str]| {
        let o = Command::new("git")
            .current_dir(d)
            .args(["-c", "user.name=t", "-c", "user.email=t@example.com"])
            .args(args)
            .output()
            .expect("git");
        assert!(
            o.status.success(),
            "git {args:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        o
    };
    git(&["init", "-q"]);
    git(&["add", "."]);
    git(&["commit", "-q", "-m", "plans"]);
    edit(
        &d.join("tasks/foam-block.yaml"),
        "force: [0, \"8 N\", 0]",
        "force: [0, \"12 N\", 0]",
    );
    edit(
        &d.join("calibrations/camera.yaml"),
        "latency: \"30 ms\"",
        "latency: \"40 ms\"",
    );
    let tool = format!("{} diff", env!("CARGO_BIN_EXE_softcut"));
    let o = git(&["difftool", "-y", "-x", &tool, "HEAD"]);
    let out = String::from_utf8_lossy(&o.stdout);
    // The plan's old side is a copy in a temporary directory: its calibrations resolve from the
    // new side's directory, and the note says so.
    assert!(out.contains("pull.force[1]  8 N -> 12 N"), "{out}");
    assert!(out.contains("latency  30 ms -> 40 ms"), "{out}");
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("calibration files were resolved from"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn both_plans_are_rehearsed_side_by_side_with_the_same_seed() {
    let dir = checkout();
    let d = dir.path();
    let new = d.join("tasks/new.yaml");
    std::fs::copy(d.join("tasks/foam-block.yaml"), &new).expect("copy");
    edit(&new, "force: [0, \"8 N\", 0]", "force: [0, \"12 N\", 0]");
    let o = in_dir(
        d,
        &[
            "diff",
            "tasks/foam-block.yaml",
            "tasks/new.yaml",
            "--dry-run",
            "--seed",
            "4",
            "--fault",
            "stop@2s",
            "--out",
            "runs/cmp",
            "--format",
            "json",
        ],
    );
    // Both rehearsals were stopped by the fault: exit 3, as for dry-run.
    let v = json_with(&o, 3);
    for side in ["old", "new"] {
        let s = &v["dry_run"][side];
        assert_eq!(s["seed"], 4, "{side}");
        assert_eq!(s["end"], "withdrawn", "{side}");
        assert_eq!(s["blade_in_material_at_end"], false, "{side}");
        let on_disk: Value = serde_json::from_str(
            &std::fs::read_to_string(d.join("runs/cmp").join(side).join("summary.json"))
                .expect("summary.json"),
        )
        .expect("JSON");
        assert_eq!(&on_disk, s, "{side}");
        assert!(d.join("runs/cmp").join(side).join("run.mcap").is_file());
    }
    assert_eq!(
        v["dry_run"]["old"]["plan"]["sha256"],
        v["old_file"]["sha256"]
    );
    assert_eq!(
        v["dry_run"]["new"]["plan"]["sha256"],
        v["new_file"]["sha256"]
    );
    // The same seed: the same simulated cell on both sides.
    assert_eq!(
        v["dry_run"]["old"]["model_mismatch"],
        v["dry_run"]["new"]["model_mismatch"]
    );
}

#[test]
fn files_of_two_kinds_an_invalid_plan_and_a_missing_file_are_refused() {
    let dir = checkout();
    let d = dir.path();
    let o = in_dir(
        d,
        &["diff", "tasks/foam-block.yaml", "calibrations/camera.yaml"],
    );
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("two files of one kind"));
    let bad = d.join("tasks/bad.yaml");
    std::fs::copy(d.join("tasks/foam-block.yaml"), &bad).expect("copy");
    edit(&bad, "feed: \"10 mm/s\"", "feed: \"-10 mm/s\"");
    let o = in_dir(d, &["diff", "tasks/foam-block.yaml", "tasks/bad.yaml"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("bad.yaml:"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(o.stdout.is_empty());
    let o = in_dir(d, &["diff", "tasks/foam-block.yaml", "tasks/missing.yaml"]);
    assert_eq!(o.status.code(), Some(2));
    let o = in_dir(
        d,
        &[
            "diff",
            "calibrations/camera.yaml",
            "calibrations/camera.yaml",
            "--dry-run",
        ],
    );
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn robot_files_pair_by_the_arm_they_serve() {
    let dir = checkout();
    let d = dir.path();
    // The puller gets its own copy of the robot file, one value changed.
    let robot = d.join("calibrations/kuka-lwr4plus.yaml");
    let text = std::fs::read_to_string(&robot).expect("robot");
    std::fs::write(d.join("calibrations/kuka-2.yaml"), &text).expect("write");
    let new = d.join("tasks/new.yaml");
    std::fs::copy(d.join("tasks/foam-block.yaml"), &new).expect("copy");
    edit(
        &new,
        "puller: ../calibrations/kuka-lwr4plus.yaml",
        "puller: ../calibrations/kuka-2.yaml",
    );
    let v = diff_json(d, "tasks/foam-block.yaml", "tasks/new.yaml");
    let files = v["files"].as_array().expect("files");
    let role = |r: &str| {
        files
            .iter()
            .find(|f| f["role"] == r)
            .unwrap_or_else(|| panic!("no {r}: {v}"))
    };
    assert_eq!(paths_of(role("plan")), ["calibration.puller"]);
    assert_eq!(role("cutter")["changed"], false);
    let puller = role("puller");
    assert_eq!(puller["kind"], "robot");
    assert_eq!(puller["old_file"], "calibrations/kuka-lwr4plus.yaml");
    assert_eq!(puller["new_file"], "calibrations/kuka-2.yaml");
    // Same bytes: only the file changed, not a field of it.
    assert!(paths_of(puller).is_empty(), "{puller}");
    // One value of the puller's copy changed: that field, and only for the puller.
    let first = text
        .lines()
        .find(|l| l.trim_start().starts_with("qd_max:"))
        .expect("qd_max line")
        .to_string();
    let changed = first.replacen("110", "100", 1);
    assert_ne!(changed, first);
    edit(&d.join("calibrations/kuka-2.yaml"), &first, &changed);
    let v = diff_json(d, "tasks/foam-block.yaml", "tasks/new.yaml");
    let files = v["files"].as_array().expect("files");
    let puller = files
        .iter()
        .find(|f| f["role"] == "puller")
        .expect("puller");
    assert_eq!(paths_of(puller), ["qd_max[0]"], "{puller}");
    let total: usize = files.iter().map(|f| paths_of(f).len()).sum();
    assert_eq!(total, 2, "calibration.puller and qd_max[0]: {v}");
}

#[test]
fn a_dry_run_diff_reruns_with_force_and_skips_an_infeasible_plan() {
    let dir = checkout();
    let d = dir.path();
    let args = |extra: &[&'static str]| {
        let mut a = vec![
            "diff",
            "tasks/foam-block.yaml",
            "tasks/foam-block.yaml",
            "--dry-run",
            "--fault",
            "stop@1s",
            "--out",
            "runs/again",
        ];
        a.extend_from_slice(extra);
        a
    };
    assert_eq!(
        in_dir(d, &args(&[])).status.code(),
        Some(3),
        "stopped by the fault: exit 3"
    );
    let o = in_dir(d, &args(&[]));
    assert_eq!(
        o.status.code(),
        Some(2),
        "a second run into the same DIR is refused"
    );
    assert!(String::from_utf8_lossy(&o.stderr).contains("--force"));
    assert_eq!(in_dir(d, &args(&["--force"])).status.code(), Some(3));
    // An infeasible plan: the diff and its consequences, no rehearsal, no directories.
    let far = d.join("tasks/far.yaml");
    std::fs::copy(d.join("tasks/foam-block.yaml"), &far).expect("copy");
    edit(
        &far,
        "translation: [\"450 mm\", \"100 mm\", 0]",
        "translation: [\"1400 mm\", \"100 mm\", 0]",
    );
    let o = in_dir(
        d,
        &[
            "diff",
            "tasks/foam-block.yaml",
            "tasks/far.yaml",
            "--dry-run",
            "--out",
            "runs/far",
            "--format",
            "json",
        ],
    );
    let v = json_of(&o);
    assert_eq!(v["new"]["feasible"], false);
    assert!(v["new"]["problem_count"].as_u64().expect("count") > 0);
    assert!(v["dry_run"].is_null());
    assert!(String::from_utf8_lossy(&o.stderr).contains("not rehearsed"));
    assert!(!d.join("runs/far").exists());
    // --base that is not a directory; a lock instead of a plan.
    let o = in_dir(
        d,
        &[
            "diff",
            "tasks/foam-block.yaml",
            "tasks/far.yaml",
            "--base",
            "nowhere",
        ],
    );
    assert_eq!(o.status.code(), Some(2));
    let o = in_dir(d, &["plan", "tasks/foam-block.yaml", "--out", "cut.lock"]);
    assert_eq!(o.status.code(), Some(0));
    let o = in_dir(d, &["diff", "cut.lock", "tasks/far.yaml"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("is a plan lock: diff the plan it locks"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// Two robot files of one name in two directories: each arm's reference resolves as the loader
/// resolves it (the plan's directory joined with the reference), so a puller's own copy beside
/// the plan is not taken for the cutter's file, and its change shows.
#[test]
fn a_reference_resolves_to_the_file_the_loader_read_not_one_of_the_same_name() {
    let dir = checkout();
    let d = dir.path();
    let robot = std::fs::read_to_string(d.join("calibrations/kuka-lwr4plus.yaml")).expect("robot");
    let line = robot
        .lines()
        .find(|l| l.trim_start().starts_with("qd_max:"))
        .expect("qd_max")
        .to_string();
    std::fs::create_dir_all(d.join("other")).expect("mkdir");
    // The same plan twice, each with the puller's robot file beside it; b's differs in one value.
    std::fs::write(d.join("tasks/kuka-lwr4plus.yaml"), &robot).expect("write");
    std::fs::write(
        d.join("other/kuka-lwr4plus.yaml"),
        robot.replacen(&line, &line.replacen("110", "100", 1), 1),
    )
    .expect("write");
    for p in [d.join("tasks/a.yaml"), d.join("other/b.yaml")] {
        std::fs::copy(d.join("tasks/foam-block.yaml"), &p).expect("copy");
        edit(
            &p,
            "puller: ../calibrations/kuka-lwr4plus.yaml",
            "puller: kuka-lwr4plus.yaml",
        );
    }
    let v = diff_json(d, "tasks/a.yaml", "other/b.yaml");
    let files = v["files"].as_array().expect("files");
    let puller = files
        .iter()
        .find(|f| f["role"] == "puller")
        .unwrap_or_else(|| panic!("no puller: {v}"));
    assert_eq!(paths_of(puller), ["qd_max[0]"], "{puller}");
    let cutter = files
        .iter()
        .find(|f| f["role"] == "cutter")
        .expect("cutter");
    assert_eq!(cutter["changed"], false, "{cutter}");
    assert_eq!(cutter["old_file"], "calibrations/kuka-lwr4plus.yaml");
}
