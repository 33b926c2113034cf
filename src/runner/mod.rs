//! The control loop shared by the dry run and the real run (Fig. 3):
//! cell -> vision pipeline -> controller -> independent supervisor check -> cell, feeding the recorder.
//!
//! The loop is the only place where the pure controller meets the edges (cell, OpenCV, MCAP). It
//! never waits on disk: records go through the recorder's bounded queue.
#![allow(non_snake_case)]

pub mod camera;
pub mod faults;
pub mod real;
pub mod recording;
pub mod summary;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

use nalgebra::Vector6;

pub use faults::{FaultKind, FaultSpec};
pub use summary::{Controllers, Outcome, PassageSummary, PlanRef, Summary};

pub use camera::VisionFeed;

use crate::cell::{Cell, Joints, MaterialTruth, Measurements};
use crate::control::{
    ControllerOptions, CutterController, EventKind, FinishKind, TickInput, VisionObservation,
};
use crate::ik;
use crate::kinematics::Chain;
use crate::plan::model::{Plan, DOF};
use crate::qp::{JointLimits, QpSettings, VelocityQp};
use crate::record::run_dir::CELL_URDF;
use crate::record::{fox, Attachment, RecordMeta, Recorder};
use crate::sim::{SimCell, SimOptions, World};
use crate::trajectory::{desired_frame, Curve};
use crate::vision;
use recording::RunRecorder;

/// Capacity of the recorder's queue (messages).
const RECORD_QUEUE: usize = 1 << 16;

/// How a dry run is to be carried out.
#[derive(Debug, Clone)]
pub struct RunOptions {
    pub seed: u64,
    pub force: bool,
    pub vision: bool,
    pub pull: bool,
    /// Whether the simulated cell differs from its calibrations (`sim::mismatch`, drawn from
    /// the seed); `false` is the ideal cell (`--no-mismatch`). Only the dry run reads it.
    pub mismatch: bool,
    pub faults: Vec<FaultSpec>,
    pub out_dir: PathBuf,
    pub command_line: Vec<String>,
    /// The plan and calibration files exactly as the load read and validated them (the plan
    /// first): hashed and attached to the recording without reading them again. Empty: the plan
    /// file is hashed from disk and nothing is attached.
    pub sources: Vec<crate::plan::SourceFile>,
    /// Where the dry run's camera observations come from: the rendered images through the
    /// OpenCV pipeline, or the fast model of [`camera::ProjectedVision`]. Only the dry run reads it.
    pub vision_model: VisionModel,
    /// Whether the run writes run.mcap (off only for `softcut tune`'s candidate runs, whose
    /// summaries are their whole result).
    pub record: bool,
    /// The plan lock the run was given (`softcut dry-run cut.lock`), verified: summary.json's
    /// `lock`. Its bytes are among `sources`.
    pub lock: Option<PlanRef>,
    /// Where the recording is also served live (`--live`): every message written to run.mcap.
    pub live: Option<Arc<crate::record::live::LiveServer>>,
}

/// How the dry run's camera is simulated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VisionModel {
    /// Every frame rendered and detected by the OpenCV pipeline (what a real camera goes
    /// through).
    #[default]
    Images,
    /// The dots projected through the real camera with the detector's measured noise and the
    /// same latency ([`camera::ProjectedVision`]): no image is made.
    Projected,
}

/// Progress of a run, for the command line (which alone decides what to print): handed to the
/// callback of [`drive`] every 100 ms of wall time and on every tick with controller events.
/// Passages are numbered from 0 here as everywhere (summary.json's `index`, the recording).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress<'a> {
    /// The passage the machine is in (0-based).
    pub passage: usize,
    pub max_passages: usize,
    /// Phase of the passage machine ("approach", "descend", "cut", "slice", "retract", ...).
    pub phase: &'a str,
    /// Where the blade is along the curve in this passage, as a share of its length (0..1).
    pub cut_fraction: f64,
    /// The blade's arc length along the curve in this passage (m).
    pub s_m: f64,
    pub curve_length_m: f64,
    /// Arc length cut through the whole height, when the cell knows it (the simulated one).
    pub through_s_m: Option<f64>,
    pub sim_time_s: f64,
    /// Wall time since the loop started (s).
    pub wall_time_s: f64,
    pub realtime_factor: f64,
    /// The controller's events of this tick (empty on a periodic update).
    pub events: &'a [crate::control::Event],
    /// Every passage so far (reached arc length, peak force, how it ended).
    pub passages: &'a [PassageSummary],
}

