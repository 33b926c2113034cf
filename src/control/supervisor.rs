//! Safety supervisor: independent limit checks on the cutter's command, every tick, after the QP.
//!
//! It shares no state with the QP or the control laws: it recomputes the tool point of the
//! commanded joints with its own kinematic chain, the force magnitude from the raw sensor sample,
//! and the ages from the time stamps. The runner may call [`Supervisor::check`] again on the final
//! command just before it leaves for the arm.
//!
//! Reactions (decided here, carried out by the controller):
//! - `Stop`: NaN anywhere, missing or stale joint measurements, a joint position limit. The
//!   runner stops both arms through `Cell::stop`; the controller finishes.
//! - `Hold`: joint velocity / acceleration limit, the tool leaving the workspace box: the cutter
//!   decelerates to rest at the acceleration limit and the passage clock stops.
//! - `Retract`: force magnitude limit, missing or stale wrench, stale vision during a cut: the blade
//!   leaves the material along -a (up) at the travel speed, and the passage is abandoned.
#![allow(non_snake_case)]

use nalgebra::{Isometry3, Vector3};
use serde::Serialize;

use crate::cell::{CutterCommand, JointState, Joints, WrenchSample};
use crate::kinematics::Chain;
use crate::plan::model::{Plan, DOF};

/// Relative tolerance on a limit (round-off of the QP's own clamping).
const REL_TOL: f64 = 1e-9;
/// Absolute tolerance on a limit.
const ABS_TOL: f64 = 1e-12;

/// What went wrong.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ViolationCode {
    NonFinite,
    MissingJoints,
    StaleJoints,
    JointPosition,
    JointVelocity,
    JointAcceleration,
    Workspace,
    ForceLimit,
    MissingWrench,
    StaleWrench,
    StaleVision,
}

/// What the controller does about it, from the mildest to the most severe.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Reaction {
    Hold,
    Retract,
    Stop,
}

impl ViolationCode {
    /// The defined reaction of each violation.
    pub fn reaction(self) -> Reaction {
        use ViolationCode::*;
        match self {
            NonFinite | MissingJoints | StaleJoints | JointPosition => Reaction::Stop,
            JointVelocity | JointAcceleration | Workspace => Reaction::Hold,
            ForceLimit | MissingWrench | StaleWrench | StaleVision => Reaction::Retract,
        }
    }
}

/// One violated limit.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Violation {
    pub code: ViolationCode,
    pub reaction: Reaction,
    /// Human-readable: which joint/axis, value and limit.
    pub reason: String,
}

impl Violation {
    fn new(code: ViolationCode, reason: String) -> Self {
        Self {
            code,
            reaction: code.reaction(),
            reason,
        }
    }
}

/// Everything one check looks at.
#[derive(Debug, Clone, Copy)]
pub struct CheckInput<'a> {
    /// Tick time (s).
    pub t_s: f64,
    pub cutter: &'a JointState,
    pub puller: &'a JointState,
    /// The command about to leave.
    pub command: &'a CutterCommand,
    /// The previous command's joint velocity (acceleration check).
    pub qdot_prev: &'a Joints,
    /// Latest raw sensor sample (bias not removed), `None` if none yet.
    pub wrench: Option<&'a WrenchSample>,
    /// Age of the vision correction (s) when vision is required now (cutting), else `None`.
    pub vision_age_s: Option<f64>,
}

/// The independent limit checker.
#[derive(Debug, Clone)]
pub struct Supervisor {
    chain: Chain<DOF>,
    X_OW: Isometry3<f64>,
    q_min: Joints,
    q_max: Joints,
    qd_max: Joints,
    qdd_max: Joints,
    dt: f64,
    max_force: f64,
    bias_force: Vector3<f64>,
    box_min: Vector3<f64>,
    box_max: Vector3<f64>,
    max_sensor_age: f64,
    max_vision_age: f64,
}

fn joints_from(v: &[f64], what: &str) -> Result<Joints, String> {
    if v.len() != DOF || v.iter().any(|x| !x.is_finite()) {
        return Err(format!("{what} must have {DOF} finite entries"));
    }
    Ok(Joints::from_iterator(v.iter().copied()))
}

