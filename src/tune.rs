//! `softcut tune PLAN`: a search over plan parameters in dry runs (beyond the paper, which found
//! its pulling force by trial).
//!
//! This module is the pure part: what a `--vary` flag means (a field of validate's diagnostics, a
//! range in the field's units within its physical bounds), the candidates (a grid for one or two
//! parameters, a scrambled Halton sequence beyond), the plan text of a candidate (only the varied
//! scalars rewritten, comments and layout kept), how a candidate is judged from its dry runs
//! (constraints on every seed, the worst seed's objectives), the Pareto front, successive halving
//! over seeds and the merge of shards. Running the dry runs, files and the terminal are
//! `cli::tune`'s.

use serde::{Deserialize, Serialize};

use crate::plan::bounds::{self, Bound};
use crate::plan::yaml::{Node, Value};
use crate::plan::SchemaKind;
use crate::units;

/// Most candidates one sweep may hold (a sweep is a batch job, not an unbounded one).
pub const MAX_CANDIDATES: usize = 4096;
/// Most seeds per candidate.
pub const MAX_SEEDS: u64 = 64;
/// Most parameters one sweep may vary.
pub const MAX_PARAMETERS: usize = 8;
/// Significant digits candidate values are rounded to (in the unit the range was written in),
/// so that the tuned plan says `11.22 N`, not `11.217391304347826 N`.
pub const SIGNIFICANT_DIGITS: i32 = 4;

/// A problem with a tune request, for the command line to render.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TuneError {
    #[error("--vary `{spec}`: {why}")]
    Vary { spec: String, why: String },
    #[error("{0}")]
    Request(String),
    #[error("cannot rewrite `{path}` in the plan: {why}")]
    Rewrite { path: String, why: String },
    #[error("--merge: {0}")]
    Merge(String),
}

/// One varied parameter, resolved against the plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Parameter {
    /// Field path as validate's diagnostics name it (`pull.force[1]`).
    pub path: String,
    /// The range (SI).
    pub lo_si: f64,
    pub hi_si: f64,
    /// The unit the range was written in (values are rounded and shown in it); empty for a
    /// plain number.
    pub unit: String,
    /// The SI unit of `lo_si`, `hi_si` and every candidate's value.
    pub si_unit: String,
    /// The plan's own value (SI).
    pub plan_si: f64,
    /// The field's physical bounds, as validate states them.
    pub allowed: String,
    /// A plain number the plan writes as an integer (`max_passages: 40`): candidates are whole.
    #[serde(default)]
    pub integer: bool,
}

impl Parameter {
    /// SI value of one `unit`.
    fn factor(&self, dim: Option<units::Dimension>) -> f64 {
        dim.and_then(|d| units::factor(d, &self.unit))
            .unwrap_or(1.0)
    }
}

/// Splits `PATH=LO..HI` (a unit after either end or both: `4N..16N`, `2..10 (mm/s)/N`).
pub fn split_vary(spec: &str) -> Result<(String, String, String), TuneError> {
    let err = |why: &str| TuneError::Vary {
        spec: spec.to_string(),
        why: why.to_string(),
    };
    let (path, range) = spec
        .split_once('=')
        .ok_or_else(|| err("expected PATH=LO..HI, e.g. pull.force[1]=4N..16N"))?;
    let path = path.trim();
    if path.is_empty() {
        return Err(err("no field path before `=`"));
    }
    let range = range.trim().trim_matches('"').trim_matches('\'');
    let (lo, hi) = range
        .split_once("..")
        .ok_or_else(|| err("expected a range LO..HI after `=`, e.g. 4N..16N"))?;
    let (lo, hi) = (lo.trim(), hi.trim());
    if lo.is_empty() || hi.is_empty() {
        return Err(err("both ends of the range are needed, e.g. 4N..16N"));
    }
    Ok((path.to_string(), lo.to_string(), hi.to_string()))
}

/// The number and unit of one end (`16N` -> ("16", "N"), `10 (mm/s)/N` -> ("10", "(mm/s)/N")).
fn number_and_unit(text: &str) -> (String, String) {
    let (n, u) = units::split_number(text);
    (n.trim().to_string(), u.trim().to_string())
}

/// The bounded quantity of the plan at `path`, with its SI value.
fn quantity(tree: &Node, path: &str) -> Option<(f64, &'static Bound)> {
    bounds::quantities(tree, SchemaKind::Plan)
        .into_iter()
        .find(|(p, _, _)| p == path)
        .map(|(_, v, b)| (v, b))
}

