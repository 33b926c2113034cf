//! Every fault kind at several moments of a passage, through the real binary: the reaction, where
//! the blade ended, and that summary.json and the recording say so.
//!
//! The paper's plan (seed 1) at these moments, after the tare above the start of the first
//! passage's run-in (0.3-1.0 s): 1.0 s the blade descends above the block (z about 130 mm; it
//! descends outside the block, 13.7 mm before the near face); 4.6 s the cut's run-in carries the
//! edge into the block through the near face (its top leads, the tip about 6 mm before the face,
//! in contact since 4.5 s); 8.7 s it cuts along the curve at full depth (3.6-12.6 s); 14.2 s it
//! returns to the next run-in's start above the block (13.2-15.2 s). The plan's own retracts
//! start when the tip has risen to within 0.5 mm of the top; for a retract in the material, the
//! camera is lost at 5 s (`camera-dropout@5s`), when the edge has entered the block: vision is
//! stale at 5.17 s and the blade retracts from the bottom at 50 mm/s; at 5.9 s it is about 30 mm
//! up, still in the block.
//! Only an emergency stop may leave the blade in the material; every other reaction lifts it out
//! first.

mod common;

use common::{dry_run, f, topic_messages, Run};
use serde_json::Value;

const PLAN: &str = "tasks/foam-block.yaml";
/// Top of the block in O (m).
const H: f64 = 0.1;
/// limits.max_sensor_age of the plan (s) and one control period (s).
const MAX_AGE: f64 = 0.005;
const DT: f64 = 0.001;
const MOMENTS: [(&str, f64); 5] = [
    ("above", 1.0),
    ("entering", 4.6),
    ("mid-cut", 8.7),
    ("retracting", 5.9),
    ("returning", 14.2),
];

/// The blade is in the material at this moment.
fn in_material(moment: &str) -> bool {
    matches!(moment, "entering" | "mid-cut" | "retracting")
}

/// `--fault KIND@TIME[:VALUE]` at `at` (after a camera dropout from 5 s for "retracting").
fn run(kind: &str, moment: &str, at: f64) -> Run {
    let spec = match kind.split_once(':') {
        Some((k, v)) => format!("{k}@{at}s:{v}"),
        None => format!("{kind}@{at}s"),
    };
    let mut args = vec!["--seed", "1", "--fault", &spec];
    if moment == "retracting" {
        args.extend(["--fault", "camera-dropout@5s"]);
    }
    dry_run(
        &format!("safety-{}-{moment}", kind.replace(':', "")),
        PLAN,
        &args,
    )
}

/// The supervisor's reactions and the run's own lines in the recording.
fn events(r: &Run) -> (Vec<(f64, String)>, Vec<String>) {
    let mut supervisor = Vec::new();
    let mut lines = Vec::new();
    for (t, v) in topic_messages(&r.dir.join("run.mcap"), "/events") {
        let msg = v["message"].as_str().unwrap_or("").to_string();
        match v["name"].as_str() {
            Some("supervisor") => supervisor.push((t, msg)),
            Some("run") => lines.push(msg),
            _ => {}
        }
    }
    (supervisor, lines)
}

/// What every stopped run must show: exit 3, the reason in summary.json and in the recording, no
/// limit violated, and the blade's final place stated the same way in both.
fn check_common(r: &Run, what: &str) -> String {
    let s = &r.summary;
    assert_eq!(r.code, 3, "{what}: exit 3 (stopped): {s}");
    assert_eq!(s["limit_violations"], 0, "{what}: {s}");
    let reason = s["stop_reason"]
        .as_str()
        .unwrap_or_else(|| panic!("{what}: no reason: {s}"));
    assert!(!reason.is_empty());
    let (_, lines) = events(r);
    assert!(
        lines.iter().any(|l| l.contains(reason)),
        "{what}: the recording states the reason {reason:?}: {lines:?}"
    );
    let blade = lines
        .iter()
        .find(|l| l.starts_with("blade at the end"))
        .unwrap_or_else(|| panic!("{what}: the recording says where the blade ended: {lines:?}"));
    let inside = s["blade_in_material_at_end"].as_bool().expect("bool");
    assert_eq!(
        blade.contains("IN the material"),
        inside,
        "{what}: {blade} vs {s}"
    );
    let z = f(s, "final_tool_z_m");
    assert!(
        blade.contains(&format!("{:.1} mm", z * 1e3)),
        "{what}: {blade} vs z {z}"
    );
    reason.to_string()
}

