//! The simulated arms.
//!
//! # Model
//! - Cutter ([`LaggedArm`]): the KRC's joint controller as a first-order lag of time constant
//!   `cell.joint_lag_s` on the commanded joint positions, discretised exactly over the control
//!   period: q+ = q + (1 - exp(-dt/tau)) (q_cmd - q), qdot = (q+ - q)/dt (so q and qdot are
//!   consistent). tau = 0 follows the command exactly. `qdot_cmd` is not used (FRI joint position
//!   mode interpolates positions).
//! - Puller ([`Puller`]): FRI Cartesian impedance (eqs. 7-8) holding the grasp. The hooks G stay on
//!   the real block's grasp (`X_WG = X_WP * X_OG`, X_WP the placed block), and the force the arm
//!   applies to the block is f = R_WB (f_p + k_p (p_BG_cmd - p_BG)), the stiffness term of eq. 7 on
//!   the translation error and the added wrench f_p. Only the part of that force along the plan's
//!   nominal pull direction counts as pulling (`pull_ratio` = that part / the material's
//!   `pull_reference`, >= 0; the reference defaults to |f_p,nominal|).
//!   With `SimOptions::pull = false` the puller only holds: `pull_ratio = 0`. The puller is modelled
//!   in Cartesian space only: its measured joints stay at `q0_puller` with zero velocity.
#![allow(non_snake_case)]

use nalgebra::{Isometry3, Vector3};

use crate::cell::{Joints, PullerCommand};

/// A joint-position-controlled arm with a first-order lag.
#[derive(Debug, Clone, PartialEq)]
pub struct LaggedArm {
    q: Joints,
    qdot: Joints,
    lag_s: f64,
}

impl LaggedArm {
    /// An arm at rest at q0 with lag time constant `lag_s` (>= 0, checked by the cell).
    pub fn new(q0: Joints, lag_s: f64) -> Self {
        Self {
            q: q0,
            qdot: Joints::zeros(),
            lag_s: lag_s.max(0.0),
        }
    }

    /// Advances by dt towards q_cmd.
    pub fn step(&mut self, q_cmd: &Joints, dt: f64) {
        let a = if self.lag_s > 0.0 {
            1.0 - (-dt / self.lag_s).exp()
        } else {
            1.0
        };
        let q_new = self.q + (q_cmd - self.q) * a;
        self.qdot = (q_new - self.q) / dt;
        self.q = q_new;
    }

    /// Standstill where it is.
    pub fn hold(&mut self) {
        self.qdot = Joints::zeros();
    }

    pub fn q(&self) -> Joints {
        self.q
    }

    pub fn qdot(&self) -> Joints {
        self.qdot
    }
}

/// The pulling arm as a Cartesian impedance at the grasp.
#[derive(Debug, Clone)]
pub struct Puller {
    X_WB: Isometry3<f64>,
    q: Joints,
    enabled: bool,
    /// Unit direction of the nominal pull in W, and the material's pull reference (N).
    u_nominal_W: Vector3<f64>,
    nominal_n: f64,
    applied_W: Vector3<f64>,
}

impl Puller {
    /// `f_nominal_W`: the plan's pull force f_p expressed in W; `reference_n`: the pull the
    /// material's pull effects are stated at (the pull ratio is the pull applied along f_p over
    /// it).
    pub fn new(
        X_WB: Isometry3<f64>,
        q0: Joints,
        f_nominal_W: Vector3<f64>,
        reference_n: f64,
        enabled: bool,
    ) -> Self {
        let n = f_nominal_W.norm();
        let (u, nominal) =
            if n.is_finite() && n > 0.0 && reference_n.is_finite() && reference_n > 0.0 {
                (f_nominal_W / n, reference_n)
            } else {
                (Vector3::zeros(), 0.0)
            };
        Self {
            X_WB,
            q: q0,
            enabled,
            u_nominal_W: u,
            nominal_n: nominal,
            applied_W: Vector3::zeros(),
        }
    }

