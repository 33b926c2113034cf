//! `softcut plan` as users run it: the real binary on the example plans, its JSON checked against
#![allow(non_snake_case)]
//! an independent forward kinematics written here from the LWR 4+ MDH table
//! (../shared/notes/kuka-lwr4.md), not the crate's.

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

fn softcut() -> Command {
    Command::new(env!("CARGO_BIN_EXE_softcut"))
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

type M4 = [[f64; 4]; 4];

fn mul(a: &M4, b: &M4) -> M4 {
    let mut c = [[0.0; 4]; 4];
    for i in 0..4 {
        for j in 0..4 {
            c[i][j] = (0..4).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    c
}

fn rot_x(a: f64) -> M4 {
    let (s, c) = a.sin_cos();
    [
        [1.0, 0.0, 0.0, 0.0],
        [0.0, c, -s, 0.0],
        [0.0, s, c, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ]
}

fn rot_z(a: f64) -> M4 {
    let (s, c) = a.sin_cos();
    [
        [c, -s, 0.0, 0.0],
        [s, c, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ]
}

fn trans(x: f64, y: f64, z: f64) -> M4 {
    [
        [1.0, 0.0, 0.0, x],
        [0.0, 1.0, 0.0, y],
        [0.0, 0.0, 1.0, z],
        [0.0, 0.0, 0.0, 1.0],
    ]
}

/// Flange pose in the arm's base: TransZ(0.3105) prod RotX(alpha) TransX(d) RotZ(q) TransZ(r)
/// TransZ(0.078), Khalil-Kleinfinger MDH as tabulated in the notes.
fn lwr_flange(q: &[f64]) -> M4 {
    use std::f64::consts::FRAC_PI_2 as H;
    let table = [
        (0.0, 0.0),
        (H, 0.0),
        (-H, 0.40),
        (-H, 0.0),
        (H, 0.39),
        (H, 0.0),
        (-H, 0.0),
    ];
    let mut t = trans(0.0, 0.0, 0.3105);
    for ((alpha, r), qj) in table.iter().zip(q) {
        t = mul(&t, &rot_x(*alpha));
        t = mul(&t, &rot_z(*qj));
        t = mul(&t, &trans(0.0, 0.0, *r));
    }
    mul(&t, &trans(0.0, 0.0, 0.078))
}

fn m4(v: &Value) -> M4 {
    let mut m = [[0.0; 4]; 4];
    for (i, row) in v.as_array().expect("matrix rows").iter().enumerate() {
        for (j, x) in row.as_array().expect("matrix row").iter().enumerate() {
            m[i][j] = x.as_f64().expect("number");
        }
    }
    m
}

fn max_abs_diff(a: &M4, b: &M4) -> f64 {
    let mut d: f64 = 0.0;
    for i in 0..4 {
        for j in 0..4 {
            d = d.max((a[i][j] - b[i][j]).abs());
        }
    }
    d
}

fn run_json(plan: &Path) -> (i32, Value) {
    let out = softcut()
        .args(["plan", "--format", "json"])
        .arg(plan)
        .output()
        .expect("run softcut");
    let v: Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "stdout is not one JSON document ({e}): {}\nstderr: {}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        )
    });
    (out.status.code().expect("exit code"), v)
}

#[test]
fn paper_plan_is_feasible_and_its_samples_match_an_independent_fk() {
    let (code, v) = run_json(&root().join("tasks/foam-block.yaml"));
    assert_eq!(code, 0, "{v}");
    assert_eq!(v["feasible"], true);
    assert!(v["problems"].as_array().expect("problems").is_empty());
    assert_eq!(
        v["plan"]["file"]
            .as_str()
            .map(|s| s.ends_with("foam-block.yaml")),
        Some(true)
    );
    assert_eq!(v["plan"]["sha256"].as_str().map(str::len), Some(64));
    // The curve y = 0.096523 + 0.40077 x - 5.49 x^2 + 18.3 x^3 over [0, 0.2]: arc length by
    // composite Simpson on 20,000 panels, independent of the crate's quadrature.
    let dy = |x: f64| 0.40077 - 2.0 * 5.49 * x + 3.0 * 18.3 * x * x;
    let f = |x: f64| (1.0 + dy(x) * dy(x)).sqrt();
    let (a, b, n) = (0.0, 0.2, 20_000);
    let h = (b - a) / n as f64;
    let mut s = f(a) + f(b);
    for i in 1..n {
        s += f(a + i as f64 * h) * if i % 2 == 1 { 4.0 } else { 2.0 };
    }
    let length = s * h / 3.0;
    let reported = v["curve_length_m"].as_f64().expect("curve_length_m");
    assert!((reported - length).abs() < 1e-9, "{reported} vs {length}");
    let passages = v["passages"].as_array().expect("passages");
    // The schedule has one depth, the full 100 mm, which every passage repeats.
    assert_eq!(passages.len(), 1);
    for (k, p) in passages.iter().enumerate() {
        assert_eq!(p["index"], k);
        let depth = p["depth_m"].as_f64().expect("depth");
        assert!((depth - 0.100).abs() < 1e-12, "passage {k}: {depth}");
        // At least the cut itself: the curve and the run-out past its end (5 mm: the top of
        // the tilted edge leads the tip) at 10 mm/s.
        let run_out = 0.005;
        assert!(p["duration_s"].as_f64().expect("duration") > (length + run_out) / 0.010);
    }
    let margin = v["min_joint_margin_rad"].as_f64().expect("margin");
    assert!(margin >= 5f64.to_radians() - 1e-9, "{margin}");
    let ratio = v["max_joint_speed_ratio"].as_f64().expect("ratio");
    assert!(
        ratio > 0.0 && ratio <= 0.5 + 1e-9,
        "velocity_scale 0.5 bounds it: {ratio}"
    );
    assert!(v["min_manipulability"].as_f64().expect("manip") > 0.0);

    for arm in ["cutter", "puller"] {
        let a = &v["arms"][arm];
        let base = m4(&a["base_in_world"]);
        let tool = m4(&a["flange_to_tool"]);
        let samples = a["samples"].as_array().expect("samples");
        assert!(!samples.is_empty(), "{arm}");
        let mut worst_track: f64 = 0.0;
        for s in samples {
            let q: Vec<f64> = s["q_rad"]
                .as_array()
                .expect("q")
                .iter()
                .map(|x| x.as_f64().expect("q number"))
                .collect();
            assert_eq!(q.len(), 7);
            let fk = mul(&mul(&base, &lwr_flange(&q)), &tool);
            let X_WT = m4(&s["X_WT"]);
            assert!(
                max_abs_diff(&fk, &X_WT) < 1e-9,
                "{arm}: X_WT is not FK of q_rad"
            );
            let X_d = m4(&s["X_WT_desired"]);
            let dp = ((0..3)
                .map(|i| (X_WT[i][3] - X_d[i][3]).powi(2))
                .sum::<f64>())
            .sqrt();
            worst_track = worst_track.max(dp);
        }
        assert!(
            worst_track < 1e-3,
            "{arm} tracks its desired poses within 1 mm: {worst_track}"
        );
    }
}

#[test]
fn the_second_example_plan_is_feasible_too() {
    let (code, v) = run_json(&root().join("tasks/wave-slab.yaml"));
    assert_eq!(code, 0, "{}", v["problems"]);
    assert_eq!(v["feasible"], true);
}

/// A copy of the paper's plan with the block moved out of the cutter's reach.
fn unreachable_plan(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(root().join("tasks/foam-block.yaml")).expect("plan");
    let moved = text
        .replace(
            "translation: [\"450 mm\", \"100 mm\", 0]",
            "translation: [\"1400 mm\", \"100 mm\", 0]",
        )
        .replace(
            "../calibrations/",
            &format!("{}/calibrations/", root().display()),
        );
    assert_ne!(moved, text, "the test must change the plan");
    let p = dir.join("far.yaml");
    std::fs::write(&p, moved).expect("write");
    p
}

#[test]
fn an_unreachable_block_is_infeasible_with_located_problems() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (code, v) = run_json(&unreachable_plan(dir.path()));
    assert_eq!(code, 1);
    assert_eq!(v["feasible"], false);
    let problems = v["problems"].as_array().expect("problems");
    assert!(!problems.is_empty());
    for p in problems {
        assert!(
            p["passage"].is_u64() && p["s_m"].is_f64() && p["message"].is_string(),
            "{p}"
        );
    }
    assert!(
        problems[0]["message"]
            .as_str()
            .unwrap_or("")
            .contains("cannot reach"),
        "{problems:?}"
    );
}

#[test]
fn missing_and_invalid_plans_move_nothing() {
    let out = softcut()
        .args(["plan", "no/such/plan.yaml"])
        .output()
        .expect("run");
    assert_eq!(out.status.code(), Some(2));
    let dir = tempfile::tempdir().expect("tempdir");
    let bad = dir.path().join("bad.yaml");
    std::fs::write(&bad, "version: 1\nobject: 3\n").expect("write");
    let out = softcut().arg("plan").arg(&bad).output().expect("run");
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.yaml:2:"), "{err}");
}

#[test]
fn a_closed_stdout_is_not_a_panic() {
    use std::io::Read;
    let mut child = softcut()
        .args(["plan", "--format", "json"])
        .arg(root().join("tasks/foam-block.yaml"))
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawn");
    // Read a few bytes, then close the pipe as `| head -c 10` would.
    let mut out = child.stdout.take().expect("stdout");
    let mut buf = [0u8; 10];
    let _ = out.read(&mut buf);
    drop(out);
    let mut err = String::new();
    let _ = child
        .stderr
        .take()
        .expect("stderr")
        .read_to_string(&mut err);
    let status = child.wait().expect("wait");
    assert_ne!(status.code(), Some(101), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn the_plan_reports_the_hash_of_what_it_validated_and_its_sample_interval() {
    let path = root().join("tasks/foam-block.yaml");
    let (code, v) = run_json(&path);
    assert_eq!(code, 0);
    let bytes = std::fs::read(&path).expect("read");
    assert_eq!(
        v["plan"]["sha256"].as_str(),
        Some(softcut::plan::sha256_hex(&bytes).as_str())
    );
    assert_eq!(v["sample_every_s"].as_f64(), Some(0.1));
}

#[test]
fn a_long_schedule_is_sampled_within_the_cap() {
    // 15 depths of the paper's plan: 15 x (37.6 s nominal) x 2 + 60 s = 1188 s, more than
    // 10,000 samples at 0.1 s: the interval grows so that at most 10,000 are output.
    let dir = tempfile::tempdir().expect("tempdir");
    let text = std::fs::read_to_string(root().join("tasks/foam-block.yaml")).expect("plan");
    let depths: Vec<String> = (0..15).map(|k| format!("\"{} mm\"", 30 + 5 * k)).collect();
    let text = text
        .replace(
            "depths: [\"100 mm\"]",
            &format!("depths: [{}]", depths.join(", ")),
        )
        .replace(
            "../calibrations/",
            &format!("{}/calibrations/", root().display()),
        );
    let p = dir.path().join("long.yaml");
    std::fs::write(&p, text).expect("write");
    let plan = softcut::plan::load(&p).expect("valid");
    let nominal: f64 = (0..15)
        .map(|k| plan.passage_time_s(plan.passages.depth(k)))
        .sum();
    let (code, v) = run_json(&p);
    assert_eq!(code, 0, "{}", v["problems"]);
    assert_eq!(v["passages"].as_array().map(Vec::len), Some(15));
    let every = v["sample_every_s"].as_f64().expect("sample_every_s");
    assert!(
        (every - (2.0 * nominal + 60.0) / 10_000.0).abs() < 1e-9 && every > 0.1,
        "{every}"
    );
    let samples = v["arms"]["cutter"]["samples"].as_array().expect("samples");
    assert!(samples.len() <= 10_000, "{}", samples.len());
    // Every passage took its nominal time or less (the budget was never reached).
    let planned: f64 = v["passages"]
        .as_array()
        .expect("passages")
        .iter()
        .map(|p| p["duration_s"].as_f64().expect("duration"))
        .sum();
    assert!(planned <= nominal + 1.0, "{planned} vs {nominal}");
}

#[test]
fn a_device_or_a_fifo_is_not_a_plan() {
    let dir = tempfile::tempdir().expect("tempdir");
    let fifo = dir.path().join("plan.fifo");
    let made = Command::new("mkfifo").arg(&fifo).status().expect("mkfifo");
    assert!(made.success());
    for file in [Path::new("/dev/zero"), fifo.as_path()] {
        let start = std::time::Instant::now();
        let mut child = softcut()
            .args(["plan", "--format", "json"])
            .arg(file)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("spawn");
        let status = loop {
            if let Some(s) = child.try_wait().expect("wait") {
                break s;
            }
            if start.elapsed().as_secs() > 10 {
                let _ = child.kill();
                panic!("softcut plan {} hangs", file.display());
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        };
        let out = child.wait_with_output().expect("output");
        assert_eq!(status.code(), Some(2), "{}", file.display());
        assert!(out.stdout.is_empty(), "nothing on stdout");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains(&format!("cannot read `{}`: it is a", file.display()))
                && err.contains("not a regular file"),
            "{err}"
        );
    }
}

#[test]
fn the_planning_budget_is_derived_from_the_plan() {
    let plan = softcut::plan::load(&root().join("tasks/foam-block.yaml")).expect("valid");
    let dt = 0.004;
    let b = softcut::feasibility::Budget::of(&plan, dt);
    // One scheduled passage: (2 x its nominal time + 60 s) / dt steps, samples every 0.1 s.
    let total = 2.0 * plan.passage_time_s(0.1) + 60.0;
    assert_eq!(b.steps, (total / dt).ceil() as u64);
    assert_eq!(b.sample_every_s, 0.1);
}

/// The paper's plan on the parabola y = 0.1 + 2 x^2 (curvature 4 1/m at its vertex x = 0) with
/// the edge tilted 10 deg: the top of the edge at the 100 mm depth is L = 0.1 tan(10 deg) along
/// the tangent ahead of the tip, off the parabola by k L^2 / 2 = 2 L^2 = 0.62 mm (closed form).
/// `plan` reports it per passage; `validate` warns, as it is above 0.5 mm. The committed paper's
/// plan (5 deg) is predicted 0.34 mm off and gets no warning.
#[test]
fn plan_predicts_the_tilted_edges_deviation_and_validate_warns_above_half_a_millimetre() {
    let dir = tempfile::tempdir().expect("tempdir");
    let text = std::fs::read_to_string(root().join("tasks/foam-block.yaml")).expect("plan");
    let bent = text
        .replace(
            "coefficients: [0.096523, 0.40077, -5.49, 18.3]",
            "coefficients: [0.1, 0, 2]",
        )
        .replace("cutting_angle: \"5 deg\"", "cutting_angle: \"10 deg\"")
        .replace(
            "../calibrations/",
            &format!("{}/calibrations/", root().display()),
        );
    assert_eq!(bent.matches("0.1, 0, 2").count(), 1);
    assert!(bent.contains("\"10 deg\""));
    let p = dir.path().join("bent.yaml");
    std::fs::write(&p, bent).expect("write");
    let (code, v) = run_json(&p);
    assert_eq!(code, 0, "{}", v["problems"]);
    let lead = 0.1 * 10f64.to_radians().tan();
    let passages = v["passages"].as_array().expect("passages");
    assert!(!passages.is_empty());
    for q in passages {
        let d = q["predicted_deviation_m"].as_f64().expect("predicted");
        assert!((d - 2.0 * lead * lead).abs() < 1e-12, "{q}");
    }
    let out = softcut()
        .args(["validate", "--format", "json"])
        .arg(&p)
        .output()
        .expect("validate");
    let report: Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(
        out.status.code(),
        Some(0),
        "a warning does not fail: {report}"
    );
    let warning = report["diagnostics"]
        .as_array()
        .expect("diagnostics")
        .iter()
        .find(|d| d["path"] == "cutting_angle")
        .unwrap_or_else(|| panic!("no cutting_angle warning: {report}"));
    assert_eq!(warning["severity"], "warning");
    assert!(
        warning["message"]
            .as_str()
            .expect("message")
            .contains("0.62 mm off the curve"),
        "{warning}"
    );
    // The committed plan: 0.34 mm predicted, no warning.
    let (_, paper) = run_json(&root().join("tasks/foam-block.yaml"));
    let d = paper["passages"][0]["predicted_deviation_m"]
        .as_f64()
        .expect("predicted");
    // Its curve y = a0 + a1 x + a2 x^2 + a3 x^3 on [0, 0.2]: the largest curvature, by dense
    // sampling of the closed form, times half the lead squared.
    let [_, a1, a2, a3] = [0.096523, 0.40077, -5.49, 18.3];
    let k_max = (0..=20_000)
        .map(|i| {
            let x = 0.2 * i as f64 / 20_000.0;
            let (y1, y2) = (
                a1 + 2.0 * a2 * x + 3.0 * a3 * x * x,
                2.0 * a2 + 6.0 * a3 * x,
            );
            y2.abs() / (1.0 + y1 * y1).powf(1.5)
        })
        .fold(0.0, f64::max);
    let lead = 0.1 * 5f64.to_radians().tan();
    let expected = 0.5 * k_max * lead * lead;
    assert!((d - expected).abs() < 1e-3 * expected, "{d} vs {expected}");
    assert!(d < 0.5e-3, "{d}");
    let out = softcut()
        .args(["validate", "--format", "json", "tasks/foam-block.yaml"])
        .current_dir(root())
        .output()
        .expect("validate");
    let report: Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(report["warning_count"], 0, "{report}");
}