/// The blade ended out of the material, lifted above the block's top.
fn assert_lifted_out(r: &Run, what: &str) {
    let s = &r.summary;
    assert_eq!(s["end"], "withdrawn", "{what}: {s}");
    assert_eq!(s["blade_in_material_at_end"], false, "{what}: {s}");
    let z = f(s, "final_tool_z_m");
    assert!(
        z > H,
        "{what}: the tip ended at z = {z} m, below the top {H} m"
    );
}

/// `t` is within one control period of `expected` (the tick on which the age bound is crossed
/// depends on rounding of the cell clock).
fn within_a_cycle(t: f64, expected: f64) -> bool {
    (t - expected).abs() <= DT + 1e-9
}

fn first_reaction(r: &Run) -> (f64, String) {
    let (sup, _) = events(r);
    sup.into_iter()
        .next()
        .unwrap_or_else(|| panic!("no supervisor reaction: {}", r.summary))
}

#[test]
fn a_wrench_dropout_retracts_within_a_cycle_of_detection_and_ends_with_the_blade_out() {
    for (moment, at) in MOMENTS {
        let r = run("wrench-dropout", moment, at);
        let what = format!("wrench-dropout at {at} s ({moment})");
        let reason = check_common(&r, &what);
        assert_lifted_out(&r, &what);
        if moment == "retracting" {
            // the camera's stale-vision retract, then the wrench lost while it rises: noted,
            // and the retract goes on
            assert!(reason.contains("StaleWrench"), "{what}: {reason}");
            let (sup, _) = events(&r);
            let (t, msg) = sup
                .iter()
                .find(|(_, m)| m.starts_with("StaleWrench"))
                .unwrap_or_else(|| panic!("{what}: {sup:?}"));
            assert!(msg.contains("while retracting"), "{what}: {msg}");
            assert!(within_a_cycle(*t, at + MAX_AGE), "{what}: noted at {t} s");
            continue;
        }
        assert!(reason.contains("StaleWrench"), "{what}: {reason}");
        // The last sample is the one before the fault: stale once older than max_sensor_age,
        // and the reaction is on that tick.
        let (t, msg) = first_reaction(&r);
        assert!(msg.starts_with("StaleWrench"), "{what}: {msg}");
        assert!(within_a_cycle(t, at + MAX_AGE), "{what}: reaction at {t} s");
        // Held 2 s past its reaction (once the blade is out), then the run ends.
        let end = f(&r.summary, "sim_time_s");
        assert!(
            end > at + 2.0 && end < at + 2.0 + 6.0,
            "{what}: ended at {end} s"
        );
    }
}

#[test]
fn an_operator_stop_at_any_moment_lifts_the_blade_out_first() {
    for (moment, at) in MOMENTS {
        let r = run("stop", moment, at);
        let what = format!("stop at {at} s ({moment})");
        let reason = check_common(&r, &what);
        assert!(reason.contains("operator stop"), "{what}: {reason}");
        assert_lifted_out(&r, &what);
        // Out of the material at once, or after a lift of at most 130 mm at up to 50 mm/s (the
        // arm's scaled joint speeds permitting).
        let end = f(&r.summary, "sim_time_s");
        assert!(
            end >= at && end < at + 2.0 * 0.13 / 0.05,
            "{what}: ended at {end} s"
        );
    }
}

#[test]
fn a_camera_dropout_retracts_then_withdraws_when_the_next_passage_needs_vision_too() {
    for (moment, at) in MOMENTS {
        let r = run("camera-dropout", moment, at);
        let what = format!("camera-dropout at {at} s ({moment})");
        let reason = check_common(&r, &what);
        assert!(reason.contains("StaleVision"), "{what}: {reason}");
        assert!(reason.contains("in a row"), "{what}: {reason}");
        assert_lifted_out(&r, &what);
    }
}

#[test]
fn a_joint_freeze_is_an_emergency_stop_that_reports_where_the_blade_stayed() {
    for (moment, at) in MOMENTS {
        let r = run("joint-freeze", moment, at);
        let what = format!("joint-freeze at {at} s ({moment})");
        let reason = check_common(&r, &what);
        let s = &r.summary;
        // Nothing about the arm can be trusted: stop where it is, within a cycle of detection.
        assert!(
            reason.starts_with("emergency stop: StaleJoints"),
            "{what}: {reason}"
        );
        assert_eq!(s["end"], "emergency", "{what}");
        let end = f(s, "sim_time_s");
        assert!(
            within_a_cycle(end, at + MAX_AGE),
            "{what}: stopped at {end} s"
        );
        let z = f(s, "final_tool_z_m");
        let deep = in_material(moment);
        assert_eq!(s["blade_in_material_at_end"], deep, "{what}: z = {z}: {s}");
        assert_eq!(z < H, deep, "{what}: z = {z}");
    }
}