/// Resolves one `--vary` flag against the plan's YAML tree: the path must be a bounded quantity
/// of the plan (a number that reads in units), the range must read in its units and lie within
/// its physical bounds, low below high.
pub fn resolve(spec: &str, tree: &Node) -> Result<Parameter, TuneError> {
    let (path, lo, hi) = split_vary(spec)?;
    let err = |why: String| TuneError::Vary {
        spec: spec.to_string(),
        why,
    };
    let Some((plan_si, bound)) = quantity(tree, &path) else {
        let names: Vec<String> = bounds::quantities(tree, SchemaKind::Plan)
            .into_iter()
            .map(|(p, _, _)| p)
            .collect();
        let close = names
            .iter()
            .map(|n| (strsim::jaro_winkler(n, &path), n))
            .filter(|(s, _)| *s > 0.8)
            .max_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, n)| format!(" (did you mean `{n}`?)"))
            .unwrap_or_default();
        return Err(err(format!(
            "`{path}` is not a numeric field of this plan{close}; fields that can be varied: {}",
            names.join(", ")
        )));
    };
    if path.starts_with("pull.force") && tree.at_path("object.material.pull_reference").is_none() {
        return Err(err(
            "object.material.pull_reference is not set, so the block's pull_deformation is stated at the plan's own pull and every candidate's pull would shift the block as far as the plan's; set pull_reference to the pull it was measured at".into(),
        ));
    }
    let (lo_n, lo_u) = number_and_unit(&lo);
    let (hi_n, hi_u) = number_and_unit(&hi);
    if let (Some(d), true) = (bound.dim, lo_u.is_empty() && hi_u.is_empty()) {
        return Err(err(format!(
            "give the range a unit (a bare number would be read in {}): {}",
            d.si_unit(),
            units::help_for(d)
        )));
    }
    let unit = match (lo_u.is_empty(), hi_u.is_empty()) {
        (_, false) => hi_u.clone(),
        (false, true) => lo_u.clone(),
        (true, true) => String::new(),
    };
    let read = |n: &str, u: &str| -> Result<f64, String> {
        let u = if u.is_empty() { unit.as_str() } else { u };
        match bound.dim {
            Some(d) if !u.is_empty() => units::parse(&format!("{n} {u}"), d)
                .map_err(|e| format!("{e}; {}", units::help_for(d))),
            _ if !u.is_empty() => Err(format!(
                "`{path}` is a plain number: write it without a unit"
            )),
            _ => n
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| format!("`{n}` is not a number")),
        }
    };
    let lo_si = read(&lo_n, &lo_u).map_err(&err)?;
    let hi_si = read(&hi_n, &hi_u).map_err(&err)?;
    let integer = bound.dim.is_none()
        && matches!(tree.at_path(&path).map(|n| &n.value), Some(Value::Scalar { text, quoted: false })
            if !text.is_empty() && text.trim_start_matches('-').chars().all(|c| c.is_ascii_digit()));
    if integer && (lo_si.fract() != 0.0 || hi_si.fract() != 0.0) {
        return Err(err(format!(
            "`{path}` is a whole number: give whole ends (e.g. {}..{})",
            lo_si.ceil(),
            hi_si.floor()
        )));
    }
    if lo_si.partial_cmp(&hi_si) != Some(std::cmp::Ordering::Less) {
        return Err(err(format!(
            "the low end ({lo}) must be below the high end ({hi})"
        )));
    }
    let tol = 1e-12 * bound.min_si().abs().max(bound.max_si().abs());
    if lo_si < bound.min_si() - tol || hi_si > bound.max_si() + tol {
        return Err(err(format!(
            "the range leaves the field's physical bounds: allowed {} ({})",
            bound.allowed(),
            bound.why
        )));
    }
    let si_unit = bound
        .dim
        .map(|d| d.si_unit().to_string())
        .unwrap_or_default();
    Ok(Parameter {
        path,
        lo_si,
        hi_si,
        unit,
        si_unit,
        plan_si,
        allowed: bound.allowed(),
        integer,
    })
}

/// The dimension of a parameter's field (for unit conversions when rewriting).
fn dimension_of(tree: &Node, path: &str) -> Option<units::Dimension> {
    quantity(tree, path).and_then(|(_, b)| b.dim)
}

/// `v` rounded to [`SIGNIFICANT_DIGITS`].
pub fn round_significant(v: f64) -> f64 {
    if v == 0.0 || !v.is_finite() {
        return v;
    }
    let e = v.abs().log10().floor() as i32;
    let scale = 10f64.powi(SIGNIFICANT_DIGITS - 1 - e);
    (v * scale).round() / scale
}

/// `v` (SI) in the parameter's unit, rounded to a step of a thousandth of the range's order of
/// magnitude (4 significant digits of its width; a whole number for an integer field), kept
/// within the range, back in SI: the value a candidate is run with.
fn rounded_si(p: &Parameter, dim: Option<units::Dimension>, v: f64) -> f64 {
    let f = p.factor(dim);
    let (lo, hi, x) = (p.lo_si / f, p.hi_si / f, v / f);
    let step = if p.integer {
        1.0
    } else {
        10f64.powi((hi - lo).log10().floor() as i32 - (SIGNIFICANT_DIGITS - 1))
    };
    let r = if step.is_finite() && step > 0.0 {
        // Rounded in the step's decimal digits, so that 4.52 is 4.52 and not 4.5200000001.
        let digits = (-step.log10().round()).max(0.0) as i32;
        let scale = 10f64.powi(digits);
        ((x / step).round() * step * scale).round() / scale
    } else {
        x
    };
    r.clamp(lo.min(hi), hi.max(lo)) * f
}

