//! The simulated cell of the dry-run: two arms, the cutting material, its deformation and the force
//! sensor (the camera renderer lives in `sim::camera`, written separately, and is plugged in through
//! [`SimCell::set_camera`]).
//!
//! # Model summary
//! - [`arm`]: the cutter follows its joint commands through a first-order lag (the KRC's own joint
//!   controller, `cell.joint_lag_s`); the puller is a Cartesian impedance holding the grasp while it
//!   applies f_p (eqs. 7-8), modelled in Cartesian space only, its joints held at `q0_puller`.
//! - [`material`]: the cut surfaces the blade really made, discretised along the planned curve in
//!   arc length s (each cell with its lateral offset from the curve) and in height z, a crack front
//!   per surface and height row, Mahvash-Hayward elastic loading before rupture, rupture at the
//!   press/slice toughness R/(1+xi^2) (paper eqs. 3-5, Atkins 2004), friction on the blade faces
//!   2 L_eff tau_f w (eq. 6) with L_eff reduced by the pull, toughness regions, the
//!   global-deformation defect (eq. 2's U term made visible) and the cut deviation.
//! - [`deformation`]: where the real block is (placement error, lateral shift by the pull that fades
//!   as the separation ends) and where its marker dots are (each moved with its side of the cut
//!   by half the opening the pull gives it).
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
    /// How far the blade's plate reaches back from its edge (along -x_T), as the camera sees it
    /// (m). Default 25 mm.
    pub blade_width_m: f64,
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
            blade_width_m: 0.025,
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
    //! The simulator's fixtures, from [`crate::testing`].
    pub(crate) use crate::testing::sim_plan as test_plan;
}
