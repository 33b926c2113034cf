//! Help that teaches: the text after each subcommand's `--help` (examples, then the exit codes
//! and the environment variables every command shares), shell completions and the man page.
//!
//! A new subcommand gets the same with `#[command(after_help = help::after_help(EXAMPLES))]`.

use std::io::Write as _;

use super::exit;

/// The exit codes of every command (../shared/notes/cli-contract.md), as help prints them.
pub const EXIT_CODES: &str = "\
Exit codes (every command):
  0  did what was asked (valid / feasible / separated / fast enough)
  1  the input is invalid or the plan infeasible: nothing moved
  2  usage error, or a file that cannot be read or written
  3  a run was stopped before its end (supervisor, Ctrl-C, SIGTERM): the reason is printed and recorded
  4  a run finished all its passages without completing the separation
  5  bench: this machine is too slow for the control cycle (more than 0.1 % of ticks overran it)";

/// The environment variables softcut reads.
pub const ENVIRONMENT: &str = "\
Environment:
  SOFTCUT_PROJECT      the project directory that default paths resolve in (runs/, bench's plan);
                       default: the nearest directory above holding tasks/ and calibrations/
  SOFTCUT_HEARTBEAT_S  seconds between progress lines when stderr is not a terminal (0-3600, default 10)
  SOFTCUT_TRACE=1      the same as -v (every controller event on stderr)";

/// `Examples:` with `examples`, then the exit codes and the environment.
pub fn after_help(examples: &str) -> String {
    // Each example indented by two (a `\`-continued string literal loses its first indent).
    let examples: Vec<String> = examples
        .lines()
        .map(|l| {
            if l.starts_with(' ') {
                l.to_string()
            } else {
                format!("  {l}")
            }
        })
        .collect();
    format!(
        "Examples:\n{}\n\n{EXIT_CODES}\n\n{ENVIRONMENT}",
        examples.join("\n")
    )
}

pub const TOP_EXAMPLES: &str = "\
  softcut validate tasks/foam-block.yaml        check a plan and its calibrations
  softcut plan tasks/foam-block.yaml            check the whole cut kinematically
  softcut dry-run tasks/foam-block.yaml --out runs/demo
  softcut report runs/demo/run.mcap             draw Figs. 5-7 into runs/demo/report/
  softcut completions bash > ~/.local/share/bash-completion/completions/softcut";

pub const VALIDATE_EXAMPLES: &str = "\
  softcut validate tasks/*.yaml                 every problem of every plan in one run
  softcut validate calibrations/camera.yaml     a calibration file, recognised by its modeline
  cat plan.yaml | softcut validate -            a plan from standard input
  softcut validate --format json tasks/foam-block.yaml | jq .error_count";

pub const SCHEMA_EXAMPLES: &str = "\
  softcut schema > schema/plan.schema.json
  softcut schema --kind camera > schema/camera.schema.json";

pub const PLAN_EXAMPLES: &str = "\
  softcut plan tasks/foam-block.yaml
  softcut plan tasks/foam-block.yaml --format json | jq .min_joint_margin_rad
  softcut plan tasks/foam-block.yaml --out cut.lock     lock what was reviewed (commit it)
  softcut plan cut.lock                                 is the lock still what is on disk?";

pub const DRY_RUN_EXAMPLES: &str = "\
  softcut dry-run tasks/foam-block.yaml                 into <project>/runs/foam-block-<UTC time>/
  softcut dry-run tasks/foam-block.yaml --out runs/demo --seed 1 --force
  softcut dry-run tasks/foam-block.yaml --no-force      see what the force controller buys
  softcut dry-run tasks/foam-block.yaml --fault force-spike@8s:40N --fault stop@20s
  softcut -q dry-run tasks/foam-block.yaml --format json | jq .separated
  softcut dry-run cut.lock --seed 3                     rehearse exactly the locked plan
  softcut dry-run tasks/foam-block.yaml --live          watch in Foxglove: ws://127.0.0.1:8765";

pub const TUNE_EXAMPLES: &str = "\
  softcut tune tasks/foam-block.yaml --vary pull.force[1]=4N..16N --out runs/tune
  softcut tune tasks/foam-block.yaml --vary pull.force[1]=4N..16N --vary force.k_z=\"2..10 (mm/s)/N\" --seeds 5
  softcut tune tasks/foam-block.yaml --vary pull.force[1]=4N..16N --minimise deviation --max-deviation-mm 1
  softcut tune tasks/foam-block.yaml --vary pull.force[1]=4N..16N --shard 2/4 --out runs/tune-2
  softcut tune --merge runs/tune-1 runs/tune-2 runs/tune-3 runs/tune-4 --out runs/tune
  git diff --no-index tasks/foam-block.yaml runs/tune/tuned.yaml   the tuning as a small diff";

pub const REPORT_EXAMPLES: &str = "\
  softcut report runs/demo/run.mcap                     figures into runs/demo/report/
  softcut report runs/demo/run.mcap --out /tmp/figs";

pub const BENCH_EXAMPLES: &str = "\
  softcut bench                                 the project's tasks/foam-block.yaml, 20,000 ticks
  softcut bench --plan tasks/wave-slab.yaml --ticks 100000
  softcut bench --cycle-us 250 --format json    against a 250 us cycle instead of the plan's";

pub const COMPLETIONS_EXAMPLES: &str = "\
  softcut completions bash > ~/.local/share/bash-completion/completions/softcut
  softcut completions zsh > ~/.zfunc/_softcut
  softcut completions fish > ~/.config/fish/completions/softcut.fish";

pub const URDF_EXAMPLES: &str = "\
  softcut urdf tasks/foam-block.yaml > cell.urdf
  (a dry run writes the same file beside its recording: runs/<id>/cell.urdf)
  Foxglove: 3D panel > Custom layers > URDF > File path (or URL) of cell.urdf";

pub const MAN_EXAMPLES: &str = "\
  softcut man > softcut.1 && man ./softcut.1
  softcut man --out /usr/local/share/man/man1   softcut.1 and softcut-<subcommand>.1";

#[derive(Debug, clap::Args)]
#[command(after_help = after_help(COMPLETIONS_EXAMPLES))]
pub struct CompletionsArgs {
    /// The shell to complete for.
    #[arg(value_enum)]
    pub shell: clap_complete::Shell,
}

#[derive(Debug, clap::Args)]
#[command(after_help = after_help(MAN_EXAMPLES))]
pub struct ManArgs {
    /// Write one page per command (softcut.1, softcut-validate.1, ...) into this directory
    /// instead of printing softcut.1 on stdout.
    #[arg(long, value_name = "DIR")]
    pub out: Option<std::path::PathBuf>,
}

/// `softcut completions SHELL`: the script on stdout.
pub fn completions(args: &CompletionsArgs) -> u8 {
    let mut cmd = super::command();
    let mut buf = Vec::new();
    clap_complete::generate(args.shell, &mut cmd, "softcut", &mut buf);
    write_stdout(&buf)
}

/// `softcut man`: softcut.1 on stdout, or every page into `--out`.
pub fn man(args: &ManArgs) -> u8 {
    let cmd = super::command();
    match &args.out {
        None => {
            let mut buf = Vec::new();
            if let Err(e) = clap_mangen::Man::new(cmd).render(&mut buf) {
                eprintln!("error: cannot render the man page: {e}");
                return exit::USAGE;
            }
            write_stdout(&buf)
        }
        Some(dir) => match clap_mangen::generate_to(cmd, dir) {
            Ok(()) => {
                println!("{}", dir.display());
                exit::OK
            }
            Err(e) => {
                eprintln!(
                    "error: cannot write the man pages into {}: {e}",
                    dir.display()
                );
                exit::USAGE
            }
        },
    }
}

pub(crate) fn write_stdout(bytes: &[u8]) -> u8 {
    let mut out = std::io::stdout().lock();
    match out.write_all(bytes).and_then(|()| out.flush()) {
        Ok(()) => exit::OK,
        Err(e) => {
            eprintln!("error: cannot write to stdout: {e}");
            exit::USAGE
        }
    }
}
