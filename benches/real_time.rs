//! The real cell's loop timing in real-time pacing (issue 11): `softcut sim-cell --pacing
//! real-time` sends a cutter and a puller measurement every millisecond of wall time, as two
//! KRCs do, and `softcut run` answers them over loopback UDP, the camera stream on loopback TCP,
//! on the paper's plan. After `SOFTCUT_BENCH_SECONDS` (default 70 s) of the cut the run is
//! interrupted (it withdraws the blade), and its summary.json's protocol statistics are printed:
//! answer latency (receipt of a measurement to its answer sent) p50 / p99 / max, cycle jitter,
//! missed cycles. The links' timeouts are the real cell's (calibrations/lab.yaml: 10 ms FRI,
//! 20 ms Net F/T), not the lenient ones of calibrations/sim-cell.yaml.
//!
//! Not a criterion bench: one long run is the measurement (a cycle's latency is only meaningful
//! under the load of the whole loop), its quantiles the result. `cargo bench --bench real_time`.
//!
//! First the machine itself is measured: one thread pacing a 1 ms cycle alone (sleep, then spin
//! the last 200 us, as sim-cell paces) for 10 s, at SCHED_FIFO when permitted. Its overshoot is
//! the floor under any figure below: a machine whose own wake-ups come a cycle late (a shared
//! virtual machine's vCPUs) cannot show a run without missed cycles, whatever softcut does.

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// One thread pacing 1 ms cycles for `n` cycles: the overshoot past each deadline (s), sorted.
fn machine_pacing(n: usize) -> (bool, Vec<f64>) {
    std::thread::spawn(move || {
        let fifo = softcut::hw::realtime::raise_current_thread(50).is_ok();
        let mut over = Vec::with_capacity(n);
        let mut deadline = Instant::now();
        for _ in 0..n {
            deadline += Duration::from_millis(1);
            softcut::sim_cell::pace_until(deadline);
            over.push(deadline.elapsed().as_secs_f64());
        }
        over.sort_by(f64::total_cmp);
        (fifo, over)
    })
    .join()
    .unwrap_or((false, Vec::new()))
}

