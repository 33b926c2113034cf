//! The validated cut plan: plain typed values in SI units, built once by the loader.
//!
//! Raw YAML never travels past `plan`; everything downstream (trajectory, control, sim, record)
//! takes these types. All lengths are metres, angles radians, times seconds, forces newtons.
//! Frame names follow the monogram convention of `../shared/notes/conventions.md`:
//! `X_AB` is the pose of frame B expressed in frame A.
#![allow(non_snake_case)]

use nalgebra::{Isometry3, Vector3, Vector6};
use std::path::PathBuf;

/// Number of joints of the arms softcut drives (KUKA LWR 4+). The kinematics module is generic;
/// the controller, the QP and the cells use this.
pub const DOF: usize = 7;

/// Margin factor of [`Plan::duration_cap_s`] over the nominal passages (slicing, holds, restarts).
pub const DURATION_CAP_FACTOR: f64 = 2.0;
/// Time [`Plan::duration_cap_s`] adds for the moves to and from the start (s).
pub const DURATION_CAP_EXTRA_S: f64 = 60.0;
/// Largest [`Plan::duration_cap_s`] a plan may have (4 h): validation refuses longer plans, so
/// that nothing a valid plan asks for can run (or record) without bound.
pub const MAX_RUN_S: f64 = 4.0 * 3600.0;
/// Mean speed of a travel move over its peak speed: the quintic smoothstep peaks at 15/8 of its
/// mean (the travel speed is the peak).
pub const TRAVEL_PEAK_OVER_MEAN: f64 = 1.875;

/// A complete, validated cut plan with the calibrations it references.
#[derive(Debug, Clone)]
pub struct Plan {
    /// File stem of the plan, e.g. "foam-block".
    pub name: String,
    /// The calibration files the plan references, as resolved paths (each once), so that a
    /// recording can attach exactly what produced it.
    pub calibration_files: Vec<std::path::PathBuf>,
    /// The object to cut (block geometry, pose, markers, simulated material).
    pub object: ObjectSpec,
    /// The cutting curve C (eqs. 9-10).
    pub curve: CurveSpec,
    /// The passages: feed, interpolation and depth schedule (Section V).
    pub passages: PassageSpec,
    /// Cutting angle theta: rotation about y_T, fixed for the whole cut (eq. 11).
    pub cutting_angle_rad: f64,
    /// Force controller (eq. 16).
    pub force: ForceControlSpec,
    /// Vision controller (eqs. 17-19).
    pub vision: VisionControlSpec,
    /// Combination of the terms into V* (Fig. 3).
    pub tracking: TrackingSpec,
    /// Pulling robot (eqs. 7-8).
    pub pull: PullSpec,
    /// Safety limits checked by the QP and again by the supervisor.
    pub limits: LimitsSpec,
    /// Calibrations the plan references.
    pub calibration: Calibration,
}

/// The block to cut. Object frame O: origin at a bottom corner, x along the length, y across, z up.
#[derive(Debug, Clone)]
pub struct ObjectSpec {
    /// Length (x), width (y), height h (z) of the block.
    pub size: Vector3<f64>,
    /// Pose of the object frame O in the world W, as the plan believes it (the simulator adds the
    /// declared placement error on top of this).
    pub X_WO: Isometry3<f64>,
    /// Dots glued beside the cut line, tracked by the vision controller.
    pub markers: MarkerSpec,
    /// What only the dry-run uses.
    pub material: MaterialSpec,
}

/// Marker dots placed beside the planned curve.
#[derive(Debug, Clone)]
pub struct MarkerSpec {
    /// Signed lateral offset of the dot row from the curve along the curve's left normal
    /// (-n of eq. 14 fixed, i.e. (-y', 1)/N): positive = +y side at zero slope.
    pub offset_m: f64,
    /// Spacing of the dots along the curve's arc length.
    pub spacing_m: f64,
    /// Dot diameter.
    pub diameter_m: f64,
}

