// Shared by the kinematics and QP benches: the KUKA LWR 4+ of ../shared/notes/kuka-lwr4.md.
use nalgebra::Isometry3;
use softcut::plan::model::{MdhJoint, RobotModel};
use std::f64::consts::FRAC_PI_2;

pub fn lwr4() -> RobotModel {
    let table = [
        (0.0, 0.0),
        (FRAC_PI_2, 0.0),
        (-FRAC_PI_2, 0.40),
        (-FRAC_PI_2, 0.0),
        (FRAC_PI_2, 0.39),
        (FRAC_PI_2, 0.0),
        (-FRAC_PI_2, 0.0),
    ];
    let deg = std::f64::consts::PI / 180.0;
    RobotModel {
        name: "lwr4".into(),
        X_B0: Isometry3::translation(0.0, 0.0, 0.3105),
        joints: table
            .iter()
            .map(|&(alpha, r)| MdhJoint {
                alpha,
                d: 0.0,
                theta_offset: 0.0,
                r,
            })
            .collect(),
        X_NF: Isometry3::translation(0.0, 0.0, 0.078),
        q_min: [-170.0, -120.0, -170.0, -120.0, -170.0, -120.0, -170.0]
            .iter()
            .map(|d| d * deg)
            .collect(),
        q_max: [170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 170.0]
            .iter()
            .map(|d| d * deg)
            .collect(),
        qd_max: [110.0, 110.0, 128.0, 128.0, 204.0, 184.0, 184.0]
            .iter()
            .map(|d| d * deg)
            .collect(),
        qdd_max: vec![10.0; 7],
        q_preferred: vec![0.0, 0.5, 0.0, -1.2, 0.0, 0.8, 0.0],
    }
}
