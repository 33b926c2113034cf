//! `softcut dry-run` as users run it: the real binary on the example plans, asserting the paper's
//! claims (Section V) on summary.json, and reading run.mcap back with the mcap crate.
//!
//! Each configuration is run once and shared by the tests that look at it.

mod common;

use std::sync::OnceLock;

use common::{dry_run, f, read_mcap, root, topic_messages, Run};
use serde_json::Value;
use std::process::Command;

macro_rules! shared_run {
    ($f:ident, $name:expr, $plan:expr, $args:expr) => {
        fn $f() -> &'static Run {
            static R: OnceLock<Run> = OnceLock::new();
            R.get_or_init(|| dry_run($name, $plan, $args))
        }
    };
}

shared_run!(paper, "paper", "tasks/foam-block.yaml", &["--seed", "1"]);
shared_run!(
    paper_ideal,
    "paper-ideal",
    "tasks/foam-block.yaml",
    &["--seed", "1", "--no-mismatch"]
);
shared_run!(
    no_vision,
    "no-vision",
    "tasks/foam-block.yaml",
    &["--seed", "1", "--no-vision"]
);
shared_run!(
    no_force,
    "no-force",
    "tasks/foam-block.yaml",
    &["--seed", "1", "--no-force"]
);
shared_run!(
    no_pull,
    "no-pull",
    "tasks/foam-block.yaml",
    &["--seed", "1", "--no-pull"]
);
shared_run!(wave, "wave", "tasks/wave-slab.yaml", &["--seed", "1"]);

/// The force limit out of reach for `--no-force`: the paper's plan with `limits.max_force` at 60 N
/// (below the sensor's 65 N range), so that the material, not the supervisor, decides the run.
fn no_force_unlimited() -> &'static Run {
    static R: OnceLock<Run> = OnceLock::new();
    R.get_or_init(|| {
        let text = std::fs::read_to_string(root().join("tasks/foam-block.yaml")).expect("plan");
        let plan = text
            .replace("max_force: \"25 N\"", "max_force: \"60 N\"")
            .replace(
                "../calibrations/",
                &format!("{}/calibrations/", root().display()),
            );
        assert!(plan.contains("\"60 N\""), "the plan's force limit is 25 N");
        let path = std::env::temp_dir().join(format!(
            "softcut-test-{}-no-force-60N.yaml",
            std::process::id()
        ));
        std::fs::write(&path, plan).expect("write the plan");
        dry_run(
            "no-force-60N",
            path.to_str().expect("utf-8"),
            &["--seed", "1", "--no-force"],
        )
    })
}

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

/// What a cut with the calibrated 0.3 kg tool must show: separated by the controller's own end
/// test despite the weight, and the tare at the real sensor's bias.
fn check_weighing_tool(r: &Run, what: &str) {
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
    // The tare found the real sensor's bias: the calibrated one plus the offset the model
    // mismatch drew (summary.json says which; its drift adds < 1e-4 N by the tare's end), plus
    // the weight the calibration misses at the tare pose (the mismatch draws the tool's mass:
    // one pose cannot tell a bias from a weight), within 5 standard errors of 500 samples of
    // 0.05 N noise. That weight error is dm g in magnitude, along the tare pose's gravity.
    let (n, b) = tare_of(r);
    assert_eq!(n, 500, "{what}: 0.5 s at 1 kHz");
    let drawn = |q: &str| -> Option<Value> {
        s["model_mismatch"]
            .as_array()
            .and_then(|m| m.iter().find(|e| e["quantity"] == q))
            .map(|e| e["value"].clone())
    };
    let offset: Vec<f64> = drawn("force_sensor.bias_offset.force_S")
        .and_then(|v| v.as_array().cloned())
        .map(|v| v.iter().filter_map(Value::as_f64).collect())
        .unwrap_or_else(|| vec![0.0; 3]);
    // calibrations/force-sensor.yaml: bias and tool_mass_kg
    let calibrated = [0.12, -0.08, 0.35];
    let mass_kg = 0.3;
    let dm = mass_kg
        * drawn("force_sensor.tool_mass")
            .and_then(|v| v.as_f64())
            .unwrap_or(0.0)
        / 100.0;
    let real: Vec<f64> = (0..3).map(|i| calibrated[i] + offset[i]).collect();
    let se = 0.05 / (n as f64).sqrt();
    // (the event prints 3 decimals)
    let tol = (5.0 * se + 5e-4 + 1e-4) * 3f64.sqrt();
    let d = (0..3).map(|i| (b[i] - real[i]).powi(2)).sum::<f64>().sqrt();
    assert!(
        (d - dm.abs() * 9.80665).abs() < tol,
        "{what}: tare {b:?} vs the real bias {real:?} and a tool {dm} kg off its calibration"
    );
}

