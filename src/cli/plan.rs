//! `softcut plan PLAN`: the whole cut checked kinematically before anything moves.

use std::fmt::Write as _;
use std::path::PathBuf;

use serde::Serialize;

use super::{exit, Format};
use crate::feasibility::{self, Feasibility};
use crate::runner::summary::PlanRef;

#[derive(Debug, clap::Args)]
#[command(after_help = super::help::after_help(super::help::PLAN_EXAMPLES))]
pub struct PlanArgs {
    /// Cut-plan file.
    pub plan: PathBuf,
    /// `text`: a table on stdout; `json`: one JSON document on stdout (the contract's fields
    /// and the sampled joint configurations). Diagnostics go to stderr either way.
    #[arg(long, value_enum, default_value_t = Format::Text)]
    pub format: Format,
}

#[derive(Serialize)]
struct PlanOutput<'a> {
    plan: PlanRef,
    #[serde(flatten)]
    check: &'a Feasibility,
}

pub fn run(args: &PlanArgs) -> u8 {
    let loaded = match super::load_plan_sources(&args.plan) {
        Ok(l) => l,
        Err(code) => return code,
    };
    let check = match feasibility::check(&loaded.plan) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {}: {e}", args.plan.display());
            return exit::INVALID;
        }
    };
    let plan_ref = super::plan_ref_of(&args.plan, &loaded);
    match args.format {
        Format::Json => {
            let out = PlanOutput {
                plan: plan_ref,
                check: &check,
            };
            match serde_json::to_string(&out) {
                Ok(s) => println!("{s}"),
                Err(e) => {
                    eprintln!("error: cannot encode the result: {e}");
                    return exit::USAGE;
                }
            }
        }
        Format::Text => print!("{}", render_text(&args.plan, &check)),
    }
    if check.feasible {
        exit::OK
    } else {
        exit::INVALID
    }
}

fn render_text(path: &std::path::Path, c: &Feasibility) -> String {
    let mut s = String::new();
    let verdict = if c.feasible { "feasible" } else { "INFEASIBLE" };
    let _ = writeln!(s, "plan {}: {verdict}", path.display());
    let _ = writeln!(
        s,
        "  curve length          {:.1} mm",
        c.curve_length_m * 1e3
    );
    let _ = writeln!(
        s,
        "  passages              {} in the schedule (the last depth repeats, at most {})",
        c.passages.len(),
        c.max_passages
    );
    for p in &c.passages {
        let _ = writeln!(
            s,
            "    passage {:>2}          depth {:>5.1} mm, {:>5.1} s",
            p.index,
            p.depth_m * 1e3,
            p.duration_s
        );
    }
    let _ = writeln!(
        s,
        "  min joint margin      {:.3} rad ({:.1} deg)",
        c.min_joint_margin_rad,
        c.min_joint_margin_rad.to_degrees()
    );
    let _ = writeln!(
        s,
        "  max joint speed       {:.0} % of its limit",
        c.max_joint_speed_ratio * 100.0
    );
    let _ = writeln!(s, "  min manipulability    {:.4}", c.min_manipulability);
    for p in &c.problems {
        let _ = writeln!(
            s,
            "  problem: passage {} at s = {:.1} mm: {}",
            p.passage,
            p.s_m * 1e3,
            p.message
        );
    }
    s
}
