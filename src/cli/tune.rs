//! `softcut tune PLAN --vary PATH=LO..HI ...`: a parameter search in dry runs, and
//! `softcut tune --merge DIR...` of the shares of one sweep run apart (`--shard K/N`).
//!
//! Each candidate is the plan with the varied scalars rewritten (`tune::rewrite`), loaded and
//! validated like any plan, and rehearsed in full dry runs with model mismatch on: one per seed,
//! run in parallel on `--jobs` threads, without recording. The dry runs see the camera through the
//! fast vision model unless `--vision-model images`; the winner is then confirmed with the image
//! pipeline. Results: DIR/tune.json (every candidate), DIR/pareto.svg and DIR/index.html, and
//! DIR/tuned.yaml (the plan with the winner's values).

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::dry_run::VisionModelArg;
use super::{exit, Format};
use crate::plan::model::Plan;
use crate::runner::{self, RunOptions, VisionModel};
use crate::tune::{
    self, Candidate, Constraints, Evaluated, Objective, Parameter, SeedResult, TuneError, Worst,
};

/// Format version of tune.json.
pub const TUNE_FORMAT: u32 = 1;
/// Largest tune.json `--merge` reads.
const MAX_TUNE_JSON_BYTES: u64 = 256 << 20;
/// Candidates tried, best first, until one passes the image pipeline's confirmation.
const CONFIRM_TRIES: usize = 3;

/// How candidates are chosen and run on the seeds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Search {
    /// A grid for one or two parameters, successive halving beyond.
    Auto,
    /// Every candidate on every seed (one that breaks a constraint stops at that seed).
    Grid,
    /// Successive halving over seeds: after each seed the better half goes on.
    Halving,
}

#[derive(Debug, clap::Args)]
#[command(after_help = super::help::after_help(super::help::TUNE_EXAMPLES))]
pub struct TuneArgs {
    /// The cut plan to tune (with --merge: the plan the shards tuned, if it is not where their
    /// tune.json says).
    pub plan: Option<PathBuf>,
    /// A parameter and its range: a field path as validate's diagnostics name it, then LO..HI in
    /// the field's units (a unit after either end), e.g. `pull.force[1]=4N..16N` or
    /// `force.k_z="2..10 (mm/s)/N"`. Repeatable (at most 8). The range must lie within the
    /// field's physical bounds.
    #[arg(long = "vary", value_name = "PATH=LO..HI")]
    pub vary: Vec<String>,
    /// Candidates besides the committed plan: the points of a grid for one parameter (the nearest
    /// square for two), of a Halton sequence for more.
    #[arg(long, default_value_t = 24, value_parser = clap::value_parser!(u64).range(1..=4096))]
    pub candidates: u64,
    /// Seeds each candidate is rehearsed on (seeds 0 .. N-1, model mismatch drawn from each).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u64).range(1..=64))]
    pub seeds: u64,
    /// Dry runs at once [default: the machine's cores].
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=256))]
    pub jobs: Option<u64>,
    /// `auto`: a grid for one or two parameters, successive halving over the seeds beyond.
    #[arg(long, value_enum, default_value_t = Search::Auto)]
    pub search: Search,
    /// What the winner minimises, on its worst seed, among the candidates that meet every
    /// constraint: `time` (the cut's duration), `deviation` (RMS cut deviation), `force` (peak
    /// resistive force) [default: time]. With --merge: chooses over the shares with it.
    #[arg(long, visible_alias = "minimize", value_enum)]
    pub minimise: Option<Objective>,
    /// Constraint: the RMS cut deviation on every seed at most this (mm) [default: 2]. Besides
    /// it every seed must separate, with no global deformation, no limit violation and the peak
    /// force within the plan's limits.max_force. With --merge: re-judges the shares with it.
    #[arg(long)]
    pub max_deviation_mm: Option<f64>,
    /// How the candidates' dry runs see the camera (see `softcut dry-run --help`); the winner is
    /// confirmed with `images` unless --no-confirm.
    #[arg(long, value_enum, default_value_t = VisionModelArg::Projected)]
    pub vision_model: VisionModelArg,
    /// Do not confirm the winner with the image pipeline.
    #[arg(long)]
    pub no_confirm: bool,
    /// Run only share K of N of the candidates (K from 1; the committed plan goes to share 1), for
    /// a CI matrix or a batch scheduler; join the shares with `softcut tune --merge`.
    #[arg(long, value_name = "K/N")]
    pub shard: Option<String>,
    /// Join the tune.json of the shares of one sweep (their directories), choose and confirm the
    /// winner over all of them, and write the results into --out.
    #[arg(long, value_name = "DIR", num_args = 1.., conflicts_with_all = ["vary", "shard"])]
    pub merge: Vec<PathBuf>,
    /// Scramble of the Halton sequence (three or more parameters).
    #[arg(long, default_value_t = 0)]
    pub search_seed: u64,
    /// Output directory [default: <project>/runs/tune-<plan name>-<UTC time>].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write into --out even if it holds a previous sweep or run (its files are deleted first).
    #[arg(long)]
    pub force: bool,
    /// `text`: the winner and the front on stdout; `json`: tune.json on stdout, nothing else
    /// there. Progress goes to stderr either way.
    #[arg(long, value_enum, default_value_t = Format::Text)]
    pub format: Format,
}

/// The machine a sweep ran on (wall times are figures of that machine only).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Machine {
    pub cores: usize,
    pub cpu: String,
}