fn main() {
    // `cargo bench` passes `--bench`; `cargo test --all-targets` runs this binary without it,
    // and a 70 s rehearsal is no test: only the benchmark run measures. A filter that is not
    // ours means another bench was asked for.
    let all: Vec<String> = std::env::args().skip(1).collect();
    if !all.iter().any(|a| a == "--bench") {
        println!("real_time: measured only by `cargo bench --bench real_time`");
        return;
    }
    let args: Vec<String> = all.into_iter().filter(|a| a != "--bench").collect();
    if args
        .iter()
        .any(|a| !a.starts_with('-') && !"real_time".contains(a.as_str()))
    {
        return;
    }
    let seconds: f64 = std::env::var("SOFTCUT_BENCH_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(70.0);
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    let (fifo, over) = machine_pacing(10_000);
    if let (Some(last), false) = (over.last(), over.is_empty()) {
        let q = |p: f64| over[((over.len() as f64 * p) as usize).min(over.len() - 1)] * 1e6;
        println!(
            "real_time: this machine ({cores} cores), one thread pacing 1 ms alone for 10 s ({}): overshoot p50 {:.1} us  p99 {:.1} us  p99.9 {:.1} us  max {:.1} us; {} of {} wake-ups later than one cycle",
            if fifo { "SCHED_FIFO 50" } else { "normal priority" },
            q(0.5),
            q(0.99),
            q(0.999),
            last * 1e6,
            over.iter().filter(|o| **o > 1e-3).count(),
            over.len()
        );
    }
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let bin = PathBuf::from(env!("CARGO_BIN_EXE_softcut"));
    let dir = std::env::temp_dir().join(format!("softcut-bench-real-time-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    if std::fs::create_dir_all(&dir).is_err() {
        eprintln!("real_time: cannot create {}", dir.display());
        return;
    }
    let cell = dir.join("cell.yaml");
    let text = format!(
        "# yaml-language-server: $schema=../schema/connection.schema.json
version: 1
cutter_fri: {{ listen: \"127.0.0.1:29938\", krc: \"127.0.0.1:29948\" }}
puller_fri: {{ listen: \"127.0.0.1:29939\", krc: \"127.0.0.1:29949\" }}
netft: {{ listen: \"127.0.0.1:29950\", sensor: \"127.0.0.1:29952\" }}
camera: \"softcut-sim://127.0.0.1:29953\"
timeouts: {{ fri: \"10 ms\", netft: \"20 ms\", connect: \"20 s\" }}
simulated: {{ world: \"{}\", seed: 1 }}
",
        root.join("tasks/foam-block.yaml").display()
    );
    if std::fs::write(&cell, text).is_err() {
        eprintln!("real_time: cannot write {}", cell.display());
        return;
    }
    let sim = Command::new(&bin)
        .arg("sim-cell")
        .arg(&cell)
        .args(["--pacing", "real-time", "--wait", "60", "--out"])
        .arg(dir.join("sim"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn();
    let Ok(mut sim) = sim else {
        eprintln!("real_time: cannot start sim-cell");
        return;
    };
    let run = Command::new(&bin)
        .arg("run")
        .arg(root.join("tasks/foam-block.yaml"))
        .arg("--cell")
        .arg(&cell)
        .args(["--confirm", "--force", "--out"])
        .arg(dir.join("run"))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn();
    let Ok(mut run) = run else {
        eprintln!("real_time: cannot start run");
        let _ = sim.kill();
        return;
    };
    // The cut starts after the start move; measure `seconds` from the first passage line.
    let pid = run.id();
    let stderr = run.stderr.take();
    let watcher = std::thread::spawn(move || {
        let mut started: Option<Instant> = None;
        let mut sent = false;
        let mut tail: Vec<String> = Vec::new();
        let Some(stderr) = stderr else { return tail };
        let mut lines = BufReader::new(stderr).lines();
        let deadline = Instant::now() + Duration::from_secs_f64(seconds + 120.0);
        while let Some(Ok(line)) = lines.next() {
            if tail.len() == 8 {
                tail.remove(0);
            }
            tail.push(line.clone());
            if started.is_none() && line.contains("passage") {
                started = Some(Instant::now());
            }
            let due = started.is_some_and(|t| t.elapsed().as_secs_f64() >= seconds);
            if !sent && (due || Instant::now() > deadline) {
                sent = true;
                let _ = Command::new("kill")
                    .args(["-INT", &pid.to_string()])
                    .status();
            }
        }
        tail
    });
    let _ = run.wait();
    let tail = watcher.join().unwrap_or_default();
    println!("real_time: the run said, last:");
    for l in &tail {
        println!("  | {l}");
    }
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(30) {
        if let Ok(Some(_)) = sim.try_wait() {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let _ = sim.kill();
    let _ = sim.wait();
    let summary: serde_json::Value = match std::fs::read_to_string(dir.join("run/summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
    {
        Some(v) => v,
        None => {
            println!("real_time: the run wrote no summary.json (it stopped before the cut)");
            let _ = std::fs::remove_dir_all(&dir);
            return;
        }
    };
    let c = &summary["cell"];
    let q = |v: &serde_json::Value| {
        format!(
            "p50 {:>7.1} us  p99 {:>7.1} us  max {:>8.1} us  (n = {})",
            v["p50"].as_f64().unwrap_or(f64::NAN),
            v["p99"].as_f64().unwrap_or(f64::NAN),
            v["max"].as_f64().unwrap_or(f64::NAN),
            v["n"].as_u64().unwrap_or(0)
        )
    };
    println!(
        "real_time: paper's plan, real-time pacing, {:.1} s simulated, end {}: {}",
        summary["sim_time_s"].as_f64().unwrap_or(f64::NAN),
        summary["end"],
        summary["stop_reason"]
    );
    println!("  cutter answer latency  {}", q(&c["answer_latency_us"]));
    println!(
        "  puller answer latency  {}",
        q(&c["puller_answer_latency_us"])
    );
    println!("  cycle jitter           {}", q(&c["cycle_jitter_us"]));
    println!(
        "  cycles {}  missed {}  sequence gaps cutter {} puller {} netft {}",
        c["cycles"],
        c["missed_cycles"],
        c["cutter_sequence_gaps"],
        c["puller_sequence_gaps"],
        c["netft_sequence_gaps"]
    );
    let _ = std::fs::remove_dir_all(&dir);
}
