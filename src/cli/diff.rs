//! `softcut diff OLD NEW`: the fields a plan change touches, with their units, and what it does
//! to the cut (the kinematic check; with `--dry-run`, both plans rehearsed side by side).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use serde::Serialize;

use super::{exit, Format};
use crate::diff::{Consequences, PlanDiff};
use crate::runner::summary::PlanRef;
use crate::runner::{self, RunOptions, Summary};

const DIFF_ABOUT: &str = "\
What a plan change does, physically: the fields that changed in the plan and in the calibration
files it reads (quantities compared in SI and shown in their units, so \"200 mm\" -> \"0.2 m\" is no
change), then the consequences from `softcut plan` of each side (curve length, passages and their
time, joint margins, manipulability). With --dry-run, both plans are rehearsed on the simulated
cell (same seed, in parallel) and their summaries shown side by side.

A plan copied out of its repository (git difftool's old side) cannot find its calibration files
by its relative references: they are then resolved from --base, else from the other plan's
directory, and a note says so. Exit codes: 0 compared, 1 a plan invalid, 2 unreadable, 3 a
rehearsal was stopped (a fault, Ctrl-C).";

const DIFF_EXAMPLES: &str = "\
  softcut diff tasks/foam-block.yaml tasks/foam-block-12N.yaml
  softcut diff old.yaml tasks/foam-block.yaml --format json | jq '.files[].fields[].path'
  softcut diff tasks/a.yaml tasks/b.yaml --dry-run --seed 3      both rehearsed, side by side
  git difftool -y -x 'softcut diff' HEAD~1 -- tasks/foam-block.yaml";

#[derive(Debug, clap::Args)]
#[command(long_about = DIFF_ABOUT, after_help = super::help::after_help(DIFF_EXAMPLES))]
pub struct DiffArgs {
    /// The plan before the change.
    pub old: PathBuf,
    /// The plan after the change.
    pub new: PathBuf,
    /// Where a plan that cannot find its calibration files by its own directory resolves them
    /// (a directory, like the one the plan lives in: `tasks`).
    #[arg(long, value_name = "DIR")]
    pub base: Option<PathBuf>,
    /// Rehearse both plans on the simulated cell and compare the summaries.
    #[arg(long)]
    pub dry_run: bool,
    /// Seed of both dry runs (the same model mismatch and noise for both).
    #[arg(long, default_value_t = 0, requires = "dry_run")]
    pub seed: u64,
    /// Inject the same fault into both dry runs (as `softcut dry-run --fault`). Repeatable.
    #[arg(long = "fault", value_name = "SPEC", requires = "dry_run")]
    pub faults: Vec<String>,
    /// Where the dry runs record: DIR/old and DIR/new [default: <project>/runs/diff-<UTC time>].
    #[arg(long, value_name = "DIR", requires = "dry_run")]
    pub out: Option<PathBuf>,
    /// Record into DIR/old and DIR/new even if they hold previous runs (as `dry-run --force`).
    #[arg(long, requires = "dry_run")]
    pub force: bool,
    /// `text`: a table on stdout; `json`: one JSON document on stdout.
    #[arg(long, value_enum, default_value_t = Format::Text)]
    pub format: Format,
}

#[derive(Serialize)]
struct DiffOutput<'a> {
    /// The two files compared (plans, or two calibration files of one kind).
    old_file: PlanRef,
    new_file: PlanRef,
    #[serde(flatten)]
    diff: &'a PlanDiff,
    /// Both summaries with --dry-run, else null.
    dry_run: Option<SideBySide<'a>>,
}

#[derive(Serialize)]
struct SideBySide<'a> {
    old: &'a Summary,
    new: &'a Summary,
}