impl Machine {
    fn this() -> Machine {
        let cpu = std::fs::read_to_string("/proc/cpuinfo")
            .ok()
            .and_then(|s| {
                s.lines()
                    .find(|l| l.starts_with("model name"))
                    .and_then(|l| l.split_once(':'))
                    .map(|(_, v)| v.trim().to_string())
            })
            .unwrap_or_else(|| std::env::consts::ARCH.to_string());
        Machine {
            cores: std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1),
            cpu,
        }
    }
}

/// The winner's dry runs with the image pipeline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Confirmation {
    pub candidate: usize,
    pub vision_model: VisionModel,
    pub results: Vec<SeedResult>,
    pub violations: Vec<String>,
    pub confirmed: bool,
    pub worst: Option<Worst>,
}

/// The winner against the committed plan, on the objective: worst seed, and seed by seed (both
/// from the sweep's dry runs, so with the same vision model).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Improvement {
    pub objective: Objective,
    pub plan: f64,
    pub tuned: f64,
    /// tuned / plan.
    pub ratio: f64,
    /// Seed by seed: the committed plan's and the tuned plan's cut time (s), RMS deviation (mm)
    /// and peak force (N).
    pub per_seed: Vec<SeedComparison>,
    /// The tuned plan is better than the committed one on every seed by at least the
    /// objective's resolution (`tune::RESOLUTION`: 1 s, 0.01 mm, 0.1 N)...
    pub better_on_every_seed: bool,
    /// ... faster by at least 1 s on every seed ...
    pub faster_on_every_seed: bool,
    /// ... and with less deviation by at least 0.01 mm on every seed.
    pub less_deviation_on_every_seed: bool,
}

/// One seed of the committed plan and of the tuned one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SeedComparison {
    pub seed: u64,
    pub plan: Worst,
    pub tuned: Worst,
}

/// tune.json.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TuneFile {
    pub softcut_tune: u32,
    pub softcut_version: String,
    pub plan: crate::runner::PlanRef,
    pub parameters: Vec<Parameter>,
    pub seeds: Vec<u64>,
    pub search: Search,
    pub objective: Objective,
    pub constraints: Constraints,
    pub vision_model: VisionModel,
    /// Model mismatch on (always: a sweep on the ideal cell would flatter every candidate).
    pub mismatch: bool,
    /// The sweep's candidates before sharding (the committed plan included).
    pub candidates_total: usize,
    pub search_seed: u64,
    /// `[K, N]` of a share; null for a whole sweep or a merge.
    pub shard: Option<[usize; 2]>,
    /// The shares' directories of a merge.
    pub merged_from: Vec<String>,
    pub jobs: usize,
    pub machine: Machine,
    /// Wall time of the sweep (the candidates' dry runs) and of the confirmation (s).
    pub sweep_wall_time_s: f64,
    pub confirm_wall_time_s: f64,
    /// Dry runs made in the sweep, and the simulated time they covered (s).
    pub dry_runs: usize,
    pub simulated_s: f64,
    /// The run was stopped (Ctrl-C, SIGTERM) before it finished: the results are partial.
    pub interrupted: bool,
    pub candidates: Vec<Evaluated>,
    /// The committed plan's candidate (its index), when this share ran it.
    pub baseline: Option<usize>,
    /// The winner (its index): feasible, best on the objective, confirmed unless --no-confirm.
    pub chosen: Option<usize>,
    pub confirmation: Vec<Confirmation>,
    pub improvement: Option<Improvement>,
    /// The tuned plan written (`tuned.yaml`), when a winner was found.
    pub tuned_plan: Option<String>,
}

pub fn run(args: &TuneArgs) -> u8 {
    match if args.merge.is_empty() {
        sweep(args)
    } else {
        merge(args)
    } {
        Ok(code) => code,
        Err(code) => code,
    }
}

/// `--max-deviation-mm` when not given.
const DEFAULT_MAX_DEVIATION_MM: f64 = 2.0;

fn check_max_deviation(args: &TuneArgs) -> Result<(), u8> {
    match args.max_deviation_mm {
        Some(v) if !(v.is_finite() && v > 0.0) => Err(usage(format!(
            "--max-deviation-mm {v}: a positive number of millimetres"
        ))),
        _ => Ok(()),
    }
}

fn usage(e: impl std::fmt::Display) -> u8 {
    eprintln!("error: {e}");
    exit::USAGE
}

/// Everything needed to make and run candidates of one plan.
struct Subject {
    plan_path: PathBuf,
    base: PathBuf,
    source: String,
    tree: crate::plan::yaml::Node,
    plan: Plan,
    plan_ref: crate::runner::PlanRef,
}

fn subject(plan_path: &Path) -> Result<Subject, u8> {
    let loaded = super::load_plan_sources(plan_path)?;
    let plan_ref = super::plan_ref_of(plan_path, &loaded);
    let Some(file) = loaded.plan_file() else {
        return Err(usage(format!(
            "{}: the plan's text is missing from its load",
            plan_path.display()
        )));
    };
    let source = match String::from_utf8(file.bytes.clone()) {
        Ok(s) => s,
        Err(_) => return Err(usage(format!("{}: not UTF-8 text", plan_path.display()))),
    };
    let tree = match crate::plan::yaml::parse(source.as_bytes()) {
        Ok(t) => t,
        Err(e) => return Err(usage(format!("{}: {}", plan_path.display(), e.message))),
    };
    let base = plan_path
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default();
    Ok(Subject {
        plan_path: plan_path.to_path_buf(),
        base,
        source,
        tree,
        plan: loaded.plan,
        plan_ref,
    })
}