/// Why a run could not be carried out.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("the plan cannot be run: {0}")]
    Infeasible(String),
    #[error("recording: {0}")]
    Record(String),
    #[error("simulator: {0}")]
    Sim(String),
    /// The cell could not be reached or configured (nothing moved).
    #[error("{0}")]
    Cell(String),
    /// Stopped before the cut started (the arms held where they were, above the block).
    #[error("{0}")]
    Stopped(String),
}

/// The configurations both arms start from: the cutter above the curve start (the approach
/// pose), the puller at its grasp, each by IK from the robot's preferred posture.
pub fn start_configurations(plan: &Plan) -> Result<(Joints, Joints), RunError> {
    let cal = &plan.calibration;
    let curve = Curve::new(&plan.curve).map_err(|e| RunError::Infeasible(e.to_string()))?;
    let (x0, _) = curve.point_at(0.0);
    let X_OT0 = desired_frame(
        &curve,
        x0,
        plan.object.size.z + plan.passages.approach_height_m,
        plan.cutting_angle_rad,
    );
    let solve = |robot: &crate::plan::model::RobotModel,
                 X_WB,
                 X_FT,
                 target: nalgebra::Isometry3<f64>,
                 what: &str|
     -> Result<Joints, RunError> {
        let chain: Chain<DOF> = Chain::new(robot, X_WB, X_FT)
            .map_err(|e| RunError::Infeasible(format!("{what}: {e}")))?;
        let limits = JointLimits::from_model(robot, &plan.limits)
            .map_err(|e| RunError::Infeasible(format!("{what}: {e}")))?;
        let mut qp = VelocityQp::new(limits, QpSettings::default())
            .map_err(|e| RunError::Infeasible(format!("{what}: {e}")))?;
        let seed = Joints::from_iterator(robot.q_preferred.iter().copied());
        ik::solve(&chain, &mut qp, &target, &seed, &ik::IkOptions::default())
            .map_err(|e| RunError::Infeasible(format!("{what} cannot reach its start pose: {e}")))
    };
    let q_c = solve(
        &cal.cutter,
        cal.cell.X_WB_cutter,
        cal.cell.X_FT_cutter,
        plan.object.X_WO * X_OT0,
        "the cutter",
    )?;
    let q_p = solve(
        &cal.puller,
        cal.cell.X_WB_puller,
        cal.cell.X_FG_puller,
        plan.object.X_WO * plan.pull.X_OG,
        "the puller",
    )?;
    Ok((q_c, q_p))
}

/// A measurement without its camera frame (which no fault holds).
fn without_frame(m: &Measurements) -> Measurements {
    Measurements {
        t_s: m.t_s,
        cutter: m.cutter,
        puller: m.puller,
        wrench: m.wrench,
        puller_wrench: m.puller_wrench,
        frame: None,
    }
}

/// Apply the injected faults to what the cell measured (edge, before the controller); also
/// what `softcut sim-cell` applies to what its devices send.
pub struct FaultState {
    faults: Vec<FaultSpec>,
    frozen: Option<Measurements>,
}

impl FaultState {
    pub fn new(faults: Vec<FaultSpec>) -> Self {
        FaultState {
            faults,
            frozen: None,
        }
    }