/// The simulated material (dry-run only). See ../shared/notes/cutting-mechanics.md.
#[derive(Debug, Clone)]
pub struct MaterialSpec {
    /// Fracture toughness R (J/m^2 = N/m) everywhere not covered by a region.
    pub toughness_n_per_m: f64,
    /// Regions along x where the toughness differs.
    pub regions: Vec<ToughnessRegion>,
    /// Pre-rupture stiffness per unit engaged edge length: F = k * w * delta (N/m^2).
    pub stiffness_n_per_m2: f64,
    /// Shear stress tau_f on the blade faces (Pa), eq. 6.
    pub friction_shear_pa: f64,
    /// Contact length L of each blade face with the material without pulling (m), eq. 6.
    pub contact_length_m: f64,
    /// Thickness of the blade behind its edge (m): where the pull opens the cut by less than
    /// this, the cut's faces rub on the blade (eq. 6's contact, see `sim::material`).
    pub blade_thickness_m: f64,
    /// Indentation beyond which the whole block deforms (global-deformation defect).
    pub deformation_tolerance_m: f64,
    /// Lateral (y in O) displacement of the cut line at full pull, before the end of separation.
    pub pull_deformation_m: f64,
    /// The pull (N) at which `pull_deformation_m` is stated;
    /// `None`: at the plan's own |f_p| (see [`MaterialSpec::pull_reference`]).
    pub pull_reference_n: Option<f64>,
    /// Placement error of the real block relative to the plan's X_WO.
    pub placement_error: PlacementError,
}

/// Blade thickness the simulated contact uses when the plan does not state one (m): a
/// single-edged industrial razor blade.
pub const DEFAULT_BLADE_THICKNESS_M: f64 = 0.5e-3;

impl MaterialSpec {
    /// The pull (N) the material's pull effects are stated at: `pull_reference_n`, else the
    /// plan's own pull `plan_pull_n` (then any pull the plan asks for is "the nominal one").
    pub fn pull_reference(&self, plan_pull_n: f64) -> f64 {
        self.pull_reference_n.unwrap_or(plan_pull_n)
    }
}

/// A stretch of the curve (in x of O) with a different toughness.
#[derive(Debug, Clone, PartialEq)]
pub struct ToughnessRegion {
    pub x_from_m: f64,
    pub x_to_m: f64,
    pub toughness_n_per_m: f64,
}

/// Where the real block sits relative to where the plan says (object frame).
#[derive(Debug, Clone, PartialEq)]
pub struct PlacementError {
    pub dx_m: f64,
    pub dy_m: f64,
    pub yaw_rad: f64,
}

/// The cutting curve y = a0 + a1 x + ... + an x^n in O, for x in [b, a] (eq. 9-10).
#[derive(Debug, Clone)]
pub struct CurveSpec {
    /// Coefficients in ascending order: `coefficients[k]` multiplies x^k (x in metres, y in metres).
    pub coefficients: Vec<f64>,
    /// Start extremity b (x in O).
    pub x_start_m: f64,
    /// End extremity a (x in O).
    pub x_end_m: f64,
}

/// Trajectory interpolation r(t) of eq. 9.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Interpolation {
    /// Constant feed: r(t) = v t / D (with a short acceleration ramp of `ramp_s` at both ends).
    ConstantFeed { ramp_s: f64 },
    /// Quintic 10t^3 - 15t^4 + 6t^5 over the passage duration D / v.
    Quintic,
}

/// The passages (Section V).
#[derive(Debug, Clone)]
pub struct PassageSpec {
    /// Constant tangential speed along the curve (m/s).
    pub feed_m_s: f64,
    pub interpolation: Interpolation,
    /// Depth below the top surface (m, positive down) of passage k; the last one repeats.
    pub depths_m: Vec<f64>,
    /// Hard cap on the number of passages.
    pub max_passages: usize,
    /// Height above the top surface where the approach and the return travel.
    pub approach_height_m: f64,
    /// Speed of the approach, descent, retract and return moves (m/s).
    pub travel_speed_m_s: f64,
}

impl PassageSpec {
    /// Depth of passage `k` (0-based): the schedule's entry, the last one repeating.
    pub fn depth(&self, k: usize) -> f64 {
        let i = k.min(self.depths_m.len().saturating_sub(1));
        self.depths_m.get(i).copied().unwrap_or(0.0)
    }