/// A candidate made into a plan: its text and the validated plan, or why it is not one.
fn make_candidate(
    s: &Subject,
    params: &[Parameter],
    c: &mut Candidate,
) -> Result<(String, Plan), String> {
    let values: Vec<(&str, f64)> = params
        .iter()
        .zip(&c.values_si)
        .map(|(p, v)| (p.path.as_str(), *v))
        .collect();
    let (text, written) = tune::rewrite(&s.source, &s.tree, &values).map_err(|e| e.to_string())?;
    c.values = written;
    match crate::plan::load_text_from(&s.plan_path, text.clone().into_bytes(), &s.base) {
        Ok(l) => Ok((text, l.plan)),
        Err(f) => Err(f
            .diagnostics
            .iter()
            .filter(|d| d.severity == crate::plan::Severity::Error)
            .map(|d| format!("{}: {}", d.path, d.message))
            .collect::<Vec<_>>()
            .join("; ")),
    }
}

fn out_dir(
    args: &TuneArgs,
    plan_path: &Path,
    name: &str,
) -> Result<crate::record::run_dir::RunDir, u8> {
    let command_line: Vec<String> = std::env::args().collect();
    super::open_run_dir(
        args.out.as_deref(),
        plan_path,
        &format!("tune-{name}"),
        args.force,
        &command_line,
    )
}

fn install_stop() -> Arc<AtomicBool> {
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    let _ = ctrlc::set_handler(move || s.store(true, Ordering::SeqCst));
    stop
}

fn sweep(args: &TuneArgs) -> Result<u8, u8> {
    let Some(plan_path) = args.plan.as_deref() else {
        return Err(usage("softcut tune needs a PLAN (or --merge DIR...)"));
    };
    check_max_deviation(args)?;
    let s = subject(plan_path)?;
    let params: Vec<Parameter> = args
        .vary
        .iter()
        .map(|v| tune::resolve(v, &s.tree))
        .collect::<Result<_, TuneError>>()
        .map_err(usage)?;
    let shard = args
        .shard
        .as_deref()
        .map(tune::parse_shard)
        .transpose()
        .map_err(usage)?;
    let all = tune::candidates(&params, &s.tree, args.candidates as usize, args.search_seed)
        .map_err(usage)?;
    let total = all.len();
    let search = match (args.search, params.len()) {
        (Search::Auto, 1 | 2) => Search::Grid,
        (Search::Auto, _) => Search::Halving,
        (other, _) => other,
    };
    if shard.is_some() && search == Search::Halving {
        return Err(usage(
            "--shard with successive halving: each share would halve only its own candidates, and the merge would depend on the number of shares; use --search grid",
        ));
    }
    let dir = out_dir(args, &s.plan_path, &s.plan.name)?;
    let stop = install_stop();
    let constraints = Constraints {
        max_deviation_mm: args.max_deviation_mm.unwrap_or(DEFAULT_MAX_DEVIATION_MM),
        max_force_n: s.plan.limits.max_force_n,
    };
    let jobs = args
        .jobs
        .map(|j| j as usize)
        .unwrap_or_else(|| Machine::this().cores);
    let seeds: Vec<u64> = (0..args.seeds).collect();
    let mut evaluated = Vec::new();
    let mut plans = Vec::new();
    for mut c in all {
        if let Some(k) = shard {
            if !tune::in_shard(c.index, k) {
                continue;
            }
        }
        let made = make_candidate(&s, &params, &mut c);
        if c.baseline {
            if let Err(why) = &made {
                return Err(usage(format!(
                    "{}: the plan's own values do not make the plan again ({why}): nothing was run",
                    s.plan_path.display()
                )));
            }
        }
        let mut e = Evaluated::new(c);
        match made {
            Ok((_, plan)) => plans.push(Some(plan)),
            Err(why) => {
                e.error = Some(why);
                plans.push(None);
            }
        }
        evaluated.push(e);
    }
    super::progress::note(format!(
        "tune: {} candidate(s){} x {} seed(s), {} search, {} jobs, vision model {}",
        evaluated.len(),
        shard
            .map(|(k, n)| format!(" (share {k}/{n} of {total})"))
            .unwrap_or_default(),
        seeds.len(),
        match search {
            Search::Grid => "grid",
            _ => "successive-halving",
        },
        jobs,
        vision_name(args.vision_model.into()),
    ));
    let t0 = Instant::now();
    let model: VisionModel = args.vision_model.into();
    let stats = race(
        &mut evaluated,
        &plans,
        &s.plan_path,
        &seeds,
        search,
        args.minimise.unwrap_or(Objective::Time),
        &constraints,
        model,
        jobs,
        &stop,
        &params,
    );
    let sweep_wall = t0.elapsed().as_secs_f64();
    let mut file = TuneFile {
        softcut_tune: TUNE_FORMAT,
        softcut_version: env!("CARGO_PKG_VERSION").into(),
        plan: s.plan_ref.clone(),
        parameters: params.clone(),
        seeds: seeds.clone(),
        search,
        objective: args.minimise.unwrap_or(Objective::Time),
        constraints,
        vision_model: model,
        mismatch: true,
        candidates_total: total,
        search_seed: args.search_seed,
        shard: shard.map(|(k, n)| [k, n]),
        merged_from: Vec::new(),
        jobs,
        machine: Machine::this(),
        sweep_wall_time_s: sweep_wall,
        confirm_wall_time_s: 0.0,
        dry_runs: stats.0,
        simulated_s: stats.1,
        interrupted: stop.load(Ordering::SeqCst),
        candidates: evaluated,
        baseline: None,
        chosen: None,
        confirmation: Vec::new(),
        improvement: None,
        tuned_plan: None,
    };
    let confirm = shard.is_none() && !args.no_confirm && model != VisionModel::Images;
    conclude(&mut file, &s, confirm, jobs, &stop);
    write_results(&file, &s, &dir, args.format)
}

