//! `softcut sim-cell CELL`: the simulated cell served behind the real protocols on loopback.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use super::exit;
use crate::runner::FaultSpec;
use crate::sim_cell::{self, Pacing, ProtocolFault, ServeOptions, TruthFile};

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PacingArg {
    /// One measurement per cycle on the wall clock, as a KRC sends them (for timing).
    RealTime,
    /// The next measurement as soon as the answers arrived, simulated time advancing one cycle
    /// (a whole cut over the real protocols in about the dry run's time).
    LockStep,
}

const SIM_CELL_ABOUT: &str = "\
Serve the simulated cell behind the real protocols on loopback, for `softcut run`.

Serves two simulated KUKA KRCs (FRI: monitor mode, quality, command mode, the KRC's own joint
and step limits), a simulated ATI Net F/T (RDT) and the simulator's camera stream at the
addresses of CELL, until the client leaves (it stops the force sensor's stream, or falls
silent), no client answers within --wait, or Ctrl-C. The world is CELL's `simulated.world`
plan: its block, material and calibrations as the simulator perturbs them. What only a
simulator knows (separated, deviation in the material) goes to DIR/truth.json with --out.

Faults: the dry run's (wrench-dropout, wrench-stuck, force-spike:N, camera-dropout,
puller-spike:N) on what the devices send, and the protocols': fri-lost[:N], fri-late[:MS],
fri-duplicate, fri-reorder, fri-quality[:N], krc-monitor, netft-stop (cutter's link).

Exit codes: 0 a client came and left, 1 invalid CELL or world, 2 no client or a port taken,
3 stopped (Ctrl-C, SIGTERM).";

const SIM_CELL_EXAMPLES: &str = "\
  softcut sim-cell calibrations/sim-cell.yaml --pacing lock-step --out runs/rehearsal
  softcut sim-cell calibrations/sim-cell.yaml --fault netft-stop@20s --out runs/netft";

#[derive(Debug, clap::Args)]
#[command(
    long_about = SIM_CELL_ABOUT,
    after_help = super::help::after_help(SIM_CELL_EXAMPLES)
)]
pub struct SimCellArgs {
    /// Cell-connection file with a `simulated:` section (e.g. calibrations/sim-cell.yaml).
    pub cell: PathBuf,
    /// Pacing of the simulated KRCs.
    #[arg(long, value_enum, default_value_t = PacingArg::RealTime)]
    pub pacing: PacingArg,
    /// Seed of the simulated world [default: the file's `simulated.seed`].
    #[arg(long)]
    pub seed: Option<u64>,
    /// Inject a fault, e.g. `force-spike@8s:80N`, `fri-lost@5s:20`, `netft-stop@10s`
    /// (simulated time). Repeatable.
    #[arg(long = "fault", value_name = "SPEC")]
    pub faults: Vec<String>,
    /// Directory for truth.json, written when the run ends.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Longest wait for a client (s).
    #[arg(long, default_value_t = 120.0)]
    pub wait: f64,
    /// Serve no camera stream.
    #[arg(long)]
    pub no_camera: bool,
    /// Serve the ideal cell: exactly its calibration files, no model mismatch.
    #[arg(long)]
    pub no_mismatch: bool,
}