/// Points of a unit hypercube [0, 1]^d for the candidates: a grid for one or two dimensions
/// (`n` points for one, the nearest square for two), the first `n` points of the Halton sequence
/// (bases 2, 3, 5, ...) with a seeded digit scramble beyond.
pub fn unit_points(d: usize, n: usize, seed: u64) -> Vec<Vec<f64>> {
    let n = n.clamp(1, MAX_CANDIDATES);
    match d {
        0 => Vec::new(),
        1 => (0..n)
            .map(|i| {
                vec![if n == 1 {
                    0.5
                } else {
                    i as f64 / (n - 1) as f64
                }]
            })
            .collect(),
        2 => {
            let k = ((n as f64).sqrt().round() as usize).max(2);
            let mut out = Vec::with_capacity(k * k);
            for i in 0..k {
                for j in 0..k {
                    out.push(vec![i as f64 / (k - 1) as f64, j as f64 / (k - 1) as f64]);
                }
            }
            out
        }
        _ => {
            const PRIMES: [u64; MAX_PARAMETERS] = [2, 3, 5, 7, 11, 13, 17, 19];
            (0..n)
                .map(|i| {
                    (0..d)
                        .map(|k| scrambled_radical_inverse(i as u64 + 1, PRIMES[k % 8], seed, k))
                        .collect()
                })
                .collect()
        }
    }
}

/// The radical inverse of `i` in `base`, rotated by a seeded offset modulo 1 (Cranley-Patterson
/// rotation: the points keep their spacing; seed 0 is the plain Halton sequence).
fn scrambled_radical_inverse(mut i: u64, base: u64, seed: u64, dim: usize) -> f64 {
    let mut f = 1.0 / base as f64;
    let mut r = 0.0;
    while i > 0 {
        r += (i % base) as f64 * f;
        i /= base;
        f /= base as f64;
    }
    if seed == 0 {
        return r;
    }
    let h = seed
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add((dim as u64).wrapping_mul(0xBF58_476D_1CE4_E5B9));
    let offset = (h >> 11) as f64 / (1u64 << 53) as f64;
    (r + offset).fract()
}

/// One point in parameter space.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    /// Its number in the sweep (0 is the committed plan's own values).
    pub index: usize,
    /// SI value per parameter, in the order of the `--vary` flags.
    pub values_si: Vec<f64>,
    /// The values as the tuned plan writes them (`"11.22 N"`), per parameter.
    pub values: Vec<String>,
    /// True for the committed plan's own values (always run, for comparison).
    pub baseline: bool,
}

/// The candidates of a sweep: the committed plan first, then `n` points mapped onto the ranges
/// (rounded to [`SIGNIFICANT_DIGITS`] in each range's unit; duplicates after rounding dropped).
pub fn candidates(
    params: &[Parameter],
    tree: &Node,
    n: usize,
    seed: u64,
) -> Result<Vec<Candidate>, TuneError> {
    if params.is_empty() {
        return Err(TuneError::Request(
            "nothing to vary: give at least one --vary PATH=LO..HI".into(),
        ));
    }
    if params.len() > MAX_PARAMETERS {
        return Err(TuneError::Request(format!(
            "{} parameters: at most {MAX_PARAMETERS} can be varied in one sweep",
            params.len()
        )));
    }
    for (i, p) in params.iter().enumerate() {
        if params[..i].iter().any(|q| q.path == p.path) {
            return Err(TuneError::Request(format!("`{}` is varied twice", p.path)));
        }
    }
    let dims: Vec<Option<units::Dimension>> =
        params.iter().map(|p| dimension_of(tree, &p.path)).collect();
    let mut out = vec![Candidate {
        index: 0,
        values_si: params.iter().map(|p| p.plan_si).collect(),
        values: Vec::new(),
        baseline: true,
    }];
    for u in unit_points(params.len(), n, seed) {
        let values_si: Vec<f64> = params
            .iter()
            .zip(&dims)
            .zip(&u)
            .map(|((p, d), t)| rounded_si(p, *d, p.lo_si + t * (p.hi_si - p.lo_si)))
            .collect();
        if out.iter().any(|c| same(&c.values_si, &values_si)) {
            continue;
        }
        out.push(Candidate {
            index: out.len(),
            values_si,
            values: Vec::new(),
            baseline: false,
        });
    }
    Ok(out)
}

fn same(a: &[f64], b: &[f64]) -> bool {
    a.iter()
        .zip(b)
        .all(|(x, y)| (x - y).abs() <= 1e-12 * x.abs().max(y.abs()).max(1e-300))
}

/// A candidate in words: `pull.force[1] = 11.22 N`, or `the committed plan`.
pub fn describe(params: &[Parameter], c: &Candidate) -> String {
    if c.baseline {
        return "the committed plan".into();
    }
    params
        .iter()
        .zip(&c.values)
        .map(|(p, v)| format!("{} = {}", p.path, v.trim_matches('"')))
        .collect::<Vec<_>>()
        .join(", ")
}