fn vision_name(m: VisionModel) -> &'static str {
    match m {
        VisionModel::Images => "images",
        VisionModel::Projected => "projected",
    }
}

/// The dry run of one candidate on one seed.
fn rehearse(
    plan: &Plan,
    plan_path: &Path,
    seed: u64,
    model: VisionModel,
    stop: &AtomicBool,
) -> Result<SeedResult, String> {
    let opts = RunOptions {
        seed,
        force: true,
        vision: true,
        pull: true,
        mismatch: true,
        faults: Vec::new(),
        out_dir: PathBuf::new(),
        command_line: Vec::new(),
        sources: Vec::new(),
        lock: None,
        vision_model: model,
        record: false,
        live: None,
    };
    runner::dry_run(plan, plan_path, &opts, stop, &mut |_| {})
        .map(|s| SeedResult::of(&s))
        .map_err(|e| e.to_string())
}

/// Runs `work` (candidate, seed) pairs on `jobs` threads; each result is handed to `done` as it
/// comes (in the caller's thread order of completion).
fn run_pool(
    work: Vec<(usize, u64)>,
    plans: &[Option<Plan>],
    plan_path: &Path,
    model: VisionModel,
    jobs: usize,
    stop: &AtomicBool,
    done: &mut (dyn FnMut(usize, Result<SeedResult, String>) + Send),
) {
    let queue = Mutex::new(work.into_iter().collect::<VecDeque<_>>());
    let sink = Mutex::new(done);
    std::thread::scope(|scope| {
        for _ in 0..jobs.max(1) {
            scope.spawn(|| loop {
                if stop.load(Ordering::SeqCst) {
                    return;
                }
                let next = queue.lock().ok().and_then(|mut q| q.pop_front());
                let Some((i, seed)) = next else {
                    return;
                };
                let r = match plans.get(i).and_then(Option::as_ref) {
                    Some(plan) => rehearse(plan, plan_path, seed, model, stop),
                    None => Err("no plan".into()),
                };
                if let Ok(mut f) = sink.lock() {
                    (*f)(i, r);
                }
            });
        }
    });
}

/// The sweep: seed after seed, the candidates still racing run it in parallel; after each seed a
/// candidate that broke a constraint leaves (it cannot be feasible), and with halving only the
/// better half goes on. Returns (dry runs, simulated seconds).
#[allow(clippy::too_many_arguments)]
fn race(
    all: &mut [Evaluated],
    plans: &[Option<Plan>],
    plan_path: &Path,
    seeds: &[u64],
    search: Search,
    objective: Objective,
    constraints: &Constraints,
    model: VisionModel,
    jobs: usize,
    stop: &AtomicBool,
    params: &[Parameter],
) -> (usize, f64) {
    let mut racing: Vec<usize> = (0..all.len()).filter(|&i| all[i].error.is_none()).collect();
    let planned_runs = match search {
        Search::Halving => {
            let mut n = racing.len();
            let mut t = 0;
            for _ in seeds {
                t += n;
                n = n.div_ceil(2).max(2).min(n);
            }
            t
        }
        _ => racing.len() * seeds.len(),
    };
    let mut runs = 0usize;
    let mut simulated = 0.0;
    let t0 = Instant::now();
    for (round, &seed) in seeds.iter().enumerate() {
        if racing.is_empty() || stop.load(Ordering::SeqCst) {
            break;
        }
        let work: Vec<(usize, u64)> = racing.iter().map(|&i| (i, seed)).collect();
        let mut results: Vec<(usize, Result<SeedResult, String>)> = Vec::new();
        {
            let names: Vec<(usize, String)> = all
                .iter()
                .map(|e| (e.candidate.index, tune::describe(params, &e.candidate)))
                .collect();
            let mut done = |i: usize, r: Result<SeedResult, String>| {
                runs += 1;
                let line = match &r {
                    Ok(r) => {
                        simulated += r.sim_time_s;
                        format!(
                            "{} in {:.0} s, deviation {:.2} mm RMS, peak {:.1} N",
                            if r.stop_reason.is_some() {
                                "stopped"
                            } else if r.separated {
                                "separated"
                            } else {
                                "NOT separated"
                            },
                            r.sim_time_s,
                            r.cut_deviation_rms_mm,
                            r.peak_resistive_force_n
                        )
                    }
                    Err(e) => format!("failed: {e}"),
                };
                super::progress::note(format!(
                    "tune: [{runs}/{planned_runs}, {:.0} s] candidate {} ({}) seed {seed}: {line}",
                    t0.elapsed().as_secs_f64(),
                    names.get(i).map(|n| n.0).unwrap_or(i),
                    names.get(i).map(|n| n.1.as_str()).unwrap_or("")
                ));
                results.push((i, r));
            };
            run_pool(work, plans, plan_path, model, jobs, stop, &mut done);
        }
        results.sort_by_key(|(i, _)| *i);
        for (i, r) in results {
            match r {
                Ok(r) => all[i].results.push(r),
                Err(e) => all[i].error = Some(e),
            }
        }
        for e in all.iter_mut() {
            e.judge(constraints, seeds.len() as u64);
        }
        let left = seeds.len() - round - 1;
        let before = racing.clone();
        racing = match search {
            Search::Halving if left > 0 => tune::survivors(all, &racing, objective, 2),
            _ => racing
                .into_iter()
                .filter(|&i| all[i].error.is_none() && all[i].violations.is_empty())
                .collect(),
        };
        if left > 0 {
            for i in before {
                if !racing.contains(&i) && all[i].dropped.is_none() {
                    all[i].dropped = Some(if !all[i].violations.is_empty() {
                        format!("after seed {seed}: it broke a constraint")
                    } else if all[i].error.is_some() {
                        format!("after seed {seed}: its dry run failed")
                    } else {
                        format!("after seed {seed}: successive halving kept the better half")
                    });
                }
            }
        }
    }
    (runs, simulated)
}

