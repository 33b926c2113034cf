//! `softcut plan`: the whole cut checked kinematically before anything moves.
//!
//! Every passage of the depth schedule is sampled as the nominal path the trajectory generator gives
//! (approach above the curve start, descent to the passage depth, the cut along C at constant feed
//! (eqs. 9-15), retract, return), and tracked in closed loop with the same per-tick QP the controller
//! uses, from a start configuration found by IK. Nothing here talks to a cell.
#![allow(non_snake_case)]

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3, Vector6};
use serde::{Deserialize, Serialize};

use crate::cell::Joints;
use crate::ik;
use crate::kinematics::{self, Chain};
use crate::plan::model::{Plan, DOF, DURATION_CAP_EXTRA_S, DURATION_CAP_FACTOR};
use crate::qp::{JointLimits, QpInput, QpSettings, VelocityQp};
use crate::trajectory::{
    cut_frame, cut_interpolation, passage_s, run_in, run_out, Curve, Interpolation,
};

/// Position error beyond which a stretch counts as unreachable (m).
const TRACKING_TOLERANCE_M: f64 = 1e-3;
/// Orientation error beyond which a stretch counts as unreachable (rad).
const ORIENTATION_TOLERANCE_RAD: f64 = 0.02;
/// One sample every this long goes into the JSON output (s), or less often: see [`MAX_SAMPLES`].
const SAMPLE_EVERY_S: f64 = 0.1;
/// Most samples per arm in the output: a long plan is sampled more sparsely (bounded output).
pub const MAX_SAMPLES: usize = 10_000;
/// The planning step (s): the QP tracks the nominal path at this period (the control period when it
/// is longer). Its velocity and position bounds are the controller's; only the acceleration bound
/// per step grows with the period.
const PLANNING_PERIOD_S: f64 = 0.004;

/// A 4x4 homogeneous matrix, rows of 4 numbers (metres).
pub type Matrix4Rows = [[f64; 4]; 4];

fn rows(X: &Isometry3<f64>) -> Matrix4Rows {
    let m = X.to_homogeneous();
    let mut r = [[0.0; 4]; 4];
    for (i, row) in r.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = m[(i, j)];
        }
    }
    r
}

/// What one stretch of the cut cannot do.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Problem {
    pub passage: usize,
    pub s_m: f64,
    pub message: String,
}

/// One passage of the schedule.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct PassagePlan {
    pub index: usize,
    pub depth_m: f64,
    pub duration_s: f64,
    /// How far the tilted straight edge strays from the curve when its tip follows it
    /// (`trajectory::edge_lead_deviation`, extension): the deviation the geometry alone predicts.
    #[serde(default)]
    pub predicted_deviation_m: f64,
}

/// One sample of an arm along the plan.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Sample {
    pub t_s: f64,
    pub passage: usize,
    pub q_rad: [f64; DOF],
    pub X_WT: Matrix4Rows,
    pub X_WT_desired: Matrix4Rows,
}

/// One arm's part of the plan.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ArmPlan {
    pub base_in_world: Matrix4Rows,
    pub flange_to_tool: Matrix4Rows,
    pub samples: Vec<Sample>,
}

/// Both arms.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Arms {
    pub cutter: ArmPlan,
    pub puller: ArmPlan,
}

/// The kinematic check of a whole plan (cli-contract.md, `softcut plan`).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Feasibility {
    pub curve_length_m: f64,
    pub feasible: bool,
    pub problems: Vec<Problem>,
    pub passages: Vec<PassagePlan>,
    pub min_joint_margin_rad: f64,
    pub max_joint_speed_ratio: f64,
    pub min_manipulability: f64,
    pub arms: Arms,
    /// Passages the schedule can run at most; the last depth repeats (extension).
    pub max_passages: usize,
    /// Interval of the samples in `arms.*.samples` (s): 0.1 s, more for long plans (extension).
    pub sample_every_s: f64,
}

/// How much planning one check may do, derived from the plan: the scheduled passages' nominal
/// time x [`DURATION_CAP_FACTOR`] + [`DURATION_CAP_EXTRA_S`], in planning steps, and at most
/// [`MAX_SAMPLES`] samples. Every loop of [`check`] counts against it, so no plan can make the
/// check run or allocate without bound.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Budget {
    /// Planning steps allowed for the whole schedule.
    pub steps: u64,
    /// Interval of the output samples (s).
    pub sample_every_s: f64,
}

