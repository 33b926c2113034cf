//! Soak: dry runs of both example plans back to back over many seeds, through the binary and in
//! one process.
//!
//! What it guarantees:
//! - `--seed` repeats exactly: the same seed gives the same summary.json (all but `wall_time_s`,
//!   `realtime_factor` and `recording`), however many runs came between and whether the run is
//!   made by the binary or by `softcut::runner::dry_run` in-process;
//! - the seed matters: different seeds give different noise, so different peak forces and cut
//!   deviations;
//! - every run ends as asked (exit 3 with the blade withdrawn for `--fault stop@..`, exit 0 or 4
//!   with the plan completed for full runs), with no limit violated and no log message dropped;
//! - no memory growth: a child's peak resident set (VmHWM, polled from /proc/<pid>/status) on
//!   the repeated seeds is not above the first runs' by more than [`RSS_MARGIN_KIB`], nor a run
//!   five times longer above a short one's; in one process, runs after the first leave neither the
//!   Rust heap (counting allocator) nor the resident set (/proc/self/statm) larger.
//!
//! CI mode (the default, about 30 s on 2 cores): short runs that end after the first passage
//! (`--fault stop@12s`, 14 s simulated), seeds 1-4 of each plan and then 1-4 again, one 60 s run
//! per plan, and 4 short runs in-process.
//!
//! The long soak, full runs (about 15 min simulated, 1 min of wall time each) of 20 seeds of each
//! plan and then the first 3 again (about 30 min on 2 cores, the two plans side by side):
//! `SOFTCUT_SOAK=1 cargo test --release --locked --test soak -- --nocapture`
//! (`SOFTCUT_SOAK_SEEDS=N` for another number of seeds).

mod common;

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use serde_json::Value;
use softcut::runner::{self, FaultSpec, RunOptions};

use common::{f, softcut_guarded, Guard};

#[global_allocator]
static ALLOC: common::alloc::Counting = common::alloc::Counting;

const PLANS: [&str; 2] = ["tasks/foam-block.yaml", "tasks/wave-slab.yaml"];
/// The short run: stopped by the operator once the first passage is over.
const SHORT: &str = "stop@12s";
/// A run five times longer, for growth with the length of a run.
const LONGER: &str = "stop@60s";
/// How much more a child's peak resident set may be than the reference runs' (KiB): identical
/// runs differ by up to about 5 MiB (the recorder's queue depth depends on thread timing).
const RSS_MARGIN_KIB: u64 = 16 << 10;
/// How much the Rust heap left live after an in-process run may exceed the first run's (bytes;
/// it is the same to the byte today).
const HEAP_MARGIN: i64 = 4 << 10;
/// How much the resident set after an in-process run may exceed the second run's (bytes; within
/// 1.5 MiB over 10 runs today).
const SELF_RSS_MARGIN: u64 = 8 << 20;

/// What this soak runs.
struct Mode {
    full: bool,
    seeds: u64,
    repeats: u64,
}

fn mode() -> Mode {
    let long = std::env::var("SOFTCUT_SOAK").is_ok_and(|v| v == "1");
    let seeds = std::env::var("SOFTCUT_SOAK_SEEDS")
        .ok()
        .and_then(|v| v.parse().ok());
    if long {
        let seeds = seeds.unwrap_or(20);
        Mode {
            full: true,
            seeds,
            repeats: seeds.min(3),
        }
    } else {
        let seeds = seeds.unwrap_or(4);
        Mode {
            full: false,
            seeds,
            repeats: seeds,
        }
    }
}

/// One dry run through the binary.
struct Run {
    seed: u64,
    summary: Value,
    peak_kib: u64,
}

/// summary.json without what differs between identical runs.
fn comparable(summary: &Value) -> Value {
    let mut s = summary.clone();
    if let Some(o) = s.as_object_mut() {
        for k in ["wall_time_s", "realtime_factor", "recording"] {
            o.remove(k);
        }
    }
    s
}

