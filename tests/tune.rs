//! `softcut tune` through the binary: a sweep of the pull on a fast plan (tasks/slab.yaml of
//! `common::slab_checkout`), its tuned plan re-run by `softcut dry-run` to the same numbers, shards
//! merged into the whole sweep, requests refused before any dry run, the image pipeline's
//! confirmation, and the fast vision model against the image pipeline on the paper's plan.

mod common;

use std::path::Path;

use serde_json::Value;

fn tune(cwd: &Path, args: &[&str]) -> (i32, Value, String) {
    let out = common::in_dir(cwd, &[&["tune"], args, &["--format", "json"]].concat());
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    let json = serde_json::from_str(&stdout).unwrap_or(Value::Null);
    (out.status.code().unwrap_or(-1), json, stderr)
}

fn results(c: &Value) -> Vec<Value> {
    c["results"].as_array().cloned().unwrap_or_default()
}

/// The results of a candidate without their wall times (the rest is deterministic).
fn numbers(c: &Value) -> Vec<Value> {
    results(c)
        .into_iter()
        .map(|mut r| {
            r.as_object_mut().map(|o| o.remove("wall_time_s"));
            r
        })
        .collect()
}

const SWEEP: [&str; 8] = [
    "tasks/slab.yaml",
    "--vary",
    "pull.force[1]=4N..12N",
    "--candidates",
    "3",
    "--seeds",
    "2",
    "--no-confirm",
];