#[test]
fn the_paper_plan_separates_the_block_passage_after_passage_without_defects() {
    let r = paper();
    let s = &r.summary;
    assert_eq!(r.code, 0, "separated: exit 0: {s}");
    assert_eq!(s["separated"], true);
    assert_eq!(s["stop_reason"], Value::Null);
    assert_eq!(
        s["global_deformation_events"], 0,
        "force control avoids global deformation"
    );
    assert_eq!(s["limit_violations"], 0);
    // A finished cut ends with the blade lifted to the approach height (130 mm, to the 2 mm
    // arrival tolerance), not at the bottom of the cut.
    assert_eq!(s["end"], "completed");
    assert_eq!(s["blade_in_material_at_end"], false);
    let z = f(s, "final_tool_z_m");
    assert!(
        (z - 0.13).abs() <= 2e-3,
        "the run ended with the tip at z = {z} m"
    );
    let passages = s["passages"].as_u64().expect("passages");
    assert!(
        (15..=40).contains(&passages),
        "about 20 passages: {passages}"
    );
    // The cell is not its calibration (seed 1 draws a 1.6 mm hand-eye error, 0.3 deg of its
    // rotation). The camera sees the blade's foot beside the dots, and the dots are corrected
    // by the foot's seen-minus-kinematic offset: the paper's 0.5 mm holds.
    assert!(
        !s["model_mismatch"].as_array().is_none_or(|m| m.is_empty()),
        "{s}"
    );
    let rms = f(s, "cut_deviation_rms_mm");
    assert!(
        rms <= 0.5,
        "with vision the cut follows the material's line: {rms} mm RMS"
    );
    assert!(f(s, "cut_deviation_max_mm") >= rms);
    // The pull opens the cut and the dots move with their side: by half the opening, which at
    // the cut's full depth is delta_inf / 2 = F / (2 k h). The puller pulls by 7.0 N of the
    // planned 8 N (its impedance against the 3 mm placement error), the world's foam is within
    // 10 % of the plan's 20 kPa: between 7.0 / (2 1.1 k h) = 1.59 mm and 8 / (2 0.9 k h) =
    // 2.22 mm. Through all that the vision controller held the line (the RMS above).
    let open = f(s, "marker_opening_max_mm");
    assert!(
        (1.59..=2.23).contains(&open),
        "the dots moved with their side by up to {open} mm"
    );
    // Fig. 5: each passage cuts further along the curve until the end is reached.
    let per = s["per_passage"].as_array().expect("per_passage");
    assert_eq!(per.len() as u64, passages);
    let reached: Vec<f64> = per.iter().map(|p| f(p, "reached_s_m")).collect();
    assert!(
        reached.windows(2).all(|w| w[1] + 1e-3 >= w[0]),
        "each passage cuts further along the curve: {reached:?}"
    );
    let length = 0.2027;
    assert!(
        reached[0] < 0.75 * length,
        "the first passage slices out early: {reached:?}"
    );
    assert!(
        reached.last().is_some_and(|r| (r - length).abs() < 1e-3),
        "the last passages reach the end of the curve: {reached:?}"
    );
    // Figs. 6-7: the initial phase has the largest resistive force (the slice brings it down),
    // the propagation phase a low one.
    let peaks: Vec<f64> = per.iter().map(|p| f(p, "peak_force_n")).collect();
    assert!(
        peaks.iter().all(|p| *p <= peaks[0] + 1e-9),
        "initial phase first: {peaks:?}"
    );
    let tail = peaks[peaks.len() - 3..]
        .iter()
        .fold(0.0_f64, |a, b| a.max(*b));
    assert!(tail < 0.3 * peaks[0], "propagation: low force: {peaks:?}");
    let peak = f(s, "peak_resistive_force_n");
    assert!(peak > 0.1 && peak < 25.0, "a few newtons at most: {peak}");
    // The last passage met no resistance at the final depth: the controller's own end test.
    let end = per
        .last()
        .and_then(|p| p["end"].as_str())
        .unwrap_or_default();
    assert!(end.contains("final depth"), "{end}");
    // The contract's fields, each of its type.
    for key in ["sim_time_s", "wall_time_s", "realtime_factor"] {
        assert!(f(s, key) > 0.0, "{key}");
    }
    assert!(s["plan"]["sha256"].as_str().map(str::len) == Some(64));
    assert!(s["dropped_log_messages"].is_u64());
    assert!(r.stdout.contains("passage  depth"), "{}", r.stdout);
    assert!(r.stdout.contains(": separated"), "{}", r.stdout);
    // The tool weighs on the sensor: the calibration carries it, the tare removes it.
    let (mass, com) = calibrated_tool();
    assert_eq!(mass, 0.3);
    assert_eq!(com, [0.0, 0.0, 0.08]);
    check_weighing_tool(r, "foam-block");
}