    /// An upper bound on the nominal time (s) of one passage at `depth_m` on a curve of arc
    /// length `curve_length_m` with cutting angle `theta`:
    /// - the cut over its run-in, the curve and its run-out (`trajectory::run_in`, `run_out`) at
    ///   the feed, plus twice
    ///   the constant-feed ramp (a short curve's triangle profile takes at most that);
    /// - the descent and the retract (approach height + depth each) and the return (at most the
    ///   curve and its run-out), each a quintic move whose peak speed is the travel speed.
    pub fn passage_time_s(&self, curve_length_m: f64, theta: f64, depth_m: f64) -> f64 {
        let cut_length = crate::trajectory::run_in(depth_m, theta)
            + curve_length_m
            + crate::trajectory::run_out(depth_m, theta);
        let ramp = match self.interpolation {
            Interpolation::ConstantFeed { ramp_s } => ramp_s,
            Interpolation::Quintic => 0.0,
        };
        let cut = cut_length / self.feed_m_s + 2.0 * ramp;
        let travel = 2.0 * (self.approach_height_m + depth_m) + cut_length;
        cut + TRAVEL_PEAK_OVER_MEAN * travel / self.travel_speed_m_s
    }

    /// The passages `softcut plan` checks: each entry of the schedule, at most `max_passages`.
    pub fn scheduled(&self) -> usize {
        self.depths_m.len().min(self.max_passages).max(1)
    }
}

impl CurveSpec {
    /// Arc length of the curve from b to a (m), as a polyline of 1024 chords: within 1e-6 of
    /// the exact length for the curves a plan may hold (the controller uses
    /// `trajectory::Curve::length`; this one serves validation and the caps).
    pub fn arc_length_m(&self) -> f64 {
        const CHORDS: usize = 1024;
        let y = |x: f64| {
            self.coefficients
                .iter()
                .rev()
                .fold(0.0, |acc, &c| acc * x + c)
        };
        let (b, a) = (self.x_start_m, self.x_end_m);
        let h = (a - b) / CHORDS as f64;
        let mut length = 0.0;
        let mut prev = (b, y(b));
        for i in 1..=CHORDS {
            let x = if i == CHORDS { a } else { b + h * i as f64 };
            let p = (x, y(x));
            length += (p.0 - prev.0).hypot(p.1 - prev.1);
            prev = p;
        }
        length
    }
}

/// A generous bound on the simulated time (s) of a whole run of these passages (see
/// [`Plan::duration_cap_s`]), from its parts, so validation can check it before the plan exists.
pub fn duration_cap_s(curve: &CurveSpec, passages: &PassageSpec, theta: f64) -> f64 {
    let length = curve.arc_length_m();
    let longest = (0..passages.depths_m.len().max(1))
        .map(|k| passages.passage_time_s(length, theta, passages.depth(k)))
        .fold(0.0, f64::max);
    DURATION_CAP_FACTOR * passages.max_passages as f64 * longest + DURATION_CAP_EXTRA_S
}

impl Plan {
    /// Upper bound on the nominal time (s) of passage at `depth_m`: see
    /// [`PassageSpec::passage_time_s`].
    pub fn passage_time_s(&self, depth_m: f64) -> f64 {
        self.passages
            .passage_time_s(self.curve.arc_length_m(), self.cutting_angle_rad, depth_m)
    }

    /// A generous bound on the whole run's simulated time (s): `max_passages` x the longest
    /// passage of the schedule ([`PassageSpec::passage_time_s`]: cut + run-out at the feed, plus
    /// the travel moves) x [`DURATION_CAP_FACTOR`] (slicing, holds and restarts) +
    /// [`DURATION_CAP_EXTRA_S`] (moves to and from the start). A run still going at this time
    /// is not going to end: stop it. Validation keeps it at most [`MAX_RUN_S`].
    pub fn duration_cap_s(&self) -> f64 {
        duration_cap_s(&self.curve, &self.passages, self.cutting_angle_rad)
    }
}

/// Force controller, eq. 16.
#[derive(Debug, Clone)]
pub struct ForceControlSpec {
    /// k_z > 0: slicing speed per newton of resistive force (m/s/N).
    pub k_z: f64,
    /// First-order low-pass cutoff on the measured wrench (Hz).
    pub filter_cutoff_hz: f64,
    /// Upper bound on the slicing speed |zdot_T| (m/s).
    pub max_slice_speed_m_s: f64,
}