/// Where a scalar lies in the source text: byte range and quote character (if quoted).
fn scalar_span(source: &str, node: &Node) -> Option<(usize, usize, Option<char>)> {
    let line_start = if node.line <= 1 {
        0
    } else {
        let mut seen = 1;
        let mut at = None;
        for (i, c) in source.char_indices() {
            if c == '\n' {
                seen += 1;
                if seen == node.line {
                    at = Some(i + 1);
                    break;
                }
            }
        }
        at?
    };
    let line_end = source[line_start..]
        .find('\n')
        .map(|e| line_start + e)
        .unwrap_or(source.len());
    let line = &source[line_start..line_end];
    let start = line_start + line.char_indices().nth(node.column.checked_sub(1)?)?.0;
    let rest = &source[start..line_end];
    let first = rest.chars().next()?;
    match first {
        '"' => {
            let mut escaped = false;
            for (i, c) in rest.char_indices().skip(1) {
                match c {
                    '\\' if !escaped => escaped = true,
                    '"' if !escaped => return Some((start, start + i + 1, Some('"'))),
                    _ => escaped = false,
                }
            }
            None
        }
        '\'' => {
            let b = rest.as_bytes();
            let mut i = 1;
            while i < b.len() {
                if b[i] == b'\'' {
                    if b.get(i + 1) == Some(&b'\'') {
                        i += 2;
                        continue;
                    }
                    return Some((start, start + i + 1, Some('\'')));
                }
                i += 1;
            }
            None
        }
        _ => {
            let mut end = rest.len();
            for (i, c) in rest.char_indices() {
                if matches!(c, ',' | ']' | '}') || (c == '#' && rest[..i].ends_with([' ', '\t'])) {
                    end = i;
                    break;
                }
            }
            let text = rest[..end].trim_end();
            Some((start, start + text.len(), None))
        }
    }
}

/// The scalar text of a value `v` (SI) for the field at `path` whose current scalar is `old`
/// (its text and quoting): the old scalar's unit where it had one, else the plain SI number.
fn scalar_text(old_text: &str, dim: Option<units::Dimension>, v: f64) -> String {
    let (_, unit) = number_and_unit(old_text);
    match dim.and_then(|d| units::factor(d, &unit).filter(|_| !unit.is_empty())) {
        Some(f) => format!("{} {unit}", bounds::num(v / f)),
        None => bounds::num(v),
    }
}

/// The plan's text with the scalar at each `(path, value SI)` rewritten, nothing else changed
/// (comments, layout, quoting and the unit each field was written in are kept). Also returns
/// each new scalar as written. The caller loads the result like any plan: the rewrite is checked
/// here only to hit exactly the scalar the tree holds at that path.
pub fn rewrite(
    source: &str,
    tree: &Node,
    values: &[(&str, f64)],
) -> Result<(String, Vec<String>), TuneError> {
    let mut edits: Vec<(usize, usize, String)> = Vec::new();
    let mut written = Vec::new();
    for (path, v) in values {
        let fail = |why: &str| TuneError::Rewrite {
            path: path.to_string(),
            why: why.to_string(),
        };
        let node = tree.at_path(path).ok_or_else(|| fail("no such field"))?;
        let Value::Scalar { text, quoted } = &node.value else {
            return Err(fail("not a scalar"));
        };
        let (a, b, quote) = scalar_span(source, node).ok_or_else(|| fail("scalar not found"))?;
        let inner = match quote {
            Some(_) => &source[a + 1..b - 1],
            None => &source[a..b],
        };
        if inner != text || quote.is_some() != *quoted {
            return Err(fail("the scalar's text in the file is not what YAML read"));
        }
        let new = scalar_text(text, dimension_of(tree, path), *v);
        let new_scalar = match quote {
            Some(q) => format!("{q}{new}{q}"),
            None if new.contains(' ') => format!("\"{new}\""),
            None => new.clone(),
        };
        if edits.iter().any(|(x, y, _)| a < *y && *x < b) {
            return Err(fail("the same scalar is rewritten twice"));
        }
        written.push(new_scalar.clone());
        edits.push((a, b, new_scalar));
    }
    edits.sort_by_key(|e| std::cmp::Reverse(e.0));
    let mut out = source.to_string();
    for (a, b, s) in edits {
        out.replace_range(a..b, &s);
    }
    Ok((out, written))
}

/// A float that tune.json may hold as null (serde_json writes NaN and infinities as null).
fn f64_or_nan<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Option::<f64>::deserialize(d).map(|v| v.unwrap_or(f64::NAN))
}