/// Figs. 5 and 7 plot each passage's progress as the material's crack front through the whole
/// height, not as the controller's set-point: the front lags the set-point (by the rows the
/// passage sliced out of, at least the process zone), and the block counts as cut through the
/// whole curve only at the end.
/// On the ideal cell (`--no-mismatch`: exactly its calibration files, as the paper's calibrated
/// cell) the cut follows the material's line within Section V's 0.5 mm, and it separates the
/// block without defects; the mismatched run above pays the calibration's errors on top.
#[test]
fn on_the_calibrated_cell_the_cut_deviates_less_than_half_a_millimetre() {
    let r = paper_ideal();
    let s = &r.summary;
    assert_eq!(r.code, 0, "separated: exit 0: {s}");
    assert_eq!(s["separated"], true);
    assert_eq!(s["model_mismatch"], serde_json::json!([]), "{s}");
    assert_eq!(s["global_deformation_events"], 0);
    assert_eq!(s["limit_violations"], 0);
    let ideal = f(s, "cut_deviation_rms_mm");
    assert!(ideal <= 0.5, "{ideal} mm RMS");
    // The blade's foot, rendered where the real blade stands, detected in the images and
    // reconstructed through the calibration, lies where the kinematics put it when the cell is
    // its calibration; on the mismatched cell it is seen off by the mounting errors, in every
    // passage.
    let feet = |r: &Run| -> Vec<(u64, f64)> {
        topic_messages(&r.dir.join("run.mcap"), "/control/terms")
            .into_iter()
            .filter_map(|(_, t)| {
                let b = t["vision"]["foot_offset_m"].as_f64()?;
                Some((t["passage"].as_u64()?, b))
            })
            .collect()
    };
    let seen = feet(r);
    assert!(
        seen.len() > 10_000,
        "the foot is seen: {} ticks",
        seen.len()
    );
    let mut off: Vec<f64> = seen.iter().map(|(_, b)| b.abs()).collect();
    off.sort_by(f64::total_cmp);
    let (median, worst) = (off[off.len() / 2], off[off.len() - 1]);
    // The detector's noise (0.12 px, about 0.02 mm a point) over a frame's candidates, smoothed.
    assert!(
        median < 0.02e-3 && worst < 0.1e-3,
        "ideal cell: foot seen {median} m (median), {worst} m (worst) off the kinematics"
    );
    let real = feet(paper());
    let passages = paper().summary["passages"].as_u64().expect("passages");
    for k in 0..passages {
        assert!(real.iter().any(|(p, _)| *p == k), "passage {k} saw no foot");
    }
    let mean = real.iter().map(|(_, b)| b).sum::<f64>() / real.len() as f64;
    assert!(
        mean.abs() > 0.05e-3,
        "the mismatched cell's foot is seen off: {mean} m"
    );
}