    /// Applies the faults active at `m.t_s`; `Some(reason)` for an operator stop.
    pub fn apply(&mut self, m: &mut Measurements) -> Option<String> {
        let t = m.t_s;
        let holds = |f: &FaultSpec| {
            matches!(
                f.kind,
                FaultKind::WrenchDropout | FaultKind::WrenchStuck | FaultKind::JointFreeze
            )
        };
        // A dropout or freeze from the very first tick holds that first measurement (a fault at
        // 0 s is a fault too).
        if self.frozen.is_none() && self.faults.iter().any(holds) {
            self.frozen = Some(without_frame(m));
        }
        for f in &self.faults {
            if !f.active(t) {
                continue;
            }
            match f.kind {
                FaultKind::WrenchDropout => {
                    m.wrench = self.frozen.as_ref().and_then(|fz| fz.wrench);
                }
                FaultKind::WrenchStuck => {
                    if let (Some(w), Some(fz)) = (&mut m.wrench, &self.frozen) {
                        if let Some(held) = fz.wrench {
                            w.wrench_S = held.wrench_S;
                        }
                    }
                }
                FaultKind::ForceSpike { newtons } => {
                    if let Some(w) = &mut m.wrench {
                        // Along the sensor's x: a blow to the blade well beyond any cutting force.
                        w.wrench_S += Vector6::new(-newtons, 0.0, 0.0, 0.0, 0.0, 0.0);
                    }
                }
                FaultKind::PullerSpike { newtons } => {
                    if let Some(w) = &mut m.puller_wrench {
                        w.wrench_S += Vector6::new(newtons, 0.0, 0.0, 0.0, 0.0, 0.0);
                    }
                }
                FaultKind::CameraDropout => m.frame = None,
                FaultKind::JointFreeze => {
                    if let Some(fz) = &self.frozen {
                        m.cutter = fz.cutter;
                        m.puller = fz.puller;
                    }
                }
                FaultKind::OperatorStop => {
                    return Some(format!("operator stop (--fault stop@{}s)", f.at_s));
                }
            }
        }
        // Remember the last good measurement for the dropout/freeze faults to hold (only when such
        // a fault is configured, and without the camera frame, which no fault holds).
        if self.faults.iter().any(holds) && !self.faults.iter().any(|f| holds(f) && f.active(t)) {
            self.frozen = Some(without_frame(m));
        }
        None
    }
}

/// Where the blade was when the run ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BladeAtEnd {
    /// Height of the tool point (the blade's tip) in O (m).
    pub z_m: f64,
    /// The blade reaches into the block: its tip below the top face, within the block's
    /// footprint widened by how far the tilted edge trails the tip at that depth.
    pub in_material: bool,
}

impl BladeAtEnd {
    pub fn new(plan: &Plan, X_OT: &nalgebra::Isometry3<f64>) -> Self {
        let p = X_OT.translation.vector;
        let size = plan.object.size;
        let below = size.z - p.z;
        let reach = below.max(0.0) * plan.cutting_angle_rad.tan().abs();
        let inside = |v: f64, len: f64| v >= -reach && v <= len + reach;
        BladeAtEnd {
            z_m: p.z,
            in_material: below > 0.0 && inside(p.x, size.x) && inside(p.y, size.y),
        }
    }

    pub fn describe(&self) -> String {
        format!(
            "blade at the end: tip at z = {:.1} mm in O, {}",
            self.z_m * 1e3,
            if self.in_material {
                "IN the material"
            } else {
                "out of the material"
            }
        )
    }
}

/// Per-passage bookkeeping from the controller's terms and events.
#[derive(Default)]
struct PassageLog {
    passages: Vec<PassageSummary>,
}

impl PassageLog {
    fn entry(&mut self, plan: &Plan, k: usize) -> Option<&mut PassageSummary> {
        while self.passages.len() <= k {
            let i = self.passages.len();
            self.passages.push(PassageSummary {
                index: i,
                depth_m: plan.passages.depth(i),
                reached_s_m: 0.0,
                peak_force_n: 0.0,
                end: "running".into(),
            });
        }
        self.passages.get_mut(k)
    }
}

