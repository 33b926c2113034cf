//! The dry run's speed against real time (issue: the paper's plan, images included, >= 30x on the
//! 2-core machine). Each iteration is the first 20 s of `tasks/foam-block.yaml` on the simulated
//! cell, exactly as `softcut dry-run --seed 1 --fault stop@20s` runs it: both arms at 1 kHz, the
//! cutting model, 30 rendered camera frames per second through the OpenCV pipeline, the MCAP
//! recording. Realtime factor = 20 s / the median reported here (the whole plan, 879 s, is what
//! `dry-run` reports as `realtime_factor`).
#![allow(non_snake_case)]

use std::hint::black_box;
use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion};
use softcut::runner::{dry_run, FaultSpec, RunOptions};

/// Simulated seconds per iteration: approach, descent and the first 17 s of the first cut.
const SIM_S: f64 = 20.0;

fn bench_dry_run(c: &mut Criterion) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tasks/foam-block.yaml");
    let plan = match softcut::plan::load(&path) {
        Ok(p) => p,
        Err(d) => {
            eprintln!("dry-run bench: cannot load {}: {d:?}", path.display());
            return;
        }
    };
    let Ok(stop_at) = FaultSpec::parse(&format!("stop@{SIM_S}s")) else {
        return;
    };
    let Ok(dir) = tempfile::tempdir() else {
        return;
    };
    let opts = RunOptions {
        seed: 1,
        force: true,
        vision: true,
        pull: true,
        mismatch: true,
        faults: vec![stop_at],
        out_dir: dir.path().to_path_buf(),
        command_line: vec!["bench".into()],
        sources: Vec::new(),
        lock: None,
        vision_model: Default::default(),
        record: true,
        live: None,
    };
    let stop = AtomicBool::new(false);
    let mut group = c.benchmark_group("dry_run");
    group.sample_size(10);
    group.measurement_time(Duration::from_secs(10));
    group.bench_function("paper_plan_first_20_s_with_images", |b| {
        b.iter(|| black_box(dry_run(&plan, &path, &opts, &stop, &mut |_| {})).ok())
    });
    group.finish();
}

criterion_group!(benches, bench_dry_run);
criterion_main!(benches);
