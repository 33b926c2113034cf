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
    assert_eq!(
        out.status.code(),
        Some(0),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    // One JSON document on stdout and nothing else there.
    let v: Value = serde_json::from_slice(&out.stdout).expect("stdout is one JSON document");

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
    assert_eq!(
        out.status.code(),
        Some(0),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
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