/// Run the whole cut on the simulated cell: the loop of [`drive`] with a [`SimCell`], its images
/// rendered on the camera thread and detected by the OpenCV pipeline; the material's truth fills
/// the summary. The cell and the renderer are built from the world `sim::mismatch` draws from the
/// seed (or the ideal one with `mismatch` off); the controller, the detector and everything the
/// loop computes keep the plan's calibrations. summary.json's `model_mismatch` says what was drawn.
pub fn dry_run(
    plan: &Plan,
    plan_path: &Path,
    opts: &RunOptions,
    stop: &AtomicBool,
    progress: &mut dyn FnMut(&Progress),
) -> Result<Summary, RunError> {
    let wall0 = Instant::now();
    let (q0_c, q0_p) = start_configurations(plan)?;
    let world =
        World::of_run(plan, opts.mismatch, opts.seed).map_err(|e| RunError::Sim(e.to_string()))?;
    let sim_opts = SimOptions {
        seed: opts.seed,
        pull: opts.pull,
        camera: opts.vision,
        ..SimOptions::default()
    };
    let mut sim = SimCell::in_world(plan, &world, sim_opts, q0_c, q0_p)
        .map_err(|e| RunError::Sim(e.to_string()))?;
    // The real camera renders (or projects); the detector knows only the calibrated one.
    let mut eyes: Box<dyn camera::VisionFeed> = match opts.vision_model {
        VisionModel::Images => {
            let thread = camera::CameraThread::attach(&mut sim, &world, plan, opts.seed)
                .map_err(|e| RunError::Sim(e.to_string()))?;
            let detector =
                crate::hw::camera::plan_detector(plan).map_err(|e| RunError::Sim(e.to_string()))?;
            Box::new(camera::RenderedVision::new(thread, detector))
        }
        VisionModel::Projected => Box::new(
            camera::ProjectedVision::attach(&mut sim, &world, plan, opts.seed)
                .map_err(|e| RunError::Sim(e.to_string()))?,
        ),
    };
    let run = drive(
        &mut sim,
        eyes.as_mut(),
        plan,
        plan_path,
        opts,
        q0_c,
        stop,
        progress,
    )?;
    let mut summary = run.summary(opts, wall0.elapsed().as_secs_f64());
    summary.model_mismatch = world.drawn;
    summary.vision_model = Some(opts.vision_model);
    summary.uncut_area_mm2 = Some(sim.uncut_area_mm2());
    summary.side_cut_area_mm2 = Some(sim.side_cut_area_mm2());
    summary.marker_opening_max_mm = Some(sim.marker_opening_max_mm());
    // The cell (and its producer) first, then the camera thread, which ends once no producer is
    // left: no rendering is still running inside OpenCV when the process exits.
    drop(sim);
    eyes.finish();
    Ok(summary)
}

/// Where a run's loop ended and what it saw, for the summary.
#[derive(Debug, Clone)]
pub struct LoopEnd {
    pub plan: PlanRef,
    pub per_passage: Vec<PassageSummary>,
    pub stop_reason: Option<String>,
    pub finish: Option<crate::control::Finish>,
    pub limit_violations: usize,
    pub dropped_log_messages: u64,
    pub t_s: f64,
    pub blade: BladeAtEnd,
    /// Largest resistive force the controller measured (N).
    pub peak_measured_force_n: f64,
    /// What only a simulated cell knows, when the cell is one.
    pub truth: Option<MaterialTruth>,
    pub recording: PathBuf,
    pub recording_error: Option<String>,
}