/// What one dry run of a candidate gave (from its summary.json).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SeedResult {
    pub seed: u64,
    pub separated: bool,
    /// Why the run was stopped, if it was.
    pub stop_reason: Option<String>,
    /// How it ended (`completed`, `withdrawn`, `emergency`).
    pub end: Option<String>,
    /// Simulated time of the whole cut (s): the cut time the objective minimises.
    #[serde(deserialize_with = "f64_or_nan")]
    pub sim_time_s: f64,
    pub passages: usize,
    #[serde(deserialize_with = "f64_or_nan")]
    pub cut_deviation_rms_mm: f64,
    #[serde(deserialize_with = "f64_or_nan")]
    pub cut_deviation_max_mm: f64,
    #[serde(deserialize_with = "f64_or_nan")]
    pub peak_resistive_force_n: f64,
    #[serde(deserialize_with = "f64_or_nan")]
    pub mean_friction_force_n: f64,
    pub global_deformation_events: usize,
    pub limit_violations: usize,
    pub uncut_area_mm2: Option<f64>,
    /// Wall time of this dry run (s).
    #[serde(deserialize_with = "f64_or_nan")]
    pub wall_time_s: f64,
}

impl SeedResult {
    pub fn of(s: &crate::runner::Summary) -> SeedResult {
        SeedResult {
            seed: s.seed,
            separated: s.separated,
            stop_reason: s.stop_reason.clone(),
            end: s.end.map(str::to_string),
            sim_time_s: s.sim_time_s,
            passages: s.passages,
            cut_deviation_rms_mm: s.cut_deviation_rms_mm,
            cut_deviation_max_mm: s.cut_deviation_max_mm,
            peak_resistive_force_n: s.peak_resistive_force_n,
            mean_friction_force_n: s.mean_friction_force_n,
            global_deformation_events: s.global_deformation_events,
            limit_violations: s.limit_violations,
            uncut_area_mm2: s.uncut_area_mm2,
            wall_time_s: s.wall_time_s,
        }
    }
}

/// What a candidate must do on every seed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Constraints {
    /// Largest RMS cut deviation on any seed (mm).
    pub max_deviation_mm: f64,
    /// Largest resistive force on any seed (N): the plan's force limit.
    pub max_force_n: f64,
}

/// The objective minimised over the feasible candidates (worst seed).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Objective {
    /// The cut's simulated time (s).
    Time = 0,
    /// The RMS cut deviation (mm).
    Deviation = 1,
    /// The peak resistive force (N).
    Force = 2,
}

/// Steps in which candidates are ranked on (time s, deviation mm, force N): differences below
/// them are not results of the plan (a millisecond of a 1000 s cut, a micron of deviation).
pub const RESOLUTION: [f64; 3] = [1.0, 0.01, 0.1];

impl Objective {
    /// The objective of one seed's result.
    pub fn of(self, r: &SeedResult) -> f64 {
        match self {
            Objective::Time => r.sim_time_s,
            Objective::Deviation => r.cut_deviation_rms_mm,
            Objective::Force => r.peak_resistive_force_n,
        }
    }
}

/// A candidate's worst seed on each objective.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Worst {
    #[serde(deserialize_with = "f64_or_nan")]
    pub sim_time_s: f64,
    #[serde(deserialize_with = "f64_or_nan")]
    pub cut_deviation_rms_mm: f64,
    #[serde(deserialize_with = "f64_or_nan")]
    pub peak_resistive_force_n: f64,
}

impl Worst {
    pub fn of(results: &[SeedResult]) -> Worst {
        let max = |f: fn(&SeedResult) -> f64| results.iter().map(f).fold(f64::NAN, f64::max);
        Worst {
            sim_time_s: max(|r| r.sim_time_s),
            cut_deviation_rms_mm: max(|r| r.cut_deviation_rms_mm),
            peak_resistive_force_n: max(|r| r.peak_resistive_force_n),
        }
    }

    pub fn get(&self, o: Objective) -> f64 {
        match o {
            Objective::Time => self.sim_time_s,
            Objective::Deviation => self.cut_deviation_rms_mm,
            Objective::Force => self.peak_resistive_force_n,
        }
    }

    fn as_array(&self) -> [f64; 3] {
        [
            self.sim_time_s,
            self.cut_deviation_rms_mm,
            self.peak_resistive_force_n,
        ]
    }
}

/// Why the results of one seed break the constraints (empty: they hold).
pub fn violations(r: &SeedResult, c: &Constraints) -> Vec<String> {
    let mut v = Vec::new();
    let seed = r.seed;
    if let Some(why) = &r.stop_reason {
        v.push(format!("seed {seed}: stopped ({why})"));
    } else if !r.separated {
        v.push(format!("seed {seed}: did not separate"));
    }
    if r.global_deformation_events > 0 {
        v.push(format!(
            "seed {seed}: {} global deformation event(s)",
            r.global_deformation_events
        ));
    }
    if r.limit_violations > 0 {
        v.push(format!(
            "seed {seed}: {} limit violation(s)",
            r.limit_violations
        ));
    }
    if r.cut_deviation_rms_mm.is_nan() || r.cut_deviation_rms_mm > c.max_deviation_mm {
        v.push(format!(
            "seed {seed}: deviation {:.2} mm RMS above {:.2} mm",
            r.cut_deviation_rms_mm, c.max_deviation_mm
        ));
    }
    if r.peak_resistive_force_n.is_nan() || r.peak_resistive_force_n > c.max_force_n {
        v.push(format!(
            "seed {seed}: peak force {:.2} N above {:.2} N",
            r.peak_resistive_force_n, c.max_force_n
        ));
    }
    v
}