impl Budget {
    pub fn of(plan: &Plan, dt: f64) -> Budget {
        let length = plan.curve.arc_length_m();
        let nominal: f64 = (0..plan.passages.scheduled())
            .map(|k| {
                plan.passages
                    .passage_time_s(length, plan.cutting_angle_rad, plan.passages.depth(k))
            })
            .sum();
        let total = DURATION_CAP_FACTOR * nominal + DURATION_CAP_EXTRA_S;
        let steps = if total.is_finite() && dt > 0.0 {
            (total / dt).ceil().min(u64::MAX as f64) as u64
        } else {
            0
        };
        let sample_every_s = SAMPLE_EVERY_S.max(if total.is_finite() {
            total / MAX_SAMPLES as f64
        } else {
            f64::INFINITY
        });
        Budget {
            steps,
            sample_every_s,
        }
    }
}

/// Why the check could not be carried out at all.
#[derive(Debug, thiserror::Error)]
pub enum FeasibilityError {
    #[error("the curve: {0}")]
    Curve(String),
    #[error("the robot model: {0}")]
    Model(String),
}

/// A segment of the nominal path of one passage.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Segment {
    /// Straight line between two poses of O at the travel speed, the orientation interpolated
    /// along the shortest rotation.
    Travel {
        from: Vector3<f64>,
        to: Vector3<f64>,
        R_from: UnitQuaternion<f64>,
        R_to: UnitQuaternion<f64>,
    },
    /// The cut along C at the passage depth and on past its end by the run-out, at the feed
    /// through r(t) (eq. 9) over D + run-out.
    Cut {
        depth_m: f64,
        interpolation: Interpolation,
    },
}

/// The nominal path of passage k: approach, descend, cut, retract, return.
fn passage_segments(
    plan: &Plan,
    curve: &Curve,
    depth_m: f64,
) -> Result<Vec<Segment>, FeasibilityError> {
    let h = plan.object.size.z;
    let above = h + plan.passages.approach_height_m;
    let theta = plan.cutting_angle_rad;
    let run_out_m = run_out(depth_m, theta);
    let (X_start, _) = cut_frame(curve, -run_in(depth_m, theta), h - depth_m, theta);
    let (X_end, _) = cut_frame(curve, curve.length() + run_out_m, h - depth_m, theta);
    let end_deep = X_end.translation.vector;
    let start_deep = X_start.translation.vector;
    let start_top = Vector3::new(start_deep.x, start_deep.y, above);
    let end_top = Vector3::new(end_deep.x, end_deep.y, above);
    let R_start = X_start.rotation;
    let R_end = X_end.rotation;
    Ok(vec![
        Segment::Travel {
            from: start_top,
            to: start_deep,
            R_from: R_start,
            R_to: R_start,
        },
        Segment::Cut {
            depth_m,
            interpolation: cut_interpolation(plan, curve, depth_m)
                .map_err(|e| FeasibilityError::Curve(e.to_string()))?,
        },
        Segment::Travel {
            from: end_deep,
            to: end_top,
            R_from: R_end,
            R_to: R_end,
        },
        Segment::Travel {
            from: end_top,
            to: start_top,
            R_from: R_end,
            R_to: R_start,
        },
    ])
}

/// The desired tool pose X_OT^d at time `t` into a segment, and whether the segment is over.
fn segment_pose(plan: &Plan, curve: &Curve, seg: &Segment, t: f64) -> (Isometry3<f64>, f64, bool) {
    let theta = plan.cutting_angle_rad;
    match *seg {
        Segment::Travel {
            from,
            to,
            R_from,
            R_to,
        } => {
            // Quintic smoothstep in time, its peak speed (15/8 of the mean) at the travel speed.
            let d = (to - from).norm();
            let v = plan.passages.travel_speed_m_s.max(1e-6);
            let dur = 1.875 * d / v;
            let tau = if dur > 0.0 {
                (t / dur).clamp(0.0, 1.0)
            } else {
                1.0
            };
            let r = tau * tau * tau * (10.0 - 15.0 * tau + 6.0 * tau * tau);
            let p = from + (to - from) * r;
            let R = R_from.slerp(&R_to, r);
            (
                Isometry3::from_parts(Translation3::from(p), R),
                0.0,
                t >= dur,
            )
        }
        Segment::Cut {
            depth_m,
            interpolation,
        } => {
            let s = passage_s(interpolation.distance(t), depth_m, theta);
            let (X, _) = cut_frame(curve, s, plan.object.size.z - depth_m, theta);
            (
                X,
                s.clamp(0.0, curve.length()),
                t >= interpolation.duration(),
            )
        }
    }
}