/// Loads one side, with the directory its calibration references resolved from; a plan that
/// cannot find its calibrations retries from `bases` in order.
fn load_side(path: &Path, bases: &[PathBuf]) -> Result<(crate::plan::Loaded, PathBuf), u8> {
    let first = match crate::plan::load_with_sources(path) {
        Ok(l) => {
            let own = path.parent().map(Path::to_path_buf).unwrap_or_default();
            return Ok((l, own));
        }
        Err(f) => f,
    };
    // Retried only when the plan could not find a calibration file: any other problem is the
    // plan's own and is reported as it is.
    let missing_file = first
        .diagnostics
        .iter()
        .any(|d| d.path.starts_with("calibration.") && d.message.starts_with("cannot read"));
    if !first.unreadable && missing_file {
        for base in bases {
            if let Ok(l) = crate::plan::load_with_sources_from(path, base) {
                super::progress::note(format!(
                    "{}: its calibration files were resolved from {} (not found from its own directory)",
                    path.display(),
                    base.display()
                ));
                return Ok((l, base.clone()));
            }
        }
    }
    let report = crate::plan::ValidationReport {
        diagnostics: first.diagnostics,
        unreadable: Vec::new(),
    };
    eprint!("{}", report.render_text());
    if missing_file && !bases.is_empty() {
        let tried: Vec<String> = bases.iter().map(|b| b.display().to_string()).collect();
        eprintln!(
            "note: {}: its calibration files were not found from {} either (--base DIR names the directory its references are relative to, e.g. tasks)",
            path.display(),
            tried.join(" nor from ")
        );
    }
    Err(if first.unreadable {
        exit::USAGE
    } else {
        exit::INVALID
    })
}