#[test]
fn a_sweep_of_the_pull_judges_every_candidate_and_its_tuned_plan_reruns_to_the_same_numbers() {
    let co = common::slab_checkout();
    let (code, t, err) = tune(co.path(), &[&SWEEP[..], &["--out", "runs/tune"]].concat());
    assert_eq!(code, 0, "{err}");
    // The file is what was printed.
    let file: Value = serde_json::from_slice(
        &std::fs::read(co.path().join("runs/tune/tune.json")).expect("tune.json"),
    )
    .unwrap();
    assert_eq!(file, t);
    for f in ["pareto.svg", "index.html", "tuned.yaml"] {
        assert!(co.path().join("runs/tune").join(f).is_file(), "{f}");
    }
    // The plan first, then the grid 4, 8, 12 N less 8 N, which is the plan's own value.
    let cands = t["candidates"].as_array().unwrap();
    let values: Vec<f64> = cands
        .iter()
        .map(|c| c["values_si"][0].as_f64().unwrap())
        .collect();
    assert_eq!(values, vec![8.0, 4.0, 12.0]);
    assert!(cands[0]["baseline"].as_bool().unwrap());
    assert_eq!(t["seeds"], serde_json::json!([0, 1]));
    assert_eq!(t["mismatch"], true);
    assert_eq!(t["vision_model"], "projected");
    // Each candidate is judged from its own results, by the constraints the file states.
    let max_dev = t["constraints"]["max_deviation_mm"].as_f64().unwrap();
    let max_force = t["constraints"]["max_force_n"].as_f64().unwrap();
    assert_eq!(max_force, 25.0);
    let mut feasible = Vec::new();
    for c in cands {
        let rs = results(c);
        let ok = rs.len() == 2
            && rs.iter().all(|r| {
                r["separated"] == true
                    && r["stop_reason"].is_null()
                    && r["global_deformation_events"] == 0
                    && r["limit_violations"] == 0
                    && r["cut_deviation_rms_mm"].as_f64().unwrap() <= max_dev
                    && r["peak_resistive_force_n"].as_f64().unwrap() <= max_force
            });
        assert_eq!(c["feasible"].as_bool().unwrap(), ok, "{c}");
        let worst = rs
            .iter()
            .map(|r| r["sim_time_s"].as_f64().unwrap())
            .fold(f64::NAN, f64::max);
        if ok {
            feasible.push((c["index"].as_u64().unwrap(), worst));
        }
    }
    assert!(!feasible.is_empty(), "{t}");
    // The winner is the quickest feasible one on its worst seed (ties within the 1 s step go to
    // the lower deviation).
    let chosen = t["chosen"].as_u64().unwrap();
    let best = feasible.iter().map(|f| f.1).fold(f64::INFINITY, f64::min);
    let chosen_time = feasible.iter().find(|f| f.0 == chosen).unwrap().1;
    assert!(chosen_time <= best + 1.0, "{chosen_time} vs {best}");
    // The tuned plan is the plan with that one scalar rewritten, the rest byte for byte.
    let plan = std::fs::read_to_string(co.path().join("tasks/slab.yaml")).unwrap();
    let tuned = std::fs::read_to_string(co.path().join("runs/tune/tuned.yaml")).unwrap();
    let changed: Vec<(&str, &str)> = plan
        .lines()
        .zip(tuned.lines())
        .filter(|(a, b)| a != b)
        .collect();
    assert_eq!(plan.lines().count(), tuned.lines().count());
    let c = &cands[chosen as usize];
    let written = c["values"][0].as_str().unwrap();
    if c["baseline"] == true {
        assert!(changed.is_empty(), "{changed:?}");
    } else {
        assert_eq!(changed.len(), 1, "{changed:?}");
        assert!(changed[0]
            .0
            .trim_start()
            .starts_with("force: [0, \"8 N\", 0]"));
        assert_eq!(
            changed[0].1,
            changed[0].0.replace("\"8 N\"", written),
            "only the scalar changes"
        );
    }
    // Independent truth: the tuned plan, put where the plan was and rehearsed by `softcut dry-run`
    // with the same vision model, gives the numbers the sweep recorded for it.
    std::fs::write(co.path().join("tasks/tuned.yaml"), &tuned).unwrap();
    for seed in ["0", "1"] {
        let out = common::in_dir(
            co.path(),
            &[
                "-q",
                "dry-run",
                "tasks/tuned.yaml",
                "--vision-model",
                "projected",
                "--seed",
                seed,
                "--out",
                &format!("runs/check-{seed}"),
                "--format",
                "json",
            ],
        );
        assert_eq!(out.status.code(), Some(0));
        let s: Value = serde_json::from_slice(&out.stdout).unwrap();
        let r = results(c)
            .into_iter()
            .find(|r| r["seed"].as_u64().map(|k| k.to_string()).as_deref() == Some(seed))
            .unwrap();
        for k in [
            "sim_time_s",
            "cut_deviation_rms_mm",
            "peak_resistive_force_n",
            "passages",
            "separated",
        ] {
            assert_eq!(s[k], r[k], "seed {seed}: {k}");
        }
    }
    // The front: the feasible candidates no other feasible one beats in all three objectives.
    let w = |c: &Value, k: &str| c["worst"][k].as_f64().unwrap();
    for a in cands.iter().filter(|c| c["feasible"] == true) {
        let dominated = cands.iter().filter(|c| c["feasible"] == true).any(|b| {
            let keys = [
                "sim_time_s",
                "cut_deviation_rms_mm",
                "peak_resistive_force_n",
            ];
            keys.iter().all(|k| w(b, k) <= w(a, k)) && keys.iter().any(|k| w(b, k) < w(a, k))
        });
        assert_eq!(a["pareto"].as_bool().unwrap(), !dominated, "{a}");
    }
    let svg = std::fs::read_to_string(co.path().join("runs/tune/pareto.svg")).unwrap();
    roxmltree::Document::parse(&svg).expect("pareto.svg is XML");
    assert!(svg.contains("Pareto front") && svg.contains("committed plan"));

    // Shares of the same sweep, merged, give the same candidates, results and winner.
    for k in ["1/2", "2/2"] {
        let dir = format!("runs/share-{}", &k[..1]);
        let (code, share, err) = tune(
            co.path(),
            &[&SWEEP[..], &["--shard", k, "--out", &dir]].concat(),
        );
        assert_eq!(code, 0, "{err}");
        assert!(share["chosen"].is_null() && share["tuned_plan"].is_null());
        assert!(!co.path().join(&dir).join("tuned.yaml").exists());
    }
    let (code, merged, err) = tune(
        co.path(),
        &[
            "--merge",
            "runs/share-1",
            "runs/share-2",
            "--no-confirm",
            "--out",
            "runs/merged",
        ],
    );
    assert_eq!(code, 0, "{err}");
    let m = merged["candidates"].as_array().unwrap();
    assert_eq!(m.len(), cands.len());
    for (a, b) in m.iter().zip(cands) {
        assert_eq!(a["index"], b["index"]);
        assert_eq!(numbers(a), numbers(b), "candidate {}", a["index"]);
    }
    assert_eq!(merged["chosen"], t["chosen"]);
    assert_eq!(
        std::fs::read_to_string(co.path().join("runs/merged/tuned.yaml")).unwrap(),
        tuned
    );
    // A share missing, or given twice, is refused.
    let (code, _, err) = tune(co.path(), &["--merge", "runs/share-1", "--out", "runs/m2"]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("missing share(s) 2/2"), "{err}");
    let (code, _, err) = tune(
        co.path(),
        &[
            "--merge",
            "runs/share-1",
            "runs/share-1",
            "--out",
            "runs/m3",
        ],
    );
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("given twice"), "{err}");
}

