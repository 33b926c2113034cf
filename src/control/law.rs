//! The combination of Fig. 3: the desired pose corrected by the force and vision terms, and the
//! Cartesian proportional law with feed-forward V* = V_ff + K dX (dX of eq. 8) in O, handed to the
//! QP.
//!
//! Decisions (documented in the report):
//! - Gains: K = diag(k_position x3, k_orientation x3) from `plan.tracking` (1/s).
//! - The vision correction enters the desired pose as an offset integrated toward the measured
//!   deviation, first order with the vision gains (k_p, k_r of `plan.vision`) and rate-limited
//!   ([`VISION_MAX_RATE_M_S`], [`VISION_MAX_RATE_RAD_S`]): the lateral offset e_y (along y of O)
//!   tends to -dp_y (eq. 18: dp_y = p_y^d - p_y^v, so -dp_y moves the path onto the seen line),
//!   and the rotation offset e_R tends to the rotation vector of dR^T = R^v (R^d)^T (eq. 19).
//!   The corrected pose is p* = p^d + e_y y_O, R* = exp(e_R) R^d.
//! - Slicing is integrated into the desired depth by the passage machine (lift along z_T).
#![allow(non_snake_case)]

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3, Vector6};

/// Largest rate of the lateral vision offset (m/s).
pub const VISION_MAX_RATE_M_S: f64 = 0.005;
/// Largest rate of the rotational vision offset (rad/s).
pub const VISION_MAX_RATE_RAD_S: f64 = 0.05;

/// dX of eq. 8: (p* - p, rotation vector of R* R^T), in the common frame.
pub fn pose_error(X: &Isometry3<f64>, X_star: &Isometry3<f64>) -> Vector6<f64> {
    let dp = X_star.translation.vector - X.translation.vector;
    let w = (X_star.rotation * X.rotation.inverse()).scaled_axis();
    Vector6::new(dp.x, dp.y, dp.z, w.x, w.y, w.z)
}

/// Fig. 3's Cartesian law: V* = V_ff + diag(k_p I, k_o I) dX(X, X*).
pub fn cartesian_law(
    X: &Isometry3<f64>,
    X_star: &Isometry3<f64>,
    V_ff: &Vector6<f64>,
    k_position: f64,
    k_orientation: f64,
) -> Vector6<f64> {
    let e = pose_error(X, X_star);
    let K = Vector6::new(
        k_position,
        k_position,
        k_position,
        k_orientation,
        k_orientation,
        k_orientation,
    );
    V_ff + K.component_mul(&e)
}

/// The integrated vision correction applied to the desired pose.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct VisionOffset {
    /// Lateral offset along y of O (m).
    pub y: f64,
    /// Rotation offset (rotation vector in O, rad).
    pub rotvec: Vector3<f64>,
}

fn clamp_norm(v: Vector3<f64>, max: f64) -> Vector3<f64> {
    let n = v.norm();
    if n > max && n > 0.0 {
        v * (max / n)
    } else {
        v
    }
}

impl VisionOffset {
    /// One period of the first-order, rate-limited integration toward the deviation measured by
    /// eqs. 18-19 (`dp_y`, `dR_rotvec` = rotation vector of R^d (R^v)^T).
    pub fn update(&mut self, dp_y: f64, dR_rotvec: &Vector3<f64>, k_p: f64, k_r: f64, dt: f64) {
        if !(dp_y.is_finite()
            && dR_rotvec.iter().all(|v| v.is_finite())
            && dt.is_finite()
            && dt > 0.0)
        {
            return;
        }
        let dy = (k_p * (-dp_y - self.y) * dt)
            .clamp(-VISION_MAX_RATE_M_S * dt, VISION_MAX_RATE_M_S * dt);
        let dr = clamp_norm(
            k_r * (-dR_rotvec - self.rotvec) * dt,
            VISION_MAX_RATE_RAD_S * dt,
        );
        if dy.is_finite() && dr.iter().all(|v| v.is_finite()) {
            self.y += dy;
            self.rotvec += dr;
        }
    }

    /// The corrected desired pose: p* = p + e_y y_O, R* = exp(e_R) R.
    pub fn apply(&self, X: &Isometry3<f64>) -> Isometry3<f64> {
        let p = X.translation.vector + Vector3::new(0.0, self.y, 0.0);
        let R = UnitQuaternion::from_scaled_axis(self.rotvec) * X.rotation;
        Isometry3::from_parts(Translation3::from(p), R)
    }

