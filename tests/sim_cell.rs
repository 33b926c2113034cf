//! `softcut run` against `softcut sim-cell` over real UDP on loopback, the way a user rehearses a
//! cut on the real cell: two processes, the FRI and Net F/T datagrams between them, the run's
//! summary.json and the simulator's truth.json read back.
//!
//! Times of the faults are the simulator's clock, which starts when sim-cell starts: the client
//! connects within about 1 s and the start move takes about 2.8 s, so the cut starts near 3.6 s
//! (the paper's plan: the blade enters the block about 1 s later, cuts at full depth from about
//! 8 s, the first passage ends near 18 s).

mod common;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::sync::atomic::{AtomicU16, Ordering};
use std::time::{Duration, Instant};

use common::{f, root, softcut};
use serde_json::Value;

const PLAN: &str = "tasks/foam-block.yaml";
/// Top of the block in O (m).
const H: f64 = 0.1;

static NEXT: AtomicU16 = AtomicU16::new(0);

/// One rehearsal at a time: each is two processes that keep a core busy (lock-step), and on
/// this 2-core machine several at once only make each slower than its links' timeouts.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Seven loopback ports for one rehearsal (five UDP, the camera's TCP), below the ephemeral
/// range, distinct per test process and per rehearsal.
fn ports() -> [u16; 7] {
    let k = NEXT.fetch_add(1, Ordering::SeqCst);
    let base = 20000 + (std::process::id() % 150) as u16 * 77 + k * 7;
    std::array::from_fn(|i| base + i as u16)
}

