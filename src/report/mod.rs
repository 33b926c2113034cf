//! `softcut report`: the paper's Figs. 5-7 as SVG and an index.html from a recording (dry or real).
//!
//! Reads `/plan/curve`, `/control/terms` and the metadata `softcut.run` / `softcut.summary` /
//! `softcut.drops` written by [`crate::record`]. A recording cut short (no summary section, or a
//! partial last chunk) is read up to its last complete chunk, and the figures say it was truncated.
//!
//! - Fig. 5: planned curve, vision-extracted curve and the tool path of each passage in the
//!   object's x-y plane.
//! - Fig. 6 (initial cut) and Fig. 7 (propagation): resistive force and tool z against progress s
//!   along the curve, one series per passage. The initial cut is the passages up to and including
//!   the one holding the run's peak resistive force (the rupture of the skin, after which the force
//!   drops); with no force data, the first passage. Propagation is the later passages.
#![allow(non_snake_case)]

pub mod svg;
pub mod tune;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde_json::Value;

use svg::{ColorBar, Panel, Series, Style, PALETTE};

/// The files written by [`write`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ReportFiles {
    pub fig5: PathBuf,
    pub fig6: PathBuf,
    pub fig7: PathBuf,
    pub index: PathBuf,
}

/// What went wrong, naming the file.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("{path}: cannot read: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not a regular file ({kind}): softcut report reads MCAP recordings")]
    NotRegular { path: PathBuf, kind: &'static str },
    #[error("{path}: not an MCAP recording: {message}")]
    NotMcap { path: PathBuf, message: String },
    #[error("{path}: nothing to report: {what}")]
    NoData { path: PathBuf, what: String },
    #[error("{path}: cannot write: {source}")]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// One `/control/terms` sample as the report uses it (SI units, object frame O).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TermSample {
    pub t_s: f64,
    pub passage: u64,
    pub s_m: Option<f64>,
    pub p_OT: Option<[f64; 3]>,
    pub resistive_force_n: Option<f64>,
    /// The blade was on its way into or along the material (phase descend, cut or slice; true when
    /// the recording has no phase). Figures 5-7 show these samples, not the travel moves.
    pub in_material: bool,
}

/// Whether a recorded phase is one of the blade's moves in the material.
fn phase_in_material(phase: Option<&str>) -> bool {
    phase.is_none_or(|p| matches!(p, "descend" | "cut" | "slice"))
}

/// Everything the report reads from a recording.
#[derive(Debug, Clone, Default)]
pub struct RunData {
    pub curve_O: Vec<[f64; 3]>,
    /// The true cut line: the curve on the simulated block as it really lay (placed and
    /// deformed), in O (`/truth/cut_line`, once a second), the recorded one farthest from the
    /// planned curve; empty for a real cell.
    pub true_line_O: Vec<[f64; 3]>,
    /// How far that line lies from the planned curve at most, point by point (m).
    pub true_line_offset_m: f64,
    pub curve_length_m: Option<f64>,
    pub terms: Vec<TermSample>,
    /// Distinct vision-extracted cut points in O (m), in recording order.
    pub vision_O: Vec<[f64; 3]>,
    /// Metadata records by name (`softcut.run`, `softcut.summary`, `softcut.drops`).
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// Attachments: (name, media type, size in bytes).
    pub attachments: Vec<(String, String, usize)>,
    /// Messages per topic.
    pub counts: BTreeMap<String, u64>,
    /// The file has no summary section or ended inside a record.
    pub truncated: bool,
    /// Messages on the read topics whose JSON could not be used.
    pub unreadable: u64,
}

impl RunData {
    /// The run summary (metadata `softcut.summary`, key `json`), if recorded.
    pub fn summary(&self) -> Option<Value> {
        let s = self.metadata.get("softcut.summary")?.get("json")?;
        serde_json::from_str(s).ok()
    }

    /// Distinct passage indices, ascending.
    pub fn passages(&self) -> Vec<u64> {
        let mut p: Vec<u64> = self.terms.iter().map(|t| t.passage).collect();
        p.sort_unstable();
        p.dedup();
        p
    }