fn parent_of(p: &Path) -> PathBuf {
    match p.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// The kind of a file from its first line (modeline), or the exit code when it cannot be read.
fn kind_of(path: &Path) -> Result<(crate::plan::SchemaKind, Vec<u8>), u8> {
    match crate::plan::read_guarded(path) {
        Ok(bytes) => Ok((crate::plan::kind_of_bytes(&bytes), bytes)),
        Err(e) => {
            eprintln!("error: {e}");
            Err(exit::USAGE)
        }
    }
}

/// Two calibration files of one kind: validated each, then their fields compared.
fn calibration_diff(args: &DiffArgs, kind: crate::plan::SchemaKind) -> u8 {
    if args.dry_run {
        eprintln!("error: --dry-run rehearses plans: give two plan files");
        return exit::USAGE;
    }
    let report = crate::plan::validate_paths(&[args.old.clone(), args.new.clone()]);
    if !report.valid() || !report.unreadable.is_empty() {
        eprint!("{}", report.render_text());
        return if report.unreadable.is_empty() {
            exit::INVALID
        } else {
            exit::USAGE
        };
    }
    let mut files = Vec::new();
    for p in [&args.old, &args.new] {
        match crate::plan::read_guarded(p) {
            Ok(bytes) => files.push(crate::plan::SourceFile {
                path: p.clone(),
                sha256: crate::plan::sha256_hex(&bytes),
                bytes,
            }),
            Err(e) => {
                eprintln!("error: {e}");
                return exit::USAGE;
            }
        }
    }
    let (Some(old), Some(new)) = (files.first(), files.get(1)) else {
        return exit::USAGE;
    };
    let diff = crate::diff::diff_files(kind, old, new);
    let reference = |f: &crate::plan::SourceFile| PlanRef {
        file: f.path.display().to_string(),
        sha256: f.sha256.clone(),
    };
    print_output(
        &DiffOutput {
            old_file: reference(old),
            new_file: reference(new),
            diff: &diff,
            dry_run: None,
        },
        args.format,
    )
}

fn print_output(out: &DiffOutput, format: Format) -> u8 {
    match format {
        Format::Json => match serde_json::to_string(out) {
            Ok(s) => println!("{s}"),
            Err(e) => {
                eprintln!("error: cannot encode the result: {e}");
                return exit::USAGE;
            }
        },
        Format::Text => print!("{}", render_text(out)),
    }
    exit::OK
}

pub fn run(args: &DiffArgs) -> u8 {
    use crate::plan::SchemaKind;
    if let Some(b) = &args.base {
        if !b.is_dir() {
            eprintln!("error: --base {}: not a directory", b.display());
            return exit::USAGE;
        }
    }
    let (old_kind, new_kind) = match (kind_of(&args.old), kind_of(&args.new)) {
        (Ok((o, ob)), Ok((n, nb))) => {
            for (p, b) in [(&args.old, &ob), (&args.new, &nb)] {
                if crate::lock::looks_like_lock(b) {
                    let plan = crate::lock::PlanLock::parse(p, b)
                        .map(|l| l.plan_path(p).display().to_string())
                        .unwrap_or_else(|_| "the plan it names".into());
                    eprintln!(
                        "error: {} is a plan lock: diff the plan it locks ({plan}), or the two locks' plans",
                        p.display()
                    );
                    return exit::INVALID;
                }
            }
            (o, n)
        }
        (Err(code), _) | (_, Err(code)) => return code,
    };
    if old_kind != new_kind {
        eprintln!(
            "error: {} is a {} file and {} a {} file: softcut diff compares two files of one kind",
            args.old.display(),
            old_kind.name(),
            args.new.display(),
            new_kind.name()
        );
        return exit::INVALID;
    }
    if old_kind != SchemaKind::Plan {
        return calibration_diff(args, old_kind);
    }
    let mut old_bases: Vec<PathBuf> = args.base.iter().cloned().collect();
    old_bases.push(parent_of(&args.new));
    let mut new_bases: Vec<PathBuf> = args.base.iter().cloned().collect();
    new_bases.push(parent_of(&args.old));
    let (old, old_base) = match load_side(&args.old, &old_bases) {
        Ok(l) => l,
        Err(code) => return code,
    };
    let (new, new_base) = match load_side(&args.new, &new_bases) {
        Ok(l) => l,
        Err(code) => return code,
    };
    let check = |path: &Path, loaded: &crate::plan::Loaded| {
        crate::feasibility::check(&loaded.plan).map_err(|e| {
            eprintln!("error: {}: {e}", path.display());
            exit::INVALID
        })
    };
    let old_check = match check(&args.old, &old) {
        Ok(c) => c,
        Err(code) => return code,
    };
    let new_check = match check(&args.new, &new) {
        Ok(c) => c,
        Err(code) => return code,
    };
    let diff = crate::diff::diff(
        crate::diff::Side {
            loaded: &old,
            base: &old_base,
            check: &old_check,
        },
        crate::diff::Side {
            loaded: &new,
            base: &new_base,
            check: &new_check,
        },
    );
    let infeasible: Vec<&str> = [("old", &old_check), ("new", &new_check)]
        .iter()
        .filter(|(_, c)| !c.feasible)
        .map(|(n, _)| *n)
        .collect();
    let summaries = if args.dry_run && !infeasible.is_empty() {
        super::progress::note(format!(
            "not rehearsed: the {} plan is infeasible (see the consequences)",
            infeasible.join(" and the ")
        ));
        None
    } else if args.dry_run {
        match dry_run_both(args, &old, &new) {
            Ok(s) => Some(s),
            Err(code) => return code,
        }
    } else {
        None
    };
    let out = DiffOutput {
        old_file: super::plan_ref_of(&args.old, &old),
        new_file: super::plan_ref_of(&args.new, &new),
        diff: &diff,
        dry_run: summaries
            .as_ref()
            .map(|(o, n)| SideBySide { old: o, new: n }),
    };
    let printed = print_output(&out, args.format);
    // A rehearsal that was stopped (a fault, Ctrl-C) is the contract's exit 3, as for dry-run.
    let stopped = summaries
        .as_ref()
        .is_some_and(|(o, n)| o.stop_reason.is_some() || n.stop_reason.is_some());
    if printed == exit::OK && stopped {
        exit::STOPPED
    } else {
        printed
    }
}

/// Both plans on the simulated cell, in parallel, recorded into DIR/old and DIR/new.
fn dry_run_both(
    args: &DiffArgs,
    old: &crate::plan::Loaded,
    new: &crate::plan::Loaded,
) -> Result<(Summary, Summary), u8> {
    let faults = args
        .faults
        .iter()
        .map(|s| runner::FaultSpec::parse(s))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| {
            eprintln!("error: --fault: {e}");
            exit::USAGE
        })?;
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        let _ = ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst));
    }
    let root = match &args.out {
        Some(d) => d.clone(),
        None => {
            let secs = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs())
                .unwrap_or(0);
            super::paths::runs_dir(&args.new)
                .join(format!("diff-{}", crate::record::run_dir::utc_stamp(secs)))
        }
    };
    let command_line: Vec<String> = std::env::args().collect();
    let sides = [("old", &args.old, old), ("new", &args.new, new)];
    let mut dirs = Vec::new();
    for (name, path, loaded) in &sides {
        let dir = super::open_run_dir(
            Some(&root.join(name)),
            path,
            &loaded.plan.name,
            args.force,
            &command_line,
        )?;
        dirs.push(dir);
    }
    super::progress::note(format!(
        "rehearsing both plans (seed {}) into {}/old and {}/new",
        args.seed,
        root.display(),
        root.display()
    ));
    let results: Vec<Result<Summary, runner::RunError>> = std::thread::scope(|s| {
        let handles: Vec<_> = sides
            .iter()
            .zip(&dirs)
            .map(|((_, path, loaded), dir)| {
                let opts = RunOptions {
                    seed: args.seed,
                    force: true,
                    vision: true,
                    pull: true,
                    mismatch: true,
                    faults: faults.clone(),
                    out_dir: dir.path().to_path_buf(),
                    command_line: command_line.clone(),
                    sources: loaded.files.clone(),
                    lock: None,
                    vision_model: Default::default(),
                    record: true,
                    live: None,
                };
                let stop = &stop;
                s.spawn(move || runner::dry_run(&loaded.plan, path, &opts, stop, &mut |_| {}))
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join().unwrap_or_else(|_| {
                    Err(runner::RunError::Sim(
                        "the dry run's thread panicked".into(),
                    ))
                })
            })
            .collect()
    });
    let mut summaries = Vec::new();
    for ((name, _, _), (result, dir)) in sides.iter().zip(results.into_iter().zip(&dirs)) {
        match result {
            Ok(summary) => {
                let json = serde_json::to_string_pretty(&summary).unwrap_or_else(|_| "{}".into());
                if let Err(e) = dir.write_file_atomically("summary.json", json.as_bytes()) {
                    eprintln!("error: {e}");
                    return Err(exit::USAGE);
                }
                summaries.push(summary);
            }
            Err(e) => {
                eprintln!("error: the {name} plan's dry run: {e}");
                return Err(exit::of_run_error(&e));
            }
        }
    }
    let new_summary = summaries.pop();
    match (summaries.pop(), new_summary) {
        (Some(o), Some(n)) => Ok((o, n)),
        _ => Err(exit::USAGE),
    }
}