/// Judges every candidate, marks the front, chooses the winner (confirmed with the image
/// pipeline when `confirm`), compares it with the committed plan.
fn conclude(file: &mut TuneFile, s: &Subject, confirm: bool, jobs: usize, stop: &AtomicBool) {
    let seeds = file.seeds.len() as u64;
    for e in file.candidates.iter_mut() {
        e.judge(&file.constraints, seeds);
    }
    tune::mark_pareto(&mut file.candidates);
    file.baseline = file.candidates.iter().position(|e| e.candidate.baseline);
    let ranked: Vec<usize> = tune::ranking(&file.candidates, file.objective)
        .into_iter()
        .filter(|&i| file.candidates[i].feasible)
        .collect();
    file.chosen = None;
    let t0 = Instant::now();
    if file.interrupted || file.shard.is_some() {
        // A partial sweep, or a share of one, names no winner: the merge of the shares does.
    } else if !confirm {
        file.chosen = ranked.first().copied();
    } else {
        for &i in ranked.iter().take(CONFIRM_TRIES) {
            if stop.load(Ordering::SeqCst) {
                file.interrupted = true;
                break;
            }
            let mut c = file.candidates[i].candidate.clone();
            let plan = match make_candidate(s, &file.parameters, &mut c) {
                Ok((_, p)) => p,
                Err(e) => {
                    file.confirmation.push(Confirmation {
                        candidate: c.index,
                        vision_model: VisionModel::Images,
                        results: Vec::new(),
                        violations: vec![e],
                        confirmed: false,
                        worst: None,
                    });
                    continue;
                }
            };
            super::progress::note(format!(
                "tune: confirming candidate {} ({}) with the image pipeline on {} seed(s)",
                c.index,
                tune::describe(&file.parameters, &c),
                seeds
            ));
            let plans = vec![Some(plan)];
            let mut results: Vec<SeedResult> = Vec::new();
            let mut errors: Vec<String> = Vec::new();
            let work: Vec<(usize, u64)> = file.seeds.iter().map(|&k| (0, k)).collect();
            run_pool(
                work,
                &plans,
                &s.plan_path,
                VisionModel::Images,
                jobs,
                stop,
                &mut |_, r| match r {
                    Ok(r) => results.push(r),
                    Err(e) => errors.push(e),
                },
            );
            results.sort_by_key(|r| r.seed);
            let mut violations: Vec<String> = results
                .iter()
                .flat_map(|r| tune::violations(r, &file.constraints))
                .collect();
            violations.extend(errors);
            if results.len() < file.seeds.len() && violations.is_empty() {
                violations.push("not every seed was run (interrupted)".into());
            }
            let confirmed = violations.is_empty();
            file.confirmation.push(Confirmation {
                candidate: c.index,
                vision_model: VisionModel::Images,
                worst: (!results.is_empty()).then(|| Worst::of(&results)),
                results,
                violations,
                confirmed,
            });
            if confirmed {
                file.chosen = Some(i);
                break;
            }
        }
    }
    if stop.load(Ordering::SeqCst) && file.chosen.is_none() {
        file.interrupted = true;
    }
    file.confirm_wall_time_s = t0.elapsed().as_secs_f64();
    file.improvement = match (file.chosen, file.baseline) {
        (Some(c), Some(b)) if file.candidates[b].feasible => {
            let o = file.objective;
            let w = |i: usize| file.candidates[i].worst.map(|w| w.get(o));
            let per_seed: Vec<SeedComparison> = file.candidates[b]
                .results
                .iter()
                .filter_map(|p| {
                    file.candidates[c]
                        .results
                        .iter()
                        .find(|t| t.seed == p.seed)
                        .map(|t| SeedComparison {
                            seed: p.seed,
                            plan: Worst::of(std::slice::from_ref(p)),
                            tuned: Worst::of(std::slice::from_ref(t)),
                        })
                })
                .collect();
            let every = |k: Objective| {
                let step = tune::RESOLUTION[k as usize];
                per_seed.len() == file.seeds.len()
                    && per_seed
                        .iter()
                        .all(|c| c.tuned.get(k) + step <= c.plan.get(k))
            };
            let better_on_every_seed = every(o);
            let faster_on_every_seed = every(Objective::Time);
            let less_deviation_on_every_seed = every(Objective::Deviation);
            match (w(b), w(c)) {
                (Some(p), Some(t)) if p > 0.0 => Some(Improvement {
                    objective: o,
                    plan: p,
                    tuned: t,
                    ratio: t / p,
                    per_seed,
                    better_on_every_seed,
                    faster_on_every_seed,
                    less_deviation_on_every_seed,
                }),
                _ => None,
            }
        }
        _ => None,
    };
}

