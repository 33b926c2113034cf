//! What a run records, and how often: the loop's side of `record` (Foxglove topics).
//!
//! Every message goes through the recorder's bounded queue and never blocks the loop. High-rate
//! streams are decimated to rates a person can watch and the report needs (see the constants).
#![allow(non_snake_case)]

use nalgebra::Isometry3;
use serde_json::Value;

use crate::cell::{CutterCommand, Measurements};
use crate::control::{ControlTerms, Event, EventKind, SafetyEvent};
use crate::plan::model::{Plan, RobotModel, DOF};
use crate::record::{self, fox, frames, Record, Recorder, Topic};

/// The arms' poses a recorded tick draws, computed only when the tick records them.
pub struct Poses {
    /// The cutter's tool in W.
    pub X_WT: Isometry3<f64>,
    /// The puller's hooks in W.
    pub X_WG: Isometry3<f64>,
    /// The camera in W.
    pub X_WC: Isometry3<f64>,
    /// The real block M in the calibrated object frame O, when the cell knows it (simulated).
    pub X_OM: Option<Isometry3<f64>>,
    /// Each cutter joint's transform `T_{j-1,j}(q_j)` (the link frames on `/tf`).
    pub cutter_joints: [Isometry3<f64>; DOF],
    /// Each puller joint's transform.
    pub puller_joints: [Isometry3<f64>; DOF],
}

/// An arm's link frames as `/tf` transforms: base -> link 0 (`X_B0`), link j-1 -> link j (`T_j`),
/// link N -> flange (`X_NF`), the tree of the URDF `softcut urdf` writes.
fn link_frames(
    arm: &str,
    base: &str,
    robot: &RobotModel,
    joints: &[Isometry3<f64>; DOF],
) -> Vec<(String, String, Isometry3<f64>)> {
    let mut out = Vec::with_capacity(DOF + 2);
    out.push((base.to_string(), frames::link(arm, 0), robot.X_B0));
    for (j, T_j) in joints.iter().enumerate() {
        out.push((frames::link(arm, j), frames::link(arm, j + 1), *T_j));
    }
    out.push((frames::link(arm, DOF), frames::flange(arm), robot.X_NF));
    out
}

/// Controller terms, joints and wrench (Hz).
pub const TERMS_RATE_HZ: f64 = 100.0;
/// Frame transforms, tool poses and the tool path samples (Hz).
pub const TF_RATE_HZ: f64 = 20.0;
/// Scene updates (Hz): the current passage's tool path and the vision-extracted curve. Foxglove
/// keeps entities by id, so each update carries only what changed, never the whole history.
pub const SCENE_RATE_HZ: f64 = 1.0;
/// At most this many points of the vision-extracted curve per scene update.
const VISION_CURVE_POINTS: usize = 400;
/// Camera frames kept in the recording (Hz); every frame still goes through the pipeline.
pub const IMAGE_RATE_HZ: f64 = 2.0;
/// JPEG quality of recorded frames.
pub const JPEG_QUALITY: i32 = 80;

const JOINT_NAMES: [&str; 7] = ["a1", "a2", "a3", "a4", "a5", "a6", "a7"];

/// Decimating front of the recorder for one run; without a recorder ([`RunRecorder::off`], the
/// dry runs of `softcut tune`) it records nothing and costs nothing.
pub struct RunRecorder {
    rec: Option<Recorder>,
    next_terms: f64,
    next_tf: f64,
    next_image: f64,
    next_scene: f64,
    /// Tool path in O of each passage so far (decimated at the tf rate).
    paths: Vec<Vec<[f64; 3]>>,
    vision_curve: Vec<[f64; 3]>,
    planned: Vec<[f64; 3]>,
    /// The curve's arc length (m), for the curve messages.
    length_m: f64,
    /// The planned curve on the real block, in O, as last recorded (simulated cells).
    true_line: Vec<[f64; 3]>,
}

fn xyz(v: &nalgebra::Vector3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}

impl RunRecorder {
    pub fn new(rec: Recorder, planned_curve_O: Vec<[f64; 3]>) -> Self {
        Self::with(Some(rec), planned_curve_O)
    }

    /// A front that records nothing (no file is created).
    pub fn off() -> Self {
        Self::with(None, Vec::new())
    }

    fn with(rec: Option<Recorder>, planned_curve_O: Vec<[f64; 3]>) -> Self {
        RunRecorder {
            rec,
            next_terms: 0.0,
            next_tf: 0.0,
            next_image: 0.0,
            next_scene: 0.0,
            paths: Vec::new(),
            vision_curve: Vec::new(),
            planned: planned_curve_O,
            length_m: 0.0,
            true_line: Vec::new(),
        }
    }

