//! The report of a `softcut tune` sweep: pareto.svg (every candidate's worst seed, time against
//! deviation and against peak force, the Pareto front, the committed plan and the winner) and
//! index.html (the verdict, the figure, then every candidate rounded, in mm, N and s).

use std::fmt::Write as _;

use super::svg::{self, esc, Panel, Series, Style};
use crate::tune::{Constraints, Evaluated, Objective, Parameter};

/// What the report needs of a sweep (tune.json's fields).
pub struct Sweep<'a> {
    pub plan_file: &'a str,
    pub parameters: &'a [Parameter],
    pub candidates: &'a [Evaluated],
    pub baseline: Option<usize>,
    pub chosen: Option<usize>,
    pub objective: Objective,
    pub constraints: Constraints,
    pub seeds: usize,
    pub vision_model: &'a str,
    pub sweep_wall_time_s: f64,
    pub confirm_wall_time_s: f64,
    pub dry_runs: usize,
    pub jobs: usize,
    pub machine: String,
    pub confirmed: bool,
    pub improvement: Option<f64>,
}

const FEASIBLE: &str = "#0072B2";
const OTHER: &str = "#999999";
const FRONT: &str = "#D55E00";
const PLAN: &str = "#000000";
const CHOSEN: &str = "#009E73";

fn points(
    s: &Sweep,
    pick: impl Fn(usize, &Evaluated) -> bool,
    y: fn(&crate::tune::Worst) -> f64,
) -> Vec<[f64; 2]> {
    s.candidates
        .iter()
        .enumerate()
        .filter(|(i, e)| pick(*i, e))
        .filter_map(|(_, e)| e.worst.map(|w| [w.sim_time_s, y(&w)]))
        .filter(|p| p[0].is_finite() && p[1].is_finite())
        .collect()
}

fn panel(s: &Sweep, y_label: &str, y: fn(&crate::tune::Worst) -> f64) -> Panel {
    let series = |name: &str, color: &str, style: Style, width: f64, pts: Vec<[f64; 2]>| Series {
        name: name.to_string(),
        points: pts,
        color: color.to_string(),
        style,
        width,
        in_legend: true,
    };
    let front = points(s, |_, e| e.pareto, y);
    let mut out = vec![
        series(
            "broke a constraint / dropped",
            OTHER,
            Style::Markers,
            1.0,
            points(s, |_, e| !e.feasible, y),
        ),
        series(
            "met every constraint",
            FEASIBLE,
            Style::Markers,
            1.0,
            points(s, |_, e| e.feasible && !e.pareto, y),
        ),
        // The front is over three objectives: in each panel its points, not a line through them.
        series(
            "Pareto front (time, deviation, force)",
            FRONT,
            Style::Markers,
            1.0,
            front,
        ),
    ];
    if let Some(b) = s.baseline {
        out.push(series(
            "committed plan",
            PLAN,
            Style::Markers,
            1.0,
            points(s, |i, _| i == b, y),
        ));
    }
    if let Some(c) = s.chosen {
        out.push(series(
            "chosen",
            CHOSEN,
            Style::Markers,
            1.0,
            points(s, |i, _| i == c, y),
        ));
    }
    out.retain(|x| !x.points.is_empty());
    Panel {
        x_label: "cut time, worst seed (s)".into(),
        y_label: y_label.into(),
        series: out,
        color_bar: None,
    }
}

/// pareto.svg.
pub fn pareto_svg(s: &Sweep) -> String {
    let names: Vec<&str> = s.parameters.iter().map(|p| p.path.as_str()).collect();
    svg::render(
        &format!("softcut tune: {}", s.plan_file),
        &format!(
            "varying {}; each point a candidate's worst of {} seed(s), model mismatch on",
            names.join(", "),
            s.seeds
        ),
        &[
            panel(s, "cut deviation RMS, worst seed (mm)", |w| {
                w.cut_deviation_rms_mm
            }),
            panel(s, "peak resistive force, worst seed (N)", |w| {
                w.peak_resistive_force_n
            }),
        ],
    )
}

fn value_cells(s: &Sweep, e: &Evaluated) -> String {
    let mut o = String::new();
    for k in 0..s.parameters.len() {
        let v = e
            .candidate
            .values
            .get(k)
            .map(|v| v.trim_matches('"').to_string())
            .unwrap_or_default();
        let plan = if e.candidate.baseline { " (plan)" } else { "" };
        let _ = write!(o, "<td>{}{plan}</td>", esc(&v));
    }
    o
}