/// `softcut dry-run PLAN --seed SEED [--fault FAULT]`, under a hang guard, its peak RSS polled.
fn dry_run(plan: &str, seed: u64, fault: Option<&str>) -> Run {
    let dir = tempfile::Builder::new()
        .prefix("softcut-soak-")
        .tempdir()
        .expect("temp dir");
    let seed_s = seed.to_string();
    let plan_path = common::root().join(plan);
    let mut args: Vec<&std::ffi::OsStr> = vec![
        "dry-run".as_ref(),
        plan_path.as_os_str(),
        "--out".as_ref(),
        dir.path().as_os_str(),
        "--seed".as_ref(),
        seed_s.as_ref(),
    ];
    if let Some(spec) = fault {
        args.extend([std::ffi::OsStr::new("--fault"), std::ffi::OsStr::new(spec)]);
    }
    let g = softcut_guarded(
        &args,
        &common::root(),
        Guard {
            // Hang guards: a short run takes about 1.5 s, a full one about 1 min.
            timeout: Duration::from_secs(if fault.is_some() { 300 } else { 1200 }),
            address_space_kib: Some(2 << 20),
        },
    );
    let what = format!("{plan} seed {seed} {fault:?}");
    assert!(!g.timed_out, "{what} HUNG: {}", g.describe());
    let text = std::fs::read_to_string(dir.path().join("summary.json"))
        .unwrap_or_else(|e| panic!("{what}: no summary.json ({e}): {}", g.describe()));
    let summary: Value = serde_json::from_str(&text).expect("summary.json is JSON");
    check_run(&what, &summary, g.code, fault);
    Run {
        seed,
        summary,
        peak_kib: g.peak_rss_kib,
    }
}

/// What every run must show, by how it was asked to end.
fn check_run(what: &str, s: &Value, code: Option<i32>, fault: Option<&str>) {
    assert_eq!(s["limit_violations"], 0, "{what}: {s}");
    assert_eq!(s["dropped_log_messages"], 0, "{what}: {s}");
    assert_eq!(s["blade_in_material_at_end"], false, "{what}: {s}");
    assert!(f(s, "peak_resistive_force_n") > 0.0, "{what}: it cut: {s}");
    // The first passage met the material (its full-height crack front may still be short: the
    // slice lifts the blade out early).
    let met = s["per_passage"][0]["peak_force_n"].as_f64().unwrap_or(0.0);
    assert!(met > 0.1, "{what}: the first passage cut: {s}");
    match fault {
        Some(spec) => {
            let at: f64 = spec
                .trim_start_matches("stop@")
                .trim_end_matches('s')
                .parse()
                .expect("stop@Ns");
            assert_eq!(code, Some(3), "{what}: stopped: {s}");
            assert_eq!(
                s["stop_reason"],
                format!("operator stop (--fault {spec})"),
                "{what}"
            );
            assert_eq!(s["end"], "withdrawn", "{what}: {s}");
            assert!(f(s, "sim_time_s") >= at, "{what}: {s}");
        }
        None => {
            assert!(matches!(code, Some(0 | 4)), "{what}: exit {code:?}: {s}");
            assert_eq!(s["separated"], code == Some(0), "{what}: {s}");
            assert_eq!(s["stop_reason"], Value::Null, "{what}: {s}");
            assert_eq!(s["end"], "completed", "{what}: {s}");
        }
    }
}