    /// Passages of the initial cut: up to and including the passage of the run's peak resistive
    /// force (the most negative f_x: the material resists the feed with f_x < 0); the first
    /// passage when no force was recorded.
    pub fn initial_passages(&self) -> Vec<u64> {
        let passages = self.passages();
        let peak = self
            .terms
            .iter()
            .filter_map(|t| t.resistive_force_n.map(|f| (-f, t.passage)))
            .fold(None, |acc: Option<(f64, u64)>, (f, p)| match acc {
                Some((fa, _)) if fa >= f => acc,
                _ => Some((f, p)),
            });
        match (peak, passages.first()) {
            (Some((_, p_peak)), _) => passages.into_iter().filter(|p| *p <= p_peak).collect(),
            (None, Some(first)) => vec![*first],
            (None, None) => Vec::new(),
        }
    }
}

fn num(v: &Value) -> Option<f64> {
    v.as_f64().filter(|x| x.is_finite())
}

fn point3(v: &Value) -> Option<[f64; 3]> {
    let a = v.as_array()?;
    if a.len() != 3 {
        return None;
    }
    Some([num(a.first()?)?, num(a.get(1)?)?, num(a.get(2)?)?])
}

fn points3(v: Option<&Value>) -> Vec<[f64; 3]> {
    v.and_then(|v| v.as_array())
        .map(|a| a.iter().filter_map(point3).collect())
        .unwrap_or_default()
}

/// Largest record the report accepts (one message, or one record inside a chunk). softcut's
/// records are far smaller; the bound keeps a corrupt length field from asking for a huge buffer.
const RECORD_LENGTH_LIMIT: usize = 256 << 20;

/// What kind of file `t` is, in words, for a refusal.
fn file_kind(t: std::fs::FileType) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    if t.is_dir() {
        "a directory"
    } else if t.is_fifo() {
        "a FIFO"
    } else if t.is_char_device() {
        "a character device"
    } else if t.is_block_device() {
        "a block device"
    } else if t.is_socket() {
        "a socket"
    } else {
        "not a regular file"
    }
}

/// Opens `path` for reading only if it is a regular file (checked before opening, so a FIFO,
/// a device or a directory is refused without blocking or reading without end, and again on the
/// open file), and returns it with its size at that moment: the most that will be read.
pub fn open_regular(path: &Path) -> Result<(std::fs::File, u64), ReportError> {
    use std::os::unix::fs::MetadataExt;
    let read_err = |source| ReportError::Read {
        path: path.to_path_buf(),
        source,
    };
    let before = std::fs::metadata(path).map_err(read_err)?;
    if !before.is_file() {
        return Err(ReportError::NotRegular {
            path: path.to_path_buf(),
            kind: file_kind(before.file_type()),
        });
    }
    let file = std::fs::File::open(path).map_err(read_err)?;
    let now = file.metadata().map_err(read_err)?;
    if !now.is_file() || now.dev() != before.dev() || now.ino() != before.ino() {
        return Err(ReportError::NotRegular {
            path: path.to_path_buf(),
            kind: "replaced while being opened",
        });
    }
    Ok((file, now.len()))
}

