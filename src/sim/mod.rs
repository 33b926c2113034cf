//! The simulated cell of the dry-run: two arms, the cutting material, its deformation and the force
//! sensor (the camera renderer lives in `sim::camera`, written separately, and is plugged in through
//! [`SimCell::set_camera`]).
//!
//! # Model summary
//! - [`arm`]: the cutter follows its joint commands through a first-order lag (the KRC's own joint
//!   controller, `cell.joint_lag_s`); the puller is a Cartesian impedance holding the grasp while it
//!   applies f_p (eqs. 7-8), modelled in Cartesian space only, its joints held at `q0_puller`.
//! - [`material`]: the cut surface under the planned curve, discretised in arc length s and height z,
//!   a crack front per height row, Mahvash-Hayward elastic loading before rupture, rupture at the
//!   press/slice toughness R/(1+xi^2) (paper eqs. 3-5, Atkins 2004), friction on the blade faces
//!   2 L_eff tau_f w (eq. 6) with L_eff reduced by the pull, toughness regions, the
//!   global-deformation defect (eq. 2's U term made visible) and the cut deviation.
//! - [`deformation`]: where the real block is (placement error, lateral shift by the pull that fades
//!   as the separation ends) and where its marker dots are.
//! - [`sensor`]: the contact wrench mapped from T to the sensor frame S, plus bias and seeded Gaussian
//!   noise, sample-and-hold at its own rate.
//! - [`cell`]: [`SimCell`], the `crate::cell::Cell` implementation tying them together.
//! - [`mismatch`]: the [`World`] the cell is built from, the plan's calibrations perturbed within
//!   stated tolerances from the seed (the controller keeps the calibration files).
#![allow(non_snake_case)]

pub mod arm;
pub mod camera;
pub mod cell;
pub mod deformation;
pub mod material;
pub mod mismatch;
pub mod sensor;

pub use cell::{CameraProducer, SimCell, SimTruth};
pub use material::ContactState;
pub use mismatch::{MismatchEntry, Tolerances, World};

/// What the dry-run simulates and how finely. Every field has a documented default.
#[derive(Debug, Clone, PartialEq)]
pub struct SimOptions {
    /// Seed of the ChaCha RNG behind all simulated noise (same seed, same run).
    pub seed: u64,
    /// Whether the force sensor produces samples (`false`: `Measurements.wrench` stays `None`).
    pub force_sensor: bool,
    /// Whether the puller applies its added wrench f_p (`false`: it only holds the grasp, its
    /// commanded added wrench is ignored, so no pull deformation and full face friction).
    pub pull: bool,
    /// Whether camera frames are produced (needs a producer set with [`SimCell::set_camera`]).
    pub camera: bool,
    /// Length of the straight blade edge from the tip T along -z_T (m). Default 120 mm, so that
    /// a blade tilted by a 20 deg cutting angle still spans a 100 mm block at the last passage.
    pub blade_length_m: f64,
    /// Least engaged edge length over which the global-deformation indentation is averaged (m).
    /// Default 10 mm (see `material`).
    pub deformation_min_engaged_m: f64,
    /// Arc-length cell size of the cut-surface grid (m). Default 0.5 mm.
    pub grid_ds_m: f64,
    /// Height row size of the cut-surface grid (m). Default 1 mm.
    pub grid_dz_m: f64,
    /// A property of the simulated foam, not of any controller: the bottom ligament thinner than
    /// this tears by itself when the block is lifted off the support (the pull and the offcut's
    /// weight), so rows whose centre lies below this height are not required for separation (m).
    /// Default 2 mm.
    pub self_tearing_ligament_m: f64,
    /// Torque noise standard deviation = `noise_n` times this lever arm (m). Default 20 mm.
    pub torque_noise_lever_m: f64,
    /// Time constant of the pull deformation's response to the applied pull (s). Default 0.2 s.
    pub deformation_lag_s: f64,
}