#[test]
fn a_force_spike_retracts_at_once_and_a_force_that_stays_while_retracting_holds_then_stops() {
    for (moment, at) in MOMENTS {
        let r = run("force-spike:40N", moment, at);
        let what = format!("force-spike 40 N at {at} s ({moment})");
        let reason = check_common(&r, &what);
        let (sup, _) = events(&r);
        let (t, msg) = sup
            .iter()
            .find(|(_, m)| m.starts_with("ForceLimit"))
            .unwrap_or_else(|| panic!("{what}: {sup:?}"));
        assert!(
            *t >= at && *t <= at + DT + 1e-9,
            "{what}: reaction at {t} s: {msg}"
        );
        let s: &Value = &r.summary;
        match in_material(moment) {
            // Above the block, or on the way back: the blade is out, the force limit holds the
            // arm, and the fault that outlasts the hold ends the run there.
            false => {
                assert_lifted_out(&r, &what);
                assert!(reason.contains("ForceLimit"), "{what}: {reason}");
            }
            // In the material: the blade retracts; a 40 N force (limit 25 N, within the sensor's
            // 65 N range) still there while it rises is a snag, not a reading to ignore: the
            // retract holds, and a force that stays ends in an emergency stop that reports the
            // blade where it is.
            true => {
                assert!(
                    sup.iter().any(|(_, m)| m.contains("while retracting")),
                    "{what}: the force limit is checked during the retract: {sup:?}"
                );
                assert_eq!(s["end"], "emergency", "{what}: {s}");
                assert!(reason.contains("ForceLimit"), "{what}: {reason}");
                let z = f(s, "final_tool_z_m");
                assert_eq!(s["blade_in_material_at_end"], z < H, "{what}: {s}");
            }
        }
    }
}

#[test]
fn a_force_on_the_puller_withdraws_the_blade() {
    for (moment, at) in MOMENTS {
        let r = run("puller-spike:40N", moment, at);
        let what = format!("puller-spike 40 N at {at} s ({moment})");
        let reason = check_common(&r, &what);
        assert!(reason.contains("PullerForce"), "{what}: {reason}");
        // the KRC's estimate on the hooks is 40 N + the pull's reaction, beyond the 25 N limit
        let (sup, _) = events(&r);
        let (t, msg) = sup
            .iter()
            .find(|(_, m)| m.starts_with("PullerForce -> "))
            .unwrap_or_else(|| panic!("{what}: {sup:?}"));
        assert!(msg.starts_with("PullerForce -> Withdraw"), "{what}: {msg}");
        assert!(
            *t >= at && *t <= at + DT + 1e-9,
            "{what}: reaction at {t} s"
        );
        assert_lifted_out(&r, &what);
    }
}

#[test]
fn a_force_reading_stuck_at_one_value_retracts_like_a_lost_sensor() {
    for (moment, at) in MOMENTS {
        let r = run("wrench-stuck", moment, at);
        let what = format!("wrench-stuck at {at} s ({moment})");
        let reason = check_common(&r, &what);
        assert!(reason.contains("StuckWrench"), "{what}: {reason}");
        assert_lifted_out(&r, &what);
        // samples keep coming on time with the last good reading: caught after 50 ms
        let (sup, _) = events(&r);
        let (t, _) = sup
            .iter()
            .find(|(_, m)| m.starts_with("StuckWrench"))
            .unwrap_or_else(|| panic!("{what}: {sup:?}"));
        assert!(within_a_cycle(*t, at + 0.05), "{what}: caught at {t} s");
    }
}

#[test]
fn faults_from_the_very_first_tick_act_too() {
    // A dropout or a freeze at 0 s used to hold nothing and rehearse a clean cut.
    let r = dry_run(
        "safety-wrench-dropout-at-0",
        PLAN,
        &["--seed", "1", "--fault", "wrench-dropout@0s"],
    );
    let reason = check_common(&r, "wrench-dropout at 0 s");
    assert!(reason.contains("StaleWrench"), "{reason}");
    assert_lifted_out(&r, "wrench-dropout at 0 s");
    assert!(
        f(&r.summary, "peak_resistive_force_n") == 0.0,
        "no cut: {}",
        r.summary
    );
    let r = dry_run(
        "safety-joint-freeze-at-0",
        PLAN,
        &["--seed", "1", "--fault", "joint-freeze@0s"],
    );
    let reason = check_common(&r, "joint-freeze at 0 s");
    assert!(
        reason.starts_with("emergency stop: StaleJoints"),
        "{reason}"
    );
    assert!(
        within_a_cycle(f(&r.summary, "sim_time_s"), MAX_AGE),
        "{}",
        r.summary
    );
    assert_eq!(r.summary["blade_in_material_at_end"], false);
}