    /// Whether anything is recorded.
    pub fn is_on(&self) -> bool {
        self.rec.is_some()
    }

    /// What is written once, at the start: the planned curve and the camera calibration.
    pub fn start(&mut self, plan: &Plan, length_m: f64) {
        self.length_m = length_m;
        let lines: Vec<fox::SceneLine<'_>> =
            vec![("planned_curve", &self.planned, [0.2, 0.4, 1.0, 1.0], 2.0)];
        self.send(
            Topic::Scene,
            0.0,
            fox::scene_lines(0.0, frames::OBJECT, &lines),
        );
        self.send(Topic::PlanCurve, 0.0, fox::curve(&self.planned, length_m));
        self.send(
            Topic::CameraCalibration,
            0.0,
            fox::camera_calibration(0.0, frames::CAMERA, &plan.calibration.camera),
        );
    }

    fn send(&self, topic: Topic, t_s: f64, payload: Value) {
        if let Some(rec) = &self.rec {
            rec.send(Record {
                topic,
                t_s,
                payload,
            });
        }
    }

    /// Messages dropped so far because the queue was full.
    pub fn dropped(&self) -> u64 {
        self.rec.as_ref().map_or(0, Recorder::dropped)
    }

    /// One control period.
    #[allow(clippy::too_many_arguments)]
    pub fn tick(
        &mut self,
        plan: &Plan,
        m: &Measurements,
        cmd: &CutterCommand,
        terms: &ControlTerms,
        poses: impl FnOnce() -> Poses,
    ) {
        let t = m.t_s;
        if self.rec.is_none() {
            return;
        }
        if due(t, TERMS_RATE_HZ, &mut self.next_terms) {
            if let Ok(v) = serde_json::to_value(terms) {
                let mut v = v;
                if let Some(o) = v.as_object_mut() {
                    o.insert("timestamp".into(), fox::time(t));
                }
                self.send(Topic::ControlTerms, t, v);
            }
            self.send(
                Topic::CutterJoints,
                t,
                fox::joint_state(
                    t,
                    &JOINT_NAMES,
                    m.cutter.q.as_slice(),
                    m.cutter.qdot.as_slice(),
                    cmd.q_cmd.as_slice(),
                ),
            );
            self.send(
                Topic::PullerJoints,
                t,
                fox::joint_state(
                    t,
                    &JOINT_NAMES,
                    m.puller.q.as_slice(),
                    m.puller.qdot.as_slice(),
                    m.puller.q.as_slice(),
                ),
            );
            let w = &terms.wrench_T;
            self.send(
                Topic::CutterWrench,
                t,
                fox::wrench(
                    t,
                    frames::CUTTER_TOOL,
                    &[w[0], w[1], w[2]],
                    &[w[3], w[4], w[5]],
                ),
            );
            // Each fresh correction once (a held correction repeats the same points).
            let fresh = terms.vision.valid && !terms.vision.held;
            if fresh && self.vision_curve.last() != terms.vision.cut_points_O.last() {
                self.vision_curve
                    .extend_from_slice(&terms.vision.cut_points_O);
            }
        }
        let tf_due = due(t, TF_RATE_HZ, &mut self.next_tf);
        let scene_due = due(t, SCENE_RATE_HZ, &mut self.next_scene);
        let poses = (tf_due || scene_due).then(poses);
        if let Some(Poses {
            X_OM: Some(X_OM), ..
        }) = &poses
        {
            if scene_due {
                self.true_line = self
                    .planned
                    .iter()
                    .map(|p| xyz(&(X_OM * nalgebra::Point3::new(p[0], p[1], p[2])).coords))
                    .collect();
                self.send(
                    Topic::TruthCutLine,
                    t,
                    fox::curve(&self.true_line, self.length_m),
                );
            }
        }
        if let (true, Some(p)) = (tf_due, &poses) {
            let (X_WT, X_WG, X_WC) = (&p.X_WT, &p.X_WG, &p.X_WC);
            let X_WO = plan.object.X_WO;
            let X_OT = X_WO.inverse() * X_WT;
            let cal = &plan.calibration;
            let links: Vec<_> = link_frames(
                frames::CUTTER,
                frames::CUTTER_BASE,
                &cal.cutter,
                &p.cutter_joints,
            )
            .into_iter()
            .chain(link_frames(
                frames::PULLER,
                frames::PULLER_BASE,
                &cal.puller,
                &p.puller_joints,
            ))
            .collect();
            let mut transforms = vec![
                (frames::WORLD, frames::OBJECT, &X_WO),
                (frames::WORLD, frames::CUTTER_BASE, &cal.cell.X_WB_cutter),
                (frames::WORLD, frames::PULLER_BASE, &cal.cell.X_WB_puller),
                (frames::WORLD, frames::CUTTER_TOOL, X_WT),
                (frames::WORLD, frames::PULLER_TOOL, X_WG),
                (frames::WORLD, frames::CAMERA, X_WC),
            ];
            transforms.extend(links.iter().map(|(a, b, X)| (a.as_str(), b.as_str(), X)));
            self.send(Topic::Tf, t, fox::frame_transforms(t, &transforms));
            self.send(
                Topic::ToolPose,
                t,
                fox::pose_in_frame(t, frames::OBJECT, &X_OT),
            );
            let d = terms.p_OT_desired;
            let X_OTd =
                Isometry3::from_parts(nalgebra::Translation3::new(d[0], d[1], d[2]), X_OT.rotation);
            self.send(
                Topic::ToolPoseDesired,
                t,
                fox::pose_in_frame(t, frames::OBJECT, &X_OTd),
            );
            let k = terms.passage;
            while self.paths.len() <= k {
                self.paths.push(Vec::new());
            }
            if let Some(path) = self.paths.get_mut(k) {
                path.push(xyz(&X_OT.translation.vector));
            }
        }
        if scene_due {
            self.send_scene(t, terms.passage);
        }
    }

