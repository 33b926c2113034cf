//! The controller's physics through the real binary: the tool's weight in the force-sensor
//! calibration (checked against the sensor's range by `validate`), the tare above the block, and
//! the paper's plan and wave-slab still separating in `softcut dry-run` with a 0.3 kg tool.
mod common;

use common::{dry_run, f, root, softcut, topic_messages, Run};

/// The calibration the plans use carries the 0.3 kg tool these runs are about.
fn calibrated_tool() -> (f64, [f64; 3]) {
    let text = std::fs::read_to_string(root().join("calibrations/force-sensor.yaml"))
        .expect("calibrations/force-sensor.yaml");
    let value = |key: &str| {
        text.lines()
            .find_map(|l| l.strip_prefix(key))
            .unwrap_or_else(|| panic!("{key} in the calibration"))
            .trim()
            .to_string()
    };
    let mass: f64 = value("tool_mass_kg:").parse().expect("a number");
    let com: Vec<f64> = value("tool_com_m:")
        .trim_matches(|c| c == '[' || c == ']')
        .split(',')
        .map(|v| v.trim().parse().expect("a number"))
        .collect();
    (mass, [com[0], com[1], com[2]])
}

/// The bias the tare found, from its event: "tared over N samples: bias (fx, fy, fz) N, ...".
fn tare_of(r: &Run) -> (usize, [f64; 3]) {
    for (_, v) in topic_messages(&r.dir.join("run.mcap"), "/events") {
        let msg = v["message"].as_str().unwrap_or("");
        if let Some(rest) = msg.split("tared over ").nth(1) {
            let n: usize = rest
                .split_whitespace()
                .next()
                .and_then(|n| n.parse().ok())
                .expect("sample count");
            let inner = rest
                .split("bias (")
                .nth(1)
                .and_then(|b| b.split(')').next())
                .expect("bias");
            let b: Vec<f64> = inner
                .split(',')
                .map(|v| v.trim().parse().expect("number"))
                .collect();
            return (n, [b[0], b[1], b[2]]);
        }
    }
    panic!("no tare event in the recording");
}

fn check_separates(r: &Run, what: &str) {
    let s = &r.summary;
    assert_eq!(r.code, 0, "{what}: exit 0 (separated): {s}\n{}", r.stderr);
    assert_eq!(s["separated"], true, "{what}: {s}");
    assert_eq!(s["limit_violations"], 0, "{what}: {s}");
    assert_eq!(f(s, "global_deformation_events"), 0.0, "{what}: {s}");
    // The controller itself declared the cut done: a final-depth passage ran out lifted by less
    // than 2 mm, with the weight and the sensor's noise (0.05 N) on every reading.
    let last = s["per_passage"]
        .as_array()
        .and_then(|p| p.last())
        .expect("passages");
    let end = last.to_string();
    assert!(
        end.contains("run-out past the curve end reached at the final depth"),
        "{what}: {end}"
    );
    // The tare found the calibrated bias (the simulated sensor has it exactly): within 5
    // standard errors of 500 samples of 0.05 N noise.
    let (n, b) = tare_of(r);
    assert_eq!(n, 500, "{what}: 0.5 s at 1 kHz");
    let calibrated = [0.12, -0.08, 0.35];
    let se = 0.05 / (n as f64).sqrt();
    for i in 0..3 {
        // (the event prints 3 decimals)
        assert!(
            (b[i] - calibrated[i]).abs() < 5.0 * se + 5e-4,
            "{what}: tare {b:?} vs {calibrated:?}"
        );
    }
}

#[test]
fn the_paper_plan_separates_with_a_weighing_tool() {
    let (mass, com) = calibrated_tool();
    assert_eq!(mass, 0.3);
    assert_eq!(com, [0.0, 0.0, 0.08]);
    let r = dry_run("ctrl-foam", "tasks/foam-block.yaml", &[]);
    check_separates(&r, "foam-block");
    let _ = std::fs::remove_dir_all(&r.dir);
}

#[test]
fn wave_slab_separates_with_a_weighing_tool() {
    assert_eq!(calibrated_tool().0, 0.3);
    let r = dry_run("ctrl-wave", "tasks/wave-slab.yaml", &[]);
    check_separates(&r, "wave-slab");
    let _ = std::fs::remove_dir_all(&r.dir);
}

/// `validate` holds the tool's weight to a quarter of the sensor's range (65 N, 5 N m): 2 kg
/// weighs 19.6 N > 16.25 N; 0.3 kg at 0.5 m is 1.47 N m > 1.25 N m; a negative mass is outside
/// the bounds table.
#[test]
fn validate_refuses_a_tool_the_sensor_cannot_carry() {
    let base = std::fs::read_to_string(root().join("calibrations/force-sensor.yaml"))
        .expect("calibration");
    let dir = std::env::temp_dir().join(format!("softcut-ctrl-tool-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    for (name, from, to, path, says) in [
        (
            "heavy",
            "tool_mass_kg: 0.3",
            "tool_mass_kg: 2.0",
            "tool_mass_kg",
            "19.6133 N",
        ),
        (
            "lever",
            "tool_com_m: [0, 0, 0.08]",
            "tool_com_m: [0, 0, 0.5]",
            "tool_com_m",
            "1.471 N m",
        ),
        (
            "negative",
            "tool_mass_kg: 0.3",
            "tool_mass_kg: -0.1",
            "tool_mass_kg",
            "0 to 10",
        ),
    ] {
        assert!(base.contains(from));
        let file = dir.join(format!("{name}.yaml"));
        std::fs::write(&file, base.replace(from, to)).expect("write");
        let out = softcut()
            .args(["validate", "--format", "json"])
            .arg(&file)
            .output()
            .expect("run");
        assert_eq!(out.status.code(), Some(1), "{name}");
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
        let d = &v["diagnostics"][0];
        assert_eq!(d["path"], path, "{name}: {v}");
        let line = base
            .lines()
            .position(|l| l.starts_with(path))
            .expect("line")
            + 1;
        assert_eq!(d["line"], line, "{name}: {v}");
        let text = format!("{} {}", d["message"], d["help"]);
        assert!(text.contains(says), "{name}: {text}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
