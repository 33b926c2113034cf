//! `softcut dry-run PLAN`: the whole cut on the simulated cell.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use super::{exit, Format};
use crate::runner::{self, RunOptions};

#[derive(Debug, clap::Args)]
#[command(after_help = super::help::after_help(super::help::DRY_RUN_EXAMPLES))]
pub struct DryRunArgs {
    /// Cut-plan file, or a plan lock written by `softcut plan PLAN --out LOCK` (refused, exit 1,
    /// if the plan or a calibration file changed since).
    pub plan: PathBuf,
    /// Output directory for run.mcap and summary.json [default: <project>/runs/<plan
    /// name>-<timestamp>, with -2, -3 ... when taken; the project is the nearest directory
    /// above the plan holding tasks/ and calibrations/, or $SOFTCUT_PROJECT, else the working
    /// directory]. Locked while the run lasts.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Record into --out even if it holds a previous run: delete its run.mcap, summary.json and
    /// report/ first (nothing else in the directory is touched).
    #[arg(long)]
    pub force: bool,
    /// Seed of every random draw of the simulation (noise, texture): same seed, same run.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Switch the force controller off (no slicing motion, eq. 16).
    #[arg(long)]
    pub no_force: bool,
    /// Switch the vision controller off (follow the off-line curve only, eqs. 17-19).
    #[arg(long)]
    pub no_vision: bool,
    /// Switch the pulling robot's wrench off (eqs. 7-8).
    #[arg(long)]
    pub no_pull: bool,
    /// Simulate the ideal cell, exactly as calibrated (by default the simulated cell differs from
    /// the calibration files within stated tolerances, drawn from --seed; see summary.json's
    /// model_mismatch).
    #[arg(long)]
    pub no_mismatch: bool,
    /// How the camera is simulated: `images` renders every frame and detects the dots with the
    /// OpenCV pipeline a real camera's frames go through; `projected` projects the dots through
    /// the simulated camera with the detector's measured noise and latency (no image is made:
    /// several times faster, used by `softcut tune`, agreeing with `images` within the bounds
    /// README states).
    #[arg(long, value_enum, default_value_t = VisionModelArg::Images)]
    pub vision_model: VisionModelArg,
    /// Serve the run live over the Foxglove WebSocket protocol while it records (Foxglove:
    /// Open connection > Foxglove WebSocket > ws://ADDR). ADDR is host:port, default
    /// 127.0.0.1:8765; port 0 picks a free one. The address is printed on stderr.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = super::DEFAULT_LIVE_ADDR)]
    pub live: Option<String>,
    /// Inject a fault, e.g. `wrench-dropout@5s`, `force-spike@8s:80N`, `camera-dropout@3s`,
    /// `joint-freeze@4s`, `stop@10s` (operator stop). Repeatable.
    #[arg(long = "fault", value_name = "SPEC")]
    pub faults: Vec<String>,
    /// `text`: a one-screen summary on stdout; `json`: summary.json on stdout, nothing else
    /// there. Progress and diagnostics go to stderr either way.
    #[arg(long, value_enum, default_value_t = Format::Text)]
    pub format: Format,
}

/// `--vision-model` on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum VisionModelArg {
    Images,
    Projected,
}

impl From<VisionModelArg> for runner::VisionModel {
    fn from(v: VisionModelArg) -> Self {
        match v {
            VisionModelArg::Images => runner::VisionModel::Images,
            VisionModelArg::Projected => runner::VisionModel::Projected,
        }
    }
}

pub fn run(args: &DryRunArgs) -> u8 {
    let input = match super::load_plan_or_lock(&args.plan) {
        Ok(i) => i,
        Err(code) => return code,
    };
    let plan = input.loaded.plan;
    let plan_path = input.plan_path;
    let mut sources = input.loaded.files;
    sources.extend(input.lock_file);
    let faults = match args
        .faults
        .iter()
        .map(|s| runner::FaultSpec::parse(s))
        .collect::<Result<Vec<_>, _>>()
    {
        Ok(f) => f,
        Err(e) => {
            eprintln!("error: --fault: {e}");
            return exit::USAGE;
        }
    };
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        // Ctrl-C and SIGTERM ask the loop to stop; the loop stops the arms, finishes the recording
        // and exits 3. A second signal while stopping is ignored: the recording must stay readable.
        // Installed before the directory is locked, so a signal never leaves the lock behind.
        let _ = ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst));
    }
    // Before the run directory: a bad --live leaves nothing behind.
    let live = match super::open_live(args.live.as_deref()) {
        Ok(l) => l,
        Err(code) => return code,
    };
    let command_line: Vec<String> = std::env::args().collect();
    // Held until this function returns: the lock goes only after summary.json is written.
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
        seed: args.seed,
        force: !args.no_force,
        vision: !args.no_vision,
        pull: !args.no_pull,
        mismatch: !args.no_mismatch,
        faults,
        out_dir: out.clone(),
        command_line,
        sources,
        lock: input.lock,
        vision_model: args.vision_model.into(),
        record: true,
        live: live.clone(),
    };
    let mut progress = super::progress::Reporter::stderr();
    let result = runner::dry_run(&plan, &plan_path, &opts, &stop, &mut |p| progress.update(p));
    progress.finish();
    let code = super::finish_run(result, &dir, &out, args.format);
    super::close_live(live);
    code
}
