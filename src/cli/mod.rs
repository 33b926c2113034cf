//! The command line: clap definitions, dispatch and exit codes (see ../shared/notes/cli-contract.md).
//! The only code that knows the terminal.

use std::path::Path;
use std::process::ExitCode;

use clap::{Parser, Subcommand, ValueEnum};

pub mod bench;
pub mod diff;
pub mod dry_run;
pub mod help;
pub mod paths;
pub mod plan;
pub mod progress;
pub mod report;
pub mod run;
pub mod schema;
pub mod sim_cell;
pub mod tune;
pub mod urdf;
pub mod validate;

/// Exit codes of the command-line contract.
pub mod exit {
    use crate::runner::{Outcome, RunError};

    pub const OK: u8 = 0;
    pub const INVALID: u8 = 1;
    pub const USAGE: u8 = 2;
    pub const STOPPED: u8 = 3;
    pub const NOT_SEPARATED: u8 = 4;
    /// `softcut bench`: this machine is too slow for the control cycle (more than 0.1 % of the
    /// ticks overran it).
    pub const TOO_SLOW: u8 = 5;

    /// The contract's code of a run's outcome: 0 separated, 3 stopped, 4 not separated.
    pub fn of_outcome(o: Outcome) -> u8 {
        match o {
            Outcome::Separated => OK,
            Outcome::Stopped => STOPPED,
            Outcome::NotSeparated => NOT_SEPARATED,
        }
    }

    /// The contract's code of a run that could not be carried out: 1 for a plan that cannot be
    /// run (nothing moved), 2 for a file or the simulator.
    pub fn of_run_error(e: &RunError) -> u8 {
        match e {
            RunError::Infeasible(_) => INVALID,
            RunError::Record(_) | RunError::Sim(_) | RunError::Cell(_) => USAGE,
            RunError::Stopped(_) => STOPPED,
        }
    }
}

/// Output format of results on stdout.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Default)]
pub enum Format {
    #[default]
    Text,
    Json,
}

#[derive(Debug, Parser)]
#[command(
    name = "softcut",
    version = crate::build_info::LONG_VERSION,
    about = "Force/vision robotic cutting of soft materials, from reviewed cut plans",
    after_help = help::after_help(help::TOP_EXAMPLES)
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
    /// Print nothing on stderr but errors (no progress, no notes).
    #[arg(short, long, global = true)]
    pub quiet: bool,
    /// Print every controller event of a run as it happens (phase changes, vision lost and
    /// recovered, supervisor reactions); the same as SOFTCUT_TRACE=1.
    #[arg(short, long, global = true, action = clap::ArgAction::Count, conflicts_with = "quiet")]
    pub verbose: u8,
}

/// The command-line interface as clap sees it (for completions and the man page).
pub fn command() -> clap::Command {
    <Cli as clap::CommandFactory>::command()
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Check cut-plan files and the calibrations they reference.
    Validate(ValidateArgs),
    /// Print the JSON Schema (draft-07) of cut-plan files.
    Schema(SchemaArgs),
    /// Check the whole cut kinematically before anything moves, and print it.
    Plan(plan::PlanArgs),
    /// Run the whole cut on the simulated cell (closed loop, faster than real time).
    #[command(name = "dry-run")]
    DryRun(dry_run::DryRunArgs),
    /// Draw the paper's figures (Figs. 5-7) of a recorded run.
    Report(report::ReportArgs),
    /// What a plan change does: the fields changed (with units) and the consequences.
    Diff(diff::DiffArgs),
    /// Search plan parameters in dry runs (model mismatch on, several seeds) and write the tuned plan.
    Tune(tune::TuneArgs),
    /// Measure this machine against the control cycle.
    Bench(bench::BenchArgs),
    /// Cut on a cell over the real protocols (KUKA FRI, ATI Net F/T, a camera).
    Run(run::RunArgs),
    /// Serve the simulated cell behind the real protocols on loopback, for `softcut run`.
    #[command(name = "sim-cell")]
    SimCell(sim_cell::SimCellArgs),
    /// Print the cell's two arms as a URDF (from the calibrations' MDH tables), for Foxglove.
    Urdf(urdf::UrdfArgs),
    /// Print a shell completion script (bash, zsh, fish, elvish, powershell).
    Completions(help::CompletionsArgs),
    /// Print the man page (roff) of softcut and its subcommands.
    Man(help::ManArgs),
}

pub use schema::SchemaArgs;
pub use validate::ValidateArgs;

