//! `softcut diff OLD NEW`: what a plan change does, physically.
//!
//! Files are compared by meaning, not by text: every bounded quantity (the rows of
//! `plan::bounds`, with their units) is compared in SI, so `"200 mm"` -> `"0.2 m"` is no change and
//! `"8 N"` -> `"12 N"` is shown in newtons with its relative change; every other leaf (a curve
//! coefficient, a file reference, a flag) is compared as the JSON value YAML gives it. The plan
//! files are paired, and their calibration files by kind (in the order the loads read them). The
//! consequences are the two kinematic checks (`feasibility::check`) side by side. Pure: the
//! loads, the checks and any dry runs are the caller's.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::feasibility::Feasibility;
use crate::plan::bounds;
use crate::plan::check::to_json;
use crate::plan::yaml::{self, Node, Value};
use crate::plan::{kind_of_bytes, Loaded, SchemaKind, SourceFile};

/// One field that differs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FieldChange {
    /// Field path as validate's diagnostics name it (`pull.force[1]`).
    pub path: String,
    /// The value as the file writes it (`"450 mm"`, `0.2`); null where the field is absent.
    pub old: Option<String>,
    pub new: Option<String>,
    /// SI values of a quantity (compared), in `si_unit`.
    pub old_si: Option<f64>,
    pub new_si: Option<f64>,
    /// The SI unit of `old_si` and `new_si` (`m`, `N`, `s`); null for a plain number.
    pub si_unit: Option<String>,
    /// Line of the field in the new file (the old one's where it was removed).
    pub line: usize,
}

impl FieldChange {
    /// `(new - old) / |old|` of a quantity, when both exist and old is not 0.
    pub fn relative(&self) -> Option<f64> {
        match (self.old_si, self.new_si) {
            (Some(o), Some(n)) if o != 0.0 => Some((n - o) / o.abs()),
            _ => None,
        }
    }
}

/// One pair of files (the plans, or the calibration files of one role).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FileDiff {
    /// `plan`, `robot`, `cell`, `camera`, `force-sensor`.
    pub kind: String,
    /// What the plans read the files as: `plan`, `cell`, `cutter`, `puller` (`cutter, puller`
    /// for one robot file serving both), `camera`, `force_sensor`.
    pub role: String,
    /// Null when the new plan reads a file of a kind the old one did not (or the reverse).
    pub old_file: Option<String>,
    pub new_file: Option<String>,
    pub old_sha256: Option<String>,
    pub new_sha256: Option<String>,
    /// Whether the bytes differ.
    pub changed: bool,
    /// The fields that differ in meaning (empty for a change of comments or layout only).
    pub fields: Vec<FieldChange>,
}

/// What `softcut plan` says of one side.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Consequences {
    pub feasible: bool,
    /// How many problems `softcut plan` lists.
    pub problem_count: usize,
    pub curve_length_m: f64,
    /// Passages in the schedule.
    pub passages: usize,
    /// Sum of the scheduled passages' durations (s).
    pub scheduled_time_s: f64,
    pub min_joint_margin_rad: f64,
    pub max_joint_speed_ratio: f64,
    pub min_manipulability: f64,
}

impl Consequences {
    pub fn of(c: &Feasibility) -> Consequences {
        Consequences {
            feasible: c.feasible,
            problem_count: c.problems.len(),
            curve_length_m: c.curve_length_m,
            passages: c.passages.len(),
            scheduled_time_s: c.passages.iter().map(|p| p.duration_s).sum(),
            min_joint_margin_rad: c.min_joint_margin_rad,
            max_joint_speed_ratio: c.max_joint_speed_ratio,
            min_manipulability: c.min_manipulability,
        }
    }
}

/// The whole comparison.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlanDiff {
    pub files: Vec<FileDiff>,
    /// The kinematic checks of both plans (null when two calibration files were compared).
    pub old: Option<Consequences>,
    pub new: Option<Consequences>,
}

impl PlanDiff {
    /// Number of fields that differ over all files.
    pub fn field_count(&self) -> usize {
        self.files.iter().map(|f| f.fields.len()).sum()
    }
}

/// One side of a plan comparison: the load, the directory its calibration references were
/// resolved from (the plan's own, or the one the load was given), and its check.
pub struct Side<'a> {
    pub loaded: &'a Loaded,
    pub base: &'a std::path::Path,
    pub check: &'a Feasibility,
}

/// Compares two loaded, checked plans.
pub fn diff(old: Side, new: Side) -> PlanDiff {
    PlanDiff {
        files: pair_files(&old, &new)
            .into_iter()
            .map(|(role, kind, o, n)| file_diff(role, kind, o, n))
            .collect(),
        old: Some(Consequences::of(old.check)),
        new: Some(Consequences::of(new.check)),
    }
}