impl LoopEnd {
    /// summary.json: the material's truth where the cell has one, else what was measured.
    pub fn summary(&self, opts: &RunOptions, wall_s: f64) -> Summary {
        let finish_kind = self.finish.as_ref().map(|f| f.kind);
        let t = self.truth.as_ref();
        let t_s = self.t_s;
        Summary {
            plan: self.plan.clone(),
            lock: opts.lock.clone(),
            separated: match t {
                Some(t) => t.separated,
                None => self.finish.as_ref().is_some_and(|f| f.separated),
            },
            passages: self.per_passage.len(),
            stop_reason: self.stop_reason.clone(),
            sim_time_s: t_s,
            wall_time_s: wall_s,
            realtime_factor: if wall_s > 0.0 { t_s / wall_s } else { 0.0 },
            peak_resistive_force_n: t
                .map(|t| t.peak_resistive_force_n)
                .unwrap_or(self.peak_measured_force_n),
            global_deformation_events: t.map(|t| t.global_deformation_events).unwrap_or(0),
            cut_deviation_rms_mm: t.map(|t| t.cut_deviation_rms_mm).unwrap_or(0.0),
            cut_deviation_max_mm: t.map(|t| t.cut_deviation_max_mm).unwrap_or(0.0),
            limit_violations: self.limit_violations,
            dropped_log_messages: self.dropped_log_messages,
            per_passage: self.per_passage.clone(),
            seed: opts.seed,
            controllers: Controllers {
                force: opts.force,
                vision: opts.vision,
                pull: opts.pull,
            },
            peak_friction_force_n: t.map(|t| t.peak_friction_force_n).unwrap_or(0.0),
            mean_friction_force_n: t.map(|t| t.mean_friction_force_n).unwrap_or(0.0),
            recording: self.recording.display().to_string(),
            recording_error: self.recording_error.clone(),
            final_tool_z_m: self.blade.z_m,
            blade_in_material_at_end: self.blade.in_material,
            model_mismatch: Vec::new(),
            vision_model: None,
            uncut_area_mm2: None,
            side_cut_area_mm2: None,
            marker_opening_max_mm: None,
            end: finish_kind.map(|k| match k {
                FinishKind::Completed => "completed",
                FinishKind::Withdrawn => "withdrawn",
                FinishKind::Emergency => "emergency",
            }),
            cell: None,
        }
    }
}

/// The control loop of Fig. 3 on any cell: measure (the real cell blocks for the next FRI
/// datagram, the simulator returns at once), faults injected at the edge, the images ready now
/// through the vision feed, the pure controller, the independent re-check, the command; every
/// tick recorded through the bounded queue. Ends when the controller finishes (the plan's end,
/// a withdraw, an emergency), the cell fails (emergency), or the run's time cap withdraws it.
#[allow(clippy::too_many_arguments)]
pub fn drive<C: Cell + ?Sized>(
    cell: &mut C,
    eyes: &mut dyn camera::VisionFeed,
    plan: &Plan,
    plan_path: &Path,
    opts: &RunOptions,
    q0_cutter: Joints,
    stop: &AtomicBool,
    progress: &mut dyn FnMut(&Progress),
) -> Result<LoopEnd, RunError> {
    Drive::prepare(plan, plan_path, opts)?.run(cell, eyes, q0_cutter, stop, progress)
}

/// The loop of [`drive`], prepared: the controller built, the recording opened and started.
/// A real cell prepares before it connects, so that the first cycles after the MON -> CMD
/// handshake are not spent building (a KRC grades two late answers in ten as BAD).
pub struct Drive<'a> {
    plan: &'a Plan,
    opts: &'a RunOptions,
    controller: CutterController,
    curve_length: f64,
    cutter_chain: Chain<DOF>,
    puller_chain: Chain<DOF>,
    plan_ref: PlanRef,
    mcap_path: std::path::PathBuf,
    rec: RunRecorder,
}

