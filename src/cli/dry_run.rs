//! `softcut dry-run PLAN`: the whole cut on the simulated cell.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use super::{exit, Format};
use crate::runner::{self, Progress, RunOptions};

#[derive(Debug, clap::Args)]
pub struct DryRunArgs {
    /// Cut-plan file.
    pub plan: PathBuf,
    /// Output directory for run.mcap and summary.json [default: runs/<plan name>-<timestamp>,
    /// with -2, -3 ... when taken]. Locked while the run lasts.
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
    /// Inject a fault, e.g. `wrench-dropout@5s`, `force-spike@8s:80N`, `camera-dropout@3s`,
    /// `joint-freeze@4s`, `stop@10s` (operator stop). Repeatable.
    #[arg(long = "fault", value_name = "SPEC")]
    pub faults: Vec<String>,
    /// Summary format on stdout.
    #[arg(long, value_enum, default_value_t = Format::Text)]
    pub format: Format,
}

pub fn run(args: &DryRunArgs) -> u8 {
    let (plan, sources) = match super::load_plan_sources(&args.plan) {
        Ok(l) => (l.plan, l.files),
        Err(code) => return code,
    };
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
    let command_line: Vec<String> = std::env::args().collect();
    // Held until this function returns: the lock goes only after summary.json is written.
    let dir = match super::open_run_dir(args.out.as_deref(), &plan.name, args.force, &command_line)
    {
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
    };
    let mut bar = ProgressBar::new(std::io::stderr().is_terminal());
    let result = runner::dry_run(&plan, &args.plan, &opts, &stop, &mut |p| bar.update(p));
    bar.finish();
    match result {
        Ok(summary) => {
            let json = serde_json::to_string_pretty(&summary).unwrap_or_else(|_| "{}".into());
            // Written whole or not at all; a failure is reported, and the summary still printed.
            let written = dir.write_file_atomically("summary.json", json.as_bytes());
            if let Err(e) = &written {
                eprintln!("error: {e}");
            }
            match args.format {
                Format::Json => println!("{json}"),
                Format::Text => print!("{}", summary.render_text(&out)),
            }
            // A recording that failed stopped the run (exit 2: a file that cannot be written).
            if let Some(f) = &summary.recording_error {
                eprintln!("error: the recording failed, the run was stopped: {f}");
                return exit::USAGE;
            }
            if written.is_err() {
                return exit::USAGE;
            }
            exit::of_outcome(summary.outcome())
        }
        Err(e) => {
            eprintln!("error: {e}");
            exit::of_run_error(&e)
        }
    }
}

/// Progress on stderr when it is a terminal; silent otherwise.
struct ProgressBar {
    bar: Option<indicatif::ProgressBar>,
}

impl ProgressBar {
    fn new(terminal: bool) -> Self {
        let bar = terminal.then(|| {
            let b = indicatif::ProgressBar::new(1000);
            if let Ok(style) = indicatif::ProgressStyle::with_template(
                "{spinner} passage {prefix} [{bar:30}] {percent:>3}% of the curve  {msg}",
            ) {
                b.set_style(style.progress_chars("=> "));
            }
            b
        });
        ProgressBar { bar }
    }
    fn update(&mut self, p: &Progress) {
        if let Some(b) = &self.bar {
            b.set_prefix(format!("{}/{}", p.passage + 1, p.max_passages));
            b.set_position((p.cut_fraction.clamp(0.0, 1.0) * 1000.0) as u64);
            b.set_message(format!(
                "sim {:.1} s, {:.0}x real time",
                p.sim_time_s, p.realtime_factor
            ));
        }
    }
    fn finish(&mut self) {
        if let Some(b) = self.bar.take() {
            b.finish_and_clear();
        }
    }
}
