//! Forward kinematics and geometric Jacobian of a serial arm (paper Section II, eq. 1).
//!
//! Modified Denavit-Hartenberg parameters in the Khalil-Kleinfinger form (the paper's ref. [20]):
//! `T_{j-1,j} = RotX(alpha_j) TransX(d_j) RotZ(theta_j + q_j) TransZ(r_j)` for revolute joints.
//! The tool pose in the world is
//! `X_WT = X_WB * X_B0 * T_1 ... T_N * X_NF * X_FT`, and the geometric Jacobian `J_W` maps joint
//! velocities to the spatial velocity of the tool point expressed in W, linear rows first:
//! `V_WT_W = (v, w) = J_W qdot` (eq. 1). `jacobian_in_frame` re-expresses it in another frame
//! (the paper's `J_O` with A = O). Everything is in SI units (m, rad). Nothing here allocates.
#![allow(non_snake_case)]

use nalgebra::{
    Isometry3, Matrix3, Matrix6, Rotation3, SMatrix, SVector, Translation3, UnitQuaternion,
    Vector3, Vector6,
};

use crate::plan::model::{Calibration, RobotModel, DOF};

/// Why a kinematic chain could not be built or evaluated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum KinematicsError {
    /// The robot model has a different number of joints than the chain's `N`.
    #[error("robot '{robot}' has {found} joints, the chain expects {expected}")]
    JointCount {
        robot: String,
        expected: usize,
        found: usize,
    },
    /// A per-joint limits vector of the robot model has the wrong length.
    #[error("robot '{robot}': {field} has {found} entries, expected {expected}")]
    LimitLength {
        robot: String,
        field: &'static str,
        expected: usize,
        found: usize,
    },
    /// A parameter or an input is NaN or infinite.
    #[error("non-finite value in {what}")]
    NonFinite { what: &'static str },
}

/// One joint with its constant part precomputed: `T_j = A_j * RotZ(theta_offset + q) TransZ(r)`
/// with `A_j = RotX(alpha) TransX(d)`, kept as `cos alpha`, `sin alpha` and `d`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct JointFrame {
    cos_alpha: f64,
    sin_alpha: f64,
    d: f64,
    theta_offset: f64,
    r: f64,
}

impl Default for JointFrame {
    fn default() -> Self {
        JointFrame {
            cos_alpha: 1.0,
            sin_alpha: 0.0,
            d: 0.0,
            theta_offset: 0.0,
            r: 0.0,
        }
    }
}

/// A frame in the world as a rotation matrix and an origin, the form the chain is composed in
/// (a joint costs one sincos and 30 multiplications this way, half the quaternions' count).
#[derive(Debug, Clone, Copy)]
struct Frame {
    R: Matrix3<f64>,
    p: Vector3<f64>,
}

impl Frame {
    fn of(X: &Isometry3<f64>) -> Frame {
        Frame {
            R: *X.rotation.to_rotation_matrix().matrix(),
            p: X.translation.vector,
        }
    }

    /// `self * X`.
    fn then(&self, X: &Frame) -> Frame {
        Frame {
            R: self.R * X.R,
            p: self.p + self.R * X.p,
        }
    }

    /// `self * T_j(q)`: RotX(alpha) TransX(d) RotZ(theta) TransZ(r), column by column.
    #[inline]
    fn joint(&mut self, j: &JointFrame, q: f64) {
        // RotX leaves x unchanged, so TransX(d) moves along the current x axis.
        let x = self.R.column(0).into_owned();
        self.p += x * j.d;
        let (ca, sa) = (j.cos_alpha, j.sin_alpha);
        let y = self.R.column(1) * ca + self.R.column(2) * sa;
        let z = self.R.column(2) * ca - self.R.column(1) * sa;
        let (s, c) = (j.theta_offset + q).sin_cos();
        self.R.set_column(0, &(x * c + y * s));
        self.R.set_column(1, &(y * c - x * s));
        self.R.set_column(2, &z);
        // RotZ leaves z unchanged, so TransZ(r) moves along the new z axis.
        self.p += z * j.r;
    }