    /// The current passage's tool path and a decimated vision-extracted curve.
    fn send_scene(&self, t: f64, passage: usize) {
        let id = format!("tool_path_{passage}");
        let mut lines: Vec<fox::SceneLine<'_>> = Vec::new();
        if let Some(path) = self.paths.get(passage).filter(|p| p.len() >= 2) {
            lines.push((id.as_str(), path, [1.0, 0.5, 0.1, 1.0], 1.5));
        }
        let step = self.vision_curve.len().div_ceil(VISION_CURVE_POINTS).max(1);
        let vision: Vec<[f64; 3]> = self.vision_curve.iter().step_by(step).copied().collect();
        if vision.len() >= 2 {
            lines.push(("vision_curve", &vision, [0.1, 0.9, 0.2, 1.0], 2.0));
        }
        if self.true_line.len() >= 2 {
            lines.push(("true_cut_line", &self.true_line, [0.8, 0.2, 0.8, 1.0], 1.5));
        }
        if !lines.is_empty() {
            self.send(Topic::Scene, t, fox::scene_lines(t, frames::OBJECT, &lines));
        }
    }

    /// A camera frame and what the pipeline found in it (recorded at [`IMAGE_RATE_HZ`]).
    pub fn frame(
        &mut self,
        t_s: f64,
        jpeg: impl FnOnce() -> Option<Vec<u8>>,
        points_px: &[[f64; 2]],
    ) {
        if self.rec.is_none() || !due(t_s, IMAGE_RATE_HZ, &mut self.next_image) {
            return;
        }
        if let Some(bytes) = jpeg() {
            self.send(
                Topic::CameraImage,
                t_s,
                fox::compressed_image(t_s, frames::CAMERA, "jpeg", &bytes),
            );
            let line = fit_image_line(points_px);
            self.send(
                Topic::CameraAnnotations,
                t_s,
                fox::image_points_and_line(t_s, points_px, line),
            );
        }
    }

    /// Controller events (passage transitions flush the chunk: a crash loses at most a passage).
    pub fn events(&self, events: &[Event]) {
        let Some(rec) = &self.rec else {
            return;
        };
        for e in events {
            let (level, name) = match &e.kind {
                EventKind::Phase { .. } => (fox::LogLevel::Info, "passage"),
                EventKind::VisionLost => (fox::LogLevel::Warning, "vision"),
                EventKind::VisionRecovered => (fox::LogLevel::Info, "vision"),
                EventKind::Safety => (fox::LogLevel::Warning, "supervisor"),
                EventKind::Finished { .. } => (fox::LogLevel::Info, "run"),
            };
            let msg = match &e.kind {
                EventKind::Phase { passage, from, to } => format!(
                    "passage {passage}: {} -> {}: {}",
                    from.as_str(),
                    to.as_str(),
                    e.reason
                ),
                _ => e.reason.clone(),
            };
            self.send(Topic::Events, e.t_s, fox::log(e.t_s, level, name, &msg));
            if let EventKind::Phase { to, .. } = &e.kind {
                if to.as_str() == "return" {
                    rec.flush_chunk();
                }
            }
        }
    }

