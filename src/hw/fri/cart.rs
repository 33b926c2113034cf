//! The puller's command in the KRC's frames: `cell::PullerCommand` (X_BG, stiffness, damping and
//! added wrench, all in softcut's puller base B2) -> the FRI fields cartPos, cartStiffness,
//! cartDamping, addTcpFT.
//!
//! # Which frames the KRC expects
//! notes/fri-lwr4.md does not say. It gives cartPos only as `f32[12]`, msrCartPos as a "3x4 frame,
//! row-major", addTcpFT's order (Fx, Fy, Fz, Tz, Ty, Tx) and the law
//! tau = J^T (k_c (x_FRI - x_msr) + F_FRI) + D(d_c) + f_dynamics. Its source, friComm.h r1.17,
//! says in the field comments:
//! * msrCartPos / cmdCartPos: "in m ... Reference: Base and tool are specified by
//!   $stiffness.base, $stiffness.tool" — so cartPos (the same kind of frame, FRI_CMD_CARTPOS) is
//!   the pose of the KRC tool T in the KRC base K: **X_KT**, metres;
//! * addTcpFT, estExtTcpFT and the Jacobian: "reference frame: $STIFFNESS.TASKFRAME" — a frame A
//!   attached to the tool (in the KRL convention the task frame is given relative to the tool;
//!   identity = the TCP). The KRC applies F_FRI through J^T with J in A, so the wrench is
//!   expressed in A's axes, about A's origin, at the *measured* tool pose. The stiffness and
//!   damping are read in A as well (the same task frame; friComm.h does not say it for them).
//!
//! # The conversion
//! With X_BK (K in B2), X_GT (T in the hooks G) and X_TA (A in T) from the KRC's configuration:
//! * cartPos = X_KT = X_BK^-1 X_BG X_GT;
//! * R_AB from the measured tool pose X_KT_msr: R_BA = R_BK R_KT_msr R_TA;
//! * addTcpFT: f_A = R_AB f_B, m_A = R_AB m_B + p_AG x f_A (softcut's wrench acts at G);
//! * stiffness and damping: K_A = R_AB diag(k_B) R_AB^T, per block (translation, rotation). FRI
//!   takes a diagonal only, so the diagonal of K_A is sent and the conversion refuses when the
//!   off-diagonal part exceeds `max_off_diagonal` of the diagonal. That is exact for a stiffness
//!   isotropic per block (any rotation) and for axis-aligned frames (any stiffness).
//!
//! With the KRC tool set to the hooks (X_GT = I) and task frame = tool (X_TA = I), the KRC's law
//! with these fields is softcut's eq. 7 at G (`control::pulling`); otherwise the translational
//! spring acts at the TCP, not at G. Verified in the tests by evaluating the note's law on the
//! converted fields against eq. 7 in B2.
#![allow(non_snake_case)]

use nalgebra::{Isometry3, Matrix3, UnitQuaternion, Vector3, Vector6};

use super::FriError;
use crate::cell::PullerCommand;

/// The KRC's Cartesian frames relative to softcut's (from the KRL program's $STIFFNESS.BASE,
/// .TOOL, .TASKFRAME and the puller's calibration).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KrcFrames {
    /// Pose of the KRC base K ($STIFFNESS.BASE) in softcut's puller base B2.
    pub X_BK: Isometry3<f64>,
    /// Pose of the KRC tool T ($STIFFNESS.TOOL) in the hooks frame G.
    pub X_GT: Isometry3<f64>,
    /// Pose of the task frame A ($STIFFNESS.TASKFRAME) in T.
    pub X_TA: Isometry3<f64>,
    /// Largest accepted ratio of off-diagonal to diagonal when a B2-diagonal stiffness or damping
    /// is rotated into A (see the module docs).
    pub max_off_diagonal: f64,
}

impl Default for KrcFrames {
    /// K = B2, T = G, A = T: the KRL program configured to softcut's frames.
    fn default() -> Self {
        Self {
            X_BK: Isometry3::identity(),
            X_GT: Isometry3::identity(),
            X_TA: Isometry3::identity(),
            max_off_diagonal: 1e-6,
        }
    }
}

/// A Cartesian impedance command in the KRC's frames, SI, softcut's axis order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CartImpedance {
    /// cartPos: desired tool T in KRC base K (m).
    pub X_KT: Isometry3<f64>,
    /// cartStiffness in A: (N/m x3, N m/rad about x, y, z).
    pub stiffness: Vector6<f64>,
    /// cartDamping in A (normalised).
    pub damping: Vector6<f64>,
    /// addTcpFT in A about A's origin: (fx, fy, fz, mx, my, mz).
    pub wrench_A: Vector6<f64>,
}

fn diag_in(R_AB: &Matrix3<f64>, d_B: &Vector3<f64>) -> (Vector3<f64>, f64) {
    let K = R_AB * Matrix3::from_diagonal(d_B) * R_AB.transpose();
    let diag = K.diagonal();
    let mut off: f64 = 0.0;
    for r in 0..3 {
        for c in 0..3 {
            if r != c {
                off = off.max(K[(r, c)].abs());
            }
        }
    }
    let scale = diag.abs().max();
    let ratio = if off == 0.0 {
        0.0
    } else if scale > 0.0 {
        off / scale
    } else {
        f64::INFINITY
    };
    (diag, ratio)
}

