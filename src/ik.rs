//! Inverse kinematics by iterating the per-tick QP (eq. 1 inverted through the bounded
//! pseudo-inverse of Section IV): `V* = gain * pose_error(X_WT(q), X_WT_target)`, `q += qdot dt`,
//! until the position error is below `tol_position_m` and the rotation error below
//! `tol_rotation_rad`. Every iterate respects the joint limits (with margin), the scaled speed and
//! the acceleration limits the QP enforces, so the result is a posture the controller can use.
//! The QP's singularity slow-down is switched off while iterating (the damping stays).
#![allow(non_snake_case)]

use nalgebra::{Isometry3, Vector6};

use crate::cell::Joints;
use crate::kinematics::{pose_error, Chain, KinematicsError};
use crate::plan::model::DOF;
use crate::qp::{QpError, QpInput, QpSettings, VelocityQp};

/// Why the IK did not produce a posture.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IkError {
    #[error("IK did not converge in {iterations} iterations: position error {position_error_m:.3e} m, rotation error {rotation_error_rad:.3e} rad")]
    NotConverged {
        iterations: usize,
        position_error_m: f64,
        rotation_error_rad: f64,
    },
    #[error("non-finite value in {what}")]
    NonFinite { what: &'static str },
    #[error("invalid IK options: {0}")]
    InvalidOptions(String),
    #[error(transparent)]
    Kinematics(#[from] KinematicsError),
    #[error(transparent)]
    Qp(#[from] QpError),
}

/// IK tuning.
#[derive(Debug, Clone, PartialEq)]
pub struct IkOptions {
    /// Pseudo-time step of each iteration (s).
    pub dt: f64,
    /// Gain (1/s) on the pose error; `gain * dt` in (0, 1] is the fraction of the error removed per
    /// step when no bound is active.
    pub gain: f64,
    pub max_iterations: usize,
    pub tol_position_m: f64,
    pub tol_rotation_rad: f64,
    /// Posture the redundancy task pulls towards while far from the target (disabled within
    /// 100 x the tolerances so that it cannot bias the converged pose). `None`: no pull.
    pub q_preferred: Option<Joints>,
}

impl Default for IkOptions {
    fn default() -> Self {
        IkOptions {
            dt: 0.01,
            gain: 50.0,
            max_iterations: 2000,
            tol_position_m: 1e-6,
            tol_rotation_rad: 1e-6,
            q_preferred: None,
        }
    }
}

impl IkOptions {
    fn validate(&self) -> Result<(), IkError> {
        let ok = self.dt.is_finite()
            && self.dt > 0.0
            && self.gain.is_finite()
            && self.gain > 0.0
            && self.tol_position_m.is_finite()
            && self.tol_position_m > 0.0
            && self.tol_rotation_rad.is_finite()
            && self.tol_rotation_rad > 0.0
            && self.max_iterations > 0;
        if !ok {
            return Err(IkError::InvalidOptions(
                "dt, gain and tolerances must be finite and > 0, max_iterations > 0".into(),
            ));
        }
        if let Some(q) = &self.q_preferred {
            if !q.iter().all(|v| v.is_finite()) {
                return Err(IkError::NonFinite {
                    what: "preferred posture",
                });
            }
        }
        Ok(())
    }
}

/// Joint positions placing the tool point T of `chain` at `X_WT_target`, starting from `q_seed`,
/// by iterating the QP `qp` (whose limits every iterate respects).
pub fn solve(
    chain: &Chain<DOF>,
    qp: &mut VelocityQp,
    X_WT_target: &Isometry3<f64>,
    q_seed: &Joints,
    opts: &IkOptions,
) -> Result<Joints, IkError> {
    opts.validate()?;
    if !(X_WT_target.translation.vector.iter().all(|v| v.is_finite())
        && X_WT_target.rotation.coords.iter().all(|v| v.is_finite()))
    {
        return Err(IkError::NonFinite { what: "IK target" });
    }
    if !q_seed.iter().all(|v| v.is_finite()) {
        return Err(IkError::NonFinite { what: "IK seed" });
    }
    // A solver, not a motion: switch the singularity slow-down off (the adaptive damping still
    // bounds the steps near singularities), and restore the caller's settings afterwards.
    let saved = qp.settings().clone();
    qp.set_settings(QpSettings {
        cond_slowdown: f64::MAX / 2.0,
        cond_stop: f64::MAX,
        ..saved.clone()
    })?;
    let result = iterate(chain, qp, X_WT_target, q_seed, opts);
    qp.set_settings(saved)?;
    result
}

fn iterate(
    chain: &Chain<DOF>,
    qp: &mut VelocityQp,
    X_WT_target: &Isometry3<f64>,
    q_seed: &Joints,
    opts: &IkOptions,
) -> Result<Joints, IkError> {
    let mut q = *q_seed;
    let mut qdot_prev = Joints::zeros();
    let (mut ep, mut er) = (f64::INFINITY, f64::INFINITY);
    for _ in 0..opts.max_iterations {
        let (X, J) = chain.try_fk_jacobian(&q)?;
        let e = pose_error(&X, X_WT_target);
        ep = e.fixed_rows::<3>(0).norm();
        er = e.fixed_rows::<3>(3).norm();
        if ep < opts.tol_position_m && er < opts.tol_rotation_rad {
            return Ok(q);
        }
        let far = ep > 100.0 * opts.tol_position_m || er > 100.0 * opts.tol_rotation_rad;
        let q_preferred = match (&opts.q_preferred, far) {
            (Some(qp_ref), true) => *qp_ref,
            _ => q,
        };
        let sol = qp.solve(&QpInput {
            J,
            V_star: e * opts.gain,
            weights: Vector6::repeat(1.0),
            q,
            qdot_prev,
            q_preferred,
            dt: opts.dt,
        })?;
        q += sol.qdot * opts.dt;
        qdot_prev = sol.qdot;
    }
    Err(IkError::NotConverged {
        iterations: opts.max_iterations,
        position_error_m: ep,
        rotation_error_rad: er,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::qp::JointLimits;
    use crate::testing::lwr4;
    use nalgebra::{Translation3, UnitQuaternion};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn setup() -> (Chain<DOF>, VelocityQp, JointLimits) {
        let r = lwr4("lwr4");
        let X_FT = Isometry3::from_parts(
            Translation3::new(0.0, 0.02, 0.12),
            UnitQuaternion::from_euler_angles(0.0, 0.3, 0.0),
        );
        let chain = Chain::<DOF>::new(&r, Isometry3::translation(0.2, 0.1, 0.0), X_FT).unwrap();
        let limits = JointLimits {
            q_min: Joints::from_column_slice(&r.q_min),
            q_max: Joints::from_column_slice(&r.q_max),
            qd_max: Joints::from_column_slice(&r.qd_max),
            qdd_max: Joints::from_column_slice(&r.qdd_max),
            margin: 0.05,
            velocity_scale: 1.0,
        };
        let qp = VelocityQp::new(limits.clone(), QpSettings::default()).unwrap();
        (chain, qp, limits)
    }

    #[test]
    fn ik_recovers_fk_of_random_postures_from_nearby_seeds() {
        let (chain, mut qp, l) = setup();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut solved = 0;
        for _ in 0..20 {
            let q =
                Joints::from_fn(|i, _| rng.random_range((l.q_min[i] + 0.4)..(l.q_max[i] - 0.4)));
            let (_, J) = chain.fk_jacobian(&q);
            // Stay clear of singular postures, where the QP deliberately slows down.
            if crate::kinematics::manipulability(&J) < 0.02 {
                continue;
            }
            let target = chain.fk(&q);
            let seed = q + Joints::from_fn(|_, _| rng.random_range(-0.1..0.1));
            let q_ik = solve(&chain, &mut qp, &target, &seed, &IkOptions::default()).unwrap();
            let e = pose_error(&chain.fk(&q_ik), &target);
            assert!(e.fixed_rows::<3>(0).norm() < 1e-6, "{e}");
            assert!(e.fixed_rows::<3>(3).norm() < 1e-6, "{e}");
            for i in 0..DOF {
                assert!(q_ik[i] >= l.q_min[i] + l.margin && q_ik[i] <= l.q_max[i] - l.margin);
            }
            solved += 1;
        }
        assert!(solved >= 10, "only {solved} well-conditioned samples");
    }

    #[test]
    fn ik_with_preferred_posture_still_converges_exactly() {
        let (chain, mut qp, _) = setup();
        let q = Joints::from_column_slice(&[0.2, 0.7, -0.3, -1.4, 0.4, 0.8, -0.2]);
        let target = chain.fk(&q);
        let seed = q + Joints::repeat(0.08);
        let opts = IkOptions {
            q_preferred: Some(Joints::from_column_slice(&[
                0.0, 0.5, 0.0, -1.2, 0.0, 0.8, 0.0,
            ])),
            ..IkOptions::default()
        };
        let q_ik = solve(&chain, &mut qp, &target, &seed, &opts).unwrap();
        let e = pose_error(&chain.fk(&q_ik), &target);
        assert!(e.fixed_rows::<3>(0).norm() < 1e-6 && e.fixed_rows::<3>(3).norm() < 1e-6);
    }

    #[test]
    fn unreachable_target_is_not_converged_error() {
        let (chain, mut qp, _) = setup();
        // 3 m away: beyond the ~1.2 m reach.
        let target = Isometry3::translation(3.0, 0.0, 0.5);
        let seed = Joints::from_column_slice(&[0.0, 0.5, 0.0, -1.2, 0.0, 0.8, 0.0]);
        let opts = IkOptions {
            max_iterations: 300,
            ..IkOptions::default()
        };
        match solve(&chain, &mut qp, &target, &seed, &opts) {
            Err(IkError::NotConverged {
                iterations,
                position_error_m,
                ..
            }) => {
                assert_eq!(iterations, 300);
                // The base is at (0.2, 0.1, 0); the shoulder 0.3105 m up; reach <= 0.92 m
                // (0.40 + 0.39 + 0.078 + |p_FT| ~ 0.12): the error stays above 3 - 0.2 - 1.3.
                assert!(position_error_m > 1.4, "{position_error_m}");
            }
            other => panic!("expected NotConverged, got {other:?}"),
        }
    }

    #[test]
    fn non_finite_target_or_seed_is_an_error() {
        let (chain, mut qp, _) = setup();
        let target = Isometry3::translation(f64::NAN, 0.0, 0.5);
        let seed = Joints::zeros();
        assert!(matches!(
            solve(&chain, &mut qp, &target, &seed, &IkOptions::default()),
            Err(IkError::NonFinite { .. })
        ));
        let mut seed = Joints::zeros();
        seed[3] = f64::INFINITY;
        assert!(matches!(
            solve(
                &chain,
                &mut qp,
                &Isometry3::identity(),
                &seed,
                &IkOptions::default()
            ),
            Err(IkError::NonFinite { .. })
        ));
    }
}