/// Seeds 1..=N, then the first `repeats` again: the same seed repeats exactly, different seeds
/// differ, and the repeated runs use no more memory than the first.
fn soak_plan(plan: &str) {
    let m = mode();
    let fault = (!m.full).then_some(SHORT);
    let first: Vec<Run> = (1..=m.seeds).map(|s| dry_run(plan, s, fault)).collect();
    let again: Vec<Run> = (1..=m.repeats).map(|s| dry_run(plan, s, fault)).collect();

    for b in &again {
        let a = &first[(b.seed - 1) as usize];
        assert_eq!(
            comparable(&a.summary),
            comparable(&b.summary),
            "{plan}: seed {} did not repeat",
            b.seed
        );
    }
    for (i, a) in first.iter().enumerate() {
        for b in &first[i + 1..] {
            for key in ["peak_resistive_force_n", "cut_deviation_rms_mm"] {
                assert_ne!(
                    f(&a.summary, key),
                    f(&b.summary, key),
                    "{plan}: seeds {} and {} gave the same {key}",
                    a.seed,
                    b.seed
                );
            }
        }
    }

    let peak = |runs: &[Run]| runs.iter().map(|r| r.peak_kib).max().unwrap_or(0);
    let reference = peak(&first[..m.repeats as usize]);
    let last = peak(&again);
    let peaks: Vec<u64> = first.iter().chain(&again).map(|r| r.peak_kib).collect();
    eprintln!("{plan}: peak RSS per run (KiB): {peaks:?}");
    assert!(reference > 10 << 10, "{plan}: the RSS polling saw the runs");
    assert!(
        last <= reference + RSS_MARGIN_KIB,
        "{plan}: the repeated runs peaked at {last} KiB, the first at {reference} KiB"
    );

    if !m.full {
        // Growth with the length of a run: five times longer, no more memory.
        let long = dry_run(plan, 1, Some(LONGER));
        let short = first[0].peak_kib;
        eprintln!(
            "{plan}: peak RSS {} KiB for 60 s, {short} KiB for 12 s",
            long.peak_kib
        );
        assert!(
            long.peak_kib <= short + RSS_MARGIN_KIB,
            "{plan}: a 60 s run peaked at {} KiB, a 12 s one at {short} KiB",
            long.peak_kib
        );
        assert!(f(&long.summary, "sim_time_s") > f(&first[0].summary, "sim_time_s") + 40.0);
    }
}

#[test]
fn foam_block_repeats_by_seed_without_memory_growth() {
    soak_plan(PLANS[0]);
}

#[test]
fn wave_slab_repeats_by_seed_without_memory_growth() {
    soak_plan(PLANS[1]);
}

/// Threads of this process now.
fn threads() -> usize {
    std::fs::read_dir("/proc/self/task").map_or(0, |d| d.count())
}

/// `softcut::runner::dry_run` several times in one process (short runs, seeds 1 2 1 2): the same
/// summaries as the binary's, the same seed repeating exactly within the process (no state
/// carried from run to run), every thread a run started gone after it, and neither the Rust heap
/// nor the resident set growing run over run.
///
/// Measured in a process of its own (this test binary again, running only
/// [`in_process_dry_runs_alone`]), so that the other tests' memory does not blur it, with one
/// malloc arena (`MALLOC_ARENA_MAX=1`), so that the resident set settles after the first run
/// instead of growing as the runs' threads are given new arenas, and without OpenCV's worker pool
/// (which outlives runs by design).
#[test]
fn in_process_dry_runs_repeat_and_do_not_grow() {
    let me = std::env::current_exe().expect("this test binary");
    let g = common::run_guarded(
        &me,
        &[
            "--exact",
            "in_process_dry_runs_alone",
            "--ignored",
            "--nocapture",
            "--test-threads=1",
        ],
        &common::root(),
        // One arena, and a fixed mmap threshold: glibc otherwise raises the threshold to the
        // largest block freed (the renderer's ray tables, megabytes), after which such blocks
        // come from the heap and its resident size steps up by what fragmentation keeps, run to
        // run, with the Rust heap flat.
        &[
            ("MALLOC_ARENA_MAX", "1"),
            ("MALLOC_MMAP_THRESHOLD_", "131072"),
        ],
        Guard {
            timeout: Duration::from_secs(300),
            address_space_kib: None,
        },
    );
    eprint!("{}", g.stderr);
    assert!(!g.timed_out, "the in-process runs HUNG: {}", g.describe());
    assert_eq!(g.code, Some(0), "{}\n{}", g.stdout, g.describe());
    assert!(
        g.stdout.contains("1 passed"),
        "the in-process runs did not run: {}",
        g.stdout
    );
}