fn render_text(out: &DiffOutput) -> String {
    let mut s = String::new();
    let d = out.diff;
    let _ = writeln!(
        s,
        "diff {} -> {}: {} field(s) changed",
        out.old_file.file,
        out.new_file.file,
        d.field_count()
    );
    for f in &d.files {
        if !f.changed {
            continue;
        }
        let name = match (&f.old_file, &f.new_file) {
            (Some(o), Some(n)) if o == n => o.clone(),
            (Some(o), Some(n)) => format!("{o} -> {n}"),
            (Some(o), None) => format!("{o} (no longer read)"),
            (None, Some(n)) => format!("{n} (newly read)"),
            (None, None) => continue,
        };
        let label = if f.role == f.kind || f.role == "plan" {
            f.kind.clone()
        } else {
            format!("{} ({})", f.kind, f.role)
        };
        let _ = writeln!(s, "\n  {label} {name}");
        if f.fields.is_empty() {
            let _ = writeln!(s, "    (comments or layout only)");
        }
        let width = f.fields.iter().map(|c| c.path.len()).max().unwrap_or(0);
        for c in &f.fields {
            let rel = c
                .relative()
                .map(|r| format!("  ({:+.1} %)", r * 100.0))
                .unwrap_or_default();
            let at = if c.line > 0 {
                format!("  [line {}]", c.line)
            } else {
                String::new()
            };
            let _ = writeln!(
                s,
                "    {:<width$}  {} -> {}{rel}{at}",
                c.path,
                c.old.as_deref().unwrap_or("(absent)"),
                c.new.as_deref().unwrap_or("(absent)"),
            );
        }
    }
    let (Some(old_c), Some(new_c)) = (&d.old, &d.new) else {
        return s;
    };
    let _ = writeln!(
        s,
        "\n  {:<28}{:>12} {:>12}",
        "consequences (softcut plan)", "old", "new"
    );
    let row = |s: &mut String, name: &str, o: String, n: String| {
        let mark = if o != n { "  *" } else { "" };
        let _ = writeln!(s, "    {name:<26}{o:>12} {n:>12}{mark}");
    };
    let c = |f: fn(&Consequences) -> String| (f(old_c), f(new_c));
    let rows: [(&str, (String, String)); 7] = [
        (
            "feasible",
            c(|x| {
                if x.feasible {
                    "yes".into()
                } else {
                    format!("NO ({})", x.problem_count)
                }
            }),
        ),
        (
            "curve length",
            c(|x| format!("{:.1} mm", x.curve_length_m * 1e3)),
        ),
        ("passages scheduled", c(|x| x.passages.to_string())),
        (
            "scheduled cut time",
            c(|x| format!("{:.1} s", x.scheduled_time_s)),
        ),
        (
            "min joint margin",
            c(|x| format!("{:.1} deg", x.min_joint_margin_rad.to_degrees())),
        ),
        (
            "max joint speed",
            c(|x| format!("{:.0} %", x.max_joint_speed_ratio * 100.0)),
        ),
        (
            "min manipulability",
            c(|x| format!("{:.4}", x.min_manipulability)),
        ),
    ];
    for (name, (o, n)) in rows {
        row(&mut s, name, o, n);
    }
    if let Some(r) = &out.dry_run {
        let _ = writeln!(
            s,
            "\n  {:<28}{:>12} {:>12}",
            format!("dry run (seed {})", r.old.seed),
            "old",
            "new"
        );
        let verdict = |x: &Summary| match (&x.stop_reason, x.separated) {
            (Some(_), _) => "stopped".to_string(),
            (None, true) => "separated".into(),
            (None, false) => "NOT separated".into(),
        };
        let v = |f: &dyn Fn(&Summary) -> String| (f(r.old), f(r.new));
        let rows: [(&str, (String, String)); 10] = [
            ("verdict", v(&verdict)),
            ("passages", v(&|x| x.passages.to_string())),
            ("simulated time", v(&|x| format!("{:.1} s", x.sim_time_s))),
            (
                "peak resistive force",
                v(&|x| format!("{:.2} N", x.peak_resistive_force_n)),
            ),
            (
                "mean friction",
                v(&|x| format!("{:.2} N", x.mean_friction_force_n)),
            ),
            (
                "cut deviation RMS",
                v(&|x| format!("{:.2} mm", x.cut_deviation_rms_mm)),
            ),
            (
                "global deformation",
                v(&|x| x.global_deformation_events.to_string()),
            ),
            ("limit violations", v(&|x| x.limit_violations.to_string())),
            (
                "uncut area",
                v(&|x| {
                    x.uncut_area_mm2
                        .map(|a| format!("{a:.0} mm^2"))
                        .unwrap_or_else(|| "-".into())
                }),
            ),
            (
                "cut beside",
                v(&|x| {
                    x.side_cut_area_mm2
                        .map(|a| format!("{a:.0} mm^2"))
                        .unwrap_or_else(|| "-".into())
                }),
            ),
        ];
        for (name, (o, n)) in rows {
            row(&mut s, name, o, n);
        }
        for (side, x) in [("old", r.old), ("new", r.new)] {
            if let Some(reason) = &x.stop_reason {
                let _ = writeln!(s, "    {side} stopped: {reason}");
            }
        }
    }
    s
}