/// A candidate with what its dry runs gave.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Evaluated {
    #[serde(flatten)]
    pub candidate: Candidate,
    /// One entry per seed it was run on (fewer than the sweep's seeds when successive halving
    /// dropped it, or a constraint failed on an earlier seed).
    pub results: Vec<SeedResult>,
    /// A load or run error that kept it from being run (a value another rule of the plan
    /// refuses).
    pub error: Option<String>,
    /// The seeds it still had to run when it was dropped, and why.
    pub dropped: Option<String>,
    /// Every constraint it broke, seed by seed.
    pub violations: Vec<String>,
    /// Run on every seed, no constraint broken.
    pub feasible: bool,
    /// Worst seed (over the seeds it ran).
    pub worst: Option<Worst>,
    /// Not dominated in (time, deviation, peak force) by another feasible candidate.
    pub pareto: bool,
}

impl Evaluated {
    pub fn new(candidate: Candidate) -> Evaluated {
        Evaluated {
            candidate,
            results: Vec::new(),
            error: None,
            dropped: None,
            violations: Vec::new(),
            feasible: false,
            worst: None,
            pareto: false,
        }
    }

    /// Recomputes violations, feasibility and the worst seed from the results.
    pub fn judge(&mut self, c: &Constraints, seeds: u64) {
        self.violations = self.results.iter().flat_map(|r| violations(r, c)).collect();
        self.worst = if self.results.is_empty() {
            None
        } else {
            Some(Worst::of(&self.results))
        };
        self.feasible = self.error.is_none()
            && self.violations.is_empty()
            && self.results.len() as u64 == seeds;
    }

    /// Ranking key: feasible first, then the objective's worst seed, then the other two, each
    /// in steps of its [`RESOLUTION`] (1 s, 0.01 mm, 0.1 N) so that two cuts a millisecond apart
    /// tie and the next objective decides.
    fn key(&self, o: Objective) -> (u8, f64, f64, f64) {
        match (&self.worst, self.feasible) {
            (Some(w), feasible) => {
                let q = |k: usize| {
                    let v = w.as_array()[k] / RESOLUTION[k];
                    if v.is_finite() {
                        v.round()
                    } else {
                        f64::INFINITY
                    }
                };
                let main = o as usize;
                let rest: Vec<usize> = (0..3).filter(|&k| k != main).collect();
                (
                    if feasible {
                        0
                    } else if self.violations.is_empty() {
                        1
                    } else {
                        2
                    },
                    q(main),
                    q(rest[0]),
                    q(rest[1]),
                )
            }
            _ => (3, f64::INFINITY, 0.0, 0.0),
        }
    }
}

/// Marks the Pareto front of the feasible candidates (minimising all three of [`Worst`]).
pub fn mark_pareto(all: &mut [Evaluated]) {
    let points: Vec<Option<[f64; 3]>> = all
        .iter()
        .map(|e| e.worst.filter(|_| e.feasible).map(|w| w.as_array()))
        .collect();
    for (i, e) in all.iter_mut().enumerate() {
        e.pareto = match points[i] {
            Some(p) => !points.iter().enumerate().any(|(j, q)| {
                j != i
                    && q.is_some_and(|q| {
                        q.iter().zip(&p).all(|(a, b)| a <= b)
                            && q.iter().zip(&p).any(|(a, b)| a < b)
                    })
            }),
            None => false,
        };
    }
}

/// The candidates ranked best first for `o` (indices into `all`).
pub fn ranking(all: &[Evaluated], o: Objective) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..all.len()).collect();
    idx.sort_by(|&a, &b| {
        let (ka, kb) = (all[a].key(o), all[b].key(o));
        ka.0.cmp(&kb.0)
            .then(ka.1.total_cmp(&kb.1))
            .then(ka.2.total_cmp(&kb.2))
            .then(ka.3.total_cmp(&kb.3))
            .then(a.cmp(&b))
    });
    idx
}

/// Successive halving over seeds: after each seed, the candidates still in the race keep the
/// better half (ranked on the seeds run so far; at least `keep_min`), the committed plan always
/// stays. Returns the indices of `all` to run on the next seed.
pub fn survivors(all: &[Evaluated], racing: &[usize], o: Objective, keep_min: usize) -> Vec<usize> {
    let ranked: Vec<usize> = ranking(all, o)
        .into_iter()
        .filter(|i| racing.contains(i))
        .filter(|&i| all[i].error.is_none() && all[i].violations.is_empty())
        .collect();
    let keep = racing.len().div_ceil(2).max(keep_min);
    let mut out: Vec<usize> = ranked.into_iter().take(keep).collect();
    if let Some(b) = racing.iter().copied().find(|&i| all[i].candidate.baseline) {
        if !out.contains(&b) {
            out.push(b);
        }
    }
    out.sort_unstable();
    out
}

