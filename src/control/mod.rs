//! The cutting controller (paper Sections III-V): force, vision geometry, pulling, passages,
//! supervisor, and their combination into the cutter's velocity command (Fig. 3).
//!
//! Pure and deterministic: measurements in, commands out; no I/O, no clocks. The runner calls
//! [`CutterController::new`], [`CutterController::start`] and then [`CutterController::tick`] every
//! control period.
#![allow(non_snake_case)]

pub mod cutter;
pub mod force;
pub mod law;
pub mod opening;
pub mod passage;
pub mod pulling;
pub mod supervisor;
pub mod vision;

use serde::Serialize;

use crate::cell::{CutterCommand, JointState, PullerCommand, WrenchSample};

pub use cutter::{ControllerOptions, CutterController};
pub use passage::{Event, EventKind, Finish, FinishKind, Phase};
pub use supervisor::{Reaction, Supervisor, Violation, ViolationCode};

/// Why the controller could not be built or started.
#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    #[error("trajectory: {0}")]
    Trajectory(#[from] crate::trajectory::TrajectoryError),
    #[error("kinematics: {0}")]
    Kinematics(String),
    #[error("QP: {0}")]
    Qp(String),
    #[error("supervisor: {0}")]
    Supervisor(String),
    #[error("invalid plan for the controller: {0}")]
    Plan(String),
}

/// Dot centres of one camera image.
#[derive(Debug, Clone, PartialEq)]
pub struct VisionObservation {
    /// Exposure time (s, cell clock).
    pub t_s: f64,
    /// All detected dot centres in the DISTORTED image (pixels, (u, v)); the controller selects
    /// those ahead of the tool.
    pub points_px: Vec<[f64; 2]>,
    /// Candidates of the blade's foot line in the DISTORTED image (pixels, [`crate::blade_foot`]);
    /// the controller keeps those on the top face near where its kinematics put the blade.
    pub foot_px: Vec<[f64; 2]>,
}

/// Everything one tick needs.
#[derive(Debug, Clone, PartialEq)]
pub struct TickInput {
    /// Cell time of this tick (s).
    pub t_s: f64,
    pub cutter: JointState,
    pub puller: JointState,
    /// Latest raw force/torque sample (sensor frame, bias not removed).
    pub wrench: Option<WrenchSample>,
    /// The wrench on the puller's hooks, in G (the KRC's estimate), if the cell gives one.
    pub puller_wrench: Option<WrenchSample>,
    /// Dots of a camera image captured since the previous tick, if any.
    pub vision: Option<VisionObservation>,
}

/// The supervisor's verdict on this tick's command.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SafetyEvent {
    pub code: ViolationCode,
    pub reaction: Reaction,
    pub reason: String,
}

/// Vision terms recorded every tick.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct VisionTerms {
    /// A fresh correction was computed this tick.
    pub valid: bool,
    /// The last correction is being held (no fresh one this tick).
    pub held: bool,
    /// Age of the correction in use (s); since the cut start when none is in use.
    pub age_s: f64,
    /// Last eq. 18 value (m).
    pub dp_y_m: f64,
    /// Last eq. 19 value as a rotation vector (rad).
    pub dR_rotvec: [f64; 3],
    /// The vision-extracted cut line points, O.
    pub cut_points_O: Vec<[f64; 3]>,
    /// Lateral offset currently applied to the desired path (m, y of O).
    pub offset_y_m: f64,
    /// Rotation currently applied to the desired orientation (rotation vector, rad).
    pub offset_rotvec: [f64; 3],
    /// The blade's foot seen in the image against the kinematics' (m, along y_T, smoothed):
    /// what the dots are corrected by (`control::vision::VisionGeometry::foot_offset`); null
    /// until the foot was seen.
    pub foot_offset_m: Option<f64>,
    /// Foot-line candidates of the last image that saw the foot.
    pub foot_points: usize,
}

/// QP terms recorded every tick.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct QpTerms {
    pub status: String,
    pub iterations: u32,
    /// Active bound of each joint, e.g. "velocity_upper", or None.
    pub active: Vec<Option<String>>,
    pub manipulability: f64,
    pub condition_number: f64,
    pub speed_scale: f64,
}

/// Everything the controller computed this tick (recorded).
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct ControlTerms {
    pub t_s: f64,
    /// 0-based passage index.
    pub passage: usize,
    pub phase: String,
    /// Arc length of the desired point along C (m).
    pub s_m: f64,
    /// Measured tool point in O.
    pub p_OT: [f64; 3],
    /// Desired tool point in O (after the force and vision corrections).
    pub p_OT_desired: [f64; 3],
    /// Filtered wrench in T (N, N m).
    pub wrench_T: [f64; 6],
    /// Resistive force f_x in T (N).
    pub resistive_force_n: f64,
    /// Slicing velocity of eq. 16 (m/s, <= 0).
    pub zdot_slice_m_s: f64,
    /// Accumulated slicing lift along z_T (m, <= 0).
    pub lift_m: f64,
    pub vision: VisionTerms,
    /// Cartesian velocity handed to the QP (O, linear then angular).
    pub V_star_O: [f64; 6],
    pub qp: QpTerms,
}

/// The result of one tick.
#[derive(Debug, Clone, PartialEq)]
pub struct TickOutput {
    pub cutter: CutterCommand,
    pub puller: PullerCommand,
    pub terms: ControlTerms,
    pub events: Vec<Event>,
    /// Set when the supervisor rejected the nominal command; `Reaction::Stop` means the runner
    /// must stop both arms through `Cell::stop` instead of sending `cutter`.
    pub safety: Option<SafetyEvent>,
    pub finished: Option<Finish>,
}

#[cfg(test)]
pub(crate) mod fixture {
    //! The control modules' fixtures, from [`crate::testing`].
    pub use crate::testing::{control_plan as plan, puller_q};
}