impl Supervisor {
    /// Limits from the plan: the data-sheet position range (hard), velocity scaled by
    /// `limits.velocity_scale`, acceleration, force, workspace box in O, sensor and vision ages.
    pub fn new(plan: &Plan) -> Result<Self, String> {
        let robot = &plan.calibration.cutter;
        let cell = &plan.calibration.cell;
        let chain = Chain::<DOF>::new(robot, cell.X_WB_cutter, cell.X_FT_cutter)
            .map_err(|e| e.to_string())?;
        let scale = plan.limits.velocity_scale;
        if !(scale.is_finite() && scale > 0.0 && scale <= 1.0) {
            return Err(format!("velocity_scale {scale} is not in (0, 1]"));
        }
        let dt = cell.control_period_s;
        if !(dt.is_finite() && dt > 0.0) {
            return Err(format!("control period {dt} s is not > 0"));
        }
        let b = plan.calibration.force_sensor.bias;
        Ok(Self {
            chain,
            X_OW: plan.object.X_WO.inverse(),
            q_min: joints_from(&robot.q_min, "q_min")?,
            q_max: joints_from(&robot.q_max, "q_max")?,
            qd_max: joints_from(&robot.qd_max, "qd_max")? * scale,
            qdd_max: joints_from(&robot.qdd_max, "qdd_max")?,
            dt,
            max_force: plan.limits.max_force_n,
            bias_force: Vector3::new(b[0], b[1], b[2]),
            box_min: plan.limits.workspace_min_O,
            box_max: plan.limits.workspace_max_O,
            max_sensor_age: plan.limits.max_sensor_age_s,
            max_vision_age: plan.vision.max_age_s,
        })
    }

    /// Scaled joint speed limits (rad/s).
    pub fn qd_max(&self) -> &Joints {
        &self.qd_max
    }

    /// Joint acceleration limits (rad/s^2).
    pub fn qdd_max(&self) -> &Joints {
        &self.qdd_max
    }