/// Every claim over a spread of cells: the paper's plan on five seeds of model mismatch (seed 1
/// is the run above). Each separates the block face to face, without defects or limit
/// violations, and ends with the blade out of the material, and the worst deviation keeps
/// Section V's 0.5 mm RMS (issue 12's "done when"). The vision controller sees the dots through
/// the calibrated hand-eye and intrinsics, not the true ones (the hand-eye alone is 1-2 mm and
/// 0.5 deg off): without the blade's foot seen beside them, seed 3 deviated 1.4 mm.
/// `plan` over seeds 0-4 of model mismatch (seed 1 is the shared `seed_1` run, with images),
/// each run checked to separate face to face without defects: the table printed and the RMS
/// deviations by seed. Seeds 0, 2, 3 and 4 see the camera through the fast vision model (the
/// dots projected with the detector's measured noise and latency, as `softcut tune` does), a
/// quarter of an image run's CPU; `tests/tune.rs` holds that model to the image pipeline's
/// summary within stated bounds on the paper's plan.
fn over_five_seeds(plan: &str, label: &str, seed_1: &Run) -> (String, Vec<f64>) {
    let others: Vec<(u64, Run)> = std::thread::scope(|scope| {
        let handles: Vec<_> = [0u64, 2, 3, 4]
            .into_iter()
            .map(|seed| {
                scope.spawn(move || {
                    let arg = seed.to_string();
                    let name = format!("{label}-seed-{seed}");
                    let args = ["--seed", arg.as_str(), "--vision-model", "projected"];
                    (seed, dry_run(&name, plan, &args))
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("a seed's run"))
            .collect()
    });
    let mut runs: Vec<(u64, &Run)> = vec![(1, seed_1)];
    runs.extend(others.iter().map(|(seed, r)| (*seed, r)));
    runs.sort_by_key(|(seed, _)| *seed);
    let mut table = format!("{label}\nseed  passages  deviation RMS  max\n");
    let mut rms = Vec::new();
    for (seed, r) in &runs {
        let s = &r.summary;
        let d = format!("{label} seed {seed}: exit {}: {s}", r.code);
        assert_eq!(r.code, 0, "{d}");
        assert_eq!(s["separated"], true, "{d}");
        assert_eq!(s["end"], "completed", "{d}");
        assert_eq!(f(s, "uncut_area_mm2"), 0.0, "{d}");
        assert_eq!(s["global_deformation_events"], 0, "{d}");
        assert_eq!(s["limit_violations"], 0, "{d}");
        assert_eq!(s["blade_in_material_at_end"], false, "{d}");
        assert_eq!(f(s, "seed"), *seed as f64, "{d}");
        let model = if *seed == 1 { "images" } else { "projected" };
        assert_eq!(s["vision_model"], model, "{d}");
        assert!(
            !s["model_mismatch"].as_array().is_none_or(|m| m.is_empty()),
            "{d}"
        );
        let dev = f(s, "cut_deviation_rms_mm");
        table.push_str(&format!(
            "{seed:>4}  {:>8}  {dev:>10.2} mm  {:.2} mm\n",
            s["passages"],
            f(s, "cut_deviation_max_mm")
        ));
        rms.push(dev);
    }
    let by_seed = rms.clone();
    rms.sort_by(f64::total_cmp);
    let (median, worst) = (rms[rms.len() / 2], rms[rms.len() - 1]);
    eprintln!("{table}median {median:.2} mm RMS, worst {worst:.2} mm RMS");
    assert!(
        worst <= 0.5,
        "Section V's 0.5 mm RMS, worst case: {worst} mm RMS\n{table}"
    );
    (table, by_seed)
}

#[test]
fn over_five_seeds_of_model_mismatch_the_paper_plan_separates_without_defects() {
    let (table, rms) = over_five_seeds("tasks/foam-block.yaml", "foam-block", paper());
    // the seeds draw different cells: what the foot does not take out of the dots differs
    let spread = rms.iter().copied().fold(f64::NEG_INFINITY, f64::max)
        - rms.iter().copied().fold(f64::INFINITY, f64::min);
    assert!(spread > 0.05, "{table}");
}

#[test]
fn over_five_seeds_of_model_mismatch_the_wave_slab_separates_without_defects() {
    over_five_seeds("tasks/wave-slab.yaml", "wave-slab", wave());
}

#[test]
fn per_passage_progress_is_the_crack_front_in_the_material() {
    let r = paper();
    let per = r.summary["per_passage"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    let mut set_point = vec![0.0_f64; per.len()];
    for (_, t) in topic_messages(&r.dir.join("run.mcap"), "/control/terms") {
        let k = t["passage"].as_u64().unwrap_or(u64::MAX) as usize;
        let phase = t["phase"].as_str().unwrap_or_default();
        if let (Some(sp), true) = (set_point.get_mut(k), phase == "cut" || phase == "slice") {
            *sp = sp.max(f(&t, "s_m").min(0.2027));
        }
    }
    let reached: Vec<f64> = per.iter().map(|p| f(p, "reached_s_m")).collect();
    for (k, (r, sp)) in reached.iter().zip(&set_point).enumerate() {
        assert!(
            *r <= sp + 1e-3,
            "passage {k}: front {r} beyond the set-point {sp}"
        );
    }
    // The first passage slices out of the block early: the bottom rows it left keep the
    // full-height front well behind where the tool got.
    assert!(
        reached[0] < set_point[0] - 0.010,
        "front {} m, set-point {} m",
        reached[0],
        set_point[0]
    );
    assert!(
        reached.last().is_some_and(|r| (r - 0.2027).abs() < 1e-3),
        "{reached:?}"
    );
    assert_eq!(
        f(&r.summary, "uncut_area_mm2"),
        0.0,
        "separated: nothing left"
    );
}

#[test]
fn without_vision_the_cut_misses_the_deformed_line() {
    let with = f(&paper().summary, "cut_deviation_rms_mm");
    let s = &no_vision().summary;
    let without = f(s, "cut_deviation_rms_mm");
    assert!(
        without >= 3.0,
        "deformation and misplacement go uncorrected: {without} mm"
    );
    assert!(without > 3.0 * with, "{without} vs {with}");
    assert_eq!(s["controllers"]["vision"], false);
}

/// Judged by the material, with the force limit out of reach: pressing without slicing needs
/// more than twice the force and deforms the whole block (a defect the paper's plan never has).
#[test]
fn without_force_control_the_peak_force_doubles_and_the_block_deforms() {
    let with = f(&paper().summary, "peak_resistive_force_n");
    let s = &no_force_unlimited().summary;
    let without = f(s, "peak_resistive_force_n");
    assert!(
        without >= 2.0 * with,
        "slicing halves the peak force: {with} vs {without}"
    );
    assert!(
        without < 0.9 * 60.0,
        "the 60 N limit is out of reach: {without} N"
    );
    assert_eq!(s["stop_reason"], Value::Null, "{s}");
    assert_eq!(paper().summary["global_deformation_events"], 0);
    let defects = s["global_deformation_events"].as_u64().unwrap_or(0);
    assert!(
        defects >= 1,
        "pressing alone deforms the block: {defects} events"
    );
    assert_eq!(s["controllers"]["force"], false);
    assert_eq!(s["blade_in_material_at_end"], false);
}

/// The committed plan's 25 N limit, without force control: the supervisor retracts two passages
/// in a row and the run ends withdrawn, the blade lifted out.
#[test]
fn without_force_control_the_force_limit_withdraws_the_blade() {
    let s = &no_force().summary;
    assert_eq!(s["controllers"]["force"], false);
    assert_eq!(s["end"], "withdrawn", "{s}");
    assert_eq!(s["blade_in_material_at_end"], false);
    assert!(f(s, "final_tool_z_m") > 0.1, "{s}");
}

#[test]
fn the_pull_lowers_the_friction_on_the_blade() {
    let with = f(&paper().summary, "mean_friction_force_n");
    let s = &no_pull().summary;
    let without = f(s, "mean_friction_force_n");
    assert!(
        without > 2.0 * with,
        "mean friction {with} N with the pull, {without} N without"
    );
    assert!(f(s, "peak_friction_force_n") >= f(&paper().summary, "peak_friction_force_n"));
    assert_eq!(s["controllers"]["pull"], false);
    // Without a pull the cut stays closed: the dots stay where they were placed.
    assert_eq!(f(s, "marker_opening_max_mm"), 0.0);
}

#[test]
fn the_second_example_plan_separates_too() {
    let r = wave();
    assert_eq!(r.code, 0, "separated: {}", r.summary);
    assert_eq!(r.summary["separated"], true);
    assert_eq!(r.summary["stop_reason"], Value::Null);
    assert_eq!(r.summary["limit_violations"], 0);
    assert_eq!(r.summary["global_deformation_events"], 0);
    // with the model mismatch's hand-eye bias, as the paper's plan above
    assert!(f(&r.summary, "cut_deviation_rms_mm") <= 1.0);
    check_weighing_tool(r, "wave-slab");
}

#[test]
fn the_recording_holds_every_channel_the_plan_and_the_summary() {
    let r = paper();
    let (topics, summary) = read_mcap(&r.dir.join("run.mcap"));
    let expect = [
        ("/tf", "foxglove.FrameTransforms"),
        ("/scene", "foxglove.SceneUpdate"),
        ("/cutter/tool_pose", "foxglove.PoseInFrame"),
        ("/cutter/tool_pose_desired", "foxglove.PoseInFrame"),
        ("/cutter/joints", "softcut.JointState"),
        ("/puller/joints", "softcut.JointState"),
        ("/cutter/wrench", "softcut.Wrench"),
        ("/control/terms", "softcut.ControlTerms"),
        ("/events", "foxglove.Log"),
        ("/camera/image", "foxglove.CompressedImage"),
        ("/camera/annotations", "foxglove.ImageAnnotations"),
        ("/camera/calibration", "foxglove.CameraCalibration"),
        ("/plan/curve", "softcut.Curve"),
        ("/truth/cut_line", "softcut.Curve"),
    ];
    for (topic, schema) in expect {
        let (s, n) = topics
            .get(topic)
            .unwrap_or_else(|| panic!("no {topic} in {topics:?}"));
        assert_eq!(s, schema, "{topic}");
        assert!(*n > 0, "{topic}");
    }
    // The terms are recorded at 100 Hz over the whole simulated time.
    let sim = f(&r.summary, "sim_time_s");
    let terms = topics["/control/terms"].1 as f64;
    assert!(
        (terms - sim * 100.0).abs() <= 2.0,
        "{terms} terms for {sim} s"
    );
    // The summary statistics count exactly what the stream holds.
    let stats = summary.stats.as_ref().expect("statistics");
    let streamed: usize = topics.values().map(|(_, n)| n).sum();
    assert_eq!(stats.message_count as usize, streamed);
    let names: Vec<String> = summary
        .attachment_indexes
        .iter()
        .map(|a| a.name.clone())
        .collect();
    assert!(
        names.iter().any(|n| n.ends_with("foam-block.yaml")),
        "{names:?}"
    );
    assert!(
        names.iter().any(|n| n.ends_with("camera.yaml")),
        "{names:?}"
    );
    assert!(names.iter().any(|n| n == "cell.urdf"), "{names:?}");
    let meta: Vec<String> = summary
        .metadata_indexes
        .iter()
        .map(|m| m.name.clone())
        .collect();
    assert!(meta.contains(&"softcut.summary".to_string()), "{meta:?}");
    assert!(meta.contains(&"softcut.run".to_string()), "{meta:?}");
}

/// `(x, y, z)` of a softcut.Curve message's points.
fn curve_points(v: &Value) -> Vec<[f64; 3]> {
    v["points_O"]
        .as_array()
        .expect("points_O")
        .iter()
        .map(|p| {
            let c = |k: usize| p[k].as_f64().expect("coordinate");
            [c(0), c(1), c(2)]
        })
        .collect()
}

#[test]
fn the_true_cut_line_is_the_planned_curve_where_the_simulated_block_lies() {
    // On the ideal cell the block lies where the plan's placement_error puts it (2 mm, 2 mm,
    // 1.5 deg about the centre of its 200 x 200 mm top: the error vision corrects), and the pull
    // shifts the pulled half along its y by d: pull_deformation (3 mm at the plan's 8 N) times
    // (1 - separated fraction^2). So each true line is the planned point p moved to
    // RotZ(yaw) (p + (0, d, 0) - c) + c + (dx, dy).
    let (dx, dy, yaw) = (2e-3, 2e-3, 1.5f64.to_radians());
    let c = [0.1, 0.1];
    let placed = |p: &[f64; 3], d: f64| {
        let (x, y) = (p[0] - c[0], p[1] + d - c[1]);
        [
            yaw.cos() * x - yaw.sin() * y + c[0] + dx,
            yaw.sin() * x + yaw.cos() * y + c[1] + dy,
            p[2],
        ]
    };
    let r = paper_ideal();
    let mcap = r.dir.join("run.mcap");
    let planned = curve_points(&topic_messages(&mcap, "/plan/curve")[0].1);
    let lines = topic_messages(&mcap, "/truth/cut_line");
    // Once a second of the run.
    let sim = f(&r.summary, "sim_time_s");
    assert!(
        (lines.len() as f64 - sim).abs() <= 2.0,
        "{} lines for {sim} s",
        lines.len()
    );
    let mut d_max: f64 = 0.0;
    for (t, v) in &lines {
        let line = curve_points(v);
        assert_eq!(line.len(), planned.len());
        // d from the first point (its y after undoing the placement), then every point.
        let q = line[0];
        let (x, y) = (q[0] - dx - c[0], q[1] - dy - c[1]);
        let d = -yaw.sin() * x + yaw.cos() * y + c[1] - planned[0][1];
        for (a, b) in line.iter().zip(&planned) {
            let e = placed(b, d);
            let err = (0..3).map(|k| (a[k] - e[k]).abs()).fold(0.0, f64::max);
            assert!(err < 1e-9, "t {t}: {a:?} vs {e:?}");
        }
        assert!((-1e-9..=3.0e-3 * 1.001).contains(&d), "t {t}: d {d}");
        if *t < 1e-9 {
            assert!(d.abs() < 1e-12, "no pull at t = 0: {d}");
        }
        d_max = d_max.max(d);
    }
    assert!(
        d_max > 2.0e-3,
        "the pull shifts the line by up to 3 mm: {d_max}"
    );
    // The model mismatch (seed 1) is the cell's, not the block's: the line at t = 0 (before the
    // pull) lies exactly where the ideal cell's does.
    let ideal_0 = curve_points(&lines[0].1);
    let seed_1 = topic_messages(&paper().dir.join("run.mcap"), "/truth/cut_line");
    let off = curve_points(&seed_1[0].1)
        .iter()
        .zip(&ideal_0)
        .map(|(a, b)| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt())
        .fold(0.0, f64::max);
    assert!(off < 1e-12, "the placement is the plan's: {off} m");
}

#[test]
fn the_report_draws_the_run() {
    let r = paper();
    let out = r.dir.join("report");
    let status = Command::new(env!("CARGO_BIN_EXE_softcut"))
        .arg("report")
        .arg(r.dir.join("run.mcap"))
        .arg("--out")
        .arg(&out)
        .status()
        .expect("run softcut report");
    assert_eq!(status.code(), Some(0));
    for fig in ["fig5-xy.svg", "fig6-initial.svg", "fig7-propagation.svg"] {
        let svg = std::fs::read_to_string(out.join(fig)).expect(fig);
        assert!(svg.starts_with("<svg") || svg.starts_with("<?xml"), "{fig}");
        assert!(svg.contains("<polyline"), "{fig} has data series");
        assert!(svg.trim_end().ends_with("</svg>"), "{fig}");
    }
    let fig5 = std::fs::read_to_string(out.join("fig5-xy.svg")).expect("fig5");
    assert!(
        fig5.contains("true cut line, most displaced ("),
        "Fig. 5 draws the true line"
    );
    let html = std::fs::read_to_string(out.join("index.html")).expect("index.html");
    assert!(
        html.contains("fig5-xy.svg") && html.contains("separated"),
        "{html}"
    );
}

#[test]
fn an_operator_stop_ends_in_exit_3_with_a_readable_recording() {
    let r = dry_run("stop", "tasks/foam-block.yaml", &["--fault", "stop@6s"]);
    assert_eq!(r.code, 3, "{}", r.summary);
    let reason = r.summary["stop_reason"].as_str().unwrap_or("");
    assert!(reason.contains("operator"), "{reason}");
    let (topics, _) = read_mcap(&r.dir.join("run.mcap"));
    assert!(topics.contains_key("/control/terms"));
    // At 6 s the blade is in the block, 2.4 s into the cut that began on the run-in outside the
    // near face: it is lifted out, from where it was (the recorded tool point) to the approach
    // height 130 mm at up to 50 mm/s (the arm's scaled joint speeds permitting), before the run
    // ends.
    let terms = topic_messages(&r.dir.join("run.mcap"), "/control/terms");
    let z_stop = terms
        .iter()
        .find(|(t, _)| *t >= 6.0)
        .and_then(|(_, v)| v["p_OT"][2].as_f64())
        .expect("the tool point at the stop");
    assert!(z_stop < 0.1, "in the block at the stop: z = {z_stop} m");
    // (to the 2 mm arrival tolerance)
    let lift = 0.13 - z_stop - 0.002;
    let t = f(&r.summary, "sim_time_s");
    assert!(
        t > 6.0 + lift / 0.05 && t < 6.0 + 2.0 * lift / 0.05 + 0.5,
        "ended at {t} s, {lift} m to lift"
    );
    assert_eq!(r.summary["end"], "withdrawn");
    assert_eq!(r.summary["blade_in_material_at_end"], false);
    // Where the blade ended is measured on the simulated arm in the real block, like the rest of
    // the summary's truth: not the controller's estimate (its last recorded tool point), from
    // which it differs by the drawn joint zeros (0.05 deg) and blade mounting (0.3 mm).
    let z_end = f(&r.summary, "final_tool_z_m");
    assert!(z_end > 0.1);
    let z_estimated = terms
        .last()
        .and_then(|(_, v)| v["p_OT"][2].as_f64())
        .expect("the last tool point");
    let d = (z_end - z_estimated).abs();
    assert!(
        d > 1e-6 && d < 2e-3,
        "truth z = {z_end} m, the controller's estimate {z_estimated} m"
    );
}

#[test]
fn a_fault_that_outlasts_the_retract_stops_the_run() {
    // The wrench stays stale from 5 s on: the supervisor retracts the blade, and when the
    // fault is still there 2 s later it ends the run instead of holding on.
    let r = dry_run(
        "wrench-dropout",
        "tasks/foam-block.yaml",
        &["--no-vision", "--fault", "wrench-dropout@5s"],
    );
    assert_eq!(r.code, 3, "{}", r.summary);
    let reason = r.summary["stop_reason"].as_str().unwrap_or("");
    assert!(
        reason.contains("StaleWrench") && reason.contains("after the Retract reaction"),
        "{reason}"
    );
    let t = f(&r.summary, "sim_time_s");
    assert!(t > 7.0 && t < 15.0, "stopped {t} s into the run");
    assert_eq!(r.summary["separated"], false);
    assert_eq!(r.summary["end"], "withdrawn");
    assert_eq!(r.summary["blade_in_material_at_end"], false);
    let (topics, summary) = read_mcap(&r.dir.join("run.mcap"));
    assert!(topics.contains_key("/events"));
    assert!(summary.stats.is_some());
}

#[test]
fn a_fault_that_retracts_two_passages_in_a_row_stops_the_run() {
    // The camera is gone from 6 s on: vision goes stale in the first cut (retract), and again as
    // soon as the second cut starts: that is no transient, the run ends once that second
    // retract has the blade out (it used to stop with the blade in the cut).
    let r = dry_run(
        "camera-dropout",
        "tasks/foam-block.yaml",
        &["--fault", "camera-dropout@6s"],
    );
    assert_eq!(r.code, 3, "{}", r.summary);
    let reason = r.summary["stop_reason"].as_str().unwrap_or("");
    assert!(
        reason.contains("StaleVision") && reason.contains("passages 0 and 1 in a row"),
        "{reason}"
    );
    assert_eq!(r.summary["passages"], 2);
    assert_eq!(r.summary["separated"], false);
    assert_eq!(r.summary["end"], "withdrawn");
    assert_eq!(r.summary["blade_in_material_at_end"], false);
    assert!(f(&r.summary, "final_tool_z_m") > 0.1);
}

#[test]
fn bad_faults_and_plans_are_refused_before_anything_moves() {
    let out = Command::new(env!("CARGO_BIN_EXE_softcut"))
        .args(["dry-run", "tasks/foam-block.yaml", "--fault", "teleport@1s"])
        .current_dir(root())
        .output()
        .expect("run");
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown fault"));
    let out = Command::new(env!("CARGO_BIN_EXE_softcut"))
        .args(["dry-run", "no/such.yaml"])
        .output()
        .expect("run");
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn ctrl_c_stops_the_run_and_leaves_a_finished_recording() {
    let dir = std::env::temp_dir().join(format!("softcut-test-{}-sigint", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut child = Command::new(env!("CARGO_BIN_EXE_softcut"))
        .arg("dry-run")
        .arg(root().join("tasks/foam-block.yaml"))
        .arg("--out")
        .arg(&dir)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("spawn");
    // Wait until the run is under way (the recording exists), then interrupt it as Ctrl-C does.
    let t0 = std::time::Instant::now();
    while !dir.join("run.mcap").exists() && t0.elapsed().as_secs() < 60 {
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    std::thread::sleep(std::time::Duration::from_millis(1500));
    let kill = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .expect("kill");
    assert!(kill.success());
    let status = child.wait().expect("wait");
    assert_eq!(status.code(), Some(3));
    let summary: Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("summary.json")).expect("summary.json"),
    )
    .expect("json");
    assert!(summary["stop_reason"]
        .as_str()
        .unwrap_or("")
        .contains("operator"));
    let (topics, summary_section) = read_mcap(&dir.join("run.mcap"));
    assert!(topics["/control/terms"].1 > 0);
    assert!(summary_section.stats.is_some());
}

/// One rule for the separation and the tear: a block counted as separated has no uncut area
/// left on its face-to-face cut surface, and a block not separated has some.
#[test]
fn separated_exactly_when_no_area_is_left_uncut() {
    for (name, r) in [
        ("paper", paper()),
        ("paper-ideal", paper_ideal()),
        ("no-vision", no_vision()),
        ("no-force", no_force()),
        ("no-pull", no_pull()),
        ("wave", wave()),
    ] {
        let s = &r.summary;
        let uncut = f(s, "uncut_area_mm2");
        let separated = s["separated"].as_bool().unwrap_or(false);
        assert_eq!(
            separated,
            uncut == 0.0,
            "{name}: separated {separated}, {uncut} mm^2 uncut"
        );
        // At most the whole surface: the block's length (face to face along the curve) x height.
        assert!((0.0..=300.5 * 100.0).contains(&uncut), "{name}: {uncut}");
    }
}

/// The crack is where the blade really went (issue 12): a passage that runs beside the earlier
/// cut meets uncut material and cuts a second surface, reported as `side_cut_area_mm2`. Without
/// vision the pull's shift of the block (3 mm, and back as the cut nears its end) puts the
/// passages beside each other; with it the blade stays in its own cut, which the pull holds open.
#[test]
fn without_vision_the_passages_cut_beside_each_other() {
    let with = f(&paper().summary, "side_cut_area_mm2");
    let s = &no_vision().summary;
    let without = f(s, "side_cut_area_mm2");
    // the face-to-face surface is about 203 mm x 100 mm
    assert!(without > 5000.0, "{without} mm^2 beside: {s}");
    assert!(without > 5.0 * with, "{with} vs {without} mm^2");
    for (name, r) in [
        ("paper", paper()),
        ("no-vision", no_vision()),
        ("wave", wave()),
    ] {
        let side = f(&r.summary, "side_cut_area_mm2");
        assert!(
            (0.0..=4.0 * 203.0 * 100.0).contains(&side),
            "{name}: {side}"
        );
    }
}

/// A `/tf` transform as an isometry.
fn tf_isometry(t: &Value) -> nalgebra::Isometry3<f64> {
    let g = |o: &str, k: &str| t[o][k].as_f64().expect("a number");
    nalgebra::Isometry3::from_parts(
        nalgebra::Translation3::new(
            g("translation", "x"),
            g("translation", "y"),
            g("translation", "z"),
        ),
        nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            g("rotation", "w"),
            g("rotation", "x"),
            g("rotation", "y"),
            g("rotation", "z"),
        )),
    )
}

/// A fixed joint's origin in a URDF, as an isometry.
fn urdf_fixed(doc: &roxmltree::Document, child: &str) -> nalgebra::Isometry3<f64> {
    let joint = doc
        .descendants()
        .find(|n| n.has_tag_name("joint") && n.attribute("name") == Some(&format!("{child}_fixed")))
        .unwrap_or_else(|| panic!("no fixed joint to {child}"));
    let o = joint
        .children()
        .find(|c| c.has_tag_name("origin"))
        .expect("origin");
    let v = |a: &str| -> Vec<f64> {
        o.attribute(a)
            .expect(a)
            .split_whitespace()
            .map(|x| x.parse().expect("number"))
            .collect()
    };
    let (p, r) = (v("xyz"), v("rpy"));
    nalgebra::Isometry3::from_parts(
        nalgebra::Translation3::new(p[0], p[1], p[2]),
        nalgebra::UnitQuaternion::from_euler_angles(r[0], r[1], r[2]),
    )
}

#[test]
#[allow(non_snake_case)]
fn the_arms_link_frames_compose_to_the_tool_and_the_run_carries_the_cells_urdf() {
    let r = paper();
    // The run directory's URDF is the one `softcut urdf` prints for the plan.
    let urdf = std::fs::read_to_string(r.dir.join("cell.urdf")).expect("cell.urdf");
    let out = Command::new(env!("CARGO_BIN_EXE_softcut"))
        .args(["urdf", "tasks/foam-block.yaml"])
        .current_dir(root())
        .output()
        .expect("softcut urdf");
    assert_eq!(out.status.code(), Some(0));
    assert_eq!(String::from_utf8_lossy(&out.stdout), urdf);
    let doc = roxmltree::Document::parse(&urdf).expect("XML");
    let tf = topic_messages(&r.dir.join("run.mcap"), "/tf");
    assert!(tf.len() > 100, "{} /tf messages", tf.len());
    for (t, m) in [&tf[0], &tf[tf.len() / 2], &tf[tf.len() - 1]] {
        let mut parent_of = std::collections::BTreeMap::new();
        for x in m["transforms"].as_array().expect("transforms") {
            let child = x["child_frame_id"].as_str().expect("child").to_string();
            let parent = x["parent_frame_id"].as_str().expect("parent").to_string();
            assert!(
                parent_of
                    .insert(child.clone(), (parent, tf_isometry(x)))
                    .is_none(),
                "{child} published twice at {t} s"
            );
        }
        // 7 named frames (world has no parent) + 2 x (link 0..7, flange)
        assert_eq!(parent_of.len(), 6 + 2 * 9, "{:?}", parent_of.keys());
        let in_world = |frame: &str| {
            let mut X = nalgebra::Isometry3::identity();
            let mut f = frame.to_string();
            let mut hops = 0;
            while f != "world" {
                let (p, X_pf) = &parent_of[&f];
                X = X_pf * X;
                f = p.clone();
                hops += 1;
            }
            (X, hops)
        };
        let close = |a: &nalgebra::Isometry3<f64>, b: &nalgebra::Isometry3<f64>| {
            (a.to_homogeneous() - b.to_homogeneous()).norm()
        };
        for (arm, tool, tool_link) in [
            ("cutter", "cutter_tool", "cutter_blade_point"),
            ("puller", "puller_tool", "puller_hooks"),
        ] {
            let (X_WF, hops) = in_world(&format!("{arm}_flange"));
            assert_eq!(hops, 10, "flange, links 7-0, base");
            let (X_WT, _) = in_world(tool);
            let d = close(&(X_WF * urdf_fixed(&doc, tool_link)), &X_WT);
            assert!(d < 1e-9, "{arm} at {t} s: {d}");
        }
        let (X_WF, _) = in_world("cutter_flange");
        let (X_WC, _) = in_world("camera");
        let d = close(&(X_WF * urdf_fixed(&doc, "cutter_camera_body")), &X_WC);
        assert!(d < 1e-9, "camera at {t} s: {d}");
    }
}
