//! `softcut run PLAN --cell CELL`: the cut on a cell reached over the real protocols (two KUKA
//! LWR 4 over FRI, an ATI Net F/T, a camera), or on `softcut sim-cell` behind the same sockets.

use std::io::{BufRead, IsTerminal, Read, Write};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use super::{exit, Format};
use crate::runner::real::{run_on_cell, CellRun, NoCamera};
use crate::runner::{camera::VisionFeed, RunOptions};

const RUN_ABOUT: &str = "\
Cut on a cell over the real protocols (KUKA FRI, ATI Net F/T, a camera), or on `softcut
sim-cell` behind the same sockets.

Before anything moves: the plan is validated and checked kinematically (exit 1 if either
fails), the cell-connection file is checked, and the arms move only after --confirm or `yes`
typed on a terminal. Then: connect (both KRCs in command mode at quality PERFECT, the sensor
streaming), a slow joint move of the cutter to the plan's start (refused if the blade's path
comes near the block), the puller to its grasp, the operator's confirmation that it holds the
block (implied by --confirm), the cut with the supervisor active.

On Ctrl-C, SIGTERM or a fault the blade is lifted out along the edge and the puller held;
a lost link to a KRC is an emergency stop (the KRC holds its arm). Exit codes: 0 separated
(on a real cell: every passage ran and the controller judged the cut done), 1 invalid or
infeasible (nothing moved), 2 usage / unreadable file / cell unreachable (nothing moved),
3 stopped, 4 all passages ran without separating.";

const RUN_EXAMPLES: &str = "\
  softcut sim-cell calibrations/sim-cell.yaml --pacing lock-step &
  softcut run tasks/foam-block.yaml --cell calibrations/sim-cell.yaml --confirm
  softcut run tasks/foam-block.yaml --cell calibrations/lab.yaml --no-vision --no-pull
  softcut run cut.lock --cell calibrations/lab.yaml     exactly what `softcut plan --out cut.lock` locked";

#[derive(Debug, clap::Args)]
#[command(
    long_about = RUN_ABOUT,
    after_help = super::help::after_help(RUN_EXAMPLES)
)]
pub struct RunArgs {
    /// Cut-plan file, or a plan lock written by `softcut plan PLAN --out LOCK`: exactly the
    /// reviewed plan and calibrations run, or nothing moves (exit 1 naming each changed file).
    pub plan: PathBuf,
    /// Cell-connection file: where the KRCs, the Net F/T and the camera are reached
    /// (e.g. calibrations/lab.yaml, calibrations/sim-cell.yaml).
    #[arg(long, value_name = "CELL")]
    pub cell: PathBuf,
    /// Move the arms without asking, and take the grasp as confirmed (scripted runs).
    #[arg(long)]
    pub confirm: bool,
    /// Output directory for run.mcap and summary.json [default: runs/<plan name>-<timestamp>].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Record into --out even if it holds a previous run.
    #[arg(long)]
    pub force: bool,
    /// Switch the force controller off (commissioning).
    #[arg(long)]
    pub no_force: bool,
    /// Switch the vision controller off (commissioning; no camera needed).
    #[arg(long)]
    pub no_vision: bool,
    /// Switch the pulling robot's wrench off (commissioning).
    #[arg(long)]
    pub no_pull: bool,
    /// Summary format on stdout.
    #[arg(long, value_enum, default_value_t = Format::Text)]
    pub format: Format,
    /// Serve the run live over the Foxglove WebSocket protocol while it records (Foxglove:
    /// Open connection > Foxglove WebSocket > ws://ADDR). ADDR is host:port, default
    /// 127.0.0.1:8765; port 0 picks a free one. The address is printed on stderr.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = super::DEFAULT_LIVE_ADDR)]
    pub live: Option<String>,
}

/// Asks on the terminal; true only for `yes`.
fn ask(question: &str) -> bool {
    eprint!("{question} ");
    let _ = std::io::stderr().flush();
    let mut line = String::new();
    let stdin = std::io::stdin();
    let mut lock = stdin.lock();
    // Bounded: a line of at most 64 bytes is read.
    let mut limited = Read::take(&mut lock, 64);
    if limited.read_line(&mut line).is_err() {
        return false;
    }
    line.trim() == "yes"
}

pub fn run(args: &RunArgs) -> u8 {
    let input = match super::load_plan_or_lock(&args.plan) {
        Ok(i) => i,
        Err(code) => return code,
    };
    let plan = input.loaded.plan;
    let plan_path = input.plan_path;
    let mut sources = input.loaded.files;
    sources.extend(input.lock_file);
    match crate::feasibility::check(&plan) {
        Ok(c) if c.feasible => {}
        Ok(c) => {
            eprintln!(
                "error: {}: the plan is infeasible ({} problem(s); `softcut plan {}` lists them): nothing moved",
                plan_path.display(),
                c.problems.len(),
                plan_path.display()
            );
            return exit::INVALID;
        }
        Err(e) => {
            eprintln!("error: {}: {e}", plan_path.display());
            return exit::INVALID;
        }
    }
    let (conn, conn_file) = match super::load_connection(&args.cell) {
        Ok(c) => c,
        Err(code) => return code,
    };
    sources.push(conn_file);
    let interactive = std::io::stdin().is_terminal() && std::io::stderr().is_terminal();
    if !args.confirm {
        if !interactive {
            eprintln!(
                "error: refusing to move the arms of {} without --confirm (or `yes` typed on a terminal): nothing moved",
                args.cell.display()
            );
            return exit::USAGE;
        }
        if !ask(&format!(
            "softcut will move the arms of {} for {}. Type `yes` to go on:",
            args.cell.display(),
            args.plan.display()
        )) {
            eprintln!("not confirmed: nothing moved");
            return exit::USAGE;
        }
    }
    let mut eyes: Box<dyn VisionFeed> = if args.no_vision {
        Box::new(NoCamera)
    } else {
        match camera_feed(&plan, &conn) {
            Ok(f) => f,
            Err(e) => {
                eprintln!(
                    "error: the camera: {e} (for a run without it: --no-vision): nothing moved"
                );
                return exit::USAGE;
            }
        }
    };
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        let _ = ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst));
    }
    // Before the run directory: a bad --live leaves nothing behind.
    let live = match super::open_live(args.live.as_deref()) {
        Ok(l) => l,
        Err(code) => return code,
    };
    let command_line: Vec<String> = std::env::args().collect();
    let dir = match super::open_run_dir(
        args.out.as_deref(),
        &plan_path,
        &plan.name,
        args.force,
        &command_line,
    ) {
        Ok(d) => d,
        Err(code) => return code,
    };
    let out = dir.path().to_path_buf();
    let opts = RunOptions {
        seed: 0,
        force: !args.no_force,
        vision: !args.no_vision,
        pull: !args.no_pull,
        mismatch: false,
        faults: Vec::new(),
        out_dir: out.clone(),
        command_line,
        sources,
        lock: input.lock,
        vision_model: Default::default(),
        record: true,
        live: live.clone(),
    };
    let grasp = Arc::new(AtomicBool::new(args.confirm));
    let reader_started = AtomicBool::new(false);
    let mut say = |line: &str| {
        eprintln!("softcut run: {line}");
        // The grasp is confirmed on the terminal only once the arms are there.
        if line.starts_with("the arms are at the start")
            && !reader_started.swap(true, Ordering::SeqCst)
        {
            let grasp = grasp.clone();
            std::thread::spawn(move || {
                if ask("type `yes` once the puller holds the block:") {
                    grasp.store(true, Ordering::SeqCst);
                }
            });
        }
    };
    let mut reporter = super::progress::Reporter::stderr();
    let mut progress = |p: &crate::runner::Progress| reporter.update(p);
    let result = run_on_cell(
        &plan,
        &plan_path,
        CellRun {
            opts: &opts,
            connection: &conn,
            grasp_confirmed: &grasp,
            say: &mut say,
        },
        eyes.as_mut(),
        &stop,
        &mut progress,
    );
    reporter.finish();
    let code = super::finish_run(result, &dir, &out, args.format);
    super::close_live(live);
    code
}

/// The camera the run watches: the connection file's `camera`, else the camera calibration's.
fn camera_feed(
    plan: &crate::plan::model::Plan,
    conn: &crate::plan::connection::Connection,
) -> Result<Box<dyn VisionFeed>, String> {
    use crate::hw::camera::{open_plan_feed, FeedOptions};
    let options = FeedOptions {
        connect_timeout: std::time::Duration::from_secs_f64(conn.connect_timeout_s),
    };
    let feed = open_plan_feed(plan, conn.camera.as_ref(), options).map_err(|e| e.to_string())?;
    Ok(feed)
}
