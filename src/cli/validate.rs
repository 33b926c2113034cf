//! `softcut validate PLAN...`: every problem of every plan (and of the calibrations it
//! references) in one run. Exit 0 all valid, 1 any error, 2 a file that cannot be read.
//!
//! As every command: the result on stdout (one line per file given: `FILE: ok` or `FILE:
//! invalid (...)`; or the JSON document), the diagnostics and the count on stderr.
use std::path::PathBuf;

use super::Format;
use crate::plan;

#[derive(Debug, clap::Args)]
#[command(after_help = super::help::after_help(super::help::VALIDATE_EXAMPLES))]
pub struct ValidateArgs {
    /// Cut-plan files (tasks/*.yaml), or calibration files (recognised by their modeline); `-`
    /// reads one from standard input (reported as `<stdin>`, its calibration paths relative to
    /// the working directory).
    #[arg(required = true)]
    pub plans: Vec<PathBuf>,
    /// `text`: diagnostics on stderr, one verdict line per file on stdout; `json`: one JSON
    /// document on stdout (`valid`, `error_count`, `warning_count`, `diagnostics`).
    #[arg(long, value_enum, default_value_t = Format::Text)]
    pub format: Format,
}

pub fn run(args: &ValidateArgs) -> u8 {
    let plans: Vec<PathBuf> = args
        .plans
        .iter()
        .map(|p| {
            if p.as_os_str() == "-" {
                PathBuf::from(plan::STDIN_NAME)
            } else {
                p.clone()
            }
        })
        .collect();
    if plans
        .iter()
        .filter(|p| p.as_os_str() == plan::STDIN_NAME)
        .count()
        > 1
    {
        eprintln!("error: `-` (standard input) may be given once");
        return super::exit::USAGE;
    }
    // One report per file given, for its verdict line; together the whole report.
    let reports: Vec<plan::ValidationReport> = plans
        .iter()
        .map(|p| plan::validate_paths(std::slice::from_ref(p)))
        .collect();
    let mut report = plan::ValidationReport::default();
    for r in &reports {
        report.diagnostics.extend(r.diagnostics.iter().cloned());
        report.unreadable.extend(r.unreadable.iter().cloned());
    }
    match args.format {
        Format::Json => {
            let text =
                serde_json::to_string_pretty(&report.to_json()).unwrap_or_else(|_| "{}".into());
            println!("{text}");
        }
        Format::Text => {
            eprint!("{}", report.render_text());
            for (p, r) in plans.iter().zip(&reports) {
                let verdict = if !r.unreadable.is_empty() {
                    "cannot be read".to_string()
                } else if r.valid() {
                    if r.warning_count() > 0 {
                        format!("ok ({} warning(s))", r.warning_count())
                    } else {
                        "ok".to_string()
                    }
                } else {
                    format!(
                        "invalid ({} error(s), {} warning(s))",
                        r.error_count(),
                        r.warning_count()
                    )
                };
                println!("{}: {verdict}", p.display());
            }
            eprintln!(
                "{} file(s): {} error(s), {} warning(s)",
                plans.len(),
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