/// Parse the arguments, run the command, map the outcome to the contract's exit code.
pub fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            let code = if e.use_stderr() {
                exit::USAGE
            } else {
                exit::OK
            };
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    progress::set_verbosity(progress::verbosity_of(
        cli.quiet,
        cli.verbose,
        std::env::var_os(progress::TRACE_ENV).as_deref(),
    ));
    // OpenCV's worker pool would busy-wait on the cores of the control loop and of softcut's
    // own camera threads; a failure here only leaves OpenCV's default.
    let _ = crate::vision::single_threaded();
    // Last line of defence: softcut never exits through a panic (101). A closed stdout (`softcut
    // plan --format json | head`) ends the command quietly with exit 2 (output not written); any
    // other panic is reported as an internal error. Library code returns typed errors; this only
    // catches what slipped through.
    std::panic::set_hook(Box::new(|info| {
        let msg = panic_message(info.payload());
        if !msg.contains("Broken pipe") {
            eprintln!(
                "softcut: internal error: {msg} (at {:?}); please report it",
                info.location()
            );
        }
    }));
    let outcome = std::panic::catch_unwind(|| match &cli.command {
        Command::Validate(args) => validate::run(args),
        Command::Schema(args) => schema::run(args),
        Command::Plan(args) => plan::run(args),
        Command::DryRun(args) => dry_run::run(args),
        Command::Report(args) => report::run(args),
        Command::Diff(args) => diff::run(args),
        Command::Tune(args) => tune::run(args),
        Command::Bench(args) => bench::run(args),
        Command::Run(args) => run::run(args),
        Command::SimCell(args) => sim_cell::run(args),
        Command::Urdf(args) => urdf::run(args),
        Command::Completions(args) => help::completions(args),
        Command::Man(args) => help::man(args),
    });
    ExitCode::from(outcome.unwrap_or(exit::USAGE))
}

fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "unknown panic".to_string()
    }
}

/// Load and validate a plan for a command that needs it; diagnostics go to stderr.
/// Returns the contract's exit code on failure: 2 when the plan cannot be read, 1 when invalid.
pub(crate) fn load_plan(path: &Path) -> Result<crate::plan::model::Plan, u8> {
    load_plan_sources(path).map(|l| l.plan)
}

/// [`load_plan`] with the files as the load read them (each once, the plan first).
pub(crate) fn load_plan_sources(path: &Path) -> Result<crate::plan::Loaded, u8> {
    match crate::plan::load_with_sources(path) {
        Ok(loaded) => Ok(loaded),
        Err(failure) => {
            let report = crate::plan::ValidationReport {
                diagnostics: failure.diagnostics,
                unreadable: Vec::new(),
            };
            eprint!("{}", report.render_text());
            Err(if failure.unreadable {
                exit::USAGE
            } else {
                exit::INVALID
            })
        }
    }
}

/// What a run command was given: a plan file, or a plan lock (`softcut plan PLAN --out LOCK`)
/// whose plan and calibrations were verified against it.
pub(crate) struct PlanInput {
    pub loaded: crate::plan::Loaded,
    /// The plan file (for a lock: the locked plan, resolved from the lock's directory).
    pub plan_path: std::path::PathBuf,
    /// The lock file and its hash, when a lock was given.
    pub lock: Option<crate::runner::summary::PlanRef>,
    /// The lock's bytes, to attach to the recording.
    pub lock_file: Option<crate::plan::SourceFile>,
}

/// Whether `path` names a plan lock rather than a plan: a regular file whose first bytes are a
/// lock's JSON ([`crate::lock::looks_like_lock`]), or a `.lock` file holding JSON (a broken lock,
/// reported as one). Anything else, a YAML plan named `*.lock` or a path that is not a regular
/// file (a FIFO is never opened here), is left to the plan loader and its diagnostics.
fn is_lock_path(path: &Path) -> bool {
    use std::io::Read;
    if path == Path::new("-") || path == Path::new(crate::plan::STDIN_NAME) {
        return false;
    }
    if !std::fs::metadata(path).is_ok_and(|m| m.is_file()) {
        return false;
    }
    let mut head = Vec::new();
    match std::fs::File::open(path) {
        Ok(f) => {
            let _ = f.take(4096).read_to_end(&mut head);
        }
        Err(_) => return false,
    }
    let json = String::from_utf8_lossy(&head).trim_start().starts_with('{');
    crate::lock::looks_like_lock(&head) || (json && path.extension().is_some_and(|e| e == "lock"))
}

