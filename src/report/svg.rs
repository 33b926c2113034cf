//! Small, dependency-free SVG line plots: axes with ticks and units, one polyline per series, and a
//! legend. Text is left to the viewer's fonts (no font files needed).

use std::fmt::Write as _;

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Style {
    Solid,
    Dashed,
    Dotted,
    /// A dot at every point, no connecting line (scattered measurements).
    Markers,
}

/// One data series (already in the plot's display units).
#[derive(Debug, Clone)]
pub struct Series {
    pub name: String,
    pub points: Vec<[f64; 2]>,
    pub color: String,
    pub style: Style,
    pub width: f64,
    /// Listed in the legend (series coloured by a [`ColorBar`] are not: the bar names them).
    pub in_legend: bool,
}

/// A continuous colour scale drawn beside the plot, for series coloured by [`sequential`].
#[derive(Debug, Clone)]
pub struct ColorBar {
    /// What the colour means (`passage`).
    pub label: String,
    /// The values at the scale's ends (t = 0 and t = 1 of [`sequential`]).
    pub lo: f64,
    pub hi: f64,
}

/// One panel: axis labels (with units) and its series.
#[derive(Debug, Clone)]
pub struct Panel {
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    pub color_bar: Option<ColorBar>,
}

/// Ten distinct colours for per-passage series (Tableau 10: as many as a figure draws
/// passages, so none repeats).
pub const PALETTE: [&str; 10] = [
    "#4E79A7", "#F28E2B", "#E15759", "#76B7B2", "#59A14F", "#EDC948", "#B07AA1", "#FF9DA7",
    "#9C755F", "#BAB0AC",
];

/// Stops of the viridis scale (perceptually uniform, colour-blind safe, dark to light).
const VIRIDIS: [[u8; 3]; 9] = [
    [68, 1, 84],
    [71, 44, 122],
    [59, 81, 139],
    [44, 113, 142],
    [33, 144, 141],
    [39, 173, 129],
    [92, 200, 99],
    [170, 220, 50],
    [253, 231, 37],
];

/// The colour at `t` in [0, 1] (clamped) of a sequential scale (viridis), as `#rrggbb`.
pub fn sequential(t: f64) -> String {
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let x = t * (VIRIDIS.len() - 1) as f64;
    let i = (x.floor() as usize).min(VIRIDIS.len() - 2);
    let f = x - i as f64;
    let c: Vec<u8> = (0..3)
        .map(|k| {
            let (a, b) = (f64::from(VIRIDIS[i][k]), f64::from(VIRIDIS[i + 1][k]));
            (a + (b - a) * f).round().clamp(0.0, 255.0) as u8
        })
        .collect();
    format!("#{:02x}{:02x}{:02x}", c[0], c[1], c[2])
}

/// Colours available to [`Style::Markers`] series (others fall back to the first).
pub const MARKER_COLORS: [&str; 5] = ["#D55E00", "#0072B2", "#999999", "#000000", "#009E73"];

fn marker_attrs(color: &str) -> String {
    let k = MARKER_COLORS.iter().position(|c| *c == color).unwrap_or(0);
    format!(r#" marker-start="url(#dot{k})" marker-mid="url(#dot{k})" marker-end="url(#dot{k})""#)
}

const WIDTH: f64 = 960.0;
const PANEL_H: f64 = 380.0;
const LEFT: f64 = 90.0;
const RIGHT: f64 = 720.0;
const TOP_PAD: f64 = 50.0;
const BOTTOM_PAD: f64 = 60.0;

/// Escapes text for XML content and attribute values.
pub fn esc(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&apos;"),
            c if (c as u32) < 0x20 && c != '\n' && c != '\t' => {}
            c => o.push(c),
        }
    }
    o
}

/// "Nice" tick positions (1, 2, 5 x 10^k steps) covering [lo, hi].
pub fn nice_ticks(lo: f64, hi: f64, target: usize) -> Vec<f64> {
    if !(lo.is_finite() && hi.is_finite()) || hi <= lo || target == 0 {
        return Vec::new();
    }
    let raw = (hi - lo) / target as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let start = (lo / step).ceil() * step;
    let mut ticks = Vec::new();
    let mut k = 0.0;
    while start + k * step <= hi + step * 1e-9 && ticks.len() < 100 {
        let v = start + k * step;
        ticks.push(if v.abs() < step * 1e-9 { 0.0 } else { v });
        k += 1.0;
    }
    ticks
}