    /// Every violated limit, most severe reaction first.
    pub fn violations(&self, i: &CheckInput) -> Vec<Violation> {
        use ViolationCode::*;
        let mut out = Vec::new();
        let finite = |j: &Joints| j.iter().all(|v| v.is_finite());
        let mut nan = Vec::new();
        if !i.t_s.is_finite() {
            nan.push("tick time");
        }
        if !(finite(&i.cutter.q) && finite(&i.cutter.qdot) && i.cutter.t_s.is_finite()) {
            nan.push("cutter joints");
        }
        if !(finite(&i.puller.q) && finite(&i.puller.qdot) && i.puller.t_s.is_finite()) {
            nan.push("puller joints");
        }
        if !(finite(&i.command.q_cmd) && finite(&i.command.qdot_cmd)) {
            nan.push("cutter command");
        }
        if !finite(i.qdot_prev) {
            nan.push("previous command");
        }
        if let Some(w) = i.wrench {
            if !(w.t_s.is_finite() && w.wrench_S.iter().all(|v| v.is_finite())) {
                nan.push("wrench");
            }
        }
        if i.vision_age_s.is_some_and(|a| a.is_nan()) {
            nan.push("vision age");
        }
        if !nan.is_empty() {
            out.push(Violation::new(
                NonFinite,
                format!("not finite: {}", nan.join(", ")),
            ));
            return out;
        }
        for (name, js) in [("cutter", i.cutter), ("puller", i.puller)] {
            let age = i.t_s - js.t_s;
            if age > self.max_sensor_age {
                out.push(Violation::new(
                    StaleJoints,
                    format!(
                        "{name} joints are {age:.4} s old (max {:.4} s)",
                        self.max_sensor_age
                    ),
                ));
            }
        }
        let q = &i.cutter.q;
        let cmd = &i.command;
        for j in 0..DOF {
            let (lo, hi) = (self.q_min[j], self.q_max[j]);
            for (what, v) in [("commanded", cmd.q_cmd[j]), ("measured", q[j])] {
                if v < lo - tol(lo) || v > hi + tol(hi) {
                    out.push(Violation::new(
                        JointPosition,
                        format!(
                            "joint {} {what} position {v:.6} rad outside [{lo:.6}, {hi:.6}]",
                            j + 1
                        ),
                    ));
                }
            }
            let vmax = self.qd_max[j];
            let implied = (cmd.q_cmd[j] - q[j]) / self.dt;
            for (what, v) in [("commanded", cmd.qdot_cmd[j]), ("step", implied)] {
                if v.abs() > vmax + tol(vmax) {
                    out.push(Violation::new(
                        JointVelocity,
                        format!(
                            "joint {} {what} velocity {v:.6} rad/s beyond {vmax:.6}",
                            j + 1
                        ),
                    ));
                }
            }
            let amax = self.qdd_max[j] * self.dt;
            let dv = cmd.qdot_cmd[j] - i.qdot_prev[j];
            if dv.abs() > amax + tol(amax) {
                out.push(Violation::new(
                    JointAcceleration,
                    format!(
                        "joint {} velocity change {dv:.6} rad/s in one period beyond {amax:.6}",
                        j + 1
                    ),
                ));
            }
        }
        let p_OT = self.X_OW * self.chain.fk(&cmd.q_cmd).translation.vector;
        let p = Vector3::new(p_OT.x, p_OT.y, p_OT.z);
        for k in 0..3 {
            if p[k] < self.box_min[k] || p[k] > self.box_max[k] || p[k].is_nan() {
                out.push(Violation::new(
                    Workspace,
                    format!(
                        "tool point {} = {:.4} m outside [{:.4}, {:.4}] in O",
                        ["x", "y", "z"][k],
                        p[k],
                        self.box_min[k],
                        self.box_max[k]
                    ),
                ));
            }
        }
        match i.wrench {
            None => out.push(Violation::new(MissingWrench, "no wrench sample yet".into())),
            Some(w) => {
                let age = i.t_s - w.t_s;
                if age > self.max_sensor_age {
                    out.push(Violation::new(
                        StaleWrench,
                        format!(
                            "wrench is {age:.4} s old (max {:.4} s)",
                            self.max_sensor_age
                        ),
                    ));
                }
                let f = Vector3::new(w.wrench_S[0], w.wrench_S[1], w.wrench_S[2]) - self.bias_force;
                if f.norm() > self.max_force {
                    out.push(Violation::new(
                        ForceLimit,
                        format!("force {:.3} N beyond {:.3} N", f.norm(), self.max_force),
                    ));
                }
            }
        }
        if let Some(age) = i.vision_age_s {
            if age > self.max_vision_age {
                out.push(Violation::new(
                    StaleVision,
                    format!(
                        "vision correction is {age:.3} s old (max {:.3} s)",
                        self.max_vision_age
                    ),
                ));
            }
        }
        out.sort_by(|a, b| b.reaction.cmp(&a.reaction));
        out
    }

    /// The check the controller and the runner call: `Ok` only when no limit is violated; else the
    /// violation with the most severe reaction.
    pub fn check(&self, input: &CheckInput) -> Result<(), Violation> {
        match self.violations(input).into_iter().next() {
            None => Ok(()),
            Some(v) => Err(v),
        }
    }

    /// A command that brings the cutter to rest at the acceleration limit from `qdot_prev`
    /// (the `Hold` reaction): qdot moves toward 0 by at most qdd_max dt, q_cmd = q + qdot dt.
    pub fn hold_command(&self, q: &Joints, qdot_prev: &Joints) -> CutterCommand {
        let mut qdot = Joints::zeros();
        for j in 0..DOF {
            let a = self.qdd_max[j] * self.dt;
            let v = qdot_prev[j];
            let v = if v.is_finite() { v } else { 0.0 };
            let next = if v > 0.0 {
                (v - a).max(0.0)
            } else {
                (v + a).min(0.0)
            };
            qdot[j] = next.clamp(-self.qd_max[j], self.qd_max[j]);
        }
        CutterCommand {
            q_cmd: q + qdot * self.dt,
            qdot_cmd: qdot,
        }
    }
}

fn tol(limit: f64) -> f64 {
    REL_TOL * limit.abs() + ABS_TOL
}