/// A connection file for a rehearsal in `dir`.
fn connection(dir: &Path, fri_timeout_ms: u32) -> PathBuf {
    let [c, p, n, s, k, kp, cam] = ports();
    let file = dir.join("cell.yaml");
    let world = root().join(PLAN);
    let text = format!(
        "# yaml-language-server: $schema=../schema/connection.schema.json
version: 1
cutter_fri: {{ listen: \"127.0.0.1:{c}\", krc: \"127.0.0.1:{k}\" }}
puller_fri: {{ listen: \"127.0.0.1:{p}\", krc: \"127.0.0.1:{kp}\" }}
netft: {{ listen: \"127.0.0.1:{n}\", sensor: \"127.0.0.1:{s}\" }}
camera: \"softcut-sim://127.0.0.1:{cam}\"
timeouts: {{ fri: \"{fri_timeout_ms} ms\", netft: \"1000 ms\", connect: \"20 s\" }}
simulated: {{ world: \"{}\", seed: 1 }}
",
        world.display()
    );
    std::fs::create_dir_all(dir).expect("dir");
    std::fs::write(&file, text).expect("write connection");
    file
}

struct Rehearsal {
    code: i32,
    summary: Value,
    stderr: String,
    sim_code: i32,
    sim_stderr: String,
    truth: Value,
}

fn wait_child(mut child: Child, limit: Duration) -> (i32, String) {
    let t0 = Instant::now();
    loop {
        match child.try_wait() {
            Ok(Some(_)) => break,
            Ok(None) if t0.elapsed() < limit => std::thread::sleep(Duration::from_millis(50)),
            _ => {
                let _ = child.kill();
                break;
            }
        }
    }
    let out = child.wait_with_output().expect("child output");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// sim-cell (lock-step) with `sim_args`, then `softcut run PLAN --cell ... --confirm` with
/// `run_args`; `interrupt_at` sends SIGINT to the run once its stderr shows that line.
fn rehearse(
    name: &str,
    sim_args: &[&str],
    run_args: &[&str],
    interrupt_at: Option<&str>,
) -> Rehearsal {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = std::env::temp_dir().join(format!("softcut-simcell-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let cell = connection(&dir, 1000);
    let sim = softcut()
        .arg("sim-cell")
        .arg(&cell)
        .args(["--pacing", "lock-step", "--wait", "300", "--out"])
        .arg(dir.join("sim"))
        .args(sim_args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn sim-cell");
    let mut run = softcut()
        .arg("run")
        .arg(root().join(PLAN))
        .arg("--cell")
        .arg(&cell)
        .arg("--confirm")
        .arg("--out")
        .arg(dir.join("run"))
        .args(run_args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn run");
    let stderr = run.stderr.take().expect("stderr");
    let pid = run.id();
    let marker = interrupt_at.map(str::to_string);
    let reader = std::thread::spawn(move || {
        let mut all = String::new();
        let mut sent = false;
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if let Some(m) = &marker {
                if !sent && line.contains(m.as_str()) {
                    sent = true;
                    let _ = std::process::Command::new("kill")
                        .args(["-INT", &pid.to_string()])
                        .status();
                }
            }
            all.push_str(&line);
            all.push('\n');
        }
        all
    });
    let (code, _) = wait_child(run, Duration::from_secs(600));
    let stderr = reader.join().unwrap_or_default();
    let (sim_code, sim_stderr) = wait_child(sim, Duration::from_secs(60));
    let summary = std::fs::read_to_string(dir.join("run/summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(Value::Null);
    let truth = std::fs::read_to_string(dir.join("sim/truth.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or_else(|| {
            panic!("{name}: no truth.json; sim-cell stderr:\n{sim_stderr}\nrun stderr:\n{stderr}")
        });
    Rehearsal {
        code,
        summary,
        stderr,
        sim_code,
        sim_stderr,
        truth,
    }
}

impl Rehearsal {
    fn describe(&self) -> String {
        format!(
            "run exit {}\nrun stderr:\n{}\nsim-cell exit {}, stderr:\n{}\nsummary: {}\ntruth: {}",
            self.code, self.stderr, self.sim_code, self.sim_stderr, self.summary, self.truth
        )
    }
}

/// The whole cut over the protocols, with the camera stream, and the short protocol glitches a
/// real link has along the way: a datagram lost, one duplicated, two reordered, one answer
/// ignored, a second apart. Each is one missed answer in the KRC's window of ten (quality OK: it
/// stays in command mode), counted, and the cut goes on to its end as the dry run's does. (Three
/// misses within ten cycles are quality BAD: the KRC falls back to monitor mode, an emergency;
/// see the lost-link test.)
#[test]
fn the_papers_cut_over_fri_and_rdt_with_glitches_matches_the_dry_run() {
    let dry = common::dry_run("simcell-reference", PLAN, &["--seed", "1"]);
    assert_eq!(dry.code, 0, "{}", dry.stderr);
    let r = rehearse(
        "full",
        &[
            "--fault",
            "fri-lost@10s:1",
            "--fault",
            "fri-duplicate@11s",
            "--fault",
            "fri-reorder@12s",
            "--fault",
            "fri-quality@13s:1",
        ],
        &[],
        None,
    );
    let d = r.describe();
    assert_eq!(r.code, 0, "{d}");
    assert_eq!(r.sim_code, 0, "{d}");
    let s = &r.summary;
    let t = &r.truth;
    assert_eq!(s["separated"], true, "{d}");
    assert_eq!(s["end"], "completed", "{d}");
    assert_eq!(t["separated"], true, "the material says so too: {d}");
    assert_eq!(t["client_came"], true, "{d}");
    // The same passages and the deviation within noise of the dry run's (same world seed).
    assert_eq!(s["passages"], dry.summary["passages"], "{d}");
    let dev = f(t, "cut_deviation_rms_mm");
    let dev_dry = f(&dry.summary, "cut_deviation_rms_mm");
    assert!(
        (dev - dev_dry).abs() <= 0.3,
        "deviation {dev} mm over FRI vs {dev_dry} mm dry: {d}"
    );
    assert_eq!(f(s, "limit_violations"), 0.0, "{d}");
    assert_eq!(f(t, "global_deformation_events"), 0.0, "{d}");
    // The blade ended out of the material, by the client's account and by the material's.
    assert_eq!(s["blade_in_material_at_end"], false, "{d}");
    assert_eq!(t["blade_in_material_at_end"], false, "{d}");
    assert!(f(t, "final_tool_z_m") > H, "{d}");
    // Lock-step: every measurement answered but the glitches', the statistics in the summary.
    let c = &s["cell"];
    assert!(f(c, "cutter_sequence_gaps") >= 2.0, "lost + reordered: {d}");
    assert!(f(c, "stale_datagrams") >= 2.0, "duplicate + reordered: {d}");
    assert!(f(c, "missed_cycles") <= 4.0, "the glitches' only: {d}");
    assert!(f(&c["answer_latency_us"], "n") > 100_000.0, "{d}");
    assert!(f(&c["answer_latency_us"], "p50") > 0.0, "{d}");
    assert!(f(c, "start_move_rad") > 0.1, "the cutter was parked: {d}");
    let served = &t["served"];
    assert!(f(served, "cutter_commands_applied") > 100_000.0, "{d}");
    assert_eq!(f(served, "cutter_interpolation_errors"), 0.0, "{d}");
    assert_eq!(f(served, "puller_interpolation_errors"), 0.0, "{d}");
    // The camera: rendered frames over the stream, detected by the run, at the camera's rate
    // (30 Hz over a cut of more than 100 s).
    assert!(f(served, "camera_frames") > 3000.0, "{d}");
}

/// The force sensor's stream stops mid-cut: the arms are still commanded, the supervisor sees
/// the stale wrench, the blade is lifted out, the run ends withdrawn.
#[test]
fn a_force_sensor_that_stops_streaming_mid_cut_withdraws_the_blade() {
    let r = rehearse(
        "netft-stop",
        &["--fault", "netft-stop@12s"],
        &["--no-vision"],
        None,
    );
    let d = r.describe();
    assert_eq!(r.code, 3, "{d}");
    assert_eq!(r.summary["end"], "withdrawn", "{d}");
    // The supervisor judged the wrench stale (5 ms of cell time) long before the link's own
    // timeout (1 s of wall time) would have.
    let why = r.summary["stop_reason"].as_str().unwrap_or_default();
    assert!(why.contains("StaleWrench"), "{d}");
    assert_eq!(r.summary["blade_in_material_at_end"], false, "{d}");
    assert_eq!(r.truth["blade_in_material_at_end"], false, "{d}");
    assert!(f(&r.truth, "final_tool_z_m") > H, "{d}");
}

/// A blow on the blade (the dry run's force spike, sent in the RDT records) mid-cut that stays:
/// as in the dry run, the blade retracts, the force still there while it rises is a snag, the
/// retract holds and the run ends in an emergency stop. The client's account of where the blade
/// ended agrees with the material's.
#[test]
fn a_force_spike_in_the_rdt_records_is_handled_as_in_the_dry_run() {
    let r = rehearse(
        "spike",
        &["--fault", "force-spike@12s:40N"],
        &["--no-vision"],
        None,
    );
    let d = r.describe();
    assert_eq!(r.code, 3, "{d}");
    assert_eq!(r.summary["end"], "emergency", "{d}");
    let why = r.summary["stop_reason"].as_str().unwrap_or_default();
    assert!(
        why.contains("ForceLimit") && why.contains("while retracting"),
        "{d}"
    );
    assert_eq!(
        r.summary["blade_in_material_at_end"], r.truth["blade_in_material_at_end"],
        "{d}"
    );
    let (z_client, z_truth) = (
        f(&r.summary, "final_tool_z_m"),
        f(&r.truth, "final_tool_z_m"),
    );
    assert!(
        (z_client - z_truth).abs() < 0.005,
        "the client's and the material's blade height within the mismatch: {d}"
    );
}

/// Ctrl-C on `softcut run` during the cut: the blade is lifted out, then the run ends.
#[test]
fn ctrl_c_during_the_cut_lifts_the_blade_out() {
    let r = rehearse("ctrl-c", &[], &["--no-vision"], Some("passage 1 of"));
    let d = r.describe();
    assert_eq!(r.code, 3, "{d}");
    assert_eq!(r.summary["end"], "withdrawn", "{d}");
    assert!(
        r.summary["stop_reason"]
            .as_str()
            .is_some_and(|s| s.contains("operator stop")),
        "{d}"
    );
    assert_eq!(r.truth["blade_in_material_at_end"], false, "{d}");
}

/// The link to the cutter's KRC is lost for 2 s mid-cut: the KRC falls back to monitor mode
/// (quality BAD after two missed answers) and the client's link times out (1 s of the file):
/// nothing can be commanded, an emergency stop, the KRC holds the arm where it is (the blade stays
/// in the block: the truth says so), and the reason names the link.
#[test]
fn a_lost_fri_link_is_an_emergency_and_says_which() {
    let r = rehearse(
        "lost",
        &["--fault", "fri-lost@12s:2000"],
        &["--no-vision"],
        None,
    );
    let d = r.describe();
    assert_eq!(r.code, 3, "{d}");
    assert_eq!(r.summary["end"], "emergency", "{d}");
    let why = r.summary["stop_reason"].as_str().unwrap_or_default();
    assert!(why.contains("cutter FRI"), "{d}");
    assert_eq!(r.truth["blade_in_material_at_end"], true, "{d}");
}

/// The KRC falls back to monitor mode mid-cut (friStop, its own supervision).
#[test]
fn a_krc_back_in_monitor_mode_is_an_emergency() {
    let r = rehearse(
        "monitor",
        &["--fault", "krc-monitor@12s"],
        &["--no-vision"],
        None,
    );
    let d = r.describe();
    assert_eq!(r.code, 3, "{d}");
    assert_eq!(r.summary["end"], "emergency", "{d}");
    let why = r.summary["stop_reason"].as_str().unwrap_or_default();
    assert!(why.contains("cutter FRI") && why.contains("Monitor"), "{d}");
}

#[test]
fn run_refuses_to_move_without_confirm_and_on_bad_input() {
    let dir = std::env::temp_dir().join(format!("softcut-simcell-{}-refuse", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let cell = connection(&dir, 1000);
    // Without --confirm and no terminal: exit 2 before any socket is opened.
    let out = softcut()
        .arg("run")
        .arg(root().join(PLAN))
        .arg("--cell")
        .arg(&cell)
        .stdin(Stdio::null())
        .output()
        .expect("run");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("without --confirm") && err.contains("nothing moved"),
        "{err}"
    );
    // A broken connection file: located diagnostics, exit 1.
    let bad = dir.join("bad.yaml");
    std::fs::write(
        &bad,
        "# yaml-language-server: $schema=../schema/connection.schema.json\nversion: 1\ncutter_fri: { listen: \"127.0.0.1:1\" }\npuller_fri: { listen: \"127.0.0.1:1\" }\nnetft: { listen: \"nowhere\" }\ntimeouts: { fri: \"0.5 ms\" }\n",
    )
    .expect("write");
    let out = softcut()
        .arg("run")
        .arg(root().join(PLAN))
        .arg("--cell")
        .arg(&bad)
        .arg("--confirm")
        .output()
        .expect("run");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("bad.yaml:6:") && err.contains("timeouts.fri"),
        "{err}"
    );
    assert!(
        err.contains("bad.yaml:5:") && err.contains("netft.listen"),
        "{err}"
    );
    assert!(
        err.contains("puller_fri.listen") && err.contains("own port"),
        "{err}"
    );
    // Nobody there: the connection times out, exit 2, nothing moved.
    let lonely = connection(&dir.join("lonely"), 1000);
    let text = std::fs::read_to_string(&lonely)
        .expect("read")
        .replace("connect: \"20 s\"", "connect: \"0.5 s\"");
    std::fs::write(&lonely, text).expect("write");
    let out = softcut()
        .arg("run")
        .arg(root().join(PLAN))
        .arg("--cell")
        .arg(&lonely)
        .arg("--confirm")
        .arg("--no-vision")
        .arg("--out")
        .arg(dir.join("lonely-run"))
        .output()
        .expect("run");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("cannot connect to the cell") && err.contains("cutter FRI"),
        "{err}"
    );
}

#[test]
fn sim_cell_without_a_client_gives_up_and_says_so() {
    let dir = std::env::temp_dir().join(format!("softcut-simcell-{}-alone", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let cell = connection(&dir, 1000);
    let out = softcut()
        .arg("sim-cell")
        .arg(&cell)
        .args(["--wait", "0.5", "--out"])
        .arg(dir.join("sim"))
        .output()
        .expect("sim-cell");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    let truth: Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("sim/truth.json")).expect("truth.json"),
    )
    .expect("json");
    assert_eq!(truth["client_came"], false);
    assert_eq!(truth["separated"], false);
    // The dry run's operator stop is the client's, not the simulator's.
    let out = softcut()
        .arg("sim-cell")
        .arg(&cell)
        .args(["--fault", "stop@3s"])
        .output()
        .expect("sim-cell");
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("operator"));
}
