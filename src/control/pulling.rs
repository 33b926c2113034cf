//! Pulling robot (paper Section IV-A, eqs. 7-8).
//!
//! The puller holds the object at the grasp G and adds the pulling wrench f_p through a Cartesian
//! stiffness law, tau = J^T (k_p dX + f_p) + H (eq. 7) with dX = (dp, delta) the position and
//! orientation error (eq. 8). On a KUKA LWR in Cartesian impedance mode the KRC evaluates that law
//! itself from (desired pose, stiffness, damping, added wrench): [`PullerCommand`] is that form.
#![allow(non_snake_case)]

use nalgebra::{Isometry3, SMatrix, Vector3, Vector6};

use crate::cell::PullerCommand;
use crate::plan::model::{CellCalibration, PullSpec};

/// dX of eq. 8 between the current and the desired pose, both in the same frame:
/// (p_d - p, rotation vector of R_d R^T).
pub fn pose_error(X: &Isometry3<f64>, X_d: &Isometry3<f64>) -> Vector6<f64> {
    let dp = X_d.translation.vector - X.translation.vector;
    let dR = (X_d.rotation * X.rotation.inverse()).scaled_axis();
    Vector6::new(dp.x, dp.y, dp.z, dR.x, dR.y, dR.z)
}

/// The Cartesian wrench of eq. 7: k_p dX + f_p (diagonal stiffness).
pub fn stiffness_wrench(k_p: &Vector6<f64>, dX: &Vector6<f64>, f_p: &Vector6<f64>) -> Vector6<f64> {
    k_p.component_mul(dX) + f_p
}

/// Eq. 7 without the dynamics term H: tau = J^T (k_p dX + f_p).
pub fn joint_torque<const N: usize>(
    J: &SMatrix<f64, 6, N>,
    k_p: &Vector6<f64>,
    dX: &Vector6<f64>,
    f_p: &Vector6<f64>,
) -> SMatrix<f64, N, 1> {
    J.transpose() * stiffness_wrench(k_p, dX, f_p)
}

/// Rotate a wrench (force and moment, same reference point) into another frame: (R f, R m).
pub fn rotate_wrench(R_BA: &nalgebra::UnitQuaternion<f64>, w_A: &Vector6<f64>) -> Vector6<f64> {
    let f = R_BA * Vector3::new(w_A[0], w_A[1], w_A[2]);
    let m = R_BA * Vector3::new(w_A[3], w_A[4], w_A[5]);
    Vector6::new(f.x, f.y, f.z, m.x, m.y, m.z)
}

/// The puller's Cartesian impedance command (FRI CART_IMP, eqs. 7-8): the grasp pose X_B2G =
/// X_WB2^-1 X_WO X_OG held fixed, stiffness k_p, damping ratio on every axis, and f_p (given in O)
/// rotated into B2. `scale` in [0, 1] ramps the pull in (0 = hold only).
pub fn puller_command(
    pull: &PullSpec,
    cell: &CellCalibration,
    X_WO: &Isometry3<f64>,
    scale: f64,
) -> PullerCommand {
    let X_BW = cell.X_WB_puller.inverse();
    let X_BO = X_BW * X_WO;
    let X_BG = X_BO * pull.X_OG;
    let s = if scale.is_finite() {
        scale.clamp(0.0, 1.0)
    } else {
        0.0
    };
    PullerCommand {
        X_BG,
        stiffness: pull.stiffness,
        damping: Vector6::repeat(pull.damping_ratio),
        wrench_B: rotate_wrench(&X_BO.rotation, &pull.wrench_O) * s,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn cell() -> CellCalibration {
        crate::testing::cell_with_puller_at(Isometry3::from_parts(
            Translation3::new(1.0, 0.0, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI),
        ))
    }

    #[test]
    fn command_rotates_the_pull_into_b2() {
        let pull = PullSpec {
            wrench_O: Vector6::new(0.0, -5.0, 0.0, 0.0, 0.0, 0.1),
            stiffness: Vector6::new(500.0, 500.0, 500.0, 20.0, 20.0, 20.0),
            damping_ratio: 0.7,
            X_OG: Isometry3::translation(0.1, 0.2, 0.05),
        };
        let X_WO = Isometry3::translation(0.5, 0.0, 0.0);
        let c = puller_command(&pull, &cell(), &X_WO, 1.0);
        // B2 is at x=1 rotated by pi: O's y axis is -y in B2, and G at W (0.6, 0.2, 0.05) -> B2
        // (0.4, -0.2, 0.05).
        assert!((c.X_BG.translation.vector - Vector3::new(0.4, -0.2, 0.05)).norm() < 1e-12);
        assert!((c.wrench_B - Vector6::new(0.0, 5.0, 0.0, 0.0, 0.0, 0.1)).norm() < 1e-12);
        assert_eq!(c.damping, Vector6::repeat(0.7));
        let half = puller_command(&pull, &cell(), &X_WO, 0.5);
        assert!((half.wrench_B[1] - 2.5).abs() < 1e-12);
    }

    #[test]
    fn eq7_torque_is_jt_times_stiffness_wrench() {
        let J = SMatrix::<f64, 6, 2>::from_row_slice(&[
            1.0, 0.0, 0.0, 1.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 2.0,
        ]);
        let k = Vector6::new(100.0, 100.0, 100.0, 10.0, 10.0, 10.0);
        let dX = Vector6::new(0.01, -0.02, 0.0, 0.0, 0.0, 0.1);
        let f = Vector6::new(0.0, -5.0, 0.0, 0.0, 0.0, 0.0);
        let tau = joint_torque(&J, &k, &dX, &f);
        // wrench = (1, -7, 0, 0, 0, 1): tau1 = 1*1 + 0.5*0 = 1 ; tau2 = 1*(-7) + 2*1 = -5
        assert!((tau[0] - 1.0).abs() < 1e-12);
        assert!((tau[1] - (-5.0)).abs() < 1e-12);
    }

    #[test]
    fn pose_error_drives_to_desired() {
        let X = Isometry3::from_parts(
            Translation3::new(0.1, 0.0, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.2),
        );
        let Xd = Isometry3::from_parts(
            Translation3::new(0.1, 0.05, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.5),
        );
        let e = pose_error(&X, &Xd);
        assert!((e - Vector6::new(0.0, 0.05, 0.0, 0.3, 0.0, 0.0)).norm() < 1e-12);
    }
}
