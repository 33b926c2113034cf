//! `softcut bench` through the real binary: the contract's JSON fields (cli-contract.md) and
//! exit codes. No timing thresholds here: speed is shown by benches/tick.rs.

use std::path::Path;
use std::process::Command;

use serde_json::Value;

fn softcut(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_softcut"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("the softcut binary runs")
}

fn number(v: &Value, path: &[&str]) -> f64 {
    let mut cur = v;
    for k in path {
        cur = cur
            .get(k)
            .unwrap_or_else(|| panic!("field {} missing in {v}", path.join(".")));
    }
    let x = cur
        .as_f64()
        .unwrap_or_else(|| panic!("field {} is not a number: {cur}", path.join(".")));
    assert!(x.is_finite() && x > 0.0, "{} = {x}", path.join("."));
    x
}

#[test]
fn json_has_every_contract_field_finite_positive_and_ordered() {
    let plan = "tasks/foam-block.yaml";
    assert!(Path::new(env!("CARGO_MANIFEST_DIR")).join(plan).exists());
    let out = softcut(&[
        "bench", "--plan", plan, "--format", "json", "--ticks", "2000",
    ]);
    // One JSON document on stdout and nothing else there, fast enough or not.
    let v: Value = serde_json::from_slice(&out.stdout).expect("stdout is one JSON document");
    // A loaded machine may be too slow for the 1 ms cycle: the exit code says which, and agrees
    // with the numbers (5 exactly when p99.9 reaches the budget).
    let too_slow = number(&v, &["tick_us", "p999"]) >= number(&v, &["cycle_budget_us"]);
    assert_eq!(
        out.status.code(),
        Some(if too_slow { 5 } else { 0 }),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );

    // The example plan's control period is 1 ms (calibrations/cell.yaml).
    assert_eq!(number(&v, &["cycle_budget_us"]), 1000.0);
    assert_eq!(v.get("ticks").and_then(Value::as_u64), Some(2000));

    let t: Vec<f64> = ["p50", "p99", "p999", "max"]
        .iter()
        .map(|k| number(&v, &["tick_us", k]))
        .collect();
    assert!(
        t.windows(2).all(|w| w[0] <= w[1]),
        "tick_us not ordered: {t:?}"
    );
    for group in ["qp_us", "vision_ms"] {
        let p50 = number(&v, &[group, "p50"]);
        let p99 = number(&v, &[group, "p99"]);
        assert!(p50 <= p99, "{group}: p50 {p50} > p99 {p99}");
    }
}

#[test]
fn default_plan_and_text_table() {
    let out = softcut(&["bench", "--ticks", "50"]);
    let text = String::from_utf8_lossy(&out.stdout);
    let too_slow = text.contains("verdict: TOO SLOW");
    assert_eq!(
        out.status.code(),
        Some(if too_slow { 5 } else { 0 }),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    for needle in ["tick (us)", "qp (us)", "vision (ms)", "verdict:", "1000 us"] {
        assert!(text.contains(needle), "{needle:?} missing in:\n{text}");
    }
}

#[test]
fn unreadable_plan_exits_2() {
    let dir = tempfile::tempdir().expect("tempdir");
    let missing = dir.path().join("no-such-plan.yaml");
    let out = softcut(&[
        "bench",
        "--plan",
        missing.to_str().expect("utf-8 path"),
        "--format",
        "json",
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(out.stdout.is_empty(), "nothing on stdout on failure");
}

#[test]
fn zero_ticks_is_a_usage_error() {
    let out = softcut(&["bench", "--ticks", "0"]);
    assert_eq!(out.status.code(), Some(2));
}

/// Exit 5 when more than 0.1 % of the ticks overrun the cycle. No tick (FK, Jacobian, QP,
/// supervisor) fits in 1 us, and every tick fits in 1 s: both verdicts without timing the
/// machine.
#[test]
fn too_slow_for_the_cycle_exits_5_and_fast_enough_exits_0() {
    let out = softcut(&[
        "bench",
        "--ticks",
        "200",
        "--cycle-us",
        "1",
        "--format",
        "json",
    ]);
    assert_eq!(out.status.code(), Some(5));
    let v: Value = serde_json::from_slice(&out.stdout).expect("stdout is one JSON document");
    assert_eq!(number(&v, &["cycle_budget_us"]), 1.0);
    assert!(number(&v, &["tick_us", "p999"]) >= 1.0);
    let out = softcut(&["bench", "--ticks", "200", "--cycle-us", "1"]);
    assert_eq!(out.status.code(), Some(5));
    assert!(String::from_utf8_lossy(&out.stdout).contains("verdict: TOO SLOW"));

    let out = softcut(&["bench", "--ticks", "200", "--cycle-us", "1000000"]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("verdict: OK"));
    // Out of its bounds: a usage error that names them.
    for bad in ["0", "-5", "2e6", "nan", "fast"] {
        let out = softcut(&["bench", "--cycle-us", bad]);
        assert_eq!(out.status.code(), Some(2), "--cycle-us {bad}");
        assert!(out.stdout.is_empty());
    }
}

/// The default plan is the project's, from any working directory.
#[test]
fn the_default_plan_resolves_from_the_project_not_the_working_directory() {
    let elsewhere = tempfile::tempdir().expect("tempdir");
    let out = Command::new(env!("CARGO_BIN_EXE_softcut"))
        .args(["bench", "--ticks", "50", "--cycle-us", "1000000"])
        .current_dir(elsewhere.path())
        .env_remove("SOFTCUT_PROJECT")
        .output()
        .expect("runs");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{err}");
    let plan = Path::new(env!("CARGO_MANIFEST_DIR")).join("tasks/foam-block.yaml");
    assert!(err.contains(&plan.display().to_string()), "{err}");
    // SOFTCUT_PROJECT names the project: one without the plan is an error that says where it
    // looked, not a silent fallback.
    let out = Command::new(env!("CARGO_BIN_EXE_softcut"))
        .args(["bench", "--ticks", "50"])
        .current_dir(elsewhere.path())
        .env("SOFTCUT_PROJECT", elsewhere.path())
        .output()
        .expect("runs");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    let looked = elsewhere.path().join("tasks/foam-block.yaml");
    assert!(err.contains(&looked.display().to_string()), "{err}");
    assert!(err.contains("SOFTCUT_PROJECT"), "{err}");
}