#[test]
#[ignore = "run alone, in a process of its own, by in_process_dry_runs_repeat_and_do_not_grow"]
fn in_process_dry_runs_alone() {
    // OpenCV's worker pool lives as long as the process, by design: without it every thread
    // left after a run is one softcut started (the results are the same, see the end).
    opencv::core::set_num_threads(0).expect("OpenCV threads");
    let plan_path: PathBuf = common::root().join(PLANS[0]);
    let plan = softcut::plan::load(&plan_path).expect("the paper's plan loads");
    let stop = AtomicBool::new(false);
    let run = |seed: u64| {
        let dir = tempfile::tempdir().expect("temp dir");
        let opts = RunOptions {
            seed,
            force: true,
            vision: true,
            pull: true,
            mismatch: true,
            faults: vec![FaultSpec::parse(SHORT).expect("fault")],
            out_dir: dir.path().to_path_buf(),
            command_line: vec!["soak".into()],
            sources: Vec::new(),
            lock: None,
            vision_model: Default::default(),
            record: true,
            live: None,
        };
        let summary = runner::dry_run(&plan, Path::new(&plan_path), &opts, &stop, &mut |_| {})
            .expect("dry run");
        serde_json::to_value(&summary).expect("summary as JSON")
    };
    let n: usize = std::env::var("SOFTCUT_SOAK_IN_PROCESS_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(4)
        .max(4);
    // Summaries are kept on disk, not in memory, so that the heap measured is the runs' alone.
    let keep = tempfile::tempdir().expect("temp dir");
    let mut heap = Vec::with_capacity(n);
    let mut rss = Vec::with_capacity(n);
    let threads_before = threads();
    for (k, seed) in [1u64, 2].into_iter().cycle().take(n).enumerate() {
        let s = run(seed);
        std::fs::write(keep.path().join(format!("{k}.json")), s.to_string()).expect("keep");
        drop(s);
        // The camera thread is not joined (runner::camera): let it end (hang guard 10 s).
        let t0 = std::time::Instant::now();
        while threads() > threads_before && t0.elapsed() < Duration::from_secs(10) {
            std::thread::sleep(Duration::from_millis(5));
        }
        assert_eq!(threads(), threads_before, "run {k}: a thread outlived it");
        heap.push(common::alloc::live_bytes());
        rss.push(common::self_resident_bytes());
    }
    eprintln!("in-process: Rust heap live after each run {heap:?} B, resident {rss:?} B");
    let summaries: Vec<Value> = (0..n)
        .map(|k| {
            let text = std::fs::read_to_string(keep.path().join(format!("{k}.json")));
            serde_json::from_str(&text.expect("kept")).expect("JSON")
        })
        .collect();
    for (i, s) in summaries.iter().enumerate() {
        check_run(&format!("in-process run {i}"), s, Some(3), Some(SHORT));
    }
    for k in 2..n {
        assert_eq!(
            comparable(&summaries[k]),
            comparable(&summaries[k % 2]),
            "run {k} (seed {}) did not repeat run {}",
            k % 2 + 1,
            k % 2
        );
    }
    assert_ne!(comparable(&summaries[0]), comparable(&summaries[1]));
    for (k, h) in heap.iter().enumerate().skip(1) {
        assert!(
            *h <= heap[0] + HEAP_MARGIN,
            "run {k} left {h} B of Rust heap live, the first {} B",
            heap[0]
        );
    }
    // The first run warms the caches (malloc's, OpenCV's); after that, flat.
    for (k, r) in rss.iter().enumerate().skip(2) {
        assert!(
            *r <= rss[1] + SELF_RSS_MARGIN,
            "resident {r} B after run {k}, {} B after the second",
            rss[1]
        );
    }

    // The binary gives the same summary for the same seed (the plan named by the same path).
    let bin = dry_run(PLANS[0], 1, Some(SHORT));
    assert_eq!(
        comparable(&summaries[0]),
        comparable(&bin.summary),
        "the library and the binary disagree for seed 1"
    );
}