    fn isometry(&self) -> Isometry3<f64> {
        let R = Rotation3::from_matrix_unchecked(self.R);
        let q = UnitQuaternion::from_rotation_matrix(&R);
        Isometry3::from_parts(
            Translation3::from(self.p),
            UnitQuaternion::new_normalize(q.into_inner()),
        )
    }
}

/// A serial chain of `N` revolute joints placed in the world, with a tool fixed to its flange.
///
/// Implements the geometric model and the kinematic Jacobian of eq. (1).
#[derive(Debug, Clone)]
pub struct Chain<const N: usize> {
    /// `X_WB * X_B0`: frame 0 of the MDH chain in the world.
    X_W0: Isometry3<f64>,
    /// `X_W0` as a matrix frame.
    F_W0: Frame,
    joints: [JointFrame; N],
    /// Last joint frame to flange.
    X_NF: Isometry3<f64>,
    /// Flange to tool point.
    X_FT: Isometry3<f64>,
    /// `X_NF` and `X_NT = X_NF * X_FT` as matrix frames.
    F_NF: Frame,
    F_NT: Frame,
}

impl<const N: usize> PartialEq for Chain<N> {
    fn eq(&self, other: &Self) -> bool {
        self.X_W0 == other.X_W0
            && self.joints == other.joints
            && self.X_NF == other.X_NF
            && self.X_FT == other.X_FT
    }
}

fn iso_finite(X: &Isometry3<f64>) -> bool {
    X.translation.vector.iter().all(|v| v.is_finite())
        && X.rotation.coords.iter().all(|v| v.is_finite())
}

impl Chain<DOF> {
    /// The cutter as the calibration describes it: its robot model on its base in the cell, the
    /// blade's point T in its flange. (The simulator's cell is another world: it builds its own.)
    pub fn cutter(cal: &Calibration) -> Result<Self, KinematicsError> {
        Self::new(&cal.cutter, cal.cell.X_WB_cutter, cal.cell.X_FT_cutter)
    }

    /// The puller as the calibration describes it, the hooks' frame G in its flange.
    pub fn puller(cal: &Calibration) -> Result<Self, KinematicsError> {
        Self::new(&cal.puller, cal.cell.X_WB_puller, cal.cell.X_FG_puller)
    }
}