/// index.html.
pub fn index_html(s: &Sweep) -> String {
    let mut o = String::new();
    let _ = write!(
        o,
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>softcut tune: {}</title>\n<style>body{{font-family:sans-serif;max-width:1000px;margin:auto}}table{{border-collapse:collapse;margin:1em 0}}td,th{{border:1px solid #bbb;padding:3px 8px;text-align:left}}td.num{{text-align:right}}.verdict{{font-size:1.2em;padding:.5em;border-left:6px solid #a00}}.verdict.ok{{border-color:#2a2}}img{{max-width:100%;border:1px solid #ddd}}tr.front td{{background:#fff3e8}}</style></head><body>\n<h1>softcut tune</h1>\n<p>Plan: <code>{}</code></p>\n",
        esc(s.plan_file),
        esc(s.plan_file)
    );
    let feasible = s.candidates.iter().filter(|e| e.feasible).count();
    let verdict = match s.chosen.and_then(|i| s.candidates.get(i)) {
        Some(e) => {
            let w = e.worst.unwrap_or(crate::tune::Worst {
                sim_time_s: f64::NAN,
                cut_deviation_rms_mm: f64::NAN,
                peak_resistive_force_n: f64::NAN,
            });
            format!(
                "<div class=\"verdict ok\">Chosen: candidate {} ({}): worst seed {:.0} s, {:.2} mm RMS, {:.1} N{}{}. Written to tuned.yaml.</div>",
                e.candidate.index,
                esc(&crate::tune::describe(s.parameters, &e.candidate)),
                w.sim_time_s,
                w.cut_deviation_rms_mm,
                w.peak_resistive_force_n,
                if s.confirmed { ", confirmed with the image pipeline" } else { "" },
                s.improvement
                    .map(|r| format!("; {:?} x {r:.3} of the committed plan's", s.objective))
                    .unwrap_or_default()
            )
        }
        None => "<div class=\"verdict\">No candidate met every constraint on every seed (or the sweep is a share or was interrupted): no tuned plan.</div>".to_string(),
    };
    o.push_str(&verdict);
    let _ = write!(
        o,
        "\n<p>{} candidate(s), {feasible} met every constraint on all {} seed(s). Minimising the worst seed's {:?}; constraints: separation, no global deformation, no limit violation, deviation &le; {:.2} mm RMS, peak force &le; {:.1} N. {} dry runs (vision model: {}) in {:.0} s, confirmation {:.0} s, on {} job(s), {}.</p>\n<p><img src=\"pareto.svg\" alt=\"Pareto front\"></p>\n",
        s.candidates.len(),
        s.seeds,
        s.objective,
        s.constraints.max_deviation_mm,
        s.constraints.max_force_n,
        s.dry_runs,
        esc(s.vision_model),
        s.sweep_wall_time_s,
        s.confirm_wall_time_s,
        s.jobs,
        esc(&s.machine)
    );
    o.push_str("<table><tr><th>#</th>");
    for p in s.parameters {
        let _ = write!(o, "<th>{}</th>", esc(&p.path));
    }
    o.push_str("<th>seeds run</th><th>time (s)</th><th>deviation (mm RMS)</th><th>peak force (N)</th><th>verdict</th></tr>\n");
    for e in s.candidates {
        let (t, d, f) = match e.worst {
            Some(w) => (
                format!("{:.0}", w.sim_time_s),
                format!("{:.2}", w.cut_deviation_rms_mm),
                format!("{:.1}", w.peak_resistive_force_n),
            ),
            None => ("".into(), "".into(), "".into()),
        };
        let verdict = if let Some(err) = &e.error {
            format!("not run: {err}")
        } else if e.feasible {
            if e.pareto {
                "on the front".into()
            } else {
                "met every constraint".into()
            }
        } else if !e.violations.is_empty() {
            e.violations.join("; ")
        } else {
            e.dropped
                .clone()
                .unwrap_or_else(|| "not run on every seed".into())
        };
        let _ = writeln!(
            o,
            "<tr{}><td>{}</td>{}<td class=\"num\">{}</td><td class=\"num\">{t}</td><td class=\"num\">{d}</td><td class=\"num\">{f}</td><td>{}</td></tr>",
            if e.pareto { " class=\"front\"" } else { "" },
            e.candidate.index,
            value_cells(s, e),
            e.results.len(),
            esc(&verdict)
        );
    }
    o.push_str(
        "</table>\n<p>Every candidate's per-seed results are in tune.json.</p>\n</body></html>\n",
    );
    o
}