fn finite6(v: &Vector6<f64>, field: &'static str) -> Result<(), FriError> {
    match v.iter().position(|x| !x.is_finite()) {
        Some(index) => Err(FriError::NonFinite { field, index }),
        None => Ok(()),
    }
}

/// `PullerCommand` (B2) -> the KRC's Cartesian impedance fields, with the task frame at the
/// measured tool pose `X_KT_msr` (the measurement's msrCartPos). See the module docs.
pub fn cart_impedance(
    cmd: &PullerCommand,
    frames: &KrcFrames,
    X_KT_msr: &Isometry3<f64>,
) -> Result<CartImpedance, FriError> {
    finite6(&cmd.stiffness, "PullerCommand.stiffness")?;
    finite6(&cmd.damping, "PullerCommand.damping")?;
    finite6(&cmd.wrench_B, "PullerCommand.wrench_B")?;
    let X_BG = &cmd.X_BG;
    if !(X_BG.translation.vector.iter().all(|v| v.is_finite())
        && X_BG.rotation.coords.iter().all(|v| v.is_finite()))
    {
        return Err(FriError::NonFinite {
            field: "PullerCommand.X_BG",
            index: 0,
        });
    }
    let X_KT = frames.X_BK.inverse() * X_BG * frames.X_GT;
    let R_BA: UnitQuaternion<f64> = frames.X_BK.rotation * X_KT_msr.rotation * frames.X_TA.rotation;
    let R_AB = R_BA.inverse().to_rotation_matrix().into_inner();
    let p_AG = (frames.X_GT * frames.X_TA).inverse().translation.vector;

    let f_B = Vector3::new(cmd.wrench_B[0], cmd.wrench_B[1], cmd.wrench_B[2]);
    let m_B = Vector3::new(cmd.wrench_B[3], cmd.wrench_B[4], cmd.wrench_B[5]);
    let f_A = R_AB * f_B;
    let m_A = R_AB * m_B + p_AG.cross(&f_A);

    let mut stiffness = Vector6::zeros();
    let mut damping = Vector6::zeros();
    for (block, (k, d)) in [("linear", (0, 0)), ("angular", (3, 3))] {
        let (sk, rk) = diag_in(&R_AB, &cmd.stiffness.fixed_rows::<3>(k).into_owned());
        let (sd, rd) = diag_in(&R_AB, &cmd.damping.fixed_rows::<3>(d).into_owned());
        let ratio = rk.max(rd);
        if ratio.is_nan() || ratio > frames.max_off_diagonal {
            return Err(FriError::NotDiagonal { block, ratio });
        }
        stiffness.fixed_rows_mut::<3>(k).copy_from(&sk);
        damping.fixed_rows_mut::<3>(d).copy_from(&sd);
    }
    Ok(CartImpedance {
        X_KT,
        stiffness,
        damping,
        wrench_A: Vector6::new(f_A.x, f_A.y, f_A.z, m_A.x, m_A.y, m_A.z),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::pulling::{pose_error, puller_command, rotate_wrench, stiffness_wrench};
    use nalgebra::Translation3;
    use std::f64::consts::FRAC_PI_2;

    fn cmd(X_BG: Isometry3<f64>, k: Vector6<f64>) -> PullerCommand {
        PullerCommand {
            X_BG,
            stiffness: k,
            damping: Vector6::repeat(0.7),
            wrench_B: Vector6::new(0.0, 5.0, 0.0, 0.0, 0.0, 0.1),
        }
    }

    #[test]
    fn hand_computed_quarter_turn() {
        // G at (0.4, -0.2, 0.05) in B2, turned +90 deg about z: x_G = y_B, y_G = -x_B.
        let X_BG = Isometry3::from_parts(
            Translation3::new(0.4, -0.2, 0.05),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), FRAC_PI_2),
        );
        let c = cmd(X_BG, Vector6::new(100.0, 200.0, 300.0, 10.0, 20.0, 30.0));
        let frames = KrcFrames::default();
        let out = cart_impedance(&c, &frames, &X_BG).unwrap();
        let f = super::super::CartFrame::from_isometry(&out.X_KT).0;
        let want = [
            0.0, -1.0, 0.0, 0.4, 1.0, 0.0, 0.0, -0.2, 0.0, 0.0, 1.0, 0.05,
        ];
        for i in 0..12 {
            assert!(
                (f[i] - want[i]).abs() < 1e-12,
                "cartPos[{i}] {} vs {}",
                f[i],
                want[i]
            );
        }
        // f_B = 5 y_B = 5 x_G; m_B = 0.1 z_B = 0.1 z_G.
        assert!((out.wrench_A - Vector6::new(5.0, 0.0, 0.0, 0.0, 0.0, 0.1)).norm() < 1e-12);
        // x_A = y_B: k 200; y_A = -x_B: k 100; z: 300. Same for the rotations.
        assert!(
            (out.stiffness - Vector6::new(200.0, 100.0, 300.0, 20.0, 10.0, 30.0)).norm() < 1e-9
        );
        assert!((out.damping - Vector6::repeat(0.7)).norm() < 1e-12);
    }

    #[test]
    fn krc_base_offset_and_tool_offset() {
        // KRC base 0.31 m above B2's origin, KRC tool 0.1 m along G's z.
        let frames = KrcFrames {
            X_BK: Isometry3::translation(0.0, 0.0, 0.31),
            X_GT: Isometry3::translation(0.0, 0.0, 0.1),
            ..KrcFrames::default()
        };
        let X_BG = Isometry3::translation(0.5, 0.0, 0.4);
        let c = cmd(X_BG, Vector6::new(500.0, 500.0, 500.0, 20.0, 20.0, 20.0));
        let X_KT_msr = frames.X_BK.inverse() * X_BG * frames.X_GT;
        let out = cart_impedance(&c, &frames, &X_KT_msr).unwrap();
        assert!((out.X_KT.translation.vector - Vector3::new(0.5, 0.0, 0.19)).norm() < 1e-12);
        // The force (0, 5, 0) at G, 0.1 m below A's origin: m_A = m + p_AG x f
        // = (0, 0, 0.1) + (0, 0, -0.1) x (0, 5, 0) = (0.5, 0, 0.1).
        assert!((out.wrench_A - Vector6::new(0.0, 5.0, 0.0, 0.5, 0.0, 0.1)).norm() < 1e-12);
    }

    #[test]
    fn anisotropic_stiffness_at_a_skew_pose_is_refused_isotropic_is_exact() {
        let X_BG = Isometry3::from_parts(
            Translation3::new(0.4, 0.0, 0.1),
            UnitQuaternion::from_euler_angles(0.3, -0.2, 0.7),
        );
        let frames = KrcFrames::default();
        let aniso = cmd(X_BG, Vector6::new(100.0, 900.0, 300.0, 10.0, 10.0, 10.0));
        assert!(matches!(
            cart_impedance(&aniso, &frames, &X_BG),
            Err(FriError::NotDiagonal {
                block: "linear",
                ..
            })
        ));
        let iso = cmd(X_BG, Vector6::new(500.0, 500.0, 500.0, 20.0, 20.0, 20.0));
        let out = cart_impedance(&iso, &frames, &X_BG).unwrap();
        assert!((out.stiffness - iso.stiffness).norm() < 1e-9);
        let nan = PullerCommand {
            wrench_B: Vector6::new(f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0),
            ..iso
        };
        assert!(cart_impedance(&nan, &frames, &X_BG).is_err());
    }

    /// The note's KRC law, F = k_c (x_FRI - x_msr) + F_FRI evaluated in the task frame A with the
    /// converted fields, equals softcut's eq. 7 wrench k_p dX + f_p at G in B2, rotated into A.
    #[test]
    fn krc_law_on_converted_fields_is_eq7() {
        use crate::plan::model::PullSpec;
        let X_WO = Isometry3::translation(0.5, 0.1, 0.0);
        let pull = PullSpec {
            wrench_O: Vector6::new(0.0, -5.0, 1.0, 0.0, 0.02, 0.1),
            stiffness: Vector6::new(800.0, 800.0, 800.0, 30.0, 30.0, 30.0),
            damping_ratio: 0.7,
            X_OG: Isometry3::from_parts(
                Translation3::new(0.1, 0.2, 0.05),
                UnitQuaternion::from_euler_angles(0.4, 0.1, -0.6),
            ),
        };
        let cell = crate::testing::cell_with_puller_at(Isometry3::from_parts(
            Translation3::new(1.0, 0.0, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 2.5),
        ));
        let c = puller_command(&pull, &cell, &X_WO, 1.0);
        // The hooks are measured slightly off the desired pose.
        let X_BG_msr = Isometry3::from_parts(
            Translation3::new(0.002, -0.001, 0.003),
            UnitQuaternion::from_euler_angles(0.01, -0.02, 0.015),
        ) * c.X_BG;
        let frames = KrcFrames::default();
        let X_KT_msr = frames.X_BK.inverse() * X_BG_msr * frames.X_GT;
        let out = cart_impedance(&c, &frames, &X_KT_msr).unwrap();
        // softcut, in B2: k_p dX + f_p with dX the pose error of the measured to the desired.
        let w_B = stiffness_wrench(&c.stiffness, &pose_error(&X_BG_msr, &c.X_BG), &c.wrench_B);
        // The KRC, in A: its pose error expressed in A, then its diagonal law.
        let R_AB = (X_KT_msr.rotation * frames.X_TA.rotation).inverse();
        let dX_A = rotate_wrench(&R_AB, &pose_error(&X_KT_msr, &out.X_KT));
        let w_A = stiffness_wrench(&out.stiffness, &dX_A, &out.wrench_A);
        assert!(
            (w_A - rotate_wrench(&R_AB, &w_B)).norm() < 1e-9,
            "{w_A} vs {w_B}"
        );
    }
}