impl<const N: usize> Chain<N> {
    /// Builds the chain of `robot` (MDH table, X_B0, X_NF) mounted at `X_WB` in the world, with the
    /// tool point T at `X_FT` in the flange.
    ///
    /// Errors when the model does not have exactly `N` joints, when a limits vector (q_min, q_max,
    /// qd_max, qdd_max, q_preferred) does not have `N` entries, or when a parameter is not finite.
    pub fn new(
        robot: &RobotModel,
        X_WB: Isometry3<f64>,
        X_FT: Isometry3<f64>,
    ) -> Result<Chain<N>, KinematicsError> {
        if robot.joints.len() != N {
            return Err(KinematicsError::JointCount {
                robot: robot.name.clone(),
                expected: N,
                found: robot.joints.len(),
            });
        }
        let vectors: [(&'static str, &Vec<f64>); 5] = [
            ("q_min", &robot.q_min),
            ("q_max", &robot.q_max),
            ("qd_max", &robot.qd_max),
            ("qdd_max", &robot.qdd_max),
            ("q_preferred", &robot.q_preferred),
        ];
        for (field, v) in vectors {
            if v.len() != N {
                return Err(KinematicsError::LimitLength {
                    robot: robot.name.clone(),
                    field,
                    expected: N,
                    found: v.len(),
                });
            }
        }
        for (what, X) in [
            ("X_WB", &X_WB),
            ("X_FT", &X_FT),
            ("X_B0", &robot.X_B0),
            ("X_NF", &robot.X_NF),
        ] {
            if !iso_finite(X) {
                return Err(KinematicsError::NonFinite { what });
            }
        }
        let mut joints = [JointFrame::default(); N];
        for (slot, j) in joints.iter_mut().zip(robot.joints.iter()) {
            if ![j.alpha, j.d, j.theta_offset, j.r]
                .iter()
                .all(|v| v.is_finite())
            {
                return Err(KinematicsError::NonFinite {
                    what: "MDH parameters",
                });
            }
            let (sin_alpha, cos_alpha) = j.alpha.sin_cos();
            *slot = JointFrame {
                cos_alpha,
                sin_alpha,
                d: j.d,
                theta_offset: j.theta_offset,
                r: j.r,
            };
        }
        let X_W0 = X_WB * robot.X_B0;
        let X_NT = robot.X_NF * X_FT;
        Ok(Chain {
            X_W0,
            F_W0: Frame::of(&X_W0),
            joints,
            X_NF: robot.X_NF,
            X_FT,
            F_NF: Frame::of(&robot.X_NF),
            F_NT: Frame::of(&X_NT),
        })
    }

    /// Tool point pose in the flange frame, `X_FT`.
    pub fn tool_in_flange(&self) -> Isometry3<f64> {
        self.X_FT
    }

    /// Last joint frame N in the world, `X_WN = X_W0 T_1(q_1) ... T_N(q_N)`, with
    /// `T_{j-1,j}(q_j) = RotX(alpha_j) TransX(d_j) RotZ(theta_offset_j + q_j) TransZ(r_j)`.
    #[inline]
    fn last_frame(&self, q: &SVector<f64, N>) -> Frame {
        let mut F = self.F_W0;
        for (j, qj) in self.joints.iter().zip(q.iter()) {
            F.joint(j, *qj);
        }
        F
    }

    /// Each joint's transform `T_{j-1,j}(q_j)` (frame j in frame j-1), for the recording's link
    /// frames: `X_WN = X_W0 T_1 ... T_N` composes them.
    pub fn joint_transforms(&self, q: &SVector<f64, N>) -> [Isometry3<f64>; N] {
        std::array::from_fn(|j| {
            let mut F = Frame {
                R: Matrix3::identity(),
                p: Vector3::zeros(),
            };
            F.joint(&self.joints[j], q[j]);
            F.isometry()
        })
    }

    /// Geometric model of eq. (1): the tool pose in the world, `X_WT(q)`.
    ///
    /// A non-finite `q` gives a non-finite pose; use [`Chain::try_fk_jacobian`] on external data.
    pub fn fk(&self, q: &SVector<f64, N>) -> Isometry3<f64> {
        self.last_frame(q).then(&self.F_NT).isometry()
    }

    /// Flange pose in the world, `X_WF(q)` (camera and force sensor are fixed to F).
    pub fn flange(&self, q: &SVector<f64, N>) -> Isometry3<f64> {
        self.last_frame(q).then(&self.F_NF).isometry()
    }

    /// The tool and the flange in the world at one q, `(X_WT(q), X_WF(q))`, from one pass down
    /// the chain.
    pub fn tool_and_flange(&self, q: &SVector<f64, N>) -> (Isometry3<f64>, Isometry3<f64>) {
        let F_WN = self.last_frame(q);
        (
            F_WN.then(&self.F_NT).isometry(),
            F_WN.then(&self.F_NF).isometry(),
        )
    }

    /// Geometric and kinematic models of eq. (1): `X_WT(q)` and the geometric Jacobian `J_W` of the
    /// tool point expressed in W, linear rows first: `(v, w) = J_W qdot`.
    ///
    /// Column j is `(z_j x (p_T - p_j), z_j)` with `z_j`, `p_j` the axis and origin of joint frame j
    /// in W (revolute joints).
    pub fn fk_jacobian(&self, q: &SVector<f64, N>) -> (Isometry3<f64>, SMatrix<f64, 6, N>) {
        let (_, X_WT, J) = self.pass_jacobian(q);
        (X_WT, J)
    }

    /// One pass down the chain: the last joint frame, `X_WT` and `J_W`.
    fn pass_jacobian(&self, q: &SVector<f64, N>) -> (Frame, Isometry3<f64>, SMatrix<f64, 6, N>) {
        let mut axes = [Vector3::zeros(); N];
        let mut origins = [Vector3::zeros(); N];
        let mut F = self.F_W0;
        for (k, (j, qj)) in self.joints.iter().zip(q.iter()).enumerate() {
            F.joint(j, *qj);
            if let (Some(a), Some(o)) = (axes.get_mut(k), origins.get_mut(k)) {
                *a = F.R.column(2).into_owned();
                *o = F.p;
            }
        }
        let F_WT = F.then(&self.F_NT);
        let p_T = F_WT.p;
        let mut J = SMatrix::<f64, 6, N>::zeros();
        for (k, (z, p)) in axes.iter().zip(origins.iter()).enumerate() {
            let v = z.cross(&(p_T - p));
            let mut col = J.column_mut(k);
            col[0] = v.x;
            col[1] = v.y;
            col[2] = v.z;
            col[3] = z.x;
            col[4] = z.y;
            col[5] = z.z;
        }
        (F, F_WT.isometry(), J)
    }

    /// [`Chain::fk_jacobian`] with the input and the outputs checked for finiteness.
    pub fn try_fk_jacobian(
        &self,
        q: &SVector<f64, N>,
    ) -> Result<(Isometry3<f64>, SMatrix<f64, 6, N>), KinematicsError> {
        if !q.iter().all(|v| v.is_finite()) {
            return Err(KinematicsError::NonFinite {
                what: "joint positions",
            });
        }
        let (X, J) = self.fk_jacobian(q);
        if !iso_finite(&X) || !J.iter().all(|v| v.is_finite()) {
            return Err(KinematicsError::NonFinite {
                what: "forward kinematics result",
            });
        }
        Ok((X, J))
    }
}

/// Re-expresses a Jacobian in frame A: `J_A = blkdiag(R_AW, R_AW) J_W` (the paper's `J_O` for
/// A = O, eq. 1). The reference point does not change.
pub fn jacobian_in_frame<const N: usize>(
    R_AW: &Rotation3<f64>,
    J_W: &SMatrix<f64, 6, N>,
) -> SMatrix<f64, 6, N> {
    let R = R_AW.matrix();
    let mut J_A = SMatrix::<f64, 6, N>::zeros();
    J_A.fixed_rows_mut::<3>(0)
        .copy_from(&(R * J_W.fixed_rows::<3>(0)));
    J_A.fixed_rows_mut::<3>(3)
        .copy_from(&(R * J_W.fixed_rows::<3>(3)));
    J_A
}

/// [`jacobian_in_frame`] with the rotation given as a unit quaternion (e.g. `X_OW.rotation`).
pub fn jacobian_in<const N: usize>(
    R_AW: &UnitQuaternion<f64>,
    J_W: &SMatrix<f64, 6, N>,
) -> SMatrix<f64, 6, N> {
    jacobian_in_frame(&R_AW.to_rotation_matrix(), J_W)
}

/// Pose error between two poses given in the same reference frame:
/// `(p_d - p, rotvec(R_d R^T))`, the spatial velocity (linear first, expressed in the reference
/// frame) that drives `X_current` onto `X_desired` in unit time. The rotation vector has angle in
/// [0, pi].
pub fn pose_error(X_current: &Isometry3<f64>, X_desired: &Isometry3<f64>) -> Vector6<f64> {
    let dp = X_desired.translation.vector - X_current.translation.vector;
    let dR = X_desired.rotation * X_current.rotation.inverse();
    let w = dR.scaled_axis();
    Vector6::new(dp.x, dp.y, dp.z, w.x, w.y, w.z)
}

/// Yoshikawa manipulability `sqrt(det(J J^T))` of a 6xN Jacobian (0 at a singularity; a negative
/// determinant from round-off is clamped to 0; NaN in J gives NaN, callers check finiteness).
pub fn manipulability<const N: usize>(J: &SMatrix<f64, 6, N>) -> f64 {
    let JJt: Matrix6<f64> = J * J.transpose();
    JJt.determinant().max(0.0).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::lwr4;
    use nalgebra::Translation3;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use std::f64::consts::FRAC_PI_2;

    fn random_q(rng: &mut ChaCha8Rng) -> SVector<f64, 7> {
        SVector::<f64, 7>::from_fn(|_, _| rng.random_range(-2.0..2.0))
    }

    fn some_tool() -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(0.02, -0.03, 0.15),
            UnitQuaternion::from_euler_angles(0.3, -0.2, 0.7),
        )
    }

    fn some_base() -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(0.5, -0.4, 0.8),
            UnitQuaternion::from_euler_angles(0.1, 0.2, -1.3),
        )
    }

    #[test]
    fn zero_configuration_is_the_stretched_arm() {
        let chain =
            Chain::<7>::new(&lwr4("lwr4"), Isometry3::identity(), Isometry3::identity()).unwrap();
        let X = chain.flange(&SVector::zeros());
        // 0.3105 + 0.40 + 0.39 + 0.078 straight up, orientation = identity.
        assert!((X.translation.vector - Vector3::new(0.0, 0.0, 1.1785)).norm() < 1e-12);
        assert!(X.rotation.angle() < 1e-12);
    }

    #[test]
    fn elbow_at_ninety_degrees_by_hand() {
        // q4 = +90 deg with everything else at 0: joint 4's axis is horizontal, so the forearm
        // (0.39 + 0.078 m) becomes horizontal while the elbow stays at z = 0.3105 + 0.40.
        let chain =
            Chain::<7>::new(&lwr4("lwr4"), Isometry3::identity(), Isometry3::identity()).unwrap();
        let mut q = SVector::<f64, 7>::zeros();
        q[3] = FRAC_PI_2;
        let p = chain.flange(&q).translation.vector;
        assert!((p.z - 0.7105).abs() < 1e-12, "{p}");
        assert!(
            ((p.x * p.x + p.y * p.y).sqrt() - 0.468).abs() < 1e-12,
            "{p}"
        );
    }

    /// `RotX(alpha) TransX(d) RotZ(theta) TransZ(r)` as a 4x4 product, written out by hand.
    fn mdh_homogeneous(alpha: f64, d: f64, theta: f64, r: f64) -> nalgebra::Matrix4<f64> {
        let (sa, ca) = alpha.sin_cos();
        let (st, ct) = theta.sin_cos();
        #[rustfmt::skip]
        let T = nalgebra::Matrix4::new(
            ct,       -st,       0.0,  d,
            ca * st,  ca * ct,  -sa,  -sa * r,
            sa * st,  sa * ct,   ca,   ca * r,
            0.0,      0.0,       0.0,  1.0,
        );
        T
    }

    #[test]
    fn the_chain_is_the_product_of_the_mdh_matrices() {
        // A table with non-zero d and theta offsets (the LWR's are 0), so every term is exercised.
        let mut robot = lwr4("lwr4");
        for (k, j) in robot.joints.iter_mut().enumerate() {
            j.d = 0.01 * (k as f64) - 0.02;
            j.theta_offset = 0.3 * (k as f64) - 0.9;
        }
        let X_WB = some_base();
        let X_FT = some_tool();
        let chain = Chain::<7>::new(&robot, X_WB, X_FT).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for _ in 0..50 {
            let q = random_q(&mut rng);
            let mut T = (X_WB * robot.X_B0).to_homogeneous();
            let each = chain.joint_transforms(&q);
            for (k, (j, qj)) in robot.joints.iter().zip(q.iter()).enumerate() {
                let T_j = mdh_homogeneous(j.alpha, j.d, j.theta_offset + qj, j.r);
                assert!((each[k].to_homogeneous() - T_j).norm() < 1e-12, "joint {k}");
                T *= T_j;
            }
            let T_WF = T * robot.X_NF.to_homogeneous();
            let T_WT = T_WF * X_FT.to_homogeneous();
            assert!((chain.flange(&q).to_homogeneous() - T_WF).norm() < 1e-12);
            assert!((chain.fk(&q).to_homogeneous() - T_WT).norm() < 1e-12);
            // The shared passes give the same poses.
            let (X_WT, X_WF) = chain.tool_and_flange(&q);
            assert!((X_WT.to_homogeneous() - T_WT).norm() < 1e-12);
            assert!((X_WF.to_homogeneous() - T_WF).norm() < 1e-12);
            let (X_WT2, _) = chain.fk_jacobian(&q);
            assert!((X_WT2.to_homogeneous() - T_WT).norm() < 1e-12);
            // Unit quaternions out of the matrix form.
            assert!((X_WT.rotation.norm() - 1.0).abs() < 1e-15);
        }
    }

    #[test]
    fn jacobian_matches_central_differences() {
        let chain = Chain::<7>::new(&lwr4("lwr4"), some_base(), some_tool()).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let h = 1e-6;
        for _ in 0..50 {
            let q = random_q(&mut rng);
            let (X, J) = chain.fk_jacobian(&q);
            assert!((X.to_homogeneous() - chain.fk(&q).to_homogeneous()).norm() < 1e-14);
            for k in 0..7 {
                let mut qp = q;
                let mut qm = q;
                qp[k] += h;
                qm[k] -= h;
                let Xp = chain.fk(&qp);
                let Xm = chain.fk(&qm);
                let v = (Xp.translation.vector - Xm.translation.vector) / (2.0 * h);
                let w = (Xp.rotation * Xm.rotation.inverse()).scaled_axis() / (2.0 * h);
                let col = J.column(k);
                for i in 0..3 {
                    assert!((col[i] - v[i]).abs() < 1e-6, "lin k={k} i={i}");
                    assert!((col[3 + i] - w[i]).abs() < 1e-6, "ang k={k} i={i}");
                }
            }
        }
    }

    #[test]
    fn frame_composition_identities() {
        let robot = lwr4("lwr4");
        let X_FT = some_tool();
        let chain_a = Chain::<7>::new(&robot, Isometry3::identity(), X_FT).unwrap();
        let X_WB = some_base();
        let chain_b = Chain::<7>::new(&robot, X_WB, X_FT).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for _ in 0..20 {
            let q = random_q(&mut rng);
            // X_WT = X_WF X_FT
            let lhs = chain_b.fk(&q);
            let rhs = chain_b.flange(&q) * X_FT;
            assert!((lhs.to_homogeneous() - rhs.to_homogeneous()).norm() < 1e-12);
            // Moving the base moves the tool accordingly: X_WT = X_WB X_BT.
            let moved = X_WB * chain_a.fk(&q);
            assert!((lhs.to_homogeneous() - moved.to_homogeneous()).norm() < 1e-12);
            // The Jacobians are related by the base rotation: J_W = blkdiag(R_WB) J_B.
            let (_, J_B) = chain_a.fk_jacobian(&q);
            let (_, J_W) = chain_b.fk_jacobian(&q);
            let J_W2 = jacobian_in(&X_WB.rotation, &J_B);
            assert!((J_W - J_W2).norm() < 1e-12);
        }
    }

    #[test]
    fn jacobian_in_object_frame_matches_finite_differences_in_o() {
        let chain = Chain::<7>::new(&lwr4("lwr4"), some_base(), some_tool()).unwrap();
        let X_WO = Isometry3::from_parts(
            Translation3::new(0.6, 0.1, 0.3),
            UnitQuaternion::from_euler_angles(-0.4, 0.25, 2.0),
        );
        let X_OW = X_WO.inverse();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let h = 1e-6;
        for _ in 0..20 {
            let q = random_q(&mut rng);
            let (_, J_W) = chain.fk_jacobian(&q);
            let J_O = jacobian_in_frame(&X_OW.rotation.to_rotation_matrix(), &J_W);
            let qdot = random_q(&mut rng);
            let V = J_O * qdot;
            // Differentiate X_OT along qdot.
            let Xp = X_OW * chain.fk(&(q + qdot * h));
            let Xm = X_OW * chain.fk(&(q - qdot * h));
            let v = (Xp.translation.vector - Xm.translation.vector) / (2.0 * h);
            let w = (Xp.rotation * Xm.rotation.inverse()).scaled_axis() / (2.0 * h);
            for i in 0..3 {
                assert!((V[i] - v[i]).abs() < 1e-6);
                assert!((V[3 + i] - w[i]).abs() < 1e-6);
            }
        }
    }

    #[test]
    fn pose_error_drives_current_to_desired_in_unit_time() {
        let X = some_base();
        let e_true = Vector6::new(0.1, -0.2, 0.05, 0.3, -0.1, 0.4);
        let w = Vector3::new(e_true[3], e_true[4], e_true[5]);
        let Xd = Isometry3::from_parts(
            Translation3::from(X.translation.vector + Vector3::new(0.1, -0.2, 0.05)),
            UnitQuaternion::from_scaled_axis(w) * X.rotation,
        );
        let e = pose_error(&X, &Xd);
        assert!((e - e_true).norm() < 1e-12, "{e}");
        assert!(pose_error(&X, &X).norm() < 1e-15);
    }

    #[test]
    fn manipulability_closed_form() {
        // J = [diag(1,2,3,4,5,6) | 0]: sqrt(det(J J^T)) = 720.
        let mut J = SMatrix::<f64, 6, 7>::zeros();
        for i in 0..6 {
            J[(i, i)] = (i + 1) as f64;
        }
        assert!((manipulability(&J) - 720.0).abs() < 1e-9);
        // Stretched LWR (q = 0) is singular.
        let chain =
            Chain::<7>::new(&lwr4("lwr4"), Isometry3::identity(), Isometry3::identity()).unwrap();
        let (_, J0) = chain.fk_jacobian(&SVector::zeros());
        assert!(manipulability(&J0) < 1e-9);
    }

    #[test]
    fn wrong_sizes_and_non_finite_are_errors() {
        let mut r = lwr4("lwr4");
        assert!(matches!(
            Chain::<6>::new(&r, Isometry3::identity(), Isometry3::identity()),
            Err(KinematicsError::JointCount {
                expected: 6,
                found: 7,
                ..
            })
        ));
        r.qd_max.pop();
        assert!(matches!(
            Chain::<7>::new(&r, Isometry3::identity(), Isometry3::identity()),
            Err(KinematicsError::LimitLength {
                field: "qd_max",
                ..
            })
        ));
        let mut r = lwr4("lwr4");
        if let Some(j) = r.joints.get_mut(2) {
            j.r = f64::NAN;
        }
        assert!(Chain::<7>::new(&r, Isometry3::identity(), Isometry3::identity()).is_err());
        let chain =
            Chain::<7>::new(&lwr4("lwr4"), Isometry3::identity(), Isometry3::identity()).unwrap();
        let mut q = SVector::<f64, 7>::zeros();
        q[4] = f64::INFINITY;
        assert!(chain.try_fk_jacobian(&q).is_err());
    }
}