/// Check the whole plan kinematically.
pub fn check(plan: &Plan) -> Result<Feasibility, FeasibilityError> {
    let curve = Curve::new(&plan.curve).map_err(|e| FeasibilityError::Curve(e.to_string()))?;
    let cal = &plan.calibration;
    let cutter = Chain::cutter(cal).map_err(|e| FeasibilityError::Model(e.to_string()))?;
    let puller = Chain::puller(cal).map_err(|e| FeasibilityError::Model(e.to_string()))?;
    let limits = JointLimits::from_model(&cal.cutter, &plan.limits)
        .map_err(|e| FeasibilityError::Model(e.to_string()))?;
    let mut qp = VelocityQp::new(limits.clone(), QpSettings::default())
        .map_err(|e| FeasibilityError::Model(e.to_string()))?;
    let dt = cal.cell.control_period_s.max(PLANNING_PERIOD_S);
    let X_WO = plan.object.X_WO;
    let R_OW = X_WO.rotation.inverse().to_rotation_matrix();
    let q_pref = Joints::from_iterator(cal.cutter.q_preferred.iter().copied());

    let mut problems = Vec::new();
    let mut passages = Vec::new();
    let mut samples = Vec::new();
    let mut min_margin = f64::INFINITY;
    let mut max_speed_ratio: f64 = 0.0;
    let mut min_manip = f64::INFINITY;

    // Start: IK to the approach pose above the curve start.
    let first = passage_segments(plan, &curve, plan.passages.depth(0))?;
    let (X_O_start, _, _) = segment_pose(plan, &curve, &first[0], 0.0);
    let mut q = match ik::solve(
        &cutter,
        &mut qp,
        &(X_WO * X_O_start),
        &q_pref,
        &ik::IkOptions::default(),
    ) {
        Ok(q) => q,
        Err(e) => {
            problems.push(Problem {
                passage: 0,
                s_m: 0.0,
                message: format!(
                    "cutter cannot reach the approach pose above the curve start: {e}"
                ),
            });
            q_pref
        }
    };
    let mut qdot_prev = Joints::zeros();
    let mut t_total = 0.0;
    let mut next_sample = 0.0;
    let schedule = plan.passages.scheduled();
    let gain = 20.0;
    let budget = Budget::of(plan, dt);
    let mut steps: u64 = 0;

    'passages: for k in 0..schedule {
        let depth = plan.passages.depth(k);
        let t_start = t_total;
        let mut reported = false;
        for seg in passage_segments(plan, &curve, depth)? {
            let mut t = 0.0;
            loop {
                steps += 1;
                if steps > budget.steps {
                    problems.push(Problem {
                        passage: k,
                        s_m: 0.0,
                        message: format!(
                            "planning stopped after {} steps ({:.0} s), the cap derived from the plan: its passages do not end",
                            budget.steps,
                            budget.steps as f64 * dt
                        ),
                    });
                    break 'passages;
                }
                let (X_OTd, s, done) = segment_pose(plan, &curve, &seg, t);
                let (X_OTd_next, _, _) = segment_pose(plan, &curve, &seg, t + dt);
                let (X_WT, J_W) = cutter.fk_jacobian(&q);
                let X_OT = X_WO.inverse() * X_WT;
                let J_O = kinematics::jacobian_in_frame(&R_OW, &J_W);
                let V_ff = kinematics::pose_error(&X_OTd, &X_OTd_next) / dt;
                let err = kinematics::pose_error(&X_OT, &X_OTd);
                let V_star: Vector6<f64> = V_ff + err * gain;
                let input = QpInput {
                    J: J_O,
                    V_star,
                    weights: Vector6::repeat(1.0),
                    q,
                    qdot_prev,
                    q_preferred: q_pref,
                    dt,
                };
                match qp.solve(&input) {
                    Ok(sol) => {
                        min_manip = min_manip.min(sol.manipulability);
                        q += sol.qdot * dt;
                        qdot_prev = sol.qdot;
                    }
                    Err(e) => {
                        if !reported {
                            problems.push(Problem {
                                passage: k,
                                s_m: s,
                                message: format!("QP failed: {e}"),
                            });
                            reported = true;
                        }
                        qdot_prev = Joints::zeros();
                    }
                }
                for j in 0..DOF {
                    let lo = cal.cutter.q_min[j];
                    let hi = cal.cutter.q_max[j];
                    min_margin = min_margin.min((q[j] - lo).min(hi - q[j]));
                    max_speed_ratio =
                        max_speed_ratio.max(qdot_prev[j].abs() / cal.cutter.qd_max[j]);
                }
                let e_p = err.fixed_rows::<3>(0).norm();
                let e_r = err.fixed_rows::<3>(3).norm();
                if t > 0.5
                    && (e_p > TRACKING_TOLERANCE_M || e_r > ORIENTATION_TOLERANCE_RAD)
                    && !reported
                {
                    problems.push(Problem {
                        passage: k,
                        s_m: s,
                        message: format!(
                            "the cutter cannot follow the path here: {:.1} mm / {:.2} deg off",
                            e_p * 1e3,
                            e_r.to_degrees()
                        ),
                    });
                    reported = true;
                }
                if t_total >= next_sample {
                    samples.push(Sample {
                        t_s: t_total,
                        passage: k,
                        q_rad: q.into(),
                        X_WT: rows(&cutter.fk(&q)),
                        X_WT_desired: rows(&(X_WO * X_OTd)),
                    });
                    next_sample += budget.sample_every_s;
                }
                t += dt;
                t_total += dt;
                if done {
                    break;
                }
            }
        }
        passages.push(PassagePlan {
            index: k,
            depth_m: depth,
            duration_s: t_total - t_start,
            predicted_deviation_m: crate::trajectory::edge_lead_deviation(
                &curve,
                depth,
                plan.cutting_angle_rad,
            )
            .0,
        });
    }

    // The puller holds the grasp for the whole cut: one configuration.
    let X_WG = X_WO * plan.pull.X_OG;
    let limits_p = JointLimits::from_model(&cal.puller, &plan.limits)
        .map_err(|e| FeasibilityError::Model(e.to_string()))?;
    let mut qp_p = VelocityQp::new(limits_p, QpSettings::default())
        .map_err(|e| FeasibilityError::Model(e.to_string()))?;
    let q_pref_p = Joints::from_iterator(cal.puller.q_preferred.iter().copied());
    let mut puller_samples = Vec::new();
    match ik::solve(
        &puller,
        &mut qp_p,
        &X_WG,
        &q_pref_p,
        &ik::IkOptions::default(),
    ) {
        Ok(qp_sol) => {
            for j in 0..DOF {
                let m = (qp_sol[j] - cal.puller.q_min[j]).min(cal.puller.q_max[j] - qp_sol[j]);
                min_margin = min_margin.min(m);
            }
            puller_samples.push(Sample {
                t_s: 0.0,
                passage: 0,
                q_rad: qp_sol.into(),
                X_WT: rows(&puller.fk(&qp_sol)),
                X_WT_desired: rows(&X_WG),
            });
        }
        Err(e) => problems.push(Problem {
            passage: 0,
            s_m: 0.0,
            message: format!("puller cannot reach the grasp: {e}"),
        }),
    }
    if min_margin < plan.limits.joint_margin_rad - 1e-9 {
        problems.push(Problem {
            passage: 0,
            s_m: 0.0,
            message: format!(
                "a joint comes within {:.3} rad of its limit (margin {:.3} rad)",
                min_margin, plan.limits.joint_margin_rad
            ),
        });
    }

    Ok(Feasibility {
        curve_length_m: curve.length(),
        feasible: problems.is_empty(),
        problems,
        passages,
        min_joint_margin_rad: min_margin,
        max_joint_speed_ratio: max_speed_ratio,
        min_manipulability: if min_manip.is_finite() {
            min_manip
        } else {
            0.0
        },
        arms: Arms {
            cutter: ArmPlan {
                base_in_world: rows(&cal.cell.X_WB_cutter),
                flange_to_tool: rows(&cal.cell.X_FT_cutter),
                samples,
            },
            puller: ArmPlan {
                base_in_world: rows(&cal.cell.X_WB_puller),
                flange_to_tool: rows(&cal.cell.X_FG_puller),
                samples: puller_samples,
            },
        },
        max_passages: plan.passages.max_passages,
        sample_every_s: budget.sample_every_s,
    })
}