/// Writes tune.json, pareto.svg, index.html and (with a winner, not for a share) tuned.yaml;
/// prints the result; returns the exit code: 0 a winner, 1 none met the constraints, 3
/// interrupted, 2 a file that could not be written.
fn write_results(
    file: &TuneFile,
    s: &Subject,
    dir: &crate::record::run_dir::RunDir,
    format: Format,
) -> Result<u8, u8> {
    let mut file = file.clone();
    let mut failed = false;
    if let (Some(i), None) = (file.chosen, file.shard) {
        let mut c = file.candidates[i].candidate.clone();
        // The committed plan as the winner: tuned.yaml is the plan, byte for byte.
        let made = if c.baseline {
            Ok((s.source.clone(), ()))
        } else {
            make_candidate(s, &file.parameters, &mut c).map(|(t, _)| (t, ()))
        };
        match made {
            Ok((text, _)) => match dir.write_file_atomically("tuned.yaml", text.as_bytes()) {
                Ok(p) => file.tuned_plan = Some(p.display().to_string()),
                Err(e) => {
                    eprintln!("error: {e}");
                    failed = true;
                }
            },
            Err(e) => {
                eprintln!("error: the winner no longer makes a plan: {e}");
                failed = true;
            }
        }
    }
    let json = serde_json::to_string_pretty(&file).unwrap_or_else(|_| "{}".into());
    for (name, bytes) in [
        ("tune.json", json.clone().into_bytes()),
        (
            "pareto.svg",
            crate::report::tune::pareto_svg(&file_view(&file)).into_bytes(),
        ),
        (
            "index.html",
            crate::report::tune::index_html(&file_view(&file)).into_bytes(),
        ),
    ] {
        if let Err(e) = dir.write_file_atomically(name, &bytes) {
            eprintln!("error: {e}");
            failed = true;
        }
    }
    match format {
        Format::Json => println!("{json}"),
        Format::Text => print!("{}", render_text(&file, dir.path())),
    }
    Ok(if failed {
        exit::USAGE
    } else if file.interrupted {
        exit::STOPPED
    } else if file.chosen.is_some() || file.shard.is_some() {
        exit::OK
    } else {
        exit::INVALID
    })
}

/// What the report draws, from tune.json.
fn file_view(f: &TuneFile) -> crate::report::tune::Sweep<'_> {
    crate::report::tune::Sweep {
        plan_file: &f.plan.file,
        parameters: &f.parameters,
        candidates: &f.candidates,
        baseline: f.baseline,
        chosen: f.chosen,
        objective: f.objective,
        constraints: f.constraints,
        seeds: f.seeds.len(),
        vision_model: vision_name(f.vision_model),
        sweep_wall_time_s: f.sweep_wall_time_s,
        confirm_wall_time_s: f.confirm_wall_time_s,
        dry_runs: f.dry_runs,
        jobs: f.jobs,
        machine: format!("{} cores, {}", f.machine.cores, f.machine.cpu),
        confirmed: f.confirmation.iter().any(|c| c.confirmed),
        improvement: f.improvement.as_ref().map(|i| i.ratio),
    }
}

fn render_text(f: &TuneFile, dir: &Path) -> String {
    use std::fmt::Write as _;
    let mut o = String::new();
    let feasible = f.candidates.iter().filter(|e| e.feasible).count();
    let _ = writeln!(
        o,
        "{} candidate(s), {feasible} met every constraint on all {} seed(s); {} dry runs in {:.0} s on {} job(s) ({} cores, {})",
        f.candidates.len(),
        f.seeds.len(),
        f.dry_runs,
        f.sweep_wall_time_s,
        f.jobs,
        f.machine.cores,
        f.machine.cpu
    );
    let line = |e: &Evaluated| -> String {
        let name = tune::describe(&f.parameters, &e.candidate);
        match e.worst {
            Some(w) => format!(
                "{name}: worst seed {:.0} s, {:.2} mm RMS, {:.1} N",
                w.sim_time_s, w.cut_deviation_rms_mm, w.peak_resistive_force_n
            ),
            None => format!("{name}: not run"),
        }
    };
    if let Some(b) = f.baseline {
        let e = &f.candidates[b];
        let _ = writeln!(
            o,
            "plan:   {}{}",
            line(e),
            if e.feasible {
                String::new()
            } else {
                format!(" (breaks: {})", e.violations.join("; "))
            }
        );
    }
    match f.chosen {
        Some(i) => {
            let _ = writeln!(o, "chosen: {}", line(&f.candidates[i]));
            if f.candidates[i].candidate.baseline {
                let _ = writeln!(
                    o,
                    "        the committed plan is already the best candidate: tuned.yaml is the plan unchanged"
                );
            }
            if let Some(c) = f
                .confirmation
                .iter()
                .find(|c| c.candidate == f.candidates[i].candidate.index)
            {
                if let Some(w) = c.worst {
                    let _ = writeln!(
                        o,
                        "        confirmed with the image pipeline: worst seed {:.0} s, {:.2} mm RMS, {:.1} N",
                        w.sim_time_s, w.cut_deviation_rms_mm, w.peak_resistive_force_n
                    );
                }
            }
            if let Some(imp) = &f.improvement {
                let _ = writeln!(
                    o,
                    "        {:?} x {:.3} of the committed plan's on the worst seed; on every seed: {}, {}",
                    imp.objective,
                    imp.ratio,
                    if imp.faster_on_every_seed {
                        "faster"
                    } else {
                        "not faster"
                    },
                    if imp.less_deviation_on_every_seed {
                        "less deviation"
                    } else {
                        "not less deviation"
                    }
                );
                for c in &imp.per_seed {
                    let _ = writeln!(
                        o,
                        "          seed {}: {:.0} s -> {:.0} s, {:.2} mm -> {:.2} mm, {:.1} N -> {:.1} N",
                        c.seed,
                        c.plan.sim_time_s,
                        c.tuned.sim_time_s,
                        c.plan.cut_deviation_rms_mm,
                        c.tuned.cut_deviation_rms_mm,
                        c.plan.peak_resistive_force_n,
                        c.tuned.peak_resistive_force_n
                    );
                }
            }
            if let Some(t) = &f.tuned_plan {
                let _ = writeln!(o, "tuned plan: {t}");
            }
        }
        None if f.interrupted => {
            let _ = writeln!(o, "STOPPED before the end: the results are partial");
        }
        None if f.shard.is_some() => {
            let _ = writeln!(
                o,
                "a share: join the shares with `softcut tune --merge DIR...`"
            );
        }
        None if feasible > 0 => {
            let _ = writeln!(
                o,
                "{feasible} candidate(s) met every constraint with the {} vision model, but the best {} failed the image pipeline's confirmation: no tuned plan",
                vision_name(f.vision_model),
                f.confirmation.len()
            );
            for c in &f.confirmation {
                let _ = writeln!(
                    o,
                    "  candidate {}: {}",
                    c.candidate,
                    c.violations.join("; ")
                );
            }
        }
        None => {
            let _ = writeln!(o, "no candidate met every constraint on every seed");
            for c in &f.confirmation {
                let _ = writeln!(
                    o,
                    "  candidate {} failed the image pipeline's confirmation: {}",
                    c.candidate,
                    c.violations.join("; ")
                );
            }
        }
    }
    let _ = writeln!(o, "results: {}", dir.join("index.html").display());
    o
}