impl<'a> Drive<'a> {
    /// Builds the controller and the chains, creates run.mcap with the plan and calibrations
    /// attached and the run's start recorded.
    pub fn prepare(
        plan: &'a Plan,
        plan_path: &Path,
        opts: &'a RunOptions,
    ) -> Result<Self, RunError> {
        let cal = &plan.calibration;
        let controller =
            CutterController::new(plan).map_err(|e| RunError::Infeasible(e.to_string()))?;
        let controller = controller.with_options(ControllerOptions {
            force: opts.force,
            vision: opts.vision,
            pull: opts.pull,
        });
        let curve_length = controller.curve().length();
        let infeasible =
            |e: crate::kinematics::KinematicsError| RunError::Infeasible(e.to_string());
        let cutter_chain = Chain::cutter(cal).map_err(infeasible)?;
        let puller_chain = Chain::puller(cal).map_err(infeasible)?;

        // The recording: plan and calibrations attached, metadata saying what produced it.
        let plan_ref = PlanRef {
            file: plan_path.display().to_string(),
            sha256: match opts.sources.first() {
                Some(f) => f.sha256.clone(),
                None => crate::plan::sha256_file(plan_path).unwrap_or_default(),
            },
        };
        let mut attachments: Vec<Attachment> = opts
            .sources
            .iter()
            .map(|f| Attachment {
                name: f.path.display().to_string(),
                media_type: if crate::lock::looks_like_lock(&f.bytes) {
                    "application/json"
                } else {
                    "application/yaml"
                }
                .into(),
                data: f.bytes.clone(),
            })
            .collect();
        let (mcap_path, rec) = if opts.record {
            // The arms for Foxglove's 3D panel, beside the recording and attached to it (made
            // only for a recorded run: tune's runs skip it).
            let urdf = crate::urdf::cell_urdf(cal);
            std::fs::write(opts.out_dir.join(CELL_URDF), &urdf).map_err(|e| {
                RunError::Record(format!("{}: {e}", opts.out_dir.join(CELL_URDF).display()))
            })?;
            attachments.push(Attachment {
                name: CELL_URDF.into(),
                media_type: "application/xml".into(),
                data: urdf.into_bytes(),
            });
            let mcap_path = opts.out_dir.join("run.mcap");
            let recorder = Recorder::create(
                &mcap_path,
                RecordMeta {
                    softcut_version: env!("CARGO_PKG_VERSION").into(),
                    plan_file: plan_ref.file.clone(),
                    plan_sha256: plan_ref.sha256.clone(),
                    seed: Some(opts.seed),
                    command_line: opts.command_line.clone(),
                    // The wall clock, read once at the edge: the recording's times are stamped
                    // from it (the controller and the simulator never see it).
                    start_unix_ns: std::time::SystemTime::now()
                        .duration_since(std::time::UNIX_EPOCH)
                        .map(|d| u64::try_from(d.as_nanos()).unwrap_or(0))
                        .unwrap_or(0),
                },
                attachments,
                RECORD_QUEUE,
            )
            .map_err(|e| RunError::Record(e.to_string()))?;
            if let Some(live) = &opts.live {
                recorder.serve_live(Arc::clone(live));
            }
            let planned =
                recording::planned_curve_points(controller.curve(), plan.object.size.z, 200);
            let mut rec = RunRecorder::new(recorder, planned);
            rec.start(plan, curve_length);
            (mcap_path, rec)
        } else {
            (PathBuf::new(), RunRecorder::off())
        };
        Ok(Self {
            plan,
            opts,
            controller,
            curve_length,
            cutter_chain,
            puller_chain,
            plan_ref,
            mcap_path,
            rec,
        })
    }

