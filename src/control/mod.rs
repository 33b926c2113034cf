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
    //! A complete plan for tests: the paper's 200 x 200 x 100 mm block, LWR 4+ arms.
    use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3, Vector6};

    use crate::plan::model::*;

    pub fn lwr(name: &str) -> RobotModel {
        use std::f64::consts::FRAC_PI_2 as H;
        let t = [
            (0.0, 0.0),
            (H, 0.0),
            (-H, 0.40),
            (-H, 0.0),
            (H, 0.39),
            (H, 0.0),
            (-H, 0.0),
        ];
        let deg = |v: f64| v.to_radians();
        RobotModel {
            name: name.into(),
            X_B0: Isometry3::translation(0.0, 0.0, 0.3105),
            joints: t
                .iter()
                .map(|&(alpha, r)| MdhJoint {
                    alpha,
                    d: 0.0,
                    theta_offset: 0.0,
                    r,
                })
                .collect(),
            X_NF: Isometry3::translation(0.0, 0.0, 0.078),
            q_min: [170., 120., 170., 120., 170., 120., 170.]
                .iter()
                .map(|v| -deg(*v))
                .collect(),
            q_max: [170., 120., 170., 120., 170., 120., 170.]
                .iter()
                .map(|v| deg(*v))
                .collect(),
            qd_max: [110., 110., 128., 128., 204., 184., 184.]
                .iter()
                .map(|v| deg(*v))
                .collect(),
            qdd_max: vec![deg(300.0); 7],
            q_preferred: vec![0.0, 0.5, 0.0, -1.4, 0.0, 1.2, 0.0],
        }
    }

    /// The puller's joints at the fixture's grasp (IK from its preferred posture).
    pub fn puller_q(plan: &Plan) -> crate::cell::Joints {
        use crate::kinematics::Chain;
        use crate::qp::{JointLimits, QpSettings, VelocityQp};
        let cal = &plan.calibration;
        let chain = Chain::puller(cal).expect("chain");
        let limits = JointLimits::from_model(&cal.puller, &plan.limits).expect("limits");
        let mut qp = VelocityQp::new(limits, QpSettings::default()).expect("qp");
        let seed = crate::cell::Joints::from_iterator(cal.puller.q_preferred.iter().copied());
        let target = plan.object.X_WO * plan.pull.X_OG;
        crate::ik::solve(
            &chain,
            &mut qp,
            &target,
            &seed,
            &crate::ik::IkOptions::default(),
        )
        .expect("the fixture's grasp is reachable")
    }

    pub fn plan() -> Plan {
        // Tool: blade 0.15 m below the flange, z_T along the flange's z (pointing down when the
        // flange points down).
        let X_FT = Isometry3::translation(0.0, 0.0, 0.15);
        Plan {
            name: "test".into(),
            calibration_files: Vec::new(),
            object: ObjectSpec {
                size: Vector3::new(0.2, 0.2, 0.1),
                X_WO: Isometry3::translation(0.45, -0.1, 0.0),
                markers: MarkerSpec {
                    offset_m: 0.01,
                    spacing_m: 0.01,
                    diameter_m: 0.004,
                },
                material: MaterialSpec {
                    toughness_n_per_m: 300.0,
                    regions: vec![],
                    stiffness_n_per_m2: 2e5,
                    friction_shear_pa: 100.0,
                    contact_length_m: 0.01,
                    blade_thickness_m: 0.5e-3,
                    deformation_tolerance_m: 0.01,
                    pull_deformation_m: 0.003,
                    pull_reference_n: None,
                    placement_error: PlacementError {
                        dx_m: 0.0,
                        dy_m: 0.0,
                        yaw_rad: 0.0,
                    },
                },
            },
            curve: CurveSpec {
                coefficients: vec![0.1, 0.0, 1.0],
                x_start_m: 0.02,
                x_end_m: 0.18,
            },
            passages: PassageSpec {
                feed_m_s: 0.01,
                interpolation: Interpolation::ConstantFeed { ramp_s: 0.2 },
                depths_m: vec![0.01, 0.02],
                max_passages: 4,
                approach_height_m: 0.02,
                travel_speed_m_s: 0.05,
            },
            cutting_angle_rad: 0.2,
            force: ForceControlSpec {
                k_z: 0.001,
                filter_cutoff_hz: 20.0,
                max_slice_speed_m_s: 0.02,
            },
            vision: VisionControlSpec {
                k_p: 2.0,
                k_r: 2.0,
                lookahead_m: vec![0.01, 0.02, 0.03],
                min_points: 3,
                camera_rate_hz: 30.0,
                max_age_s: 0.5,
            },
            tracking: TrackingSpec {
                k_position: 20.0,
                k_orientation: 10.0,
            },
            pull: PullSpec {
                wrench_O: Vector6::new(0.0, -5.0, 0.0, 0.0, 0.0, 0.0),
                stiffness: Vector6::new(800.0, 800.0, 800.0, 50.0, 50.0, 50.0),
                damping_ratio: 0.7,
                // hooks pointing down into the top face, as on the real cell
                X_OG: Isometry3::from_parts(
                    Translation3::new(0.1, 0.17, 0.1),
                    UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
                ),
            },
            limits: LimitsSpec {
                max_force_n: 40.0,
                joint_margin_rad: 0.05,
                velocity_scale: 0.5,
                workspace_min_O: Vector3::new(-0.1, -0.1, 0.0),
                workspace_max_O: Vector3::new(0.3, 0.3, 0.4),
                max_sensor_age_s: 0.01,
            },
            calibration: Calibration {
                cell: CellCalibration {
                    X_WB_cutter: Isometry3::identity(),
                    X_WB_puller: Isometry3::from_parts(
                        Translation3::new(1.1, 0.0, 0.0),
                        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI),
                    ),
                    X_FT_cutter: X_FT,
                    X_FG_puller: Isometry3::translation(0.0, 0.0, 0.05),
                    control_period_s: 0.001,
                    joint_lag_s: 0.0,
                    support_slot_depth_m: 0.0,
                    cutter_fri: String::new(),
                    puller_fri: String::new(),
                    netft: String::new(),
                },
                cutter: lwr("cutter"),
                puller: lwr("puller"),
                camera: CameraCalibration {
                    width: 1280,
                    height: 960,
                    fx: 1100.0,
                    fy: 1100.0,
                    cx: 640.0,
                    cy: 480.0,
                    distortion: [-0.2, 0.05, 0.0, 0.0, 0.0],
                    // Where a camera 0.05 m ahead along x_F, tilted 0.15 rad forward, sat
                    // when the blade leaned back by the cutting angle 0.2 rad: the flange now
                    // leans the other way (the top of the edge leading), so the camera turns
                    // by 2 x 0.2 rad about y through the tip to see the same dots ahead.
                    X_FC: X_FT
                        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.4)
                        * X_FT.inverse()
                        * Isometry3::from_parts(
                            Translation3::new(0.05, 0.0, 0.0),
                            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.15),
                        ),
                },
                camera_capture: Default::default(),
                force_sensor: ForceSensorCalibration {
                    X_FS: Isometry3::translation(0.0, 0.0, 0.03),
                    counts_per_force: 1e6,
                    counts_per_torque: 1e6,
                    bias: Vector6::new(0.3, -0.2, 1.0, 0.01, 0.0, 0.0),
                    noise_n: 0.0,
                    rate_hz: 1000.0,
                    range_force_n: 65.0,
                    range_torque_nm: 10.0,
                    tool_mass_kg: 0.0,
                    tool_com_S: Vector3::zeros(),
                },
            },
        }
    }

    #[allow(dead_code)]
    pub fn down() -> UnitQuaternion<f64> {
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
    }
}
