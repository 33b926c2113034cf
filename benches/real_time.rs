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

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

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
        let Some(stderr) = stderr else { return };
        let mut lines = BufReader::new(stderr).lines();
        let deadline = Instant::now() + Duration::from_secs_f64(seconds + 120.0);
        while let Some(Ok(line)) = lines.next() {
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
    });
    let _ = run.wait();
    let _ = watcher.join();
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
            eprintln!("real_time: the run wrote no summary.json");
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
        "real_time: paper's plan, real-time pacing, {:.1} s simulated, end {}",
        summary["sim_time_s"].as_f64().unwrap_or(f64::NAN),
        summary["end"]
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
