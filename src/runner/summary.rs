//! summary.json of a run (the command-line contract's fields) and its one-screen text form.

use std::fmt::Write as _;
use std::path::Path;

use serde::Serialize;

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// All passages ran and the block is cut through.
    Separated,
    /// All passages ran; the block is not cut through.
    NotSeparated,
    /// Stopped before its end (the supervisor, the operator, a fault); the reason is recorded.
    Stopped,
}

/// Which plan produced a run.
#[derive(Debug, Clone, Serialize, serde::Deserialize, PartialEq)]
pub struct PlanRef {
    pub file: String,
    pub sha256: String,
}

/// One passage of a run.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct PassageSummary {
    pub index: usize,
    pub depth_m: f64,
    /// Arc length along the curve up to which the cut runs through the whole height at the end
    /// of this passage: the material's crack front on a simulated cell, the set-point's progress
    /// on a real one.
    pub reached_s_m: f64,
    pub peak_force_n: f64,
    /// How the passage ended (e.g. "rose out of the material", "reached the end", "stopped").
    pub end: String,
}

/// summary.json, as in ../shared/notes/cli-contract.md (fields may be added, never renamed).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Summary {
    pub plan: PlanRef,
    /// The plan lock the run was given and verified (`softcut dry-run cut.lock`, `softcut run
    /// cut.lock`); null for a run given the plan itself (extension).
    pub lock: Option<PlanRef>,
    pub separated: bool,
    pub passages: usize,
    pub stop_reason: Option<String>,
    pub sim_time_s: f64,
    pub wall_time_s: f64,
    pub realtime_factor: f64,
    pub peak_resistive_force_n: f64,
    pub global_deformation_events: usize,
    pub cut_deviation_rms_mm: f64,
    pub cut_deviation_max_mm: f64,
    pub limit_violations: usize,
    pub dropped_log_messages: u64,
    pub per_passage: Vec<PassageSummary>,
    /// Extensions (see README): the switches the run used, its seed, the peak friction force
    /// and the mean friction while the blade touched material.
    pub seed: u64,
    pub controllers: Controllers,
    pub peak_friction_force_n: f64,
    pub mean_friction_force_n: f64,
    pub recording: String,
    /// Height of the tool point (blade tip) in O when the run ended (m).
    pub final_tool_z_m: f64,
    /// Whether the blade was still in the material when the run ended (only an emergency stop
    /// may leave it there).
    pub blade_in_material_at_end: bool,
    /// Why the recording (run.mcap) could not be written, when it could not: the run was stopped
    /// at the first write error (the file keeps what was written before it).
    pub recording_error: Option<String>,
    /// How the run ended: "completed" (the plan's end, blade lifted out), "withdrawn" (stopped,
    /// blade lifted out first) or "emergency" (stopped where the arm was).
    pub end: Option<&'static str>,
    /// A run on a cell reached over the protocols (`softcut run`): protocol statistics and the
    /// loop's timing. Absent from a dry run.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cell: Option<super::real::CellReport>,
    /// How the simulated cell differed from its calibrations (`sim::mismatch`): one entry per
    /// quantity with its value, unit and tolerance; empty for the ideal cell (`--no-mismatch`)
    /// and for a real cell.
    pub model_mismatch: Vec<crate::sim::MismatchEntry>,
    /// How the dry run's camera was simulated: "images" (every frame rendered and detected) or
    /// "projected" (`--vision-model projected`, the fast model); null for a real cell.
    pub vision_model: Option<super::VisionModel>,
    /// The area of the face-to-face cut surface the run left uncut (mm^2), measured in the
    /// simulated material; 0 for a separated block, null for a real cell.
    pub uncut_area_mm2: Option<f64>,
    /// The area cut beside the surface that goes farthest (mm^2): where a passage ran beside the
    /// earlier cut and made a second cut surface, measured in the simulated material; null for a
    /// real cell.
    pub side_cut_area_mm2: Option<f64>,
    /// The most a marker dot moved with its side of the cut as the pull opened it (mm), measured
    /// in the simulated material at the camera's frames; null for a real cell.
    pub marker_opening_max_mm: Option<f64>,
}

/// Which controllers were on.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct Controllers {
    pub force: bool,
    pub vision: bool,
    pub pull: bool,
}