pub fn run(args: &SimCellArgs) -> u8 {
    let (conn, _) = match super::load_connection(&args.cell) {
        Ok(c) => c,
        Err(code) => return code,
    };
    let Some(simulated) = conn.simulated.clone() else {
        eprintln!(
            "error: {}: not a simulated cell: it has no `simulated:` section (the world to simulate)",
            args.cell.display()
        );
        return exit::INVALID;
    };
    if !(args.wait.is_finite() && args.wait > 0.0 && args.wait <= 3600.0) {
        eprintln!(
            "error: --wait {}: expected a time in (0, 3600] s",
            args.wait
        );
        return exit::USAGE;
    }
    let world = match super::load_plan(&simulated.world) {
        Ok(p) => p,
        Err(code) => return code,
    };
    let mut faults = Vec::new();
    let mut protocol_faults = Vec::new();
    for spec in &args.faults {
        let kind = spec.split('@').next().unwrap_or_default();
        if kind.starts_with("fri-") || kind.starts_with("krc-") || kind.starts_with("netft-") {
            match ProtocolFault::parse(spec) {
                Ok(f) => protocol_faults.push(f),
                Err(e) => {
                    eprintln!("error: --fault: {e}");
                    return exit::USAGE;
                }
            }
        } else {
            match FaultSpec::parse(spec) {
                Ok(f) => faults.push(f),
                Err(e) => {
                    eprintln!(
                        "error: --fault: {e}; or a protocol fault: {}",
                        sim_cell::PROTOCOL_KINDS
                    );
                    return exit::USAGE;
                }
            }
        }
    }
    let opts = ServeOptions {
        pacing: match args.pacing {
            PacingArg::RealTime => Pacing::RealTime,
            PacingArg::LockStep => Pacing::LockStep,
        },
        seed: args.seed.unwrap_or(simulated.seed),
        mismatch: !args.no_mismatch,
        faults,
        protocol_faults,
        wait_client_s: args.wait,
        client_gone_s: 2.0_f64.max(conn.fri_timeout_s * 10.0),
        camera: !args.no_camera,
    };
    if let Err(e) = opts.check() {
        eprintln!("error: --fault: {e}");
        return exit::USAGE;
    }
    let camera = if args.no_camera {
        None
    } else {
        match camera_stream(&conn) {
            Ok(c) => c,
            Err(e) => {
                eprintln!("error: the camera stream: {e}");
                return exit::USAGE;
            }
        }
    };
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        let _ = ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst));
    }
    eprintln!(
        "softcut sim-cell: serving {} ({} pacing, seed {}): cutter KRC {}, puller KRC {}, Net F/T {}",
        simulated.world.display(),
        opts.pacing.as_str(),
        opts.seed,
        fmt(conn.cutter.krc),
        fmt(conn.puller.krc),
        fmt(conn.netft_sensor),
    );
    let mut log = |line: &str| eprintln!("softcut sim-cell: {line}");
    let end = match sim_cell::serve(&world, &conn, &opts, camera, &stop, &mut log) {
        Ok(e) => e,
        Err(e) => {
            eprintln!("error: {e}");
            return match e {
                sim_cell::ServeError::World(_) => exit::INVALID,
                _ => exit::USAGE,
            };
        }
    };
    let truth = TruthFile::new(&simulated.world, &opts, &end);
    let json = serde_json::to_string_pretty(&truth).unwrap_or_else(|_| "{}".into());
    if let Some(dir) = &args.out {
        if let Err(e) = write_truth(dir, &json) {
            eprintln!("error: {}: {e}", dir.display());
            return exit::USAGE;
        }
    }
    println!(
        "sim-cell ended: {}; separated: {}, deviation {:.2} mm RMS, {} cycles",
        end.why.describe(),
        truth.separated,
        truth.cut_deviation_rms_mm,
        truth.served.cycles
    );
    match end.why {
        sim_cell::EndWhy::NoClient { .. } => exit::USAGE,
        sim_cell::EndWhy::Stopped => exit::STOPPED,
        sim_cell::EndWhy::SimFailed(_) => exit::USAGE,
        _ => exit::OK,
    }
}

fn fmt(a: Option<std::net::SocketAddr>) -> String {
    a.map(|a| a.to_string()).unwrap_or_else(|| "(none)".into())
}

/// truth.json, written whole or not at all.
fn write_truth(dir: &std::path::Path, json: &str) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    let tmp = dir.join(".truth.json.tmp");
    std::fs::write(&tmp, json)?;
    std::fs::rename(&tmp, dir.join("truth.json"))
}

/// The camera stream of the connection file's `softcut-sim://` camera, listening before the
/// run connects (a run retries until its connect timeout). Another source is not served.
fn camera_stream(
    conn: &crate::plan::connection::Connection,
) -> Result<Option<Box<dyn sim_cell::FrameStream>>, String> {
    use crate::plan::model::CameraSource;
    match &conn.camera {
        None => Ok(None),
        Some(CameraSource::SimCell(addr)) => {
            let server = crate::hw::camera::SimCameraServer::bind(addr.as_str())
                .map_err(|e| format!("{e} (softcut-sim://{addr})"))?;
            Ok(Some(Box::new(server)))
        }
        Some(other) => Err(format!(
            "the connection's camera is {other}: sim-cell serves only softcut-sim://HOST:PORT (or give --no-camera)"
        )),
    }
}