/// Compares two calibration files of one kind (validated by the caller).
pub fn diff_files(kind: SchemaKind, old: &SourceFile, new: &SourceFile) -> PlanDiff {
    PlanDiff {
        files: vec![file_diff(
            kind.name().to_string(),
            kind,
            Some(old),
            Some(new),
        )],
        old: None,
        new: None,
    }
}

/// The calibration roles of a plan file (`calibration.<role>`), in the order they are shown.
const ROLES: [&str; 5] = ["cell", "cutter", "puller", "camera", "force_sensor"];

/// The file a load read for each calibration role: the one at the path the loader resolved the
/// plan's reference to (`base` joined with it).
fn by_role<'a>(
    loaded: &'a Loaded,
    base: &std::path::Path,
) -> Vec<(&'static str, Option<&'a SourceFile>)> {
    let refs = loaded
        .files
        .first()
        .and_then(|f| yaml::parse(&f.bytes).ok())
        .map(|t| to_json(&t));
    ROLES
        .iter()
        .map(|role| {
            let r = refs
                .as_ref()
                .and_then(|j| j.get("calibration"))
                .and_then(|c| c.get(*role))
                .and_then(|v| v.as_str());
            let file = r.and_then(|r| {
                let at = base.join(r);
                loaded.files.iter().skip(1).find(|f| f.path == at)
            });
            (*role, file)
        })
        .collect()
}

/// One pair of files to compare: role, kind, old, new.
type Pair<'a> = (
    String,
    SchemaKind,
    Option<&'a SourceFile>,
    Option<&'a SourceFile>,
);

/// The plans first, then the calibration files paired by role; roles the same pair of files
/// serves (one robot file for both arms) are listed once, their names joined.
fn pair_files<'a>(old: &Side<'a>, new: &Side<'a>) -> Vec<Pair<'a>> {
    let mut out: Vec<Pair<'a>> = vec![(
        "plan".into(),
        SchemaKind::Plan,
        old.loaded.files.first(),
        new.loaded.files.first(),
    )];
    let same = |a: Option<&SourceFile>, b: Option<&SourceFile>| match (a, b) {
        (Some(a), Some(b)) => a.path == b.path && a.sha256 == b.sha256,
        (None, None) => true,
        _ => false,
    };
    for ((role, o), (_, n)) in by_role(old.loaded, old.base)
        .into_iter()
        .zip(by_role(new.loaded, new.base))
    {
        if o.is_none() && n.is_none() {
            continue;
        }
        if let Some(entry) = out
            .iter_mut()
            .skip(1)
            .find(|e| same(e.2, o) && same(e.3, n))
        {
            entry.0 = format!("{}, {role}", entry.0);
            continue;
        }
        let kind = o
            .or(n)
            .map(|f| kind_of_bytes(&f.bytes))
            .unwrap_or(SchemaKind::Plan);
        out.push((role.to_string(), kind, o, n));
    }
    out
}

fn file_diff(
    role: String,
    kind: SchemaKind,
    old: Option<&SourceFile>,
    new: Option<&SourceFile>,
) -> FileDiff {
    let tree = |f: Option<&SourceFile>| f.and_then(|f| yaml::parse(&f.bytes).ok());
    let (ot, nt) = (tree(old), tree(new));
    let changed = old.map(|f| &f.sha256) != new.map(|f| &f.sha256);
    let fields = if changed {
        field_changes(kind, ot.as_ref(), nt.as_ref())
    } else {
        Vec::new()
    };
    let shown = |f: &SourceFile| crate::lock::lexical_normal(&f.path).display().to_string();
    FileDiff {
        kind: kind.name().to_string(),
        role,
        old_file: old.map(shown),
        new_file: new.map(shown),
        old_sha256: old.map(|f| f.sha256.clone()),
        new_sha256: new.map(|f| f.sha256.clone()),
        changed,
        fields,
    }
}

/// What one side holds at a path: a quantity (SI, its row, its text as written) or any other
/// leaf; each with its line.
enum Leaf<'b> {
    Quantity(f64, &'b bounds::Bound, String, usize),
    Other(serde_json::Value, usize),
}

fn leaves(kind: SchemaKind, tree: Option<&Node>) -> BTreeMap<String, Leaf<'static>> {
    let mut out = BTreeMap::new();
    let Some(tree) = tree else {
        return out;
    };
    let mut written = BTreeMap::new();
    flatten(tree, String::new(), &mut |p, n| {
        let v = to_json(n);
        written.insert(p.clone(), (show_json(&v), n.line));
        out.insert(p, Leaf::Other(v, n.line));
    });
    for (p, v, b) in bounds::quantities(tree, kind) {
        let (text, line) = written
            .get(&p)
            .cloned()
            .unwrap_or_else(|| (b.show_si(v), 0));
        out.insert(p, Leaf::Quantity(v, b, text, line));
    }
    out
}