impl Summary {
    /// How the run ended, for whoever maps it to an exit code (`cli`).
    pub fn outcome(&self) -> Outcome {
        if self.stop_reason.is_some() {
            Outcome::Stopped
        } else if self.separated {
            Outcome::Separated
        } else {
            Outcome::NotSeparated
        }
    }

    /// The one-screen text summary.
    pub fn render_text(&self, out_dir: &Path) -> String {
        let mut s = String::new();
        let verdict = match (&self.stop_reason, self.separated) {
            (Some(r), _) => format!("STOPPED: {r}"),
            (None, true) => "separated".to_string(),
            (None, false) => "NOT separated".to_string(),
        };
        let on = |b: bool| if b { "on" } else { "off" };
        let what = if self.cell.is_some() {
            "run"
        } else {
            "dry-run"
        };
        let _ = writeln!(s, "{what} {}: {verdict}", self.plan.file);
        let _ = writeln!(
            s,
            "  controllers       force {}, vision {}, pull {}   (seed {})",
            on(self.controllers.force),
            on(self.controllers.vision),
            on(self.controllers.pull),
            self.seed
        );
        let _ = writeln!(s, "  passages          {}", self.passages);
        match &self.cell {
            None => {
                let _ = writeln!(
                    s,
                    "  time              {:.1} s simulated in {:.1} s ({:.0}x real time)",
                    self.sim_time_s, self.wall_time_s, self.realtime_factor
                );
                let _ = writeln!(
                    s,
                    "  peak force        {:.2} N resistive, {:.2} N friction ({:.2} N mean friction)",
                    self.peak_resistive_force_n,
                    self.peak_friction_force_n,
                    self.mean_friction_force_n
                );
                let _ = writeln!(
                    s,
                    "  cut deviation     {:.2} mm RMS, {:.2} mm max (in the material)",
                    self.cut_deviation_rms_mm, self.cut_deviation_max_mm
                );
            }
            Some(c) => {
                let _ = writeln!(
                    s,
                    "  time              {:.1} s on the cell's clock, {:.1} s wall",
                    self.sim_time_s, self.wall_time_s
                );
                let _ = writeln!(
                    s,
                    "  peak force        {:.2} N resistive (measured; friction and the cut's deviation are not measurable on a cell)",
                    self.peak_resistive_force_n
                );
                let _ = writeln!(
                    s,
                    "  cell              {} cycles, {} missed; answer latency p50 {:.0} us, p99 {:.0} us, max {:.0} us; jitter p99 {:.0} us",
                    c.cycles,
                    c.missed_cycles,
                    c.answer_latency_us.p50,
                    c.answer_latency_us.p99,
                    c.answer_latency_us.max,
                    c.cycle_jitter_us.p99
                );
                if let Some(f) = &c.netft_fault {
                    let _ = writeln!(s, "  force sensor      {f}");
                }
            }
        }
        let _ = writeln!(
            s,
            "  defects           {} global deformation, {} limit violations",
            self.global_deformation_events, self.limit_violations
        );
        if let Some(a) = self.uncut_area_mm2 {
            let _ = writeln!(s, "  uncut             {a:.0} mm^2 of the cut surface");
        }
        if let Some(a) = self.side_cut_area_mm2.filter(|a| *a > 0.0) {
            let _ = writeln!(s, "  cut beside        {a:.0} mm^2 beside the farthest cut");
        }
        if let Some(d) = self.marker_opening_max_mm.filter(|d| *d > 0.0) {
            let _ = writeln!(
                s,
                "  cut opening       dots moved up to {d:.2} mm with their side"
            );
        }
        if self.dropped_log_messages > 0 {
            let _ = writeln!(
                s,
                "  recording         {} messages dropped (queue full)",
                self.dropped_log_messages
            );
        }
        let _ = writeln!(s, "  passage  depth    reached   peak force  end");
        for p in &self.per_passage {
            let _ = writeln!(
                s,
                "  {:>7}  {:>5.1} mm {:>6.1} mm {:>8.2} N   {}",
                p.index,
                p.depth_m * 1e3,
                p.reached_s_m * 1e3,
                p.peak_force_n,
                p.end
            );
        }
        let _ = writeln!(
            s,
            "  wrote             {}, {}",
            out_dir.join("run.mcap").display(),
            out_dir.join("summary.json").display()
        );
        s
    }
}