#[test]
fn requests_that_cannot_be_swept_are_refused_before_any_dry_run() {
    let co = common::slab_checkout();
    let cases: [(&[&str], &str); 5] = [
        (
            &["--vary", "pull.forse[1]=4N..12N"],
            "did you mean `pull.force[1]`",
        ),
        (
            &["--vary", "pull.force[1]=4N..1200N"],
            "physical bounds: allowed",
        ),
        (&["--vary", "pull.force[1]=4mm..12mm"], "unit of length"),
        (&["--vary", "force.k_z=2..10"], "(mm/s)/N"),
        (&[], "nothing to vary"),
    ];
    for (args, msg) in cases {
        let (code, _, err) = tune(
            co.path(),
            &[&["tasks/slab.yaml", "--out", "runs/refused"], args].concat(),
        );
        assert_eq!(code, 2, "{args:?}: {err}");
        assert!(err.contains(msg), "{args:?}: {err}");
        assert!(!co.path().join("runs/refused").exists(), "{args:?}");
    }
    // A material whose pull effects are stated at the plan's own pull: varying the pull would
    // change nothing in the simulated material.
    common::edit(
        &co.path().join("tasks/slab.yaml"),
        "    pull_reference: \"8 N\"",
        "",
    );
    let (code, _, err) = tune(
        co.path(),
        &[
            "tasks/slab.yaml",
            "--vary",
            "pull.force[1]=4N..12N",
            "--out",
            "runs/refused",
        ],
    );
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("pull_reference is not set"), "{err}");
}

/// The winner of the fast model is confirmed with rendered images and the OpenCV detector; the
/// confirmation's numbers are the image pipeline's, close to the model's.
#[test]
fn the_winner_is_confirmed_with_the_image_pipeline() {
    let co = common::slab_checkout();
    let (code, t, err) = tune(
        co.path(),
        &[
            "tasks/slab.yaml",
            "--vary",
            "pull.force[1]=9N..11N",
            "--candidates",
            "1",
            "--seeds",
            "1",
            "--out",
            "runs/tune",
        ],
    );
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("confirming candidate"), "{err}");
    let conf = &t["confirmation"][0];
    assert_eq!(conf["vision_model"], "images");
    assert_eq!(conf["confirmed"], true);
    assert_eq!(conf["candidate"], t["chosen"]);
    let chosen = &t["candidates"][t["chosen"].as_u64().unwrap() as usize];
    let (model, images) = (&chosen["results"][0], &conf["results"][0]);
    assert_eq!(images["separated"], true);
    assert_eq!(model["passages"], images["passages"]);
    let d = |k: &str| (model[k].as_f64().unwrap() - images[k].as_f64().unwrap()).abs();
    assert!(d("cut_deviation_rms_mm") < 0.1, "{model} {images}");
    assert!(d("sim_time_s") < 0.02 * images["sim_time_s"].as_f64().unwrap());
}

/// The bounds README states for the fast vision model: on the paper's plan with model mismatch,
/// the same verdict and passages as the image pipeline, the cut deviation within 0.1 mm RMS, the
/// cut time within 1 % and the peak force within 0.5 N.
#[test]
fn projected_vision_gives_the_summary_of_the_images() {
    let run = |model: &str| {
        common::dry_run(
            &format!("tune-vision-{model}"),
            "tasks/foam-block.yaml",
            &["--seed", "1", "--vision-model", model],
        )
    };
    let images = run("images");
    let model = run("projected");
    assert_eq!(images.code, 0, "{}", images.stderr);
    assert_eq!(model.code, 0, "{}", model.stderr);
    let (a, b) = (&images.summary, &model.summary);
    assert_eq!(a["separated"], b["separated"]);
    assert_eq!(a["passages"], b["passages"]);
    let d = |k: &str| (common::f(a, k) - common::f(b, k)).abs();
    eprintln!(
        "images {:.3} mm, {:.1} s, {:.2} N; projected {:.3} mm, {:.1} s, {:.2} N; wall {:.0} s vs {:.0} s",
        common::f(a, "cut_deviation_rms_mm"),
        common::f(a, "sim_time_s"),
        common::f(a, "peak_resistive_force_n"),
        common::f(b, "cut_deviation_rms_mm"),
        common::f(b, "sim_time_s"),
        common::f(b, "peak_resistive_force_n"),
        common::f(a, "wall_time_s"),
        common::f(b, "wall_time_s"),
    );
    assert!(d("cut_deviation_rms_mm") <= 0.1);
    assert!(d("sim_time_s") <= 0.01 * common::f(a, "sim_time_s"));
    assert!(d("peak_resistive_force_n") <= 0.5);
    assert_eq!(
        a["global_deformation_events"],
        b["global_deformation_events"]
    );
}