/// Reads one share's tune.json.
fn read_share(dir: &Path) -> Result<TuneFile, String> {
    use std::io::Read as _;
    let path = dir.join("tune.json");
    let cannot = |e: std::io::Error| format!("{}: {e}", path.display());
    // A regular file only, opened without blocking (a FIFO named tune.json is refused).
    if !std::fs::metadata(&path).map_err(cannot)?.is_file() {
        return Err(format!("{}: not a regular file", path.display()));
    }
    let mut options = std::fs::OpenOptions::new();
    options.read(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        options.custom_flags(libc::O_NONBLOCK);
    }
    let f = options.open(&path).map_err(cannot)?;
    if !f.metadata().map_err(cannot)?.is_file() {
        return Err(format!("{}: not a regular file", path.display()));
    }
    let mut bytes = Vec::new();
    f.take(MAX_TUNE_JSON_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| format!("{}: {e}", path.display()))?;
    if bytes.len() as u64 > MAX_TUNE_JSON_BYTES {
        return Err(format!(
            "{}: larger than {MAX_TUNE_JSON_BYTES} bytes",
            path.display()
        ));
    }
    let t: TuneFile = serde_json::from_slice(&bytes)
        .map_err(|e| format!("{}: not a softcut tune.json: {e}", path.display()))?;
    if t.softcut_tune != TUNE_FORMAT {
        return Err(format!(
            "{}: tune.json format {} (this softcut reads {TUNE_FORMAT})",
            path.display(),
            t.softcut_tune
        ));
    }
    Ok(t)
}