/// Vision controller, eqs. 17-19.
#[derive(Debug, Clone)]
pub struct VisionControlSpec {
    /// Gain on the lateral correction dp_y (1/s).
    pub k_p: f64,
    /// Gain on the orientation correction dR (1/s).
    pub k_r: f64,
    /// Distances ahead of the tool point along the curve at which markers are used (m).
    pub lookahead_m: Vec<f64>,
    /// Minimum number of points to fit the line (>= 3 in the paper).
    pub min_points: usize,
    /// Camera frame rate (Hz).
    pub camera_rate_hz: f64,
    /// Oldest usable correction (s); older and the supervisor reacts.
    pub max_age_s: f64,
}

/// Cartesian tracking law: V* = V_ff + K (X* - X) (Fig. 3).
#[derive(Debug, Clone)]
pub struct TrackingSpec {
    /// Position gain (1/s).
    pub k_position: f64,
    /// Orientation gain (1/s).
    pub k_orientation: f64,
}

/// The pulling robot, eqs. 7-8.
#[derive(Debug, Clone)]
pub struct PullSpec {
    /// Pulling wrench f_p (force N, torque N m) expressed in the object frame O.
    pub wrench_O: Vector6<f64>,
    /// Diagonal Cartesian stiffness k_p (N/m x3, N m/rad x3).
    pub stiffness: Vector6<f64>,
    /// Damping ratio of the Cartesian impedance (dimensionless).
    pub damping_ratio: f64,
    /// Pose of the hooks (puller tool frame) in O at the grasp.
    pub X_OG: Isometry3<f64>,
}

/// Safety limits.
#[derive(Debug, Clone)]
pub struct LimitsSpec {
    /// Largest allowed magnitude of the measured force at the tool (N).
    pub max_force_n: f64,
    /// Margin kept from each joint's position limit (rad).
    pub joint_margin_rad: f64,
    /// Fraction (0, 1] of the data-sheet joint speed the QP may use.
    pub velocity_scale: f64,
    /// Axis-aligned box in O that the tool point must stay inside (min, max corners).
    pub workspace_min_O: Vector3<f64>,
    pub workspace_max_O: Vector3<f64>,
    /// Oldest usable joint / wrench measurement (s).
    pub max_sensor_age_s: f64,
}

/// All calibrations a plan references.
#[derive(Debug, Clone)]
pub struct Calibration {
    pub cell: CellCalibration,
    pub cutter: RobotModel,
    pub puller: RobotModel,
    pub camera: CameraCalibration,
    /// Where the real run's frames come from (the camera file's `source` and `latency`).
    pub camera_capture: CameraCapture,
    pub force_sensor: ForceSensorCalibration,
}

/// One joint's Khalil-Kleinfinger MDH parameters:
/// T_{j-1,j} = RotX(alpha) TransX(d) RotZ(theta + q) TransZ(r) (revolute joints only).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MdhJoint {
    pub alpha: f64,
    pub d: f64,
    pub theta_offset: f64,
    pub r: f64,
}

/// A serial robot: MDH table and limits (calibrations/<robot>.yaml).
#[derive(Debug, Clone)]
pub struct RobotModel {
    pub name: String,
    /// Fixed transform from the mounting base to frame 0 (LWR 4+: TransZ(0.3105)).
    pub X_B0: Isometry3<f64>,
    pub joints: Vec<MdhJoint>,
    /// Fixed transform from the last joint frame to the flange (LWR 4+: TransZ(0.078)).
    pub X_NF: Isometry3<f64>,
    pub q_min: Vec<f64>,
    pub q_max: Vec<f64>,
    /// Data-sheet joint speed limits (rad/s).
    pub qd_max: Vec<f64>,
    /// Joint acceleration limits (rad/s^2).
    pub qdd_max: Vec<f64>,
    /// Preferred posture used by the redundancy task and as the IK seed.
    pub q_preferred: Vec<f64>,
}