/// Loads the plan a run command was given. A plan lock is read, its binary checked against this
/// one, its plan loaded from the recorded path and every file the load read compared with the
/// lock: any difference refuses the run (exit 1, each changed file named, nothing moved). A lock
/// that cannot be read exits 2, a malformed one 1.
pub(crate) fn load_plan_or_lock(path: &Path) -> Result<PlanInput, u8> {
    if !is_lock_path(path) {
        let loaded = load_plan_sources(path)?;
        return Ok(PlanInput {
            loaded,
            plan_path: path.to_path_buf(),
            lock: None,
            lock_file: None,
        });
    }
    use crate::lock::{self, LockError};
    let refuse = |e: LockError| {
        eprintln!("error: {e}: nothing moved");
        match e {
            LockError::Unreadable { .. } | LockError::TooLarge { .. } => exit::USAGE,
            _ => exit::INVALID,
        }
    };
    let (locked, bytes) = lock::read(path).map_err(refuse)?;
    locked
        .check_build(path, &lock::BuildRef::current())
        .map_err(refuse)?;
    let plan_path = locked.plan_path(path);
    let loaded = match crate::plan::load_with_sources(&plan_path) {
        Ok(l) => l,
        Err(failure) => {
            let report = crate::plan::ValidationReport {
                diagnostics: failure.diagnostics,
                unreadable: Vec::new(),
            };
            eprint!("{}", report.render_text());
            let what = if failure.unreadable {
                "is locked but cannot be read (moved or deleted?)"
            } else {
                "is locked but no longer loads (a file it reads changed or is gone)"
            };
            eprintln!(
                "error: {}: the plan {} {what}: nothing moved",
                path.display(),
                plan_path.display()
            );
            // A locked file that is gone or unreadable is a changed file: refused as invalid.
            return Err(exit::INVALID);
        }
    };
    let changes = locked.changes(path, &loaded).map_err(refuse)?;
    if !changes.is_empty() {
        for c in &changes {
            eprintln!("error: {}: {c}", path.display());
        }
        eprintln!(
            "error: {}: {} file(s) differ from what was locked: nothing moved. Review the change, then lock it again with `softcut plan {} --out {}`",
            path.display(),
            changes.len(),
            plan_path.display(),
            path.display()
        );
        return Err(exit::INVALID);
    }
    // The same files and binary give the same check: only an edited lock differs here.
    let check = crate::feasibility::check(&loaded.plan).map_err(|e| {
        eprintln!("error: {}: {e}: nothing moved", plan_path.display());
        exit::INVALID
    })?;
    locked.check_matches(path, &check).map_err(refuse)?;
    progress::note(format!(
        "{}: the plan and its {} calibration file(s) are as locked",
        path.display(),
        locked.calibrations.len()
    ));
    let sha256 = crate::plan::sha256_hex(&bytes);
    Ok(PlanInput {
        loaded,
        plan_path,
        lock: Some(crate::runner::summary::PlanRef {
            file: path.display().to_string(),
            sha256: sha256.clone(),
        }),
        lock_file: Some(crate::plan::SourceFile {
            path: path.to_path_buf(),
            bytes,
            sha256,
        }),
    })
}

/// Opens the output directory of a run (`softcut dry-run`, and `softcut run` alike): `--out DIR`,
/// or a fresh `<project>/runs/<plan name>-<UTC timestamp>` (`-2`, `-3` ... when that name is
/// taken; the project of `plan`'s directory, see [`paths::runs_dir`]), locked
/// for this process until the returned [`RunDir`] is dropped. A directory holding another run is
/// refused unless `force`, which deletes that run's files first. Says on stderr what it did about a
/// stale lock or a previous run; on failure prints the error (naming the directory, and the run
/// holding it) and returns exit code 2.
///
/// [`RunDir`]: crate::record::run_dir::RunDir
pub(crate) fn open_run_dir(
    out: Option<&Path>,
    plan: &Path,
    plan_name: &str,
    force: bool,
    command_line: &[String],
) -> Result<crate::record::run_dir::RunDir, u8> {
    use crate::record::run_dir::{utc_stamp, OutDir, RunDir};
    let stem;
    let runs = paths::runs_dir(plan);
    let target = match out {
        Some(dir) => OutDir::Given(dir),
        None => {
            let secs = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs())
                .unwrap_or(0);
            // The plan's name comes from its file name: keep it to one plain path component.
            let name: String = plan_name
                .chars()
                .map(|c| {
                    if c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.') {
                        c
                    } else {
                        '_'
                    }
                })
                .collect();
            let name = name.trim_start_matches('.');
            stem = format!(
                "{}-{}",
                if name.is_empty() { "plan" } else { name },
                utc_stamp(secs)
            );
            OutDir::Fresh {
                parent: &runs,
                stem: &stem,
            }
        }
    };
    let fail = |e: crate::record::run_dir::RunDirError| {
        eprintln!("error: {e}");
        exit::USAGE
    };
    let mut dir = RunDir::lock(target, command_line).map_err(fail)?;
    if let Some(h) = dir.stale_lock() {
        eprintln!(
            "warning: removed the stale lock of a run that is no longer running ({h}) from {}",
            dir.path().display()
        );
    }
    dir.claim(force).map_err(fail)?;
    if !dir.cleared().is_empty() {
        let names: Vec<String> = dir
            .cleared()
            .iter()
            .map(|p| p.display().to_string())
            .collect();
        eprintln!(
            "note: --force: deleted the previous run's {}",
            names.join(", ")
        );
    }
    Ok(dir)
}