    /// Runs the loop on `cell` from the cutter at `q0_cutter` to the end of the run.
    pub fn run<C: Cell + ?Sized>(
        self,
        cell: &mut C,
        eyes: &mut dyn camera::VisionFeed,
        q0_cutter: Joints,
        stop: &AtomicBool,
        progress: &mut dyn FnMut(&Progress),
    ) -> Result<LoopEnd, RunError> {
        let Self {
            plan,
            opts,
            mut controller,
            curve_length,
            cutter_chain,
            puller_chain,
            plan_ref,
            mcap_path,
            mut rec,
        } = self;
        let wall0 = Instant::now();
        let cal = &plan.calibration;
        let mut faults = FaultState::new(opts.faults.clone());
        let mut log = PassageLog::default();
        let mut stop_reason: Option<String> = None;
        let mut limit_violations = 0usize;
        // The plan's own cap (validation keeps it at most 4 h): past it the run is withdrawn; a
        // withdraw that has not ended well after it is cut short.
        let t_max = plan.duration_cap_s();
        let t_hard = t_max + 60.0;
        let mut next_progress = Instant::now();
        let mut last_q = q0_cutter;
        let mut last_t = 0.0;
        let mut finish = None;
        let mut peak_measured = 0.0_f64;
        let mut recording_error: Option<String> = None;
        // The run's clock starts at its first measurement (a real cell's clock has run before).
        let mut t_first: Option<f64> = None;
        let robot = &cal.cutter;

        loop {
            let mut m = match cell.measure() {
                Ok(m) => m,
                Err(e) => {
                    // No measurement: nothing can be moved safely (emergency).
                    stop_reason = Some(format!("emergency stop: cell: {e}"));
                    break;
                }
            };
            let t = m.t_s;
            last_t = t;
            last_q = m.cutter.q;
            // Stops from outside the controller lift the blade out first (the withdraw), then end.
            if stop.load(Ordering::SeqCst) {
                controller.request_withdraw(t, "operator stop (Ctrl-C / SIGTERM)");
            }
            // A recording that cannot be written stops the run at its first write error: nothing
            // more is recorded, the blade is lifted out.
            if recording_error.is_none() {
                if let Some(f) = rec.failure() {
                    controller.request_withdraw(t, &format!("recording failed: {f}"));
                    recording_error = Some(f);
                }
            }
            let captured = m.frame.as_ref().map(|f| f.t_s);
            if let Some(r) = faults.apply(&mut m) {
                controller.request_withdraw(t, &r);
            }
            if let Some(t_f) = captured {
                eyes.captured(t_f, m.frame.is_some());
            }
            let t_run = t - *t_first.get_or_insert(t);
            if t_run > t_max {
                controller.request_withdraw(t, &format!("time limit of {t_max:.0} s reached"));
            }
            if t_run > t_hard {
                stop_reason = Some(format!(
                "emergency stop: the withdraw after the time limit of {t_max:.0} s did not end by {t_hard:.0} s"
            ));
                break;
            }
            // Independent observation of the arm: limits of the data sheet, not the QP's.
            for j in 0..DOF {
                let (q, qd) = (m.cutter.q[j], m.cutter.qdot[j]);
                if q < robot.q_min[j] || q > robot.q_max[j] || qd.abs() > robot.qd_max[j] {
                    limit_violations += 1;
                    break;
                }
            }
            // The images ready now (the dry run detects them here; a real camera on its own
            // thread), then the pure controller.
            let mut vision_obs = None;
            for seen in eyes.ready(t) {
                match seen {
                    Ok(f) => {
                        rec.frame(
                            f.t_s,
                            || {
                                f.image.as_ref().and_then(|i| {
                                    vision::encode_jpeg(i, recording::JPEG_QUALITY).ok()
                                })
                            },
                            &f.points_px,
                        );
                        vision_obs = Some(VisionObservation {
                            t_s: f.t_s,
                            points_px: f.points_px,
                            foot_px: f.foot_px,
                        });
                    }
                    Err(e) => rec.log(t, fox::LogLevel::Warning, &format!("vision pipeline: {e}")),
                }
            }
            let input = TickInput {
                t_s: t,
                cutter: m.cutter,
                puller: m.puller,
                wrench: m.wrench,
                puller_wrench: m.puller_wrench,
                vision: if opts.vision { vision_obs } else { None },
            };
            let out = controller.tick(&input);
            rec.events(&out.events);
            for e in &out.events {
                if let EventKind::Phase { passage, from, to } = &e.kind {
                    if from.in_material() && !to.in_material() {
                        if let Some(p) = log.entry(plan, *passage) {
                            p.end = e.reason.clone();
                        }
                    }
                }
            }
            if let Some(p) = log.entry(plan, out.terms.passage) {
                if out.terms.phase == "cut" || out.terms.phase == "slice" {
                    // Figs. 5 and 7: how far the crack runs through the whole height, measured
                    // in the material where the cell knows it (the simulator), else the set-point.
                    let reached = match cell.material_truth() {
                        Some(truth) => truth.reached_s_m,
                        None => out.terms.s_m.min(curve_length),
                    };
                    p.reached_s_m = p.reached_s_m.max(reached);
                    p.peak_force_n = p.peak_force_n.max(-out.terms.resistive_force_n);
                    peak_measured = peak_measured.max(-out.terms.resistive_force_n);
                }
            }
            // The command line hears of every event on the tick it happens, and of the run's state
            // every 100 ms of wall time.
            if !out.events.is_empty() || Instant::now() >= next_progress {
                next_progress = Instant::now() + std::time::Duration::from_millis(100);
                let wall = wall0.elapsed().as_secs_f64();
                let s = out.terms.s_m.clamp(0.0, curve_length);
                progress(&Progress {
                    passage: out.terms.passage,
                    max_passages: plan.passages.max_passages,
                    phase: &out.terms.phase,
                    cut_fraction: s / curve_length.max(1e-9),
                    s_m: s,
                    curve_length_m: curve_length,
                    through_s_m: cell.material_truth().map(|t| t.reached_s_m),
                    sim_time_s: t,
                    wall_time_s: wall,
                    realtime_factor: if wall > 0.0 { t / wall } else { 0.0 },
                    events: &out.events,
                    passages: &log.passages,
                });
            }
            if let Some(s) = &out.safety {
                rec.safety(t, s);
            }
            if let Some(f) = &out.finished {
                if f.kind != FinishKind::Completed {
                    stop_reason = Some(f.reason.clone());
                }
                finish = Some(f.clone());
            }
            if finish.as_ref().map(|f| f.kind) == Some(FinishKind::Emergency) {
                break;
            }
            if let Err(v) = controller.recheck(&input, &out) {
                limit_violations += 1;
                stop_reason = Some(format!(
                    "emergency stop: the supervisor's re-check blocked the command: {:?}: {}",
                    v.code, v.reason
                ));
                break;
            }
            rec.tick(plan, &m, &out.cutter, &out.terms, || {
                let (X_WT, X_WF) = cutter_chain.tool_and_flange(&m.cutter.q);
                recording::Poses {
                    X_WT,
                    X_WG: puller_chain.fk(&m.puller.q),
                    X_WC: X_WF * controller.hand_eye(),
                    X_OM: cell
                        .block_truth()
                        .map(|X_WM| plan.object.X_WO.inverse() * X_WM),
                    cutter_joints: cutter_chain.joint_transforms(&m.cutter.q),
                    puller_joints: puller_chain.joint_transforms(&m.puller.q),
                }
            });
            if let Some(f) = &out.finished {
                rec.log(t, fox::LogLevel::Info, &f.reason);
                break;
            }
            if let Err(e) = cell.command(&out.cutter, &out.puller) {
                stop_reason = Some(format!("emergency stop: the cell refused the command: {e}"));
                break;
            }
        }
        let _ = cell.stop();
        // Where the blade ended: on a simulated cell measured on its arm in the real block (the
        // truth, like the rest of the summary); on a real cell from the last measured joints
        // (what it can know).
        let X_OT_end = cell
            .tool_truth()
            .unwrap_or_else(|| controller.tool_in_object(&last_q));
        let blade = BladeAtEnd::new(plan, &X_OT_end);
        rec.log(
            last_t,
            if blade.in_material {
                fox::LogLevel::Error
            } else {
                fox::LogLevel::Info
            },
            &blade.describe(),
        );
        if stop_reason.is_some()
            && finish
                .as_ref()
                .is_none_or(|f| f.kind == FinishKind::Completed)
        {
            // The loop itself stopped the arm where it was.
            finish = Some(crate::control::Finish {
                separated: false,
                kind: FinishKind::Emergency,
                reason: stop_reason.clone().unwrap_or_default(),
            });
        }
        if let Some(r) = &stop_reason {
            rec.log(last_t, fox::LogLevel::Error, &format!("stopped: {r}"));
            if let Some(last) = log.passages.last_mut() {
                if last.end == "running" {
                    last.end = format!("stopped: {r}");
                }
            }
        }
        let truth = cell.material_truth();
        let mut end = LoopEnd {
            plan: plan_ref,
            per_passage: log.passages,
            stop_reason,
            finish,
            limit_violations,
            dropped_log_messages: rec.dropped(),
            t_s: truth.as_ref().map(|t| t.t_s).unwrap_or(last_t),
            blade,
            peak_measured_force_n: peak_measured,
            truth,
            recording: mcap_path,
            recording_error,
        };
        // The summary goes into the recording too (wall time as of now).
        let summary = end.summary(opts, wall0.elapsed().as_secs_f64());
        let json = serde_json::to_value(&summary).unwrap_or(serde_json::Value::Null);
        match rec.finish(&json) {
            Ok(stats) => end.dropped_log_messages = stats.dropped,
            // The run still reports (summary.json), with the recording's failure in it.
            Err(e) => {
                end.recording_error.get_or_insert_with(|| e.to_string());
            }
        }
        Ok(end)
    }
}