/// Reads into `buf` until it is full or the input ends; returns the bytes read.
fn fill(input: &mut impl std::io::Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match input.read(buf.get_mut(n..).unwrap_or_default()) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

/// Reads a recording, finished or cut short, in one linear pass over its records (chunks are
/// decompressed and their CRCs checked). Reading stops at the first record that cannot be read
/// (a truncated or damaged file): everything before it is kept and `truncated` is set. A file
/// without its footer is truncated too.
///
/// Only a regular file is read ([`open_regular`]), once, streamed (one record in memory at a
/// time), and no further than its size when opened: a recording still being written is read up to
/// there.
pub fn read_run(path: &Path) -> Result<RunData, ReportError> {
    use std::io::Read;
    let (file, len) = open_regular(path)?;
    let read_err = |source| ReportError::Read {
        path: path.to_path_buf(),
        source,
    };
    let mut input = std::io::BufReader::with_capacity(1 << 16, file.take(len));
    let mut magic = [0u8; 8];
    let n = fill(&mut input, &mut magic).map_err(read_err)?;
    if magic.get(..n) != Some(mcap::MAGIC) {
        return Err(ReportError::NotMcap {
            path: path.to_path_buf(),
            message: "the file does not start with the MCAP magic bytes".into(),
        });
    }
    let mut input = std::io::Cursor::new(magic).chain(input);
    let mut run = RunData::default();
    let mut reader = mcap::sans_io::LinearReader::new_with_options(
        mcap::sans_io::LinearReaderOptions::default()
            .with_skip_end_magic(true)
            .with_validate_chunk_crcs(true)
            .with_record_length_limit(RECORD_LENGTH_LIMIT),
    );
    let mut topics: BTreeMap<u16, String> = BTreeMap::new();
    let mut last_vision: Vec<[f64; 3]> = Vec::new();
    let mut saw_footer = false;
    let mut left = len;
    while let Some(event) = reader.next_event() {
        let (opcode, data) = match event {
            Ok(mcap::sans_io::LinearReadEvent::ReadRequest(need)) => {
                // Never ask for more than the file still holds (a damaged length field).
                let want = need.min(usize::try_from(left).unwrap_or(usize::MAX));
                let n = fill(&mut input, reader.insert(want)).map_err(read_err)?;
                reader.notify_read(n);
                left = left.saturating_sub(n as u64);
                continue;
            }
            Ok(mcap::sans_io::LinearReadEvent::Record { opcode, data }) => (opcode, data),
            Err(_) => {
                run.truncated = true;
                break;
            }
        };
        match mcap::parse_record(opcode, data) {
            Ok(mcap::records::Record::Channel(c)) => {
                topics.insert(c.id, c.topic);
            }
            Ok(mcap::records::Record::Message { header, data }) => {
                if let Some(topic) = topics.get(&header.channel_id) {
                    take_message(&mut run, topic, &data, &mut last_vision);
                }
            }
            Ok(mcap::records::Record::Metadata(m)) => {
                run.metadata.insert(m.name, m.metadata);
            }
            Ok(mcap::records::Record::Attachment { header, data, .. }) => {
                run.attachments
                    .push((header.name, header.media_type, data.len()));
            }
            Ok(mcap::records::Record::Footer(_)) => saw_footer = true,
            Ok(_) => {}
            Err(_) => {
                run.truncated = true;
                break;
            }
        }
    }
    if !saw_footer {
        run.truncated = true;
    }
    Ok(run)
}

/// Adds one message to `run`: counts it, and keeps what the figures need from `/plan/curve` and
/// `/control/terms`.
fn take_message(run: &mut RunData, topic: &str, data: &[u8], last_vision: &mut Vec<[f64; 3]>) {
    *run.counts.entry(topic.to_string()).or_insert(0) += 1;
    if topic != "/control/terms" && topic != "/plan/curve" && topic != "/truth/cut_line" {
        return;
    }
    let v: Value = match serde_json::from_slice(data) {
        Ok(v) => v,
        Err(_) => {
            run.unreadable += 1;
            return;
        }
    };
    if topic == "/plan/curve" {
        run.curve_O = points3(v.get("points_O"));
        run.curve_length_m = v.get("length_m").and_then(num);
        return;
    }
    if topic == "/truth/cut_line" {
        // Sampled at the planned curve's points: the largest pointwise distance is the line's
        // displacement. Keep the most displaced (the pull shifts it less as the cut separates);
        // without the planned curve (dropped, or not read yet) there is nothing to measure
        // against, and the latest line is kept with an unknown offset.
        let line = points3(v.get("points_O"));
        if run.curve_O.len() != line.len() {
            run.true_line_O = line;
            run.true_line_offset_m = f64::NAN;
            return;
        }
        let offset = line
            .iter()
            .zip(&run.curve_O)
            .map(|(a, b)| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt())
            .fold(0.0, f64::max);
        let farther = run.true_line_offset_m.is_nan() || offset > run.true_line_offset_m;
        if run.true_line_O.is_empty() || farther {
            run.true_line_O = line;
            run.true_line_offset_m = offset;
        }
        return;
    }
    let (Some(t_s), Some(passage)) = (
        v.get("t_s").and_then(num),
        v.get("passage").and_then(|p| p.as_u64()),
    ) else {
        run.unreadable += 1;
        return;
    };
    run.terms.push(TermSample {
        t_s,
        passage,
        s_m: v.get("s_m").and_then(num),
        p_OT: v.get("p_OT").and_then(point3),
        resistive_force_n: v.get("resistive_force_n").and_then(num),
        in_material: phase_in_material(v.get("phase").and_then(|p| p.as_str())),
    });
    let vision = points3(v.get("vision").and_then(|x| x.get("cut_points_O")));
    if !vision.is_empty() && vision != *last_vision {
        run.vision_O.extend_from_slice(&vision);
        *last_vision = vision;
    }
}

/// At most `n` points, evenly picked (keeps the first and last).
fn decimate<T: Copy>(v: &[T], n: usize) -> Vec<T> {
    if v.len() <= n || n < 2 {
        return v.to_vec();
    }
    (0..n)
        .filter_map(|i| v.get(i * (v.len() - 1) / (n - 1)).copied())
        .collect()
}

const MAX_POINTS: usize = 4000;
/// Most passages drawn in one of Figs. 6-7.
const MAX_PASSAGE_SERIES: usize = PALETTE.len();
const MM: f64 = 1e3;

fn truncation_note(run: &RunData) -> &'static str {
    if run.truncated {
        "recording truncated: showing every complete chunk"
    } else {
        ""
    }
}