/// The plan's file name and content hash, as runs and plans report them (the file is read
/// again, with the loader's guards: prefer [`plan_ref_of`]).
pub(crate) fn plan_ref(path: &Path) -> crate::runner::summary::PlanRef {
    crate::runner::summary::PlanRef {
        file: path.display().to_string(),
        sha256: crate::plan::sha256_file(path).unwrap_or_default(),
    }
}

/// The plan's file name and the hash of the bytes the load validated.
pub(crate) fn plan_ref_of(
    path: &Path,
    loaded: &crate::plan::Loaded,
) -> crate::runner::summary::PlanRef {
    crate::runner::summary::PlanRef {
        file: path.display().to_string(),
        sha256: loaded
            .plan_file()
            .map(|f| f.sha256.clone())
            .unwrap_or_default(),
    }
}

/// `--live` without an address: Foxglove's default.
pub(crate) const DEFAULT_LIVE_ADDR: &str = "127.0.0.1:8765";

/// `--live ADDR`: the server bound before anything moves (exit 2 for an address that is not
/// host:port or cannot be listened on), its address printed on stderr.
pub(crate) fn open_live(
    addr: Option<&str>,
) -> Result<Option<std::sync::Arc<crate::record::live::LiveServer>>, u8> {
    use std::net::ToSocketAddrs;
    let Some(addr) = addr else {
        return Ok(None);
    };
    let resolved = addr.to_socket_addrs().ok().and_then(|mut a| a.next());
    let Some(socket) = resolved else {
        eprintln!("error: --live {addr}: not host:port (e.g. 127.0.0.1:8765); nothing moved");
        if Path::new(addr).exists() {
            eprintln!("  = help: --live takes an optional address: put the plan before it, or write --live=ADDR");
        }
        return Err(exit::USAGE);
    };
    let session = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos().to_string())
        .unwrap_or_default();
    match crate::record::live::LiveServer::bind(socket, &session) {
        Ok(server) => {
            eprintln!(
                "live: ws://{} (Foxglove: Open connection > Foxglove WebSocket)",
                server.local_addr()
            );
            Ok(Some(std::sync::Arc::new(server)))
        }
        Err(e) => {
            eprintln!("error: --live {addr}: cannot listen there: {e}; nothing moved");
            Err(exit::USAGE)
        }
    }
}

/// Ends `--live`: the clients get what is queued for them, then the connections close.
pub(crate) fn close_live(live: Option<std::sync::Arc<crate::record::live::LiveServer>>) {
    if let Some(l) = live {
        l.shutdown();
        let dropped = l.dropped();
        let served = l.clients_served();
        let mut line = format!("live: closed ({served} client(s) served");
        if dropped > 0 {
            line.push_str(&format!(", {dropped} message(s) dropped for slow clients"));
        }
        line.push(')');
        eprintln!("{line}");
    }
}

/// The end of a run on any cell, the same for `dry-run` and `run`: summary.json written whole
/// or not at all, the summary printed (text or JSON), and the outcome as the contract's exit code
/// (a recording or summary that could not be written: 2).
pub(crate) fn finish_run(
    result: Result<crate::runner::Summary, crate::runner::RunError>,
    dir: &crate::record::run_dir::RunDir,
    out: &Path,
    format: Format,
) -> u8 {
    match result {
        Ok(summary) => {
            let json = serde_json::to_string_pretty(&summary).unwrap_or_else(|_| "{}".into());
            // Written whole or not at all; a failure is reported, and the summary still printed.
            let written = dir.write_file_atomically("summary.json", json.as_bytes());
            if let Err(e) = &written {
                eprintln!("error: {e}");
            }
            match format {
                Format::Json => println!("{json}"),
                Format::Text => print!("{}", summary.render_text(out)),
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

/// Loads a cell-connection file, or prints its diagnostics and returns the exit code: 2 when it
/// cannot be read, 1 when it is invalid.
pub(crate) fn load_connection(
    path: &Path,
) -> Result<(crate::plan::connection::Connection, crate::plan::SourceFile), u8> {
    crate::plan::connection::load(path).map_err(|diagnostics| {
        let unreadable = diagnostics.iter().any(|d| d.line == 0);
        let report = crate::plan::ValidationReport {
            diagnostics,
            unreadable: Vec::new(),
        };
        eprint!("{}", report.render_text());
        if unreadable {
            exit::USAGE
        } else {
            exit::INVALID
        }
    })
}
