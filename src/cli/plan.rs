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
    /// Cut-plan file, or a plan lock: checked again after its files were verified against it.
    pub plan: PathBuf,
    /// `text`: a table on stdout; `json`: one JSON document on stdout (the contract's fields
    /// and the sampled joint configurations). Diagnostics go to stderr either way.
    #[arg(long, value_enum, default_value_t = Format::Text)]
    pub format: Format,
    /// Write a plan lock to this file when the plan is feasible: the SHA-256 of the plan and of
    /// every calibration file it reads, this binary's version and commit, and the check's
    /// results. `softcut dry-run LOCK` and `softcut run LOCK --cell CELL` then run exactly that,
    /// or refuse (exit 1) naming each file that changed. Not written for an infeasible plan.
    #[arg(long, value_name = "LOCK")]
    pub out: Option<PathBuf>,
}

#[derive(Serialize)]
struct PlanOutput<'a> {
    plan: PlanRef,
    /// The lock `plan LOCK` verified (extension); null for a plan given itself.
    lock: Option<PlanRef>,
    #[serde(flatten)]
    check: &'a Feasibility,
}

pub fn run(args: &PlanArgs) -> u8 {
    let input = match super::load_plan_or_lock(&args.plan) {
        Ok(i) => i,
        Err(code) => return code,
    };
    let (loaded, plan_path, lock_ref) = (input.loaded, input.plan_path, input.lock);
    let check = match feasibility::check(&loaded.plan) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {}: {e}", plan_path.display());
            return exit::INVALID;
        }
    };
    let plan_ref = super::plan_ref_of(&plan_path, &loaded);
    match args.format {
        Format::Json => {
            let out = PlanOutput {
                plan: plan_ref,
                lock: lock_ref,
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
        Format::Text => print!("{}", render_text(&plan_path, &check)),
    }
    if let Some(lock_path) = &args.out {
        return write_lock(lock_path, &plan_path, &loaded, &check);
    }
    if check.feasible {
        exit::OK
    } else {
        exit::INVALID
    }
}

/// Where a lock may be written: a new file, or a regular file that holds a lock already (it is
/// replaced); never the plan or a calibration file it reads, a symlink, a device or a directory.
fn lock_target_is_safe(
    lock_path: &std::path::Path,
    loaded: &crate::plan::Loaded,
) -> Result<(), String> {
    let Ok(meta) = std::fs::symlink_metadata(lock_path) else {
        return Ok(());
    };
    if meta.file_type().is_symlink() || !meta.is_file() {
        return Err(
            "it exists and is not a regular file (a symlink, a directory or a device): write the lock to a file of its own".into(),
        );
    }
    let target = std::fs::canonicalize(lock_path).map_err(|e| e.to_string())?;
    for f in &loaded.files {
        if std::fs::canonicalize(&f.path).is_ok_and(|p| p == target) {
            return Err(format!(
                "it is {}, which this plan reads: write the lock to a file of its own (e.g. cut.lock)",
                f.path.display()
            ));
        }
    }
    let mut head = Vec::new();
    {
        use std::io::Read;
        let f = std::fs::File::open(lock_path).map_err(|e| e.to_string())?;
        let _ = f.take(4096).read_to_end(&mut head);
    }
    if !crate::lock::looks_like_lock(&head) {
        return Err("it exists and is not a plan lock: not overwritten".into());
    }
    Ok(())
}

/// Writes the plan lock (atomically: a temporary file in the same directory, then renamed), or
/// says why not: 1 for an infeasible plan or one read from stdin, 2 for a file that cannot be
/// written.
fn write_lock(
    lock_path: &std::path::Path,
    plan_path: &std::path::Path,
    loaded: &crate::plan::Loaded,
    check: &Feasibility,
) -> u8 {
    if let Err(why) = lock_target_is_safe(lock_path, loaded) {
        eprintln!("error: {}: not written: {why}", lock_path.display());
        return exit::USAGE;
    }
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let created = crate::record::run_dir::utc_rfc3339(secs);
    let lock = match crate::lock::lock_of(loaded, check, lock_path, created) {
        Ok(l) => l,
        Err(e) => {
            let code = match e {
                crate::lock::LockError::Infeasible { .. } | crate::lock::LockError::FromStdin => {
                    exit::INVALID
                }
                _ => exit::USAGE,
            };
            let kept = if lock_path.exists() {
                " (the file already there was left as it was: it no longer matches this plan)"
            } else {
                ""
            };
            eprintln!("error: {}: not written: {e}{kept}", lock_path.display());
            return code;
        }
    };
    let tmp = lock_path.with_file_name(format!(
        ".{}.tmp-{}",
        lock_path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "softcut.lock".into()),
        std::process::id()
    ));
    let written =
        std::fs::write(&tmp, lock.to_json()).and_then(|()| std::fs::rename(&tmp, lock_path));
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        eprintln!("error: cannot write `{}`: {e}", lock_path.display());
        return exit::USAGE;
    }
    super::progress::note(format!(
        "wrote {}: {} and {} calibration file(s) locked; rehearse it with `softcut dry-run {}`, cut it with `softcut run {} --cell CELL`",
        lock_path.display(),
        plan_path.display(),
        lock.calibrations.len(),
        lock_path.display(),
        lock_path.display()
    ));
    exit::OK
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
            "    passage {:>2}          depth {:>5.1} mm, {:>5.1} s, edge off the curve {:.2} mm (predicted)",
            p.index,
            p.depth_m * 1e3,
            p.duration_s,
            p.predicted_deviation_m * 1e3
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