/// Fig. 5: planned curve, vision-extracted curve, tool path of each passage (x-y plane of O, mm).
pub fn fig5_svg(run: &RunData) -> String {
    let mut series = vec![Series {
        name: "planned curve".into(),
        points: decimate(&run.curve_O, MAX_POINTS)
            .iter()
            .map(|p| [p[0] * MM, p[1] * MM])
            .collect(),
        color: "#000000".into(),
        style: Style::Solid,
        width: 2.5,
        in_legend: true,
    }];
    if !run.true_line_O.is_empty() {
        // The line the blade had to follow: the curve on the simulated block where it really
        // lay (placed off its calibration, shifted by the pull). The tool paths' gap to the
        // planned curve is the vision controller's correction towards it.
        series.push(Series {
            name: if run.true_line_offset_m.is_finite() {
                format!(
                    "true cut line, most displaced ({:.1} mm off the plan)",
                    run.true_line_offset_m * MM
                )
            } else {
                "true cut line (last recorded)".into()
            },
            points: decimate(&run.true_line_O, MAX_POINTS)
                .iter()
                .map(|p| [p[0] * MM, p[1] * MM])
                .collect(),
            color: "#CC79A7".into(),
            style: Style::Dashed,
            width: 2.0,
            in_legend: true,
        });
    }
    let mut vision: Vec<[f64; 2]> = run
        .vision_O
        .iter()
        .map(|p| [p[0] * MM, p[1] * MM])
        .collect();
    vision.sort_by(|a, b| a[0].total_cmp(&b[0]));
    series.push(Series {
        name: "vision-extracted curve".into(),
        points: decimate(&vision, MAX_POINTS),
        color: "#D55E00".into(),
        style: Style::Markers,
        width: 1.0,
        in_legend: true,
    });
    // Every passage on one sequential scale (dark: first, light: last), named by a colour bar
    // rather than a legend entry each: 30 entries do not fit, and 8 colours repeat.
    let passages = run.passages();
    let (first, last) = (
        passages.first().copied().unwrap_or(0),
        passages.last().copied().unwrap_or(0),
    );
    let span = last.saturating_sub(first).max(1) as f64;
    for p in passages.iter() {
        let path: Vec<[f64; 2]> = run
            .terms
            .iter()
            .filter(|t| t.passage == *p && t.in_material)
            .filter_map(|t| t.p_OT.map(|q| [q[0] * MM, q[1] * MM]))
            .collect();
        series.push(Series {
            name: format!("tool path, passage {p}"),
            points: decimate(&path, MAX_POINTS),
            color: svg::sequential(p.saturating_sub(first) as f64 / span),
            style: Style::Solid,
            width: 1.2,
            in_legend: false,
        });
    }
    let color_bar = (!passages.is_empty()).then(|| ColorBar {
        label: "tool path, passage".into(),
        lo: first as f64,
        hi: last as f64,
    });
    svg::render(
        "Fig. 5: cutting curve in the object's x-y plane",
        truncation_note(run),
        &[Panel {
            x_label: "x in object frame O (mm)".into(),
            y_label: "y in object frame O (mm)".into(),
            series,
            color_bar,
        }],
    )
}

/// The force axis of Figs. 6-7: f_x as measured, negative when the material resists (the
/// summary's "peak resistive force" is its magnitude).
pub const FORCE_LABEL: &str = "f_x in T (N): negative = the material resists the blade";

