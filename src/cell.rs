//! The one interface that the simulated cell and the real cell implement.
//!
//! The run loop reads [`Measurements`] from a [`Cell`], runs the vision pipeline on a new camera
//! frame, ticks the controller and sends the commands back. Nothing here knows OpenCV, MCAP or
//! the network: images travel as plain [`GrayImage`] buffers.
#![allow(non_snake_case)]

use nalgebra::{Isometry3, SVector, Vector6};

use crate::plan::model::DOF;

/// Joint-space vector of one arm.
pub type Joints = SVector<f64, DOF>;

/// An 8-bit single-channel image, row-major, `data.len() == width * height`.
#[derive(Debug, Clone, PartialEq)]
pub struct GrayImage {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u8>,
}

/// Measured joint state of one arm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointState {
    /// Time of the measurement (s, cell clock).
    pub t_s: f64,
    pub q: Joints,
    pub qdot: Joints,
}

/// One force/torque sample, in the sensor frame S, SI units, bias NOT removed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WrenchSample {
    pub t_s: f64,
    /// (f_x, f_y, f_z, m_x, m_y, m_z) exerted by the environment on the tool, in S.
    pub wrench_S: Vector6<f64>,
}

/// One camera image.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraFrame {
    /// Exposure time (s, cell clock).
    pub t_s: f64,
    pub image: GrayImage,
}

/// Everything the cell measured since the last command.
#[derive(Debug, Clone, PartialEq)]
pub struct Measurements {
    /// Cell time of this tick (s).
    pub t_s: f64,
    pub cutter: JointState,
    pub puller: JointState,
    /// Latest wrench sample, `None` while the sensor has produced none.
    pub wrench: Option<WrenchSample>,
    /// The wrench the environment exerts on the puller's hooks, in G, as the KRC estimates it
    /// from its joint torques (FRI estExtTcpFT); `None` when the cell gives none.
    pub puller_wrench: Option<WrenchSample>,
    /// A camera frame captured since the previous tick, if any.
    pub frame: Option<CameraFrame>,
}

/// Joint-position command for the cutter (FRI joint position mode), one control period ahead.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CutterCommand {
    pub q_cmd: Joints,
    pub qdot_cmd: Joints,
}

/// Cartesian impedance command for the puller (FRI Cartesian impedance mode, eqs. 7-8).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PullerCommand {
    /// Desired pose of the hooks G in the puller's base B2.
    pub X_BG: Isometry3<f64>,
    /// Diagonal Cartesian stiffness (N/m, N m/rad) in B2.
    pub stiffness: Vector6<f64>,
    /// Diagonal damping ratios (dimensionless, FRI convention).
    pub damping: Vector6<f64>,
    /// Added wrench (f_p of eq. 7) in B2.
    pub wrench_B: Vector6<f64>,
}

/// Why the cell could not measure or command.
#[derive(Debug, thiserror::Error)]
pub enum CellError {
    #[error("no measurement from {device} for {age_s:.3} s")]
    Timeout { device: &'static str, age_s: f64 },
    #[error("{device} reported a fault: {message}")]
    Device {
        device: &'static str,
        message: String,
    },
    #[error("I/O error talking to {device}: {source}")]
    Io {
        device: &'static str,
        #[source]
        source: std::io::Error,
    },
}

/// What only a simulated cell knows, measured in its material: the dry run's truth. A real cell
/// has none; the run's summary then reports what was measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MaterialTruth {
    /// Cell time (s).
    pub t_s: f64,
    /// The block is cut through.
    pub separated: bool,
    /// Global-deformation defects.
    pub global_deformation_events: usize,
    /// RMS and largest lateral offset of the cut from the planned curve in the material (mm).
    pub cut_deviation_rms_mm: f64,
    pub cut_deviation_max_mm: f64,
    /// Largest resistive force, noiseless (N).
    pub peak_resistive_force_n: f64,
    /// Largest and mean face friction while the blade touches material (N).
    pub peak_friction_force_n: f64,
    pub mean_friction_force_n: f64,
    /// Arc length cut through the whole height (m).
    pub reached_s_m: f64,
}

/// A cell: two arms, a force sensor and a camera, real or simulated.
pub trait Cell {
    /// Read the state at the start of a control period (the real cell blocks for the next FRI
    /// datagram; the simulator returns at once).
    fn measure(&mut self) -> Result<Measurements, CellError>;
    /// Send both arms their commands for this period (the simulator advances by one period).
    fn command(&mut self, cutter: &CutterCommand, puller: &PullerCommand) -> Result<(), CellError>;
    /// Bring both arms to a standstill where they are (safe stop). Must not fail silently.
    fn stop(&mut self) -> Result<(), CellError>;
    /// What the material really did, for a simulated cell (the optional channel of truth).
    fn material_truth(&self) -> Option<MaterialTruth> {
        None
    }
    /// Where the blade really is, X_MT in the real block's frame M, for a simulated cell (the
    /// same channel of truth); a real cell knows only its calibrated estimate.
    fn tool_truth(&self) -> Option<Isometry3<f64>> {
        None
    }
    /// Where the real block is, X_WM (placed off its calibration and deformed by the pull), for
    /// a simulated cell (the same channel of truth); the cutting curve lies on it in M.
    fn block_truth(&self) -> Option<Isometry3<f64>> {
        None
    }
}