    /// The inverse of [`VisionOffset::apply`]: where a corrected pose lies on the planned path
    /// (p = p* - e_y y_O, R = exp(-e_R) R*), so that the passage machine judges arrival and
    /// progress in the planned frame while the tool follows the corrected one.
    pub fn remove(&self, X: &Isometry3<f64>) -> Isometry3<f64> {
        let p = X.translation.vector - Vector3::new(0.0, self.y, 0.0);
        let R = UnitQuaternion::from_scaled_axis(-self.rotvec) * X.rotation;
        Isometry3::from_parts(Translation3::from(p), R)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn remove_inverts_apply() {
        let mut o = VisionOffset::default();
        for _ in 0..200 {
            o.update(0.004, &Vector3::new(0.0, 0.0, -0.03), 2.0, 1.0, 0.01);
        }
        assert!(
            o.y.abs() > 1e-3 && o.rotvec.norm() > 1e-3,
            "offset built up: {o:?}"
        );
        let X = Isometry3::from_parts(
            Translation3::new(0.1, 0.05, 0.09),
            UnitQuaternion::from_euler_angles(3.1, 0.3, 0.2),
        );
        let back = o.remove(&o.apply(&X));
        assert!((back.translation.vector - X.translation.vector).norm() < 1e-15);
        assert!((back.rotation * X.rotation.inverse()).angle() < 1e-12);
    }

    /// Integrate a pose by a twist (v, w) in the common frame over dt (exact for constant twist of
    /// the point and rotation).
    fn integrate(X: &Isometry3<f64>, V: &Vector6<f64>, dt: f64) -> Isometry3<f64> {
        let v = Vector3::new(V[0], V[1], V[2]);
        let w = Vector3::new(V[3], V[4], V[5]);
        Isometry3::from_parts(
            Translation3::from(X.translation.vector + v * dt),
            UnitQuaternion::from_scaled_axis(w * dt) * X.rotation,
        )
    }

    #[test]
    fn proportional_law_decays_geometrically() {
        let (kp, ko, dt) = (20.0, 10.0, 1e-3);
        let Xs = Isometry3::from_parts(
            Translation3::new(0.1, 0.2, 0.05),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.3),
        );
        let mut X = Isometry3::from_parts(
            Translation3::new(0.11, 0.19, 0.06),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.2),
        );
        let e0 = pose_error(&X, &Xs);
        for _ in 0..100 {
            let V = cartesian_law(&X, &Xs, &Vector6::zeros(), kp, ko);
            X = integrate(&X, &V, dt);
        }
        let e = pose_error(&X, &Xs);
        let fp = (1.0 - kp * dt).powi(100);
        let fo = (1.0 - ko * dt).powi(100);
        for k in 0..3 {
            assert!((e[k] - e0[k] * fp).abs() < 1e-12);
            assert!((e[k + 3] - e0[k + 3] * fo).abs() < 1e-9);
        }
    }

    #[test]
    fn feed_forward_tracks_a_moving_target_without_error() {
        let V_ff = Vector6::new(0.01, -0.002, 0.0, 0.0, 0.0, 0.05);
        let mut Xs = Isometry3::translation(0.0, 0.0, 0.1);
        let mut X = Xs;
        for _ in 0..500 {
            let V = cartesian_law(&X, &Xs, &V_ff, 20.0, 10.0);
            X = integrate(&X, &V, 1e-3);
            Xs = integrate(&Xs, &V_ff, 1e-3);
        }
        assert!(pose_error(&X, &Xs).norm() < 1e-12);
    }

    #[test]
    fn vision_offset_is_first_order_and_rate_limited() {
        let mut o = VisionOffset::default();
        // small deviation: not rate limited; e_y = -dp_y (1 - (1 - k dt)^n)
        for _ in 0..200 {
            o.update(0.001, &Vector3::new(0.0, 0.0, 0.01), 2.0, 2.0, 1e-3);
        }
        let f = 1.0 - (1.0 - 2.0 * 1e-3f64).powi(200);
        assert!((o.y - (-0.001 * f)).abs() < 1e-15);
        assert!((o.rotvec.z - (-0.01 * f)).abs() < 1e-15);
        // large deviation: rate limited
        let mut o = VisionOffset::default();
        o.update(0.5, &Vector3::new(0.0, 0.0, 1.0), 2.0, 2.0, 1e-3);
        assert!((o.y + VISION_MAX_RATE_M_S * 1e-3).abs() < 1e-18);
        assert!((o.rotvec.z + VISION_MAX_RATE_RAD_S * 1e-3).abs() < 1e-18);
        o.update(f64::NAN, &Vector3::zeros(), 2.0, 2.0, 1e-3);
        assert!(o.y.is_finite());
        // apply: lateral offset along y of O and rotation about z
        let X = Isometry3::translation(0.1, 0.1, 0.1);
        let o = VisionOffset {
            y: 0.003,
            rotvec: Vector3::new(0.0, 0.0, 0.1),
        };
        let Xc = o.apply(&X);
        assert!((Xc.translation.vector - Vector3::new(0.1, 0.103, 0.1)).norm() < 1e-15);
        assert!((Xc.rotation.angle() - 0.1).abs() < 1e-12);
    }
}