/// Figs. 6 and 7: resistive force (N) and tool z in O (mm) against progress s along the curve (mm).
pub fn force_z_svg(run: &RunData, title: &str, passages: &[u64]) -> String {
    let mut force = Vec::new();
    let mut z = Vec::new();
    // At most MAX_PASSAGE_SERIES passages, evenly spread (first and last kept): more would not
    // fit the legend and could not be told apart.
    let shown = decimate(passages, MAX_PASSAGE_SERIES);
    for (k, p) in shown.iter().enumerate() {
        // At most MAX_PASSAGE_SERIES (= the palette's size) series: no colour repeats.
        let color = PALETTE.get(k % PALETTE.len()).copied().unwrap_or("#000000");
        let samples: Vec<&TermSample> = run
            .terms
            .iter()
            .filter(|t| t.passage == *p && t.in_material)
            .collect();
        let f: Vec<[f64; 2]> = samples
            .iter()
            .filter_map(|t| Some([t.s_m? * MM, t.resistive_force_n?]))
            .collect();
        let zz: Vec<[f64; 2]> = samples
            .iter()
            .filter_map(|t| Some([t.s_m? * MM, t.p_OT?[2] * MM]))
            .collect();
        force.push(Series {
            name: format!("passage {p}"),
            points: decimate(&f, MAX_POINTS),
            color: color.into(),
            style: Style::Solid,
            width: 1.5,
            in_legend: true,
        });
        z.push(Series {
            name: format!("passage {p}"),
            points: decimate(&zz, MAX_POINTS),
            color: color.into(),
            style: Style::Solid,
            width: 1.5,
            in_legend: true,
        });
    }
    svg::render(
        title,
        truncation_note(run),
        &[
            Panel {
                x_label: "progress s along the curve (mm)".into(),
                y_label: FORCE_LABEL.into(),
                series: force,
                color_bar: None,
            },
            Panel {
                x_label: "progress s along the curve (mm)".into(),
                y_label: "tool z in object frame O (mm)".into(),
                series: z,
                color_bar: None,
            },
        ],
    )
}

fn scalar_text(v: &Value) -> Option<String> {
    match v {
        Value::String(s) => Some(s.clone()),
        Value::Number(n) => Some(n.to_string()),
        Value::Bool(b) => Some(b.to_string()),
        Value::Null => Some("-".into()),
        _ => None,
    }
}

/// A number with `decimals` decimals, trailing zeros kept (columns line up).
fn fixed(x: f64, decimals: usize) -> String {
    format!("{x:.decimals$}")
}

/// How a summary value reads: lengths in mm (the key's `_m` suffix says metres), forces in N,
/// times in s, each rounded to what the run can tell; whole numbers, text and flags as they are.
pub fn readable(key: &str, v: &Value) -> Option<String> {
    let Value::Number(n) = v else {
        return scalar_text(v);
    };
    if n.is_u64() || n.is_i64() {
        return Some(n.to_string());
    }
    let x = n.as_f64()?;
    let unit = key.rsplit('_').next().unwrap_or("");
    Some(match unit {
        "m" if key.contains('_') => format!("{} mm", fixed(x * 1e3, 2)),
        "mm" => format!("{} mm", fixed(x, 2)),
        "n" => format!("{} N", fixed(x, 2)),
        "s" => format!("{} s", fixed(x, 2)),
        "rad" => format!("{} deg", fixed(x.to_degrees(), 2)),
        "us" => format!("{} us", fixed(x, 1)),
        _ => {
            // A plain ratio or factor: three significant digits.
            let digits = if x == 0.0 {
                0
            } else {
                (2 - x.abs().log10().floor() as i64).clamp(0, 6) as usize
            };
            fixed(x, digits)
        }
    })
}