/// Which shard a candidate falls in (`--shard K/N`, K from 1): candidate i goes to shard
/// `i % N + 1`; the committed plan (0) is run by shard 1 only.
pub fn in_shard(index: usize, shard: (usize, usize)) -> bool {
    let (k, n) = shard;
    n > 0 && index % n + 1 == k
}

/// Parses `K/N` (1 <= K <= N <= 1024).
pub fn parse_shard(text: &str) -> Result<(usize, usize), TuneError> {
    let bad = || {
        TuneError::Request(format!(
            "--shard `{text}`: expected K/N with 1 <= K <= N <= 1024, e.g. 2/4"
        ))
    };
    let (k, n) = text.split_once('/').ok_or_else(bad)?;
    let k: usize = k.trim().parse().map_err(|_| bad())?;
    let n: usize = n.trim().parse().map_err(|_| bad())?;
    if k == 0 || n == 0 || k > n || n > 1024 {
        return Err(bad());
    }
    Ok((k, n))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::yaml;

    const PLAN: &str = include_str!("../tasks/foam-block.yaml");

    fn tree() -> Node {
        yaml::parse(PLAN.as_bytes()).expect("paper plan parses")
    }

    #[test]
    fn vary_reads_units_at_either_end_and_checks_the_bounds() {
        let t = tree();
        let p = resolve("pull.force[1]=4N..16N", &t).unwrap();
        assert_eq!((p.lo_si, p.hi_si), (4.0, 16.0));
        assert_eq!(p.unit, "N");
        assert_eq!(p.plan_si, 8.0);
        let k = resolve("force.k_z=2..10 (mm/s)/N", &t).unwrap();
        assert!((k.lo_si - 2e-3).abs() < 1e-15 && (k.hi_si - 10e-3).abs() < 1e-15);
        assert!((k.plan_si - 6e-3).abs() < 1e-15);
        let e = resolve("pull.force[1]=4N..16000N", &t)
            .unwrap_err()
            .to_string();
        assert!(e.contains("physical bounds"), "{e}");
        let e = resolve("pull.forse[1]=4N..16N", &t)
            .unwrap_err()
            .to_string();
        assert!(e.contains("did you mean `pull.force[1]`"), "{e}");
        let e = resolve("pull.force[1]=4mm..16mm", &t)
            .unwrap_err()
            .to_string();
        assert!(e.contains("unit of length"), "{e}");
        let e = resolve("pull.force[1]=16N..4N", &t)
            .unwrap_err()
            .to_string();
        assert!(e.contains("below the high end"), "{e}");
        assert!(split_vary("pull.force[1]").is_err());
        assert!(split_vary("pull.force[1]=4N").is_err());
    }

    #[test]
    fn a_grid_of_one_parameter_spans_the_range_in_rounded_steps() {
        let t = tree();
        let p = resolve("pull.force[1]=4N..16N", &t).unwrap();
        let c = candidates(std::slice::from_ref(&p), &t, 24, 0).unwrap();
        assert!(c[0].baseline && c[0].values_si == vec![8.0]);
        // 24 grid points, none equal to 8 N after rounding to 4 digits (8 is not on the grid
        // 4 + 12 k / 23), so 25 in all.
        assert_eq!(c.len(), 25);
        assert_eq!(c[1].values_si, vec![4.0]);
        assert_eq!(c[24].values_si, vec![16.0]);
        // 4 + 12/23 = 4.52173... -> 4.52 (steps of 0.01 N: 4 digits of the 12 N width)
        assert_eq!(c[2].values_si, vec![4.52]);
        // An integer field gets whole candidates (5, 6, ... 20 without repeats).
        let m = resolve("passages.max_passages=5..20", &t).unwrap();
        assert!(m.integer);
        let c = candidates(std::slice::from_ref(&m), &t, 24, 0).unwrap();
        assert!(c.iter().all(|c| c.values_si[0].fract() == 0.0));
        assert_eq!(c.len(), 17, "the plan's 40 and 5..=20");
        let two = candidates(
            &[p, resolve("force.k_z=2..10 (mm/s)/N", &t).unwrap()],
            &t,
            24,
            0,
        )
        .unwrap();
        // sqrt(24) -> 5 per axis, 25 points, plus the plan.
        assert_eq!(two.len(), 26);
    }

    #[test]
    fn halton_points_fill_the_cube_evenly() {
        let pts = unit_points(3, 64, 7);
        assert_eq!(pts.len(), 64);
        for k in 0..3 {
            // Each axis: every eighth of [0, 1] holds some of the 64 points.
            for b in 0..8 {
                let lo = b as f64 / 8.0;
                let n = pts
                    .iter()
                    .filter(|p| p[k] >= lo && p[k] < lo + 0.125)
                    .count();
                assert!((4..=12).contains(&n), "axis {k} bin {b}: {n}");
            }
        }
    }

    #[test]
    fn rewrite_changes_only_the_scalars_and_keeps_units_and_comments() {
        let t = tree();
        let (out, written) =
            rewrite(PLAN, &t, &[("pull.force[1]", 11.25), ("force.k_z", 4.5e-3)]).unwrap();
        assert_eq!(written, vec!["\"11.25 N\"", "\"4.5 (mm/s)/N\""]);
        let changed: Vec<(&str, &str)> = PLAN
            .lines()
            .zip(out.lines())
            .filter(|(a, b)| a != b)
            .collect();
        assert_eq!(changed.len(), 2, "{changed:?}");
        assert_eq!(
            changed[0].1,
            "  k_z: \"4.5 (mm/s)/N\"     # eq. 16: zdot_T = min(0, k_z f_x)"
        );
        assert!(changed[1]
            .1
            .starts_with("  force: [0, \"11.25 N\", 0]          # f_p in O"));
        let back = yaml::parse(out.as_bytes()).unwrap();
        let v = bounds::quantities(&back, SchemaKind::Plan);
        let get = |p: &str| v.iter().find(|(q, _, _)| q == p).unwrap().1;
        assert_eq!(get("pull.force[1]"), 11.25);
        assert!((get("force.k_z") - 4.5e-3).abs() < 1e-18);
        // A plain number stays a plain number.
        let src = "a:\n  b: 0.25 # note\n";
        let tr = yaml::parse(src.as_bytes()).unwrap();
        let node = tr.at_path("a.b").unwrap();
        let (x, y, q) = scalar_span(src, node).unwrap();
        assert_eq!((&src[x..y], q), ("0.25", None));
    }

    fn result(seed: u64, time: f64, dev: f64, force: f64) -> SeedResult {
        SeedResult {
            seed,
            separated: true,
            stop_reason: None,
            end: Some("completed".into()),
            sim_time_s: time,
            passages: 10,
            cut_deviation_rms_mm: dev,
            cut_deviation_max_mm: dev * 2.0,
            peak_resistive_force_n: force,
            mean_friction_force_n: 0.1,
            global_deformation_events: 0,
            limit_violations: 0,
            uncut_area_mm2: Some(0.0),
            wall_time_s: 1.0,
        }
    }

    fn evaluated(i: usize, rs: Vec<SeedResult>) -> Evaluated {
        let mut e = Evaluated::new(Candidate {
            index: i,
            values_si: vec![i as f64],
            values: vec![],
            baseline: i == 0,
        });
        e.results = rs;
        e.judge(
            &Constraints {
                max_deviation_mm: 1.0,
                max_force_n: 25.0,
            },
            2,
        );
        e
    }

    #[test]
    fn the_worst_seed_judges_and_the_front_keeps_the_undominated() {
        let mut all = vec![
            evaluated(
                0,
                vec![result(0, 900.0, 0.3, 7.0), result(1, 950.0, 0.4, 7.5)],
            ),
            // faster, worse deviation: on the front
            evaluated(
                1,
                vec![result(0, 600.0, 0.6, 9.0), result(1, 650.0, 0.5, 9.0)],
            ),
            // dominated by 1 in every objective
            evaluated(
                2,
                vec![result(0, 700.0, 0.7, 9.5), result(1, 700.0, 0.6, 9.1)],
            ),
            // fastest but one seed breaks the deviation bound: infeasible
            evaluated(
                3,
                vec![result(0, 500.0, 0.5, 8.0), result(1, 520.0, 1.2, 8.0)],
            ),
            // one seed only: not feasible (not run on every seed)
            evaluated(4, vec![result(0, 400.0, 0.1, 5.0)]),
        ];
        assert_eq!(all[0].worst.unwrap().sim_time_s, 950.0);
        assert!(all[0].feasible && all[1].feasible && all[2].feasible);
        assert!(!all[3].feasible && all[3].violations[0].contains("seed 1: deviation 1.20 mm"));
        assert!(!all[4].feasible && all[4].violations.is_empty());
        mark_pareto(&mut all);
        let front: Vec<bool> = all.iter().map(|e| e.pareto).collect();
        assert_eq!(front, vec![true, true, false, false, false]);
        assert_eq!(ranking(&all, Objective::Time)[..3], [1, 2, 0]);
        assert_eq!(ranking(&all, Objective::Deviation)[0], 0);
        // Halving keeps the better half (2 of 4) of those still racing that broke nothing (1
        // and 2; 3 broke the deviation bound), and never drops the plan.
        let keep = survivors(&all, &[0, 1, 2, 3], Objective::Time, 1);
        assert_eq!(keep, vec![0, 1, 2]);
        let keep = survivors(&all, &[1, 2, 3], Objective::Time, 1);
        assert_eq!(keep, vec![1, 2]);
    }

    #[test]
    fn shards_split_the_candidates_without_overlap() {
        assert_eq!(parse_shard("2/4").unwrap(), (2, 4));
        for bad in ["0/4", "5/4", "x", "1/0", "1/2000"] {
            assert!(parse_shard(bad).is_err(), "{bad}");
        }
        for i in 0..50 {
            let owners = (1..=4).filter(|&k| in_shard(i, (k, 4))).count();
            assert_eq!(owners, 1);
        }
        assert!(in_shard(0, (1, 3)));
    }
}