/// The cell: where the arms are and how to reach them.
#[derive(Debug, Clone)]
pub struct CellCalibration {
    /// Pose of the cutter's base B1 in the world.
    pub X_WB_cutter: Isometry3<f64>,
    /// Pose of the puller's base B2 in the world.
    pub X_WB_puller: Isometry3<f64>,
    /// Blade cutting point T in the cutter's flange F.
    pub X_FT_cutter: Isometry3<f64>,
    /// Hooks G in the puller's flange F.
    pub X_FG_puller: Isometry3<f64>,
    /// Control period (s); 1 ms for FRI at 1 kHz.
    pub control_period_s: f64,
    /// First-order lag of the KRC's joint controller (s), used by the simulator.
    pub joint_lag_s: f64,
    /// Depth of the slot in the support under the cut (m, >= 0): the blade tip may go down to
    /// z = -support_slot_depth_m in O, never lower (0 = a flat support: never below z = 0).
    /// Validation keeps the workspace box and every passage's tip above it.
    pub support_slot_depth_m: f64,
    /// Network addresses of the real cell ("host:port").
    pub cutter_fri: String,
    pub puller_fri: String,
    pub netft: String,
}

/// The eye-in-hand camera.
#[derive(Debug, Clone)]
pub struct CameraCalibration {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// OpenCV order: k1, k2, p1, p2, k3.
    pub distortion: [f64; 5],
    /// Pose of the camera frame C (OpenCV: z forward, x right, y down) in the cutter's flange F.
    pub X_FC: Isometry3<f64>,
}

/// Where the real run's camera frames come from (`source` of calibrations/camera.yaml).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CameraSource {
    /// An OS camera device by index (OpenCV `VideoCapture(index)`, V4L2 on Linux).
    Device(u32),
    /// A video file or an image sequence (`frame_%04d.png`), the calibration file's folder
    /// already joined to a relative path.
    File(PathBuf),
    /// A network stream OpenCV opens by URL (`rtsp://`, `rtsps://`, `http://`, `https://`).
    Url(String),
    /// The simulated cell's camera stream (`softcut-sim://HOST:PORT`): `host:port`.
    SimCell(String),
}

impl Default for CameraSource {
    fn default() -> Self {
        CameraSource::Device(0)
    }
}

impl CameraSource {
    /// The source a text names (a connection file's or a command line's camera), a relative
    /// path joined to `base`: see [`super::rules::parse_camera_source`].
    pub fn parse(
        text: &str,
        base: &std::path::Path,
    ) -> Result<CameraSource, super::rules::SourceProblem> {
        super::rules::parse_camera_source(text, base)
    }
}

impl std::fmt::Display for CameraSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CameraSource::Device(i) => write!(f, "camera device {i}"),
            CameraSource::File(p) => write!(f, "video file {}", p.display()),
            CameraSource::Url(u) => write!(f, "stream {u}"),
            CameraSource::SimCell(a) => write!(f, "softcut-sim://{a}"),
        }
    }
}

/// How the real run captures frames: the source and the camera's latency.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraCapture {
    pub source: CameraSource,
    /// Exposure to frame available in memory (s): a frame grabbed at local time t_grab was
    /// exposed at t_grab - latency_s.
    pub latency_s: f64,
}

impl Default for CameraCapture {
    /// Device 0, 30 ms (a USB camera at 30 Hz delivers about a frame time after exposure).
    fn default() -> Self {
        CameraCapture {
            source: CameraSource::default(),
            latency_s: 0.03,
        }
    }
}

/// The force/torque sensor on the cutter.
#[derive(Debug, Clone)]
pub struct ForceSensorCalibration {
    /// Pose of the sensor frame S in the cutter's flange F.
    pub X_FS: Isometry3<f64>,
    /// Raw counts per newton and per newton-metre (Net F/T "counts per force/torque").
    pub counts_per_force: f64,
    pub counts_per_torque: f64,
    /// Bias to remove, in SI (N, N m), sensor frame.
    pub bias: Vector6<f64>,
    /// Standard deviation of the measurement noise (N), dry-run only.
    pub noise_n: f64,
    /// Output rate (Hz).
    pub rate_hz: f64,
    /// Measuring range of each force axis (N) and torque axis (N m), +-: a raw reading at or
    /// beyond it is saturated.
    pub range_force_n: f64,
    pub range_torque_nm: f64,
    /// Mass of the tool below the sensor (kg): its weight is removed from the reading
    /// (`control::force`).
    pub tool_mass_kg: f64,
    /// The tool's centre of mass in S (m).
    pub tool_com_S: Vector3<f64>,
}