/// The run's verdict in one sentence, from its summary.
fn verdict(summary: &serde_json::Map<String, Value>) -> (bool, String) {
    let passages = summary.get("passages").and_then(Value::as_u64).unwrap_or(0);
    let separated = summary.get("separated").and_then(Value::as_bool) == Some(true);
    let reason = summary
        .get("stop_reason")
        .and_then(Value::as_str)
        .unwrap_or("");
    let head = if separated {
        format!("Separated in {passages} passage(s).")
    } else if !reason.is_empty() {
        format!("Stopped after {passages} passage(s): {reason}.")
    } else {
        format!("Not separated after {passages} passage(s).")
    };
    let mut facts = Vec::new();
    for (key, what) in [
        ("peak_resistive_force_n", "peak resistive force"),
        ("cut_deviation_rms_mm", "cut deviation RMS"),
        ("global_deformation_events", "global deformation events"),
        ("limit_violations", "limit violations"),
    ] {
        if let Some(t) = summary.get(key).and_then(|v| readable(key, v)) {
            facts.push(format!("{what} {t}"));
        }
    }
    if let Some(z) = summary
        .get("final_tool_z_m")
        .and_then(|v| readable("final_tool_z_m", v))
    {
        let inside = summary
            .get("blade_in_material_at_end")
            .and_then(Value::as_bool);
        facts.push(format!(
            "blade at the end: z = {z}{}",
            match inside {
                Some(true) => ", in the material",
                Some(false) => ", out of the material",
                None => "",
            }
        ));
    }
    let text = if facts.is_empty() {
        head
    } else {
        format!("{head} {}.", facts.join("; "))
    };
    (separated, text)
}