fn fmt_tick(v: f64) -> String {
    let s = format!("{v:.6}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" {
        "0".into()
    } else {
        s.to_string()
    }
}

/// Data range of the finite points of all series, padded; a degenerate range is widened.
fn range(series: &[Series], axis: usize) -> (f64, f64) {
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for s in series {
        for p in &s.points {
            let v = p[axis];
            if v.is_finite() {
                lo = lo.min(v);
                hi = hi.max(v);
            }
        }
    }
    if !lo.is_finite() || !hi.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-12 {
        let d = if lo.abs() > 1e-12 {
            lo.abs() * 0.1
        } else {
            1.0
        };
        return (lo - d, hi + d);
    }
    let pad = (hi - lo) * 0.05;
    (lo - pad, hi + pad)
}

/// Renders panels stacked vertically under one title, as a standalone SVG document.
pub fn render(title: &str, subtitle: &str, panels: &[Panel]) -> String {
    let n = panels.len().max(1) as f64;
    let height = 40.0 + n * PANEL_H;
    let mut o = String::new();
    let _ = writeln!(o, r#"<?xml version="1.0" encoding="UTF-8"?>"#);
    let _ = writeln!(
        o,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{WIDTH}" height="{height}" viewBox="0 0 {WIDTH} {height}" font-family="sans-serif" font-size="13">"#
    );
    let _ = writeln!(o, "<title>{}</title>", esc(title));
    // One dot marker per colour used by marker series (markers inherit no stroke colour in SVG 1.1).
    let _ = writeln!(o, "<defs>");
    for (k, c) in MARKER_COLORS.iter().enumerate() {
        let _ = writeln!(
            o,
            r#"<marker id="dot{k}" viewBox="0 0 6 6" refX="3" refY="3" markerWidth="6" markerHeight="6" markerUnits="userSpaceOnUse"><circle cx="3" cy="3" r="2.2" fill="{c}"/></marker>"#
        );
    }
    let _ = writeln!(o, "</defs>");
    let _ = writeln!(
        o,
        r#"<rect x="0" y="0" width="{WIDTH}" height="{height}" fill="white"/>"#
    );
    let _ = writeln!(
        o,
        r#"<text x="{}" y="22" text-anchor="middle" font-size="16" font-weight="bold">{}</text>"#,
        WIDTH / 2.0,
        esc(title)
    );
    if !subtitle.is_empty() {
        let _ = writeln!(
            o,
            r##"<text x="{}" y="38" text-anchor="middle" fill="#a00">{}</text>"##,
            WIDTH / 2.0,
            esc(subtitle)
        );
    }
    for (i, panel) in panels.iter().enumerate() {
        render_panel(&mut o, panel, i, 40.0 + i as f64 * PANEL_H);
    }
    o.push_str("</svg>\n");
    o
}

fn render_panel(o: &mut String, panel: &Panel, index: usize, y0: f64) {
    let top = y0 + TOP_PAD - 30.0;
    let bottom = y0 + PANEL_H - BOTTOM_PAD;
    let (xlo, xhi) = range(&panel.series, 0);
    let (ylo, yhi) = range(&panel.series, 1);
    let sx = |x: f64| LEFT + (x - xlo) / (xhi - xlo) * (RIGHT - LEFT);
    let sy = |y: f64| bottom - (y - ylo) / (yhi - ylo) * (bottom - top);
    let _ = writeln!(o, r#"<g class="panel">"#);
    let _ = writeln!(
        o,
        r##"<rect x="{LEFT}" y="{top}" width="{}" height="{}" fill="none" stroke="#444"/>"##,
        RIGHT - LEFT,
        bottom - top
    );
    for t in nice_ticks(xlo, xhi, 8) {
        let x = sx(t);
        let _ = writeln!(
            o,
            r##"<line x1="{x:.2}" y1="{top}" x2="{x:.2}" y2="{bottom}" stroke="#ddd"/><text x="{x:.2}" y="{:.2}" text-anchor="middle">{}</text>"##,
            bottom + 16.0,
            fmt_tick(t)
        );
    }
    for t in nice_ticks(ylo, yhi, 6) {
        let y = sy(t);
        let _ = writeln!(
            o,
            r##"<line x1="{LEFT}" y1="{y:.2}" x2="{RIGHT}" y2="{y:.2}" stroke="#ddd"/><text x="{:.2}" y="{:.2}" text-anchor="end">{}</text>"##,
            LEFT - 6.0,
            y + 4.0,
            fmt_tick(t)
        );
    }
    let _ = writeln!(
        o,
        r#"<text class="x-label" x="{:.2}" y="{:.2}" text-anchor="middle">{}</text>"#,
        (LEFT + RIGHT) / 2.0,
        bottom + 40.0,
        esc(&panel.x_label)
    );
    let cy = (top + bottom) / 2.0;
    let _ = writeln!(
        o,
        r#"<text class="y-label" x="24" y="{cy:.2}" text-anchor="middle" transform="rotate(-90 24 {cy:.2})">{}</text>"#,
        esc(&panel.y_label)
    );
    let drawn: Vec<&Series> = panel
        .series
        .iter()
        .filter(|s| {
            s.points
                .iter()
                .any(|p| p[0].is_finite() && p[1].is_finite())
        })
        .collect();
    if drawn.is_empty() {
        let _ = writeln!(
            o,
            r##"<text x="{:.2}" y="{cy:.2}" text-anchor="middle" fill="#888">no data recorded</text>"##,
            (LEFT + RIGHT) / 2.0
        );
    }
    for s in &drawn {
        let mut pts = String::new();
        for p in s
            .points
            .iter()
            .filter(|p| p[0].is_finite() && p[1].is_finite())
        {
            let _ = write!(pts, "{:.2},{:.2} ", sx(p[0]), sy(p[1]));
        }
        let (stroke, extra) = match s.style {
            Style::Solid => (s.color.as_str(), String::new()),
            Style::Dashed => (s.color.as_str(), r#" stroke-dasharray="8 5""#.to_string()),
            Style::Dotted => (s.color.as_str(), r#" stroke-dasharray="2 4""#.to_string()),
            Style::Markers => ("none", marker_attrs(&s.color)),
        };
        let _ = writeln!(
            o,
            r#"<polyline data-series="{}" points="{}" fill="none" stroke="{stroke}" stroke-width="{}"{extra}><title>{}</title></polyline>"#,
            esc(&s.name),
            pts.trim_end(),
            s.width,
            esc(&s.name)
        );
    }
    // Legend to the right of the plot area.
    let _ = writeln!(o, r#"<g class="legend">"#);
    let listed: Vec<&&Series> = drawn.iter().filter(|s| s.in_legend).collect();
    for (k, s) in listed.iter().enumerate() {
        let y = top + 12.0 + k as f64 * 20.0;
        let dash = match s.style {
            Style::Solid => "",
            Style::Dashed => r#" stroke-dasharray="8 5""#,
            Style::Dotted => r#" stroke-dasharray="2 4""#,
            Style::Markers => {
                let _ = writeln!(
                    o,
                    r#"<circle cx="{:.2}" cy="{y:.2}" r="3" fill="{}"/><text x="{:.2}" y="{:.2}">{}</text>"#,
                    RIGHT + 30.0,
                    esc(&s.color),
                    RIGHT + 52.0,
                    y + 4.0,
                    esc(&s.name)
                );
                continue;
            }
        };
        let _ = writeln!(
            o,
            r#"<line x1="{:.2}" y1="{y:.2}" x2="{:.2}" y2="{y:.2}" stroke="{}" stroke-width="{}"{dash}/><text x="{:.2}" y="{:.2}">{}</text>"#,
            RIGHT + 15.0,
            RIGHT + 45.0,
            esc(&s.color),
            s.width.max(2.0),
            RIGHT + 52.0,
            y + 4.0,
            esc(&s.name)
        );
    }
    if let Some(bar) = &panel.color_bar {
        color_bar(
            o,
            bar,
            index,
            top + 12.0 + listed.len() as f64 * 20.0 + 10.0,
            bottom,
        );
    }
    let _ = writeln!(o, "</g>\n</g>");
}

/// A vertical colour bar right of the plot, from `y_top` down to at most `y_bottom`: the scale's
/// `hi` at the top, `lo` at the bottom, its label above.
fn color_bar(o: &mut String, bar: &ColorBar, index: usize, y_top: f64, y_bottom: f64) {
    let id = format!("colorbar{index}");
    let (x, w) = (RIGHT + 20.0, 16.0);
    let top = y_top + 16.0;
    let h = (y_bottom - top).clamp(40.0, 220.0);
    let _ = writeln!(
        o,
        r#"<defs><linearGradient id="{id}" x1="0" y1="1" x2="0" y2="0">"#
    );
    for k in 0..=8 {
        let t = f64::from(k) / 8.0;
        let _ = writeln!(
            o,
            r#"<stop offset="{t:.3}" stop-color="{}"/>"#,
            sequential(t)
        );
    }
    let _ = writeln!(o, "</linearGradient></defs>");
    let _ = writeln!(
        o,
        r##"<g class="color-bar"><text x="{x:.2}" y="{:.2}">{}</text><rect x="{x:.2}" y="{top:.2}" width="{w}" height="{h:.2}" fill="url(#{id})" stroke="#444"/><text x="{:.2}" y="{:.2}">{}</text><text x="{:.2}" y="{:.2}">{}</text></g>"##,
        top - 6.0,
        esc(&bar.label),
        x + w + 6.0,
        top + 10.0,
        fmt_tick(bar.hi),
        x + w + 6.0,
        top + h,
        fmt_tick(bar.lo)
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_one_two_five_steps_covering_the_range() {
        assert_eq!(
            nice_ticks(0.0, 10.0, 5),
            vec![0.0, 2.0, 4.0, 6.0, 8.0, 10.0]
        );
        // raw step 0.25 -> 0.5; ticks inside [-0.3, 0.7].
        assert_eq!(nice_ticks(-0.3, 0.7, 4), vec![0.0, 0.5]);
        // raw step 17.5 -> 20.
        assert_eq!(nice_ticks(13.0, 83.0, 4), vec![20.0, 40.0, 60.0, 80.0]);
        assert!(nice_ticks(1.0, 1.0, 5).is_empty());
        assert!(nice_ticks(f64::NAN, 1.0, 5).is_empty());
        assert_eq!(fmt_tick(0.30000000000000004), "0.3");
        assert_eq!(fmt_tick(-0.0), "0");
    }

    #[test]
    fn the_sequential_scale_runs_from_its_first_stop_to_its_last_getting_lighter() {
        assert_eq!(sequential(0.0), "#440154");
        assert_eq!(sequential(1.0), "#fde725");
        assert_eq!(sequential(-3.0), "#440154");
        assert_eq!(sequential(f64::NAN), "#440154");
        // Halfway between stops 4 and 5 (t = 4.5 / 8): the rounded mean of the two.
        assert_eq!(sequential(4.5 / 8.0), "#249f87");
        // Luminance rises monotonically: passages later in the run are lighter.
        let lum = |c: &str| {
            let v = |i: usize| f64::from(u8::from_str_radix(&c[i..i + 2], 16).unwrap_or(0));
            0.2126 * v(1) + 0.7152 * v(3) + 0.0722 * v(5)
        };
        let l: Vec<f64> = (0..=20)
            .map(|k| lum(&sequential(f64::from(k) / 20.0)))
            .collect();
        assert!(l.windows(2).all(|w| w[1] > w[0]), "{l:?}");
        // The qualitative palette has no repeats.
        let mut p = PALETTE.to_vec();
        p.sort_unstable();
        p.dedup();
        assert_eq!(p.len(), PALETTE.len());
    }

    #[test]
    fn text_is_escaped_for_xml() {
        assert_eq!(esc("a<b & \"c\"\u{1}"), "a&lt;b &amp; &quot;c&quot;");
    }

    #[test]
    fn non_finite_points_are_skipped_and_empty_panels_say_so() {
        let panel = Panel {
            x_label: "x (m)".into(),
            y_label: "y (m)".into(),
            series: vec![Series {
                name: "s".into(),
                points: vec![[0.0, 0.0], [f64::NAN, 1.0], [1.0, 1.0]],
                color: "#000000".into(),
                style: Style::Solid,
                width: 1.0,
                in_legend: true,
            }],
            color_bar: None,
        };
        let svg = render("t", "", &[panel]);
        let line = svg
            .lines()
            .find(|l| l.starts_with("<polyline"))
            .unwrap_or_default();
        // Two finite points: corners of the padded plot area (5 % padding on each side).
        let w = RIGHT - LEFT;
        let x0 = LEFT + w * 0.05 / 1.1;
        let x1 = LEFT + w * 1.05 / 1.1;
        assert!(line.contains(&format!("points=\"{x0:.2},")), "{line}");
        assert!(line.contains(&format!(" {x1:.2},")), "{line}");
        let empty = render(
            "t",
            "",
            &[Panel {
                x_label: "x".into(),
                y_label: "y".into(),
                series: vec![],
                color_bar: None,
            }],
        );
        assert!(empty.contains("no data recorded"));
    }
}