fn merge(args: &TuneArgs) -> Result<u8, u8> {
    check_max_deviation(args)?;
    let shares: Vec<TuneFile> = args
        .merge
        .iter()
        .map(|d| read_share(d))
        .collect::<Result<_, _>>()
        .map_err(|e| usage(TuneError::Merge(e)))?;
    let first = &shares[0];
    let invalid = |why: String| {
        eprintln!("error: {}", TuneError::Merge(why));
        exit::INVALID
    };
    let mut n_shards = None;
    let mut seen = Vec::new();
    for (t, d) in shares.iter().zip(&args.merge) {
        let same = t.plan.sha256 == first.plan.sha256
            && t.parameters == first.parameters
            && t.seeds == first.seeds
            && t.search == first.search
            && t.objective == first.objective
            && t.constraints == first.constraints
            && t.vision_model == first.vision_model
            && t.candidates_total == first.candidates_total
            && t.search_seed == first.search_seed;
        if !same {
            return Err(invalid(format!(
                "{} is a share of another sweep (plan, parameters, seeds, search, objective, constraints or vision model differ from {})",
                d.display(),
                args.merge[0].display()
            )));
        }
        let Some([k, n]) = t.shard else {
            return Err(invalid(format!(
                "{} is a whole sweep, not a share (--shard)",
                d.display()
            )));
        };
        if tune::parse_shard(&format!("{k}/{n}")).is_err() {
            return Err(invalid(format!(
                "{}: share {k}/{n} is not a share",
                d.display()
            )));
        }
        let seeds_ok = !t.seeds.is_empty()
            && t.seeds.len() as u64 <= tune::MAX_SEEDS
            && t.seeds.iter().enumerate().all(|(i, s)| *s == i as u64);
        if !seeds_ok || t.candidates_total > tune::MAX_CANDIDATES + 1 {
            return Err(invalid(format!(
                "{}: its seeds or candidate count are not a sweep's",
                d.display()
            )));
        }
        for e in &t.candidates {
            let i = e.candidate.index;
            if i >= t.candidates_total
                || !tune::in_shard(i, (k, n))
                || e.candidate.values_si.len() != t.parameters.len()
            {
                return Err(invalid(format!(
                    "{}: candidate {i} does not belong to share {k}/{n}",
                    d.display()
                )));
            }
        }
        if *n_shards.get_or_insert(n) != n {
            return Err(invalid(format!(
                "{} is share {k}/{n}, the others are of {}",
                d.display(),
                n_shards.unwrap_or(0)
            )));
        }
        if seen.contains(&k) {
            return Err(invalid(format!("share {k}/{n} is given twice")));
        }
        if t.interrupted {
            return Err(invalid(format!(
                "{} was interrupted: run that share again",
                d.display()
            )));
        }
        seen.push(k);
    }
    let n = n_shards.unwrap_or(1);
    let missing: Vec<String> = (1..=n)
        .filter(|k| !seen.contains(k))
        .map(|k| format!("{k}/{n}"))
        .collect();
    if !missing.is_empty() {
        return Err(invalid(format!("missing share(s) {}", missing.join(", "))));
    }
    let plan_path = args
        .plan
        .clone()
        .unwrap_or_else(|| PathBuf::from(&first.plan.file));
    let s = subject(&plan_path)?;
    if s.plan_ref.sha256 != first.plan.sha256 {
        return Err(invalid(format!(
            "{} is not the plan the shares tuned (its sha256 differs): give that plan as PLAN",
            plan_path.display()
        )));
    }
    // The shares' parameters must still be fields of this plan, each once.
    for (i, p) in first.parameters.iter().enumerate() {
        let known = crate::plan::bounds::quantities(&s.tree, crate::plan::SchemaKind::Plan)
            .iter()
            .any(|(q, _, _)| *q == p.path);
        if !known || first.parameters[..i].iter().any(|q| q.path == p.path) {
            return Err(invalid(format!(
                "the shares vary `{}`, which is not a field of {} (or is varied twice)",
                p.path,
                plan_path.display()
            )));
        }
    }
    let mut candidates: Vec<Evaluated> = shares.iter().flat_map(|t| t.candidates.clone()).collect();
    candidates.sort_by_key(|e| e.candidate.index);
    if candidates
        .windows(2)
        .any(|w| w[0].candidate.index == w[1].candidate.index)
    {
        return Err(invalid("a candidate appears in two shares".into()));
    }
    // Together the shares hold every candidate of the sweep once, in order (so a candidate's
    // position is its index), the committed plan as candidate 0 only, each with results of the
    // sweep's seeds and numbers a dry run can give, and values that still make a plan.
    if candidates.len() != first.candidates_total
        || candidates
            .iter()
            .enumerate()
            .any(|(i, e)| e.candidate.index != i)
    {
        return Err(invalid(format!(
            "the shares hold {} candidate(s), the sweep {}: a share is incomplete",
            candidates.len(),
            first.candidates_total
        )));
    }
    for e in candidates.iter_mut() {
        let i = e.candidate.index;
        if e.candidate.baseline != (i == 0) {
            return Err(invalid(format!(
                "candidate {i}: only candidate 0 is the committed plan"
            )));
        }
        let mut seen = Vec::new();
        for r in &e.results {
            let sane = [
                r.sim_time_s,
                r.cut_deviation_rms_mm,
                r.cut_deviation_max_mm,
                r.peak_resistive_force_n,
            ]
            .iter()
            .all(|v| v.is_nan() || (v.is_finite() && *v >= 0.0));
            if !first.seeds.contains(&r.seed) || seen.contains(&r.seed) || !sane {
                return Err(invalid(format!(
                    "candidate {i}: a result for seed {} is not one of this sweep's dry runs",
                    r.seed
                )));
            }
            seen.push(r.seed);
        }
        if e.error.is_none() {
            if let Err(why) = make_candidate(&s, &first.parameters, &mut e.candidate) {
                return Err(invalid(format!(
                    "candidate {i}: its values do not make a plan: {why}"
                )));
            }
        }
    }
    let dir = out_dir(args, &s.plan_path, &s.plan.name)?;
    let stop = install_stop();
    let jobs = args
        .jobs
        .map(|j| j as usize)
        .unwrap_or_else(|| Machine::this().cores);
    let mut file = TuneFile {
        softcut_tune: TUNE_FORMAT,
        softcut_version: env!("CARGO_PKG_VERSION").into(),
        plan: s.plan_ref.clone(),
        parameters: first.parameters.clone(),
        seeds: first.seeds.clone(),
        search: first.search,
        objective: first.objective,
        constraints: first.constraints,
        vision_model: first.vision_model,
        mismatch: true,
        candidates_total: first.candidates_total,
        search_seed: first.search_seed,
        shard: None,
        merged_from: args.merge.iter().map(|d| d.display().to_string()).collect(),
        jobs,
        machine: Machine::this(),
        sweep_wall_time_s: shares
            .iter()
            .map(|t| t.sweep_wall_time_s)
            .fold(0.0, f64::max),
        confirm_wall_time_s: 0.0,
        dry_runs: shares.iter().map(|t| t.dry_runs).sum(),
        simulated_s: shares.iter().map(|t| t.simulated_s).sum(),
        interrupted: false,
        candidates,
        baseline: None,
        chosen: None,
        confirmation: Vec::new(),
        improvement: None,
        tuned_plan: None,
    };
    // Chosen over the shares with this command's objective and deviation bound, when given.
    if let Some(o) = args.minimise {
        file.objective = o;
    }
    if let Some(d) = args.max_deviation_mm {
        file.constraints.max_deviation_mm = d;
    }
    let confirm = !args.no_confirm && file.vision_model != VisionModel::Images;
    conclude(&mut file, &s, confirm, jobs, &stop);
    write_results(&file, &s, &dir, args.format)
}