impl Default for SimOptions {
    fn default() -> Self {
        Self {
            seed: 0,
            force_sensor: true,
            pull: true,
            camera: true,
            blade_length_m: 0.120,
            deformation_min_engaged_m: 0.010,
            grid_ds_m: 0.5e-3,
            grid_dz_m: 1.0e-3,
            self_tearing_ligament_m: 2.0e-3,
            torque_noise_lever_m: 0.020,
            deformation_lag_s: 0.2,
        }
    }
}

/// Why the simulated cell could not be built.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A plan or option value the simulator cannot work with.
    #[error("simulator cannot use {field}: {message}")]
    Invalid {
        field: &'static str,
        message: String,
    },
    /// The kinematic chain of an arm could not be built.
    #[error("kinematics of the {arm}: {message}")]
    Kinematics { arm: &'static str, message: String },
}

pub(crate) fn invalid(field: &'static str, message: impl Into<String>) -> SimError {
    SimError::Invalid {
        field,
        message: message.into(),
    }
}

/// `Ok(v)` when `v` is finite and strictly positive.
pub(crate) fn positive(field: &'static str, v: f64) -> Result<f64, SimError> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(invalid(field, format!("must be finite and > 0, got {v}")))
    }
}

/// `Ok(v)` when `v` is finite and >= 0.
pub(crate) fn non_negative(field: &'static str, v: f64) -> Result<f64, SimError> {
    if v.is_finite() && v >= 0.0 {
        Ok(v)
    } else {
        Err(invalid(field, format!("must be finite and >= 0, got {v}")))
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3, Vector6};
    use std::f64::consts::FRAC_PI_2;

    use crate::plan::model::*;

    /// KUKA LWR 4+ (../shared/notes/kuka-lwr4.md).
    pub(crate) fn lwr4(name: &str) -> RobotModel {
        let j = |alpha: f64, r: f64| MdhJoint {
            alpha,
            d: 0.0,
            theta_offset: 0.0,
            r,
        };
        let deg = |v: f64| v.to_radians();
        RobotModel {
            name: name.into(),
            X_B0: Isometry3::translation(0.0, 0.0, 0.3105),
            joints: vec![
                j(0.0, 0.0),
                j(FRAC_PI_2, 0.0),
                j(-FRAC_PI_2, 0.40),
                j(-FRAC_PI_2, 0.0),
                j(FRAC_PI_2, 0.39),
                j(FRAC_PI_2, 0.0),
                j(-FRAC_PI_2, 0.0),
            ],
            X_NF: Isometry3::translation(0.0, 0.0, 0.078),
            q_min: [170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 170.0]
                .iter()
                .map(|v| -deg(*v))
                .collect(),
            q_max: [170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 170.0]
                .iter()
                .map(|v| deg(*v))
                .collect(),
            qd_max: [110.0, 110.0, 128.0, 128.0, 204.0, 184.0, 184.0]
                .iter()
                .map(|v| deg(*v))
                .collect(),
            qdd_max: vec![10.0; 7],
            q_preferred: vec![0.0, 0.5, 0.0, -1.2, 0.0, 0.8, 0.0],
        }
    }

    /// A 200 x 200 x 100 mm block, straight curve y = 0.1 from x = 0 to 0.2, R = 300 N/m,
    /// k = 30 kN/m^2 (R/k = 10 mm), tolerance 6 mm, tau_f = 2 kPa, L = 10 mm, pull reduction 0.8.
    pub(crate) fn test_plan() -> Plan {
        Plan {
            name: "test".into(),
            calibration_files: Vec::new(),
            object: ObjectSpec {
                size: Vector3::new(0.2, 0.2, 0.1),
                X_WO: Isometry3::translation(0.5, -0.1, 0.0),
                markers: MarkerSpec {
                    offset_m: 0.01,
                    spacing_m: 0.01,
                    diameter_m: 0.004,
                },
                material: MaterialSpec {
                    toughness_n_per_m: 300.0,
                    regions: vec![],
                    stiffness_n_per_m2: 30_000.0,
                    friction_shear_pa: 2000.0,
                    contact_length_m: 0.01,
                    blade_thickness_m: 0.5e-3,
                    deformation_tolerance_m: 0.006,
                    pull_deformation_m: 0.004,
                    pull_reference_n: None,
                    placement_error: PlacementError {
                        dx_m: 0.0,
                        dy_m: 0.0,
                        yaw_rad: 0.0,
                    },
                },
            },
            curve: CurveSpec {
                coefficients: vec![0.1],
                x_start_m: 0.0,
                x_end_m: 0.2,
            },
            passages: PassageSpec {
                feed_m_s: 0.01,
                interpolation: Interpolation::Quintic,
                depths_m: vec![0.01],
                max_passages: 20,
                approach_height_m: 0.02,
                travel_speed_m_s: 0.05,
            },
            cutting_angle_rad: 0.0,
            force: ForceControlSpec {
                k_z: 0.005,
                filter_cutoff_hz: 20.0,
                max_slice_speed_m_s: 0.03,
            },
            vision: VisionControlSpec {
                k_p: 1.0,
                k_r: 1.0,
                lookahead_m: vec![0.01, 0.02, 0.03],
                min_points: 3,
                camera_rate_hz: 30.0,
                max_age_s: 0.2,
            },
            tracking: TrackingSpec {
                k_position: 5.0,
                k_orientation: 5.0,
            },
            pull: PullSpec {
                wrench_O: Vector6::new(0.0, -10.0, 0.0, 0.0, 0.0, 0.0),
                stiffness: Vector6::new(1000.0, 1000.0, 1000.0, 50.0, 50.0, 50.0),
                damping_ratio: 0.7,
                X_OG: Isometry3::translation(0.1, 0.0, 0.05),
            },
            limits: LimitsSpec {
                max_force_n: 40.0,
                joint_margin_rad: 0.05,
                velocity_scale: 0.5,
                workspace_min_O: Vector3::new(-0.1, -0.1, -0.01),
                workspace_max_O: Vector3::new(0.3, 0.3, 0.3),
                max_sensor_age_s: 0.05,
            },
            calibration: Calibration {
                cell: CellCalibration {
                    X_WB_cutter: Isometry3::identity(),
                    X_WB_puller: Isometry3::from_parts(
                        Translation3::new(1.2, 0.0, 0.0),
                        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI),
                    ),
                    X_FT_cutter: Isometry3::translation(0.0, 0.0, 0.15),
                    X_FG_puller: Isometry3::translation(0.0, 0.0, 0.1),
                    control_period_s: 1e-3,
                    joint_lag_s: 0.005,
                    support_slot_depth_m: 0.0,
                    cutter_fri: "127.0.0.1:49938".into(),
                    puller_fri: "127.0.0.1:49939".into(),
                    netft: "127.0.0.1:49152".into(),
                },
                cutter: lwr4("cutter"),
                puller: lwr4("puller"),
                camera: CameraCalibration {
                    width: 640,
                    height: 480,
                    fx: 600.0,
                    fy: 600.0,
                    cx: 320.0,
                    cy: 240.0,
                    distortion: [0.0; 5],
                    X_FC: Isometry3::translation(0.05, 0.0, 0.05),
                },
                camera_capture: Default::default(),
                force_sensor: ForceSensorCalibration {
                    X_FS: Isometry3::translation(0.0, 0.0, 0.02),
                    counts_per_force: 1e6,
                    counts_per_torque: 1e6,
                    bias: Vector6::new(0.2, -0.1, 0.3, 0.0, 0.0, 0.0),
                    noise_n: 0.05,
                    rate_hz: 500.0,
                    range_force_n: 65.0,
                    range_torque_nm: 5.0,
                    tool_mass_kg: 0.0,
                    tool_com_S: Vector3::zeros(),
                },
            },
        }
    }
}