    /// Applies the command with the hooks at `X_WG` (eq. 7); returns the pull ratio.
    pub fn step(&mut self, cmd: &PullerCommand, X_WG: &Isometry3<f64>) -> f64 {
        if !self.enabled || self.nominal_n <= 0.0 {
            self.applied_W = Vector3::zeros();
            return 0.0;
        }
        let p_BG = (self.X_WB.inverse() * X_WG).translation.vector;
        let err = cmd.X_BG.translation.vector - p_BG;
        let k = Vector3::new(cmd.stiffness[0], cmd.stiffness[1], cmd.stiffness[2]);
        let f_B =
            Vector3::new(cmd.wrench_B[0], cmd.wrench_B[1], cmd.wrench_B[2]) + k.component_mul(&err);
        let f_W = self.X_WB.rotation * f_B;
        self.applied_W = if f_W.iter().all(|v| v.is_finite()) {
            f_W
        } else {
            Vector3::zeros()
        };
        (self.applied_W.dot(&self.u_nominal_W) / self.nominal_n).max(0.0)
    }

    /// The part of the applied force along the plan's pull direction (N, >= 0): what opens
    /// the cut (`material`).
    pub fn pulling_n(&self) -> f64 {
        self.applied_W.dot(&self.u_nominal_W).max(0.0)
    }

    /// Force the puller applies to the block, in W (N).
    pub fn applied_W(&self) -> Vector3<f64> {
        self.applied_W
    }

    /// Measured joints (held at q0, see the module docs).
    pub fn q(&self) -> Joints {
        self.q
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector6};

    #[test]
    fn lag_reaches_one_minus_1_over_e_after_one_time_constant() {
        let mut arm = LaggedArm::new(Joints::zeros(), 0.01);
        let cmd = Joints::from_element(0.2);
        let mut prev = arm.q();
        for _ in 0..10 {
            arm.step(&cmd, 1e-3);
            // qdot is the finite difference of q.
            assert!(((arm.q() - prev) / 1e-3 - arm.qdot()).norm() < 1e-12);
            prev = arm.q();
        }
        let expected = 0.2 * (1.0 - (-1.0f64).exp());
        assert!((arm.q()[3] - expected).abs() < 1e-12);
        let mut exact = LaggedArm::new(Joints::zeros(), 0.0);
        exact.step(&cmd, 1e-3);
        assert_eq!(exact.q(), cmd);
        assert!((exact.qdot()[0] - 200.0).abs() < 1e-9);
    }

    #[test]
    fn puller_applies_added_wrench_plus_stiffness_error() {
        let X_WB = Isometry3::from_parts(
            Translation3::new(1.0, 0.0, 0.0),
            UnitQuaternion::from_axis_angle(
                &nalgebra::Vector3::z_axis(),
                std::f64::consts::FRAC_PI_2,
            ),
        );
        let f_nom_W = Vector3::new(0.0, 10.0, 0.0);
        let mut p = Puller::new(X_WB, Joints::zeros(), f_nom_W, f_nom_W.norm(), true);
        let X_WG = Isometry3::translation(0.5, 0.2, 0.1);
        let X_BG = X_WB.inverse() * X_WG;
        // f_p in B along +x_B = +y_W, 10 N; hooks exactly at the command: ratio 1.
        let cmd = PullerCommand {
            X_BG,
            stiffness: Vector6::new(1000.0, 1000.0, 1000.0, 10.0, 10.0, 10.0),
            damping: Vector6::from_element(0.7),
            wrench_B: Vector6::new(10.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        };
        assert!((p.step(&cmd, &X_WG) - 1.0).abs() < 1e-12);
        // The block sits 2 mm further along +y_W than commanded: the spring pulls back 2 N.
        let X_WG2 = Isometry3::translation(0.5, 0.202, 0.1);
        assert!((p.step(&cmd, &X_WG2) - 0.8).abs() < 1e-9);
        assert!((p.applied_W() - Vector3::new(0.0, 8.0, 0.0)).norm() < 1e-9);
        let mut off = Puller::new(X_WB, Joints::zeros(), f_nom_W, f_nom_W.norm(), false);
        assert_eq!(off.step(&cmd, &X_WG), 0.0);
    }
}
