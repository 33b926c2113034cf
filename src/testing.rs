//! Test and benchmark fixtures, one set for the crate: the KUKA LWR 4+ model and two complete
//! plans (the simulator's straight cut and the controller's parabola). Nothing outside tests
//! and benches calls them; they are public so that benches and integration tests share them.
#![allow(non_snake_case)]

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3, Vector6};
use std::f64::consts::FRAC_PI_2;

use crate::plan::model::*;

/// KUKA LWR 4+ (../shared/notes/kuka-lwr4.md): joint accelerations up to 10 rad/s^2, the
/// preferred posture (0, 0.5, 0, -1.2, 0, 0.8, 0).
pub fn lwr4(name: &str) -> RobotModel {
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
pub fn sim_plan() -> Plan {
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

/// The LWR 4+ as the control fixtures were tuned with: joint accelerations up to 300 deg/s^2
/// and the preferred posture (0, 0.5, 0, -1.4, 0, 1.2, 0).
pub fn lwr4_for_control(name: &str) -> RobotModel {
    RobotModel {
        qdd_max: vec![300.0_f64.to_radians(); 7],
        q_preferred: vec![0.0, 0.5, 0.0, -1.4, 0.0, 1.2, 0.0],
        ..lwr4(name)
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

/// The control modules' plan: the paper's 200 x 200 x 100 mm block, a parabola from x = 0.02
/// to 0.18 m, two depths, a 0.2 rad cutting angle, a distorting 1280 x 960 camera.
pub fn control_plan() -> Plan {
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
            cutter: lwr4_for_control("cutter"),
            puller: lwr4_for_control("puller"),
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

/// A bare cell: the cutter at the world's origin, the puller's base at `X_WB_puller`, both tools
/// at their flanges, a 1 ms cycle, no joint lag, no addresses.
pub fn cell_with_puller_at(X_WB_puller: Isometry3<f64>) -> CellCalibration {
    CellCalibration {
        X_WB_cutter: Isometry3::identity(),
        X_WB_puller,
        X_FT_cutter: Isometry3::identity(),
        X_FG_puller: Isometry3::identity(),
        control_period_s: 0.001,
        joint_lag_s: 0.0,
        support_slot_depth_m: 0.0,
        cutter_fri: String::new(),
        puller_fri: String::new(),
        netft: String::new(),
    }
}