    /// A supervisor reaction.
    pub fn safety(&self, t_s: f64, s: &SafetyEvent) {
        let msg = format!("{:?} -> {:?}: {}", s.code, s.reaction, s.reason);
        self.send(
            Topic::Events,
            t_s,
            fox::log(t_s, fox::LogLevel::Error, "supervisor", &msg),
        );
    }

    /// A line of the run's own (stop reasons, the outcome).
    pub fn log(&self, t_s: f64, level: fox::LogLevel, message: &str) {
        self.send(Topic::Events, t_s, fox::log(t_s, level, "run", message));
    }

    /// Why the recording failed, once a write to run.mcap failed (a cheap check).
    pub fn failure(&self) -> Option<String> {
        self.rec
            .as_ref()
            .filter(|r| r.failed())
            .and_then(Recorder::failure)
    }

    /// Finish the file with the summary as metadata (nothing to finish when off).
    pub fn finish(self, summary: &Value) -> Result<record::RecordStats, record::RecordError> {
        match self.rec {
            Some(rec) => rec.finish(summary),
            None => Ok(record::RecordStats {
                messages: 0,
                dropped: 0,
                bytes: 0,
            }),
        }
    }
}

/// Whether a stream decimated to `rate_hz` is due at `t_s`: once per slot of 1/rate_hz, slots
/// counted from t = 0 (so the rate does not drift with the control period's rounding).
/// `next_slot` holds the first slot not yet recorded.
pub(crate) fn due(t_s: f64, rate_hz: f64, next_slot: &mut f64) -> bool {
    let slot = (t_s * rate_hz + 1e-6).floor();
    if slot >= *next_slot {
        *next_slot = slot + 1.0;
        true
    } else {
        false
    }
}

/// Least-squares line through image points, as the two image points at its ends (for the
/// annotation): the principal direction of the points' covariance.
fn fit_image_line(points: &[[f64; 2]]) -> Option<([f64; 2], [f64; 2])> {
    if points.len() < 2 {
        return None;
    }
    let n = points.len() as f64;
    let (mx, my) = points
        .iter()
        .fold((0.0, 0.0), |(a, b), p| (a + p[0] / n, b + p[1] / n));
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for p in points {
        let (dx, dy) = (p[0] - mx, p[1] - my);
        sxx += dx * dx;
        sxy += dx * dy;
        syy += dy * dy;
    }
    let angle = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    let (c, s) = (angle.cos(), angle.sin());
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for p in points {
        let u = (p[0] - mx) * c + (p[1] - my) * s;
        lo = lo.min(u);
        hi = hi.max(u);
    }
    Some(([mx + lo * c, my + lo * s], [mx + hi * c, my + hi * s]))
}

/// Point helper for the planned curve in O at the top surface.
pub fn planned_curve_points(curve: &crate::trajectory::Curve, h: f64, n: usize) -> Vec<[f64; 3]> {
    let n = n.max(2);
    (0..n)
        .map(|i| {
            let s = curve.length() * i as f64 / (n - 1) as f64;
            let (x, y) = curve.point_at(s);
            [x, y, h]
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::fit_image_line;

    #[test]
    fn decimation_keeps_exactly_one_sample_per_slot() {
        let mut next = 0.0;
        // 10 s of a 1 kHz loop with its accumulated rounding, decimated to 100 Hz.
        let mut t = 0.0;
        let mut n = 0;
        for _ in 0..10_000 {
            if super::due(t, 100.0, &mut next) {
                n += 1;
            }
            t += 0.001;
        }
        assert_eq!(n, 1000);
    }

    #[test]
    fn image_line_spans_collinear_points() {
        let pts = [[10.0, 20.0], [20.0, 30.0], [40.0, 50.0]];
        let (a, b) = fit_image_line(&pts).expect("line");
        // Direction (1, 1)/sqrt2 through the points: the ends are the extreme points.
        let close = |p: [f64; 2], q: [f64; 2]| (p[0] - q[0]).hypot(p[1] - q[1]) < 1e-9;
        assert!(
            (close(a, [10.0, 20.0]) && close(b, [40.0, 50.0]))
                || (close(b, [10.0, 20.0]) && close(a, [40.0, 50.0])),
            "{a:?} {b:?}"
        );
        assert!(fit_image_line(&pts[..1]).is_none());
    }
}