/// index.html: the verdict and the three figures first, then the summary and per-passage tables
/// (rounded, lengths in mm), what produced the run, and the recording's contents.
pub fn index_html(run: &RunData, source: &Path) -> String {
    use std::fmt::Write as _;
    let e = svg::esc;
    let mut o = String::new();
    let _ = write!(
        o,
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>softcut report: {}</title>\n<style>body{{font-family:sans-serif;max-width:1000px;margin:auto}}table{{border-collapse:collapse;margin:1em 0}}td,th{{border:1px solid #bbb;padding:3px 8px;text-align:left}}td.num{{text-align:right}}.warn{{color:#a00;font-weight:bold}}.verdict{{font-size:1.2em;padding:.5em;border-left:6px solid #a00}}.verdict.ok{{border-color:#2a2}}img{{max-width:100%;border:1px solid #ddd}}</style></head><body>\n<h1>softcut report</h1>\n<p>Recording: <code>{}</code></p>\n",
        e(&source.display().to_string()),
        e(&source.display().to_string())
    );
    if run.truncated {
        o.push_str("<p class=\"warn\">This recording was cut short: the report shows every complete chunk.</p>\n");
    }
    let summary = match run.summary() {
        Some(Value::Object(s)) => Some(s),
        _ => None,
    };
    match &summary {
        Some(s) => {
            let (ok, text) = verdict(s);
            let _ = writeln!(
                o,
                "<p class=\"verdict{}\">{}</p>",
                if ok { " ok" } else { "" },
                e(&text)
            );
        }
        None => o.push_str("<p class=\"warn\">No run summary was recorded (the run did not finish normally).</p>\n"),
    }
    let list = |p: &[u64]| {
        if p.is_empty() {
            "none".to_string()
        } else {
            p.iter()
                .map(|k| k.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        }
    };
    let initial = run.initial_passages();
    let propagation: Vec<u64> = run
        .passages()
        .into_iter()
        .filter(|p| !initial.contains(p))
        .collect();
    let _ = writeln!(
        o,
        "<p>Initial cut (Fig. 6): passages {}; propagation (Fig. 7): passages {}. The initial cut ends with the passage of the run's peak resistive force; each figure draws at most {MAX_PASSAGE_SERIES} of its passages, evenly spread.</p>",
        list(&initial),
        list(&propagation)
    );
    for (file, caption) in [
        ("fig5-xy.svg", "Fig. 5: planned curve, vision-extracted curve, the true cut line on a simulated block (dashed) and the tool path of each passage (colour: passage number), in the object's x-y plane."),
        ("fig6-initial.svg", "Fig. 6: initial cut: force f_x (negative: the material resists) and tool z against progress along the curve."),
        ("fig7-propagation.svg", "Fig. 7: propagation: force f_x (negative: the material resists) and tool z against progress along the curve."),
    ] {
        let _ = writeln!(
            o,
            "<figure><img src=\"{file}\" alt=\"{}\"><figcaption>{}</figcaption></figure>",
            e(caption),
            e(caption)
        );
    }
    if let Some(summary) = &summary {
        o.push_str("<h2>Summary</h2>\n<table>\n");
        for (k, v) in summary {
            if let Some(t) = readable(k, v) {
                let _ = writeln!(o, "<tr><th>{}</th><td>{}</td></tr>", e(k), e(&t));
            } else if let Value::Object(inner) = v {
                for (k2, v2) in inner {
                    if let Some(t) = readable(k2, v2) {
                        let _ =
                            writeln!(o, "<tr><th>{}.{}</th><td>{}</td></tr>", e(k), e(k2), e(&t));
                    }
                }
            }
        }
        o.push_str("</table>\n");
        if let Some(Value::Array(rows)) = summary.get("per_passage") {
            let mut cols: Vec<String> = Vec::new();
            for r in rows {
                if let Value::Object(m) = r {
                    for k in m.keys() {
                        if !cols.contains(k) {
                            cols.push(k.clone());
                        }
                    }
                }
            }
            o.push_str("<h3>Per passage</h3>\n<table>\n<tr>");
            for c in &cols {
                let _ = write!(o, "<th>{}</th>", e(c));
            }
            o.push_str("</tr>\n");
            for r in rows {
                o.push_str("<tr>");
                for c in &cols {
                    let v = r.get(c).unwrap_or(&Value::Null);
                    let t = readable(c, v).unwrap_or_default();
                    let class = if v.is_number() { " class=\"num\"" } else { "" };
                    let _ = write!(o, "<td{class}>{}</td>", e(&t));
                }
                o.push_str("</tr>\n");
            }
            o.push_str("</table>\n");
        }
    }
    if let Some(meta) = run.metadata.get("softcut.run") {
        o.push_str("<h2>What produced it</h2>\n<table>\n");
        for (k, v) in meta {
            let _ = writeln!(o, "<tr><th>{}</th><td>{}</td></tr>", e(k), e(v));
        }
        for (name, media, size) in &run.attachments {
            let _ = writeln!(
                o,
                "<tr><th>attached file</th><td>{} ({}, {size} bytes)</td></tr>",
                e(name),
                e(media)
            );
        }
        o.push_str("</table>\n");
    }
    o.push_str("<h2>Recording contents</h2>\n<table>\n<tr><th>topic</th><th>messages</th></tr>\n");
    for (t, n) in &run.counts {
        let _ = writeln!(o, "<tr><td>{}</td><td>{n}</td></tr>", e(t));
    }
    if let Some(d) = run
        .metadata
        .get("softcut.drops")
        .and_then(|d| d.get("total"))
    {
        let _ = writeln!(
            o,
            "<tr><td>dropped by the recorder</td><td>{}</td></tr>",
            e(d)
        );
    }
    o.push_str("</table>\n");
    o.push_str("</body></html>\n");
    o
}

/// Reads `run` and writes fig5-xy.svg, fig6-initial.svg, fig7-propagation.svg and index.html into
/// `out_dir` (created if missing).
pub fn write(run: &Path, out_dir: &Path) -> Result<ReportFiles, ReportError> {
    let data = read_run(run)?;
    if data.curve_O.is_empty() && data.terms.is_empty() {
        return Err(ReportError::NoData {
            path: run.to_path_buf(),
            what: "no /plan/curve and no /control/terms message could be read".into(),
        });
    }
    std::fs::create_dir_all(out_dir).map_err(|source| ReportError::Write {
        path: out_dir.to_path_buf(),
        source,
    })?;
    let initial = data.initial_passages();
    let propagation: Vec<u64> = data
        .passages()
        .into_iter()
        .filter(|p| !initial.contains(p))
        .collect();
    let files = ReportFiles {
        fig5: out_dir.join("fig5-xy.svg"),
        fig6: out_dir.join("fig6-initial.svg"),
        fig7: out_dir.join("fig7-propagation.svg"),
        index: out_dir.join("index.html"),
    };
    let contents = [
        (&files.fig5, fig5_svg(&data)),
        (
            &files.fig6,
            force_z_svg(&data, "Fig. 6: initial cut", &initial),
        ),
        (
            &files.fig7,
            force_z_svg(&data, "Fig. 7: propagation", &propagation),
        ),
        (&files.index, index_html(&data, run)),
    ];
    for (path, text) in contents {
        std::fs::write(path, text).map_err(|source| ReportError::Write {
            path: path.clone(),
            source,
        })?;
    }
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_true_line_kept_is_the_most_displaced_and_needs_the_planned_curve_to_say_so() {
        let curve = |dy: f64| serde_json::json!({"points_O": [[0.0, 0.1 + dy, 0.1], [0.2, 0.1 + dy, 0.1]], "length_m": 0.2});
        let bytes = |v: serde_json::Value| serde_json::to_vec(&v).unwrap();
        let mut last = Vec::new();
        // A line before the planned curve: kept, its offset unknown.
        let mut run = RunData::default();
        take_message(&mut run, "/truth/cut_line", &bytes(curve(0.002)), &mut last);
        assert!(run.true_line_offset_m.is_nan());
        assert!(fig5_svg(&run).contains("true cut line (last recorded)"));
        // Then the planned curve and lines 1, 3 and 2 mm off: the 3 mm one is kept.
        take_message(&mut run, "/plan/curve", &bytes(curve(0.0)), &mut last);
        for dy in [0.001, 0.003, 0.002] {
            take_message(&mut run, "/truth/cut_line", &bytes(curve(dy)), &mut last);
        }
        assert!((run.true_line_offset_m - 0.003).abs() < 1e-12);
        assert!((run.true_line_O[0][1] - 0.103).abs() < 1e-12);
        assert!(fig5_svg(&run).contains("true cut line, most displaced (3.0 mm off the plan)"));
        // A real cell's recording has none: no such series.
        assert!(!fig5_svg(&RunData::default()).contains("true cut line"));
    }

    fn sample(passage: u64, f: Option<f64>) -> TermSample {
        TermSample {
            t_s: passage as f64,
            passage,
            s_m: Some(0.0),
            p_OT: None,
            resistive_force_n: f,
            in_material: true,
        }
    }

    #[test]
    fn travel_moves_are_not_part_of_the_figures() {
        for p in ["descend", "cut", "slice"] {
            assert!(phase_in_material(Some(p)), "{p}");
        }
        for p in ["approach", "retract", "return", "done"] {
            assert!(!phase_in_material(Some(p)), "{p}");
        }
        assert!(
            phase_in_material(None),
            "a recording without phases shows everything"
        );
    }

    #[test]
    fn initial_cut_ends_with_the_passage_of_the_peak_force() {
        let mut run = RunData::default();
        // f_x < 0 while the material resists; a positive noise spike in passage 7 is no peak.
        for (p, f) in [(3, -1.0), (4, -2.5), (5, -4.0), (6, -1.5), (7, -3.9)] {
            run.terms.push(sample(p, Some(f)));
            run.terms.push(sample(p, Some(f * 0.5)));
        }
        run.terms.push(sample(7, Some(0.3)));
        assert_eq!(run.passages(), vec![3, 4, 5, 6, 7]);
        assert_eq!(run.initial_passages(), vec![3, 4, 5]);
        // No force recorded: the first passage alone.
        let mut run = RunData::default();
        run.terms.push(sample(2, None));
        run.terms.push(sample(1, None));
        assert_eq!(run.initial_passages(), vec![1]);
        assert!(RunData::default().initial_passages().is_empty());
    }

    #[test]
    fn figures_draw_at_most_ten_passages_first_and_last_included() {
        let mut run = RunData::default();
        for p in 0..30 {
            let mut t = sample(p, Some(-1.0));
            t.p_OT = Some([0.0, 0.0, 0.05]);
            run.terms.push(t);
            let mut t = sample(p, Some(-0.5));
            t.s_m = Some(0.01);
            t.p_OT = Some([0.01, 0.0, 0.05]);
            run.terms.push(t);
        }
        let all: Vec<u64> = (0..30).collect();
        let svg = force_z_svg(&run, "Fig. 7", &all);
        let drawn: Vec<u64> = (0..30)
            .filter(|p| svg.contains(&format!(">passage {p}<")))
            .collect();
        assert!(drawn.len() <= MAX_PASSAGE_SERIES, "{drawn:?}");
        assert_eq!(drawn.first(), Some(&0));
        assert_eq!(drawn.last(), Some(&29));
    }

    #[test]
    fn decimate_keeps_ends_and_count() {
        let v: Vec<u32> = (0..101).collect();
        assert_eq!(decimate(&v, 5), vec![0, 25, 50, 75, 100]);
        assert_eq!(decimate(&v[..3], 5), vec![0, 1, 2]);
    }
}
