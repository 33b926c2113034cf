//! `softcut validate PLAN...`: every problem of every plan (and of the calibrations it
//! references) in one run. Exit 0 all valid, 1 any error, 2 a file that cannot be read.
use std::path::PathBuf;

use super::Format;
use crate::plan;

#[derive(Debug, clap::Args)]
pub struct ValidateArgs {
    /// Cut-plan files (tasks/*.yaml).
    #[arg(required = true)]
    pub plans: Vec<PathBuf>,
    #[arg(long, value_enum, default_value_t = Format::Text)]
    pub format: Format,
}

pub fn run(args: &ValidateArgs) -> u8 {
    let report = plan::validate_paths(&args.plans);
    match args.format {
        Format::Json => {
            let text =
                serde_json::to_string_pretty(&report.to_json()).unwrap_or_else(|_| "{}".into());
            println!("{text}");
        }
        Format::Text => {
            print!("{}", report.render_text());
            if report.valid() {
                for p in &args.plans {
                    println!("{}: ok", p.display());
                }
            }
            eprintln!(
                "{} file(s): {} error(s), {} warning(s)",
                args.plans.len(),
                report.error_count(),
                report.warning_count()
            );
        }
    }
    if !report.unreadable.is_empty() {
        super::exit::USAGE
    } else if report.valid() {
        super::exit::OK
    } else {
        super::exit::INVALID
    }
}