/// Every leaf of a tree (scalars, and empty sequences or maps) with its path.
fn flatten(n: &Node, path: String, f: &mut impl FnMut(String, &Node)) {
    match &n.value {
        Value::Map(entries) if !entries.is_empty() => {
            for (k, v) in entries {
                let p = if path.is_empty() {
                    k.name.clone()
                } else {
                    format!("{path}.{}", k.name)
                };
                flatten(v, p, f);
            }
        }
        Value::Seq(items) if !items.is_empty() => {
            for (i, v) in items.iter().enumerate() {
                flatten(v, format!("{path}[{i}]"), f);
            }
        }
        _ => f(path, n),
    }
}

/// Relative tolerance under which two SI values are the same quantity written differently.
const SAME_SI_REL: f64 = 1e-12;

fn field_changes(kind: SchemaKind, old: Option<&Node>, new: Option<&Node>) -> Vec<FieldChange> {
    let (o, n) = (leaves(kind, old), leaves(kind, new));
    let mut paths: Vec<&String> = o.keys().chain(n.keys()).collect();
    paths.sort_unstable();
    paths.dedup();
    let mut out = Vec::new();
    for p in paths {
        let (a, b) = (o.get(p), n.get(p));
        let change = match (a, b) {
            (Some(Leaf::Quantity(x, _, _, _)), Some(Leaf::Quantity(y, _, _, _)))
                if (x - y).abs() <= SAME_SI_REL * x.abs().max(y.abs()) =>
            {
                continue;
            }
            (Some(Leaf::Other(x, _)), Some(Leaf::Other(y, _))) if x == y => continue,
            (a, b) => {
                let text = |l: Option<&Leaf>| match l {
                    Some(Leaf::Quantity(_, _, t, _)) => Some(t.clone()),
                    Some(Leaf::Other(v, _)) => Some(show_json(v)),
                    None => None,
                };
                let si = |l: Option<&Leaf>| match l {
                    Some(Leaf::Quantity(v, _, _, _)) => Some(*v),
                    _ => None,
                };
                let line = |l: Option<&Leaf>| match l {
                    Some(Leaf::Quantity(_, _, _, line)) | Some(Leaf::Other(_, line)) => *line,
                    None => 0,
                };
                let si_unit = match (a, b) {
                    (_, Some(Leaf::Quantity(_, r, _, _)))
                    | (Some(Leaf::Quantity(_, r, _, _)), _) => {
                        r.dim.map(|d| d.si_unit().to_string())
                    }
                    _ => None,
                };
                FieldChange {
                    path: p.clone(),
                    old: text(a),
                    new: text(b),
                    old_si: si(a),
                    new_si: si(b),
                    si_unit,
                    line: if b.is_some() { line(b) } else { line(a) },
                }
            }
        };
        out.push(change);
    }
    out
}

fn show_json(v: &serde_json::Value) -> String {
    match v {
        serde_json::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tree(text: &str) -> Node {
        yaml::parse(text.as_bytes()).expect("yaml")
    }

    #[test]
    fn quantities_compare_in_si_and_other_leaves_as_values() {
        let old = tree(
            "pull:\n  force: [0, \"8 N\", 0]\nobject:\n  size: [\"200 mm\", \"120 mm\", \"100 mm\"]\ncurve:\n  coefficients: [0.1, 0.2]\n",
        );
        let new = tree(
            "pull:\n  force: [0, \"12 N\", 0]\nobject:\n  size: [\"0.2 m\", \"120 mm\", \"100 mm\"]\ncurve:\n  coefficients: [0.1, 0.25]\n  order: descending\n",
        );
        let c = field_changes(SchemaKind::Plan, Some(&old), Some(&new));
        let paths: Vec<&str> = c.iter().map(|f| f.path.as_str()).collect();
        // 200 mm and 0.2 m are the same length: no change.
        assert_eq!(
            paths,
            ["curve.coefficients[1]", "curve.order", "pull.force[1]"],
            "{c:#?}"
        );
        let force = &c[2];
        assert_eq!((force.old_si, force.new_si), (Some(8.0), Some(12.0)));
        assert_eq!(force.si_unit.as_deref(), Some("N"));
        assert_eq!(force.new.as_deref(), Some("12 N"));
        assert_eq!(force.relative(), Some(0.5));
        assert_eq!(force.line, 2);
        assert_eq!(c[1].old, None);
        assert_eq!(c[1].new.as_deref(), Some("descending"));
        assert_eq!(c[0].old.as_deref(), Some("0.2"));
        assert_eq!(c[0].new.as_deref(), Some("0.25"));
    }
}
