//! Safety supervisor: independent limit checks on the cutter's command, every tick, after the QP.
//!
//! It shares no state with the QP or the control laws: it recomputes the tool point of the
//! commanded joints with its own kinematic chain, the force magnitude from the raw sensor sample
//! (the calibration's bias and the tool's weight at the measured joints removed),
//! and the ages from the time stamps. The runner may call [`Supervisor::check`] again on the final
//! command just before it leaves for the arm.
//!
//! Reactions (decided here, carried out by the controller):
//! - `Stop`: NaN anywhere, missing or stale joint measurements, a joint position limit. The
//!   runner stops both arms through `Cell::stop`; the controller finishes.
//! - `Hold`: joint velocity / acceleration limit, the tool leaving the workspace box: the cutter
//!   decelerates to rest at the acceleration limit and the passage clock stops. A QP failure
//!   (reported by the controller) is handled the same way.
//! - `Retract`: force magnitude limit, missing, stale or stuck wrench, stale vision during a cut: the blade
//!   leaves the material along -a (up) at the travel speed, and the passage is abandoned.
//! - `Withdraw`: the puller's faults (joint speed, its command, the grasp, the wrench the KRC
//!   estimates on its hooks), a tare far from the calibration, the escalation of any fault that outlasts its reaction, and the
//!   operator's stop: the blade leaves the material as for a retract, then the run ends with the
//!   arm at rest above the block.
//!
//! `Stop` is the emergency: the only reaction that may leave the blade in the material, for
//! faults under which no motion can be trusted (the arm's state unknown, a joint at its limit).
//! Every other fault ends, at the latest, in a `Withdraw`.
#![allow(non_snake_case)]

use nalgebra::{Isometry3, UnitQuaternion, Vector3, Vector6};
use serde::Serialize;

use crate::cell::{CutterCommand, JointState, Joints, PullerCommand, WrenchSample};
use crate::kinematics::Chain;
use crate::plan::model::{Plan, DOF};
use crate::tool_weight::{tool_weight_S, ToolMass};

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
    /// The QP returned no solution (reported by the controller, not by `check`).
    QpFailure,
    /// A withdraw did not get the blade out in time (reported by the controller).
    WithdrawTimeout,
    /// A raw force/torque reading at or beyond the sensor's measuring range: saturated, the true
    /// value is unknown (at least the range).
    SensorSaturated,
    /// The raw force/torque reading has not changed over [`STUCK_READING_S`]: a live sensor's
    /// noise never repeats a reading on all six axes for that long.
    StuckWrench,
    /// The puller's measured joints outside the data sheet's range.
    PullerJointPosition,
    /// The puller's measured joints faster than the data sheet allows.
    PullerJointVelocity,
    /// The puller's impedance command (stiffness, damping, added wrench) outside the plan or the
    /// KRC's ranges.
    PullerCommand,
    /// The puller's commanded or measured grasp off the planned grasp: the block is not held
    /// where the plan says.
    PullerGrasp,
    /// The wrench the KRC estimates on the puller's hooks beyond the force limit.
    PullerForce,
    /// The tare taken above the block before the first cut is far from the calibration's bias,
    /// or gathered too few samples (reported by the controller): the force path cannot be
    /// trusted, and the run ends before the blade enters the material.
    TareFault,
}

/// What the controller does about it, from the mildest to the most severe.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Reaction {
    Hold,
    Retract,
    /// Lift the blade out of the material, then end the run.
    Withdraw,
    /// Emergency: stop where the arm is.
    Stop,
}

impl ViolationCode {
    /// A limit on the command itself (as opposed to the state of the sensors): a replacement
    /// command (hold, retract) must satisfy all of these.
    pub fn is_command_limit(self) -> bool {
        use ViolationCode::*;
        matches!(
            self,
            NonFinite | JointPosition | JointVelocity | JointAcceleration | Workspace
        )
    }

    /// A limit on the puller's command (checked again before the command leaves).
    pub fn is_puller_command_limit(self) -> bool {
        matches!(
            self,
            ViolationCode::PullerCommand | ViolationCode::PullerGrasp
        )
    }

    /// The defined reaction of each violation.
    pub fn reaction(self) -> Reaction {
        use ViolationCode::*;
        match self {
            NonFinite | MissingJoints | StaleJoints | JointPosition | WithdrawTimeout
            | PullerJointPosition => Reaction::Stop,
            // The block is no longer held as planned: the cut cannot go on; the blade leaves.
            PullerJointVelocity | PullerCommand | PullerGrasp | PullerForce | TareFault => {
                Reaction::Withdraw
            }
            JointVelocity | JointAcceleration | Workspace | QpFailure => Reaction::Hold,
            ForceLimit | MissingWrench | StaleWrench | StuckWrench | SensorSaturated
            | StaleVision => Reaction::Retract,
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

/// Longest time the arm may lag its commanded joint positions at the velocity limit (s): the
/// command may lead the measured joints by at most `qd_max` times this (plus one period's step).
/// A servo lag of `cell.joint_lag` (5 ms in the calibration) leads by `qdot` times the lag.
pub const MAX_FOLLOWING_S: f64 = 0.02;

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
    /// The servo's set-point the command steps from: the previous commanded joint positions as
    /// [`Supervisor::servo_base`] bounds them (the KRC interpolates from its last command, not
    /// from where the arm lags behind it). `None`: the measured joints (before any command).
    pub q_ref: Option<&'a Joints>,
    /// Latest raw sensor sample (bias not removed), `None` if none yet.
    pub wrench: Option<&'a WrenchSample>,
    /// Age of the vision correction (s) when vision is required now (cutting), else `None`.
    pub vision_age_s: Option<f64>,
}

/// A raw force/torque reading unchanged on all six axes for this long (s) is stuck.
pub const STUCK_READING_S: f64 = 0.05;

/// The one check of the raw force/torque reading that needs its history: a reading stuck at one
/// value while its time stamps advance (a frozen driver, a cut cable re-sending the last sample).
/// Only for a sensor whose calibration states measurement noise (a noiseless sensor's reading
/// may legitimately repeat).
#[derive(Debug, Clone, Default)]
pub struct RawWrenchWatch {
    enabled: bool,
    last: Option<WrenchSample>,
    /// Time of the first sample of the current run of identical readings.
    same_since: Option<f64>,
}

impl RawWrenchWatch {
    pub fn new(sensor_noise_n: f64) -> Self {
        RawWrenchWatch {
            enabled: sensor_noise_n.is_finite() && sensor_noise_n > 0.0,
            ..Default::default()
        }
    }

    /// Feed the latest sample (the same sample twice counts once); the violation while the
    /// reading is stuck.
    pub fn update(&mut self, w: Option<&WrenchSample>) -> Option<Violation> {
        let w = w?;
        if !self.enabled {
            return None;
        }
        match self.last {
            Some(prev) if w.t_s > prev.t_s => {
                if w.wrench_S == prev.wrench_S {
                    self.same_since.get_or_insert(prev.t_s);
                } else {
                    self.same_since = None;
                }
                self.last = Some(*w);
            }
            Some(_) => {}
            None => self.last = Some(*w),
        }
        let since = self.same_since?;
        let for_s = w.t_s - since;
        (for_s > STUCK_READING_S).then(|| {
            Violation::new(
                ViolationCode::StuckWrench,
                format!("force/torque reading unchanged for {for_s:.3} s (stuck at one value)"),
            )
        })
    }
}

/// What the puller check looks at.
#[derive(Debug, Clone, Copy)]
pub struct PullerCheck<'a> {
    pub puller: &'a JointState,
    /// The command about to leave for the puller.
    pub command: &'a PullerCommand,
    /// The wrench the environment exerts on the hooks, in G (the KRC's estExtTcpFT), if any.
    pub wrench_G: Option<&'a WrenchSample>,
}

/// The KRC's Cartesian impedance ranges (KUKA FRI for the LWR 4: translational stiffness
/// 0.01-5000 N/m, rotational 0.01-300 N m/rad, normalised damping 0.1-1.0).
pub const KRC_CART_STIFFNESS_N_M: (f64, f64) = (0.01, 5000.0);
pub const KRC_ROT_STIFFNESS_NM_RAD: (f64, f64) = (0.01, 300.0);
pub const KRC_CART_DAMPING: (f64, f64) = (0.1, 1.0);
/// Commanded grasp off the planned one by more than this is not the plan's grasp (m, rad).
pub const GRASP_COMMAND_TOL_M: f64 = 1e-3;
pub const GRASP_COMMAND_TOL_RAD: f64 = 0.01;
/// How far the measured hooks may be from the commanded grasp beyond the stiffness law's own
/// give |f_p,i| / k_i (m): more than that and the block slipped or the puller was pushed.
pub const GRASP_SLIP_TOL_M: f64 = 0.01;

/// The puller's limits, from the plan (see [`Supervisor::puller_violations`]).
#[derive(Debug, Clone)]
struct PullerLimits {
    chain: Chain<DOF>,
    /// The world in the puller's base B2.
    X_BW: Isometry3<f64>,
    q_min: Joints,
    q_max: Joints,
    qd_max: Joints,
    /// The planned grasp in the puller's base.
    X_BG: Isometry3<f64>,
    stiffness: Vector6<f64>,
    /// The planned added wrench in B2 (the command may ramp it in, never exceed it).
    wrench_B: Vector6<f64>,
    /// Largest give of the stiffness law under the full pull, plus the slip tolerance (m).
    slip_m: f64,
    max_force: f64,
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
    /// The tool below the sensor and the sensor's orientation in T: the force limit applies to
    /// the contact, the tool's weight removed at the measured pose (`tool_weight::tool_weight_S`).
    tool: ToolMass,
    R_TS: UnitQuaternion<f64>,
    box_min: Vector3<f64>,
    box_max: Vector3<f64>,
    max_sensor_age: f64,
    max_vision_age: f64,
    /// The force sensor's measuring range per axis (N, N m).
    range_force: f64,
    range_torque: f64,
    puller: PullerLimits,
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
        // A NaN limit would make every comparison pass: reject it here.
        for (what, v) in [
            ("limits.max_force_n", plan.limits.max_force_n),
            ("limits.max_sensor_age_s", plan.limits.max_sensor_age_s),
            ("vision.max_age_s", plan.vision.max_age_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{what} = {v} must be finite and > 0"));
            }
        }
        let (lo, hi) = (plan.limits.workspace_min_O, plan.limits.workspace_max_O);
        if !(0..3).all(|k| lo[k].is_finite() && hi[k].is_finite() && lo[k] < hi[k]) {
            return Err(format!(
                "workspace box {lo:?} .. {hi:?} must be finite with min < max"
            ));
        }
        if b.iter().any(|v| !v.is_finite()) {
            return Err("force sensor bias must be finite".into());
        }
        let pr = &plan.calibration.puller;
        let pull = &plan.pull;
        let puller_chain = Chain::<DOF>::new(pr, cell.X_WB_puller, cell.X_FG_puller)
            .map_err(|e| format!("puller: {e}"))?;
        let X_BO = cell.X_WB_puller.inverse() * plan.object.X_WO;
        let wrench_B = super::pulling::rotate_wrench(&X_BO.rotation, &pull.wrench_O);
        if !(pull.stiffness.iter().all(|k| k.is_finite() && *k > 0.0)
            && wrench_B.iter().all(|v| v.is_finite()))
        {
            return Err("pull stiffness must be finite and > 0, the pull wrench finite".into());
        }
        let give = (0..3)
            .map(|i| wrench_B[i].abs() / pull.stiffness[i])
            .fold(0.0_f64, f64::max);
        let puller = PullerLimits {
            chain: puller_chain,
            X_BW: cell.X_WB_puller.inverse(),
            q_min: joints_from(&pr.q_min, "puller q_min")?,
            q_max: joints_from(&pr.q_max, "puller q_max")?,
            qd_max: joints_from(&pr.qd_max, "puller qd_max")?,
            X_BG: X_BO * pull.X_OG,
            stiffness: pull.stiffness,
            wrench_B,
            slip_m: give + GRASP_SLIP_TOL_M,
            max_force: plan.limits.max_force_n,
        };
        Ok(Self {
            puller,
            chain,
            X_OW: plan.object.X_WO.inverse(),
            q_min: joints_from(&robot.q_min, "q_min")?,
            q_max: joints_from(&robot.q_max, "q_max")?,
            qd_max: joints_from(&robot.qd_max, "qd_max")? * scale,
            qdd_max: joints_from(&robot.qdd_max, "qdd_max")?,
            dt,
            max_force: plan.limits.max_force_n,
            bias_force: Vector3::new(b[0], b[1], b[2]),
            tool: super::force::tool_mass(&plan.calibration.force_sensor),
            R_TS: (cell.X_FT_cutter.inverse() * plan.calibration.force_sensor.X_FS).rotation,
            // The support under the block: the tip never below its slot (z = -slot depth).
            box_min: {
                let mut m = plan.limits.workspace_min_O;
                m.z = m.z.max(-plan.calibration.cell.support_slot_depth_m);
                m
            },
            range_force: plan.calibration.force_sensor.range_force_n,
            range_torque: plan.calibration.force_sensor.range_torque_nm,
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
            let from = i.q_ref.map_or(q[j], |r| r[j]);
            let implied = (cmd.q_cmd[j] - from) / self.dt;
            // How far the command leads the measured joints, as the velocity that would cover
            // it in the following window: a servo that lags by more than the window's travel at
            // the velocity limit is not following.
            let lead = (cmd.q_cmd[j] - q[j]) / (MAX_FOLLOWING_S + self.dt);
            for (what, v) in [
                ("commanded", cmd.qdot_cmd[j]),
                ("step", implied),
                ("following (command ahead of the measured joints)", lead),
            ] {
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
        // Tool point of the commanded joints, in O (a pose product: the translation counts).
        let p = (self.X_OW * self.chain.fk(&cmd.q_cmd)).translation.vector;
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
                let raw = &w.wrench_S;
                let saturated = (0..3)
                    .find(|&k| raw[k].abs() >= self.range_force)
                    .map(|k| format!("force {} = {:.2} N", ["x", "y", "z"][k], raw[k]));
                let saturated = saturated.or_else(|| {
                    (3..6)
                        .find(|&k| raw[k].abs() >= self.range_torque)
                        .map(|k| format!("torque {} = {:.3} N m", ["x", "y", "z"][k - 3], raw[k]))
                });
                if let Some(what) = saturated {
                    out.push(Violation::new(
                        SensorSaturated,
                        format!(
                            "raw reading saturated: {what} at the range ({:.1} N, {:.2} N m)",
                            self.range_force, self.range_torque
                        ),
                    ));
                }
                let R_WS = self.chain.fk(&i.cutter.q).rotation * self.R_TS;
                let weight = tool_weight_S(&self.tool, &R_WS);
                let f = Vector3::new(w.wrench_S[0], w.wrench_S[1], w.wrench_S[2])
                    - self.bias_force
                    - Vector3::new(weight[0], weight[1], weight[2]);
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
        out.sort_by_key(|v| std::cmp::Reverse(v.reaction));
        out
    }

    /// Every violated limit of the puller, most severe reaction first: its measured joints
    /// (data-sheet position and speed), its command (finite, stiffness and damping within the
    /// plan and the KRC's ranges, the added wrench never beyond the plan's f_p, the grasp the
    /// planned one), the measured hooks on the grasp (within the stiffness law's give under f_p
    /// plus [`GRASP_SLIP_TOL_M`]), and the wrench the KRC estimates on the hooks within the force
    /// limit.
    pub fn puller_violations(&self, i: &PullerCheck) -> Vec<Violation> {
        use ViolationCode::*;
        let l = &self.puller;
        let mut out = Vec::new();
        let c = i.command;
        let finite = i
            .puller
            .q
            .iter()
            .chain(i.puller.qdot.iter())
            .all(|v| v.is_finite())
            && c.X_BG.translation.vector.iter().all(|v| v.is_finite())
            && c.X_BG.rotation.coords.iter().all(|v| v.is_finite())
            && c.stiffness
                .iter()
                .chain(c.damping.iter())
                .all(|v| v.is_finite())
            && c.wrench_B.iter().all(|v| v.is_finite())
            && i.wrench_G
                .is_none_or(|w| w.wrench_S.iter().all(|v| v.is_finite()));
        if !finite {
            out.push(Violation::new(
                NonFinite,
                "not finite: puller joints, command or wrench".into(),
            ));
            return out;
        }
        for j in 0..DOF {
            let (q, qd) = (i.puller.q[j], i.puller.qdot[j]);
            let (lo, hi) = (l.q_min[j], l.q_max[j]);
            if q < lo - tol(lo) || q > hi + tol(hi) {
                out.push(Violation::new(
                    PullerJointPosition,
                    format!(
                        "puller joint {} position {q:.6} rad outside [{lo:.6}, {hi:.6}]",
                        j + 1
                    ),
                ));
            }
            let vmax = l.qd_max[j];
            if qd.abs() > vmax + tol(vmax) {
                out.push(Violation::new(
                    PullerJointVelocity,
                    format!(
                        "puller joint {} velocity {qd:.6} rad/s beyond {vmax:.6}",
                        j + 1
                    ),
                ));
            }
        }
        for k in 0..6 {
            let (lo, hi) = if k < 3 {
                KRC_CART_STIFFNESS_N_M
            } else {
                KRC_ROT_STIFFNESS_NM_RAD
            };
            let v = c.stiffness[k];
            let planned = l.stiffness[k];
            if v < lo || v > hi || (v - planned).abs() > tol(planned) {
                out.push(Violation::new(
                    PullerCommand,
                    format!(
                        "puller stiffness {k} = {v} is not the plan's {planned} within the KRC's [{lo}, {hi}]"
                    ),
                ));
            }
            let d = c.damping[k];
            if d < KRC_CART_DAMPING.0 || d > KRC_CART_DAMPING.1 {
                out.push(Violation::new(
                    PullerCommand,
                    format!(
                        "puller damping {k} = {d} outside the KRC's [{}, {}]",
                        KRC_CART_DAMPING.0, KRC_CART_DAMPING.1
                    ),
                ));
            }
        }
        let norm3 = |w: &Vector6<f64>, a: usize| Vector3::new(w[a], w[a + 1], w[a + 2]).norm();
        for (what, a) in [("force", 0), ("moment", 3)] {
            let (v, planned) = (norm3(&c.wrench_B, a), norm3(&l.wrench_B, a));
            if v > planned + tol(planned) {
                out.push(Violation::new(
                    PullerCommand,
                    format!("puller added {what} {v:.4} beyond the plan's {planned:.4}"),
                ));
            }
        }
        let dp = (c.X_BG.translation.vector - l.X_BG.translation.vector).norm();
        let dR = (c.X_BG.rotation * l.X_BG.rotation.inverse()).angle();
        if dp > GRASP_COMMAND_TOL_M || dR > GRASP_COMMAND_TOL_RAD {
            out.push(Violation::new(
                PullerGrasp,
                format!(
                    "puller commanded {:.1} mm / {:.3} rad off the planned grasp",
                    dp * 1e3,
                    dR
                ),
            ));
        }
        let X_BG_msr = self.puller_base_to_hooks(&i.puller.q);
        let slip = (X_BG_msr.translation.vector - l.X_BG.translation.vector).norm();
        if slip > l.slip_m {
            out.push(Violation::new(
                PullerGrasp,
                format!(
                    "puller hooks {:.1} mm from the grasp (at most {:.1} mm under the pull)",
                    slip * 1e3,
                    l.slip_m * 1e3
                ),
            ));
        }
        if let Some(w) = i.wrench_G {
            let f = norm3(&w.wrench_S, 0);
            if f > l.max_force {
                out.push(Violation::new(
                    PullerForce,
                    format!(
                        "force on the puller's hooks {f:.3} N beyond {:.3} N",
                        l.max_force
                    ),
                ));
            }
        }
        out.sort_by_key(|v| std::cmp::Reverse(v.reaction));
        out
    }

    /// The hooks G in the puller's base B2 at the joints q (the supervisor's own kinematics).
    fn puller_base_to_hooks(&self, q: &Joints) -> Isometry3<f64> {
        self.puller.X_BW * self.puller.chain.fk(q)
    }

    /// The puller command that only holds the planned grasp with the plan's stiffness and no
    /// added wrench: what the puller is sent once the supervisor has rejected its command.
    pub fn puller_hold_command(&self) -> PullerCommand {
        PullerCommand {
            X_BG: self.puller.X_BG,
            stiffness: self.puller.stiffness,
            damping: Vector6::repeat(KRC_CART_DAMPING.1),
            wrench_B: Vector6::zeros(),
        }
    }

    /// The check the controller and the runner call: `Ok` only when no limit is violated; else the
    /// violation with the most severe reaction.
    pub fn check(&self, input: &CheckInput) -> Result<(), Violation> {
        match self.violations(input).into_iter().next() {
            None => Ok(()),
            Some(v) => Err(v),
        }
    }

    /// The joint positions a command steps from: the previous command `q_cmd_prev` (the servo's
    /// set-point, which a lagging arm follows), each joint kept within
    /// `qd_max MAX_FOLLOWING_S` of the measured `q` (so that a stalled arm's command cannot run
    /// away from it); `q` itself before the first command or when either is not finite.
    pub fn servo_base(&self, q: &Joints, q_cmd_prev: Option<&Joints>) -> Joints {
        let finite = |v: &Joints| v.iter().all(|x| x.is_finite());
        let Some(r) = q_cmd_prev.filter(|r| finite(r) && finite(q)) else {
            return *q;
        };
        Joints::from_fn(|j, _| {
            let d = self.qd_max[j] * MAX_FOLLOWING_S;
            r[j].clamp(q[j] - d, q[j] + d)
        })
    }

    /// A command that brings the cutter to rest at the acceleration limit from `qdot_prev`
    /// (the `Hold` reaction): qdot moves toward 0 by at most qdd_max dt, q_cmd = q + qdot dt, `q`
    /// the servo's set-point ([`Supervisor::servo_base`]).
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::fixture;
    use nalgebra::{Translation3, UnitQuaternion, Vector6};
    use proptest::prelude::*;

    /// Independent forward kinematics (MDH product written out) for the truth.
    fn fk_truth(plan: &Plan, q: &Joints) -> Vector3<f64> {
        let r = &plan.calibration.cutter;
        let mut X = plan.calibration.cell.X_WB_cutter * r.X_B0;
        for (j, qj) in r.joints.iter().zip(q.iter()) {
            X =
                X * Isometry3::from_parts(
                    Translation3::identity(),
                    UnitQuaternion::from_axis_angle(&Vector3::x_axis(), j.alpha),
                ) * Isometry3::translation(j.d, 0.0, 0.0)
                    * Isometry3::from_parts(
                        Translation3::identity(),
                        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), j.theta_offset + qj),
                    )
                    * Isometry3::translation(0.0, 0.0, j.r);
        }
        let X = X * r.X_NF * plan.calibration.cell.X_FT_cutter;
        (plan.object.X_WO.inverse() * X).translation.vector
    }

    fn q_pref(plan: &Plan) -> Joints {
        Joints::from_iterator(plan.calibration.cutter.q_preferred.iter().copied())
    }

    /// The fixture with a workspace box of +-6 cm around the tool at the preferred posture.
    fn plan_with_box() -> Plan {
        let mut plan = fixture::plan();
        let p = fk_truth(&plan, &q_pref(&plan));
        plan.limits.workspace_min_O = p - Vector3::repeat(0.06);
        plan.limits.workspace_max_O = p + Vector3::repeat(0.06);
        plan
    }

    fn js(t: f64, q: Joints) -> JointState {
        JointState {
            t_s: t,
            q,
            qdot: Joints::zeros(),
        }
    }

    /// Commands step from the servo's set-point: a step of at most vmax dt from the previous
    /// command passes even when the arm lags it, a command that leads the measured joints by
    /// more than vmax (MAX_FOLLOWING_S + dt) holds, and `servo_base` never builds on a set-point
    /// further ahead than vmax MAX_FOLLOWING_S.
    #[test]
    fn commands_step_from_the_servos_set_point_and_may_not_run_away_from_the_arm() {
        let plan = plan_with_box();
        let s = Supervisor::new(&plan).expect("supervisor");
        let q = q_pref(&plan);
        let dt = plan.calibration.cell.control_period_s;
        let cut = js(1.0, q);
        let w = WrenchSample {
            t_s: 1.0,
            wrench_S: plan.calibration.force_sensor.bias,
        };
        let vmax = s.qd_max()[2];
        let v = 0.9 * vmax;
        // the arm lags its set-point by v x 10 ms: the set-point, then one step at v
        let mut set_point = q;
        set_point[2] += v * 0.010;
        let mut cmd = CutterCommand {
            q_cmd: set_point,
            qdot_cmd: Joints::zeros(),
        };
        cmd.qdot_cmd[2] = v;
        cmd.q_cmd[2] += v * dt;
        let prev = cmd.qdot_cmd;
        let check = |c: &CutterCommand, q_ref: Option<&Joints>| {
            s.check(&CheckInput {
                t_s: 1.0,
                cutter: &cut,
                puller: &cut,
                command: c,
                qdot_prev: &prev,
                q_ref,
                wrench: Some(&w),
                vision_age_s: None,
            })
            .err()
            .map(|v| (v.code, v.reaction))
        };
        assert_eq!(check(&cmd, Some(&set_point)), None);
        // judged from the measured joints, the same command's step is 11 periods of travel
        assert_eq!(
            check(&cmd, None),
            Some((ViolationCode::JointVelocity, Reaction::Hold))
        );
        // a set-point run away from the arm: the lead itself is refused
        let mut far = q;
        far[2] += 1.01 * vmax * (MAX_FOLLOWING_S + dt);
        let mut run_away = cmd;
        run_away.q_cmd = far;
        let mut far_ref = far;
        far_ref[2] -= v * dt;
        assert_eq!(
            check(&run_away, Some(&far_ref)),
            Some((ViolationCode::JointVelocity, Reaction::Hold))
        );
        // and the base the controller steps from is kept within vmax MAX_FOLLOWING_S of the arm
        let base = s.servo_base(&q, Some(&far));
        assert!((base[2] - (q[2] + vmax * MAX_FOLLOWING_S)).abs() < 1e-12);
        assert_eq!(s.servo_base(&q, Some(&set_point)), set_point);
        assert_eq!(s.servo_base(&q, None), q);
        let mut nan = set_point;
        nan[0] = f64::NAN;
        assert_eq!(s.servo_base(&q, Some(&nan)), q);
    }

    #[test]
    fn each_limit_has_its_code_and_reaction() {
        let plan = plan_with_box();
        let s = Supervisor::new(&plan).expect("supervisor");
        let q = q_pref(&plan);
        let dt = plan.calibration.cell.control_period_s;
        let cut = js(1.0, q);
        let bias = plan.calibration.force_sensor.bias;
        let w = WrenchSample {
            t_s: 1.0,
            wrench_S: bias,
        };
        let still = CutterCommand {
            q_cmd: q,
            qdot_cmd: Joints::zeros(),
        };
        let zero = Joints::zeros();
        let base = CheckInput {
            t_s: 1.0,
            cutter: &cut,
            puller: &cut,
            command: &still,
            qdot_prev: &zero,
            q_ref: None,
            wrench: Some(&w),
            vision_age_s: Some(0.1),
        };
        assert_eq!(s.check(&base), Ok(()));
        let code = |i: &CheckInput| s.check(i).err().map(|v| (v.code, v.reaction));
        // velocity: joint 3 at 1.01 x the scaled limit, reached from the same previous speed
        let vmax = s.qd_max()[2];
        let mut fast = still;
        fast.qdot_cmd[2] = 1.01 * vmax;
        fast.q_cmd[2] += 1.01 * vmax * dt;
        let prev = fast.qdot_cmd;
        assert_eq!(
            code(&CheckInput {
                command: &fast,
                qdot_prev: &prev,
                ..base
            }),
            Some((ViolationCode::JointVelocity, Reaction::Hold))
        );
        // acceleration: a jump of 1.01 qdd_max dt
        let mut jump = still;
        jump.qdot_cmd[0] = 1.01 * s.qdd_max()[0] * dt;
        jump.q_cmd[0] += jump.qdot_cmd[0] * dt;
        assert_eq!(
            code(&CheckInput {
                command: &jump,
                ..base
            }),
            Some((ViolationCode::JointAcceleration, Reaction::Hold))
        );
        // position beyond the data-sheet range
        let mut far = still;
        far.q_cmd[1] = plan.calibration.cutter.q_max[1] + 1e-6;
        assert_eq!(
            code(&CheckInput {
                command: &far,
                ..base
            })
            .map(|c| c.1),
            Some(Reaction::Stop)
        );
        // force: bias + 41 N along z (limit 40 N)
        let big = WrenchSample {
            t_s: 1.0,
            wrench_S: bias + Vector6::new(0.0, 0.0, 41.0, 0.0, 0.0, 0.0),
        };
        assert_eq!(
            code(&CheckInput {
                wrench: Some(&big),
                ..base
            }),
            Some((ViolationCode::ForceLimit, Reaction::Retract))
        );
        let ok = WrenchSample {
            t_s: 1.0,
            wrench_S: bias + Vector6::new(0.0, 0.0, 39.0, 5.0, 5.0, 5.0),
        };
        assert_eq!(
            s.check(&CheckInput {
                wrench: Some(&ok),
                ..base
            }),
            Ok(())
        );
        // staleness
        let old = WrenchSample { t_s: 0.98, ..w };
        assert_eq!(
            code(&CheckInput {
                wrench: Some(&old),
                ..base
            }),
            Some((ViolationCode::StaleWrench, Reaction::Retract))
        );
        assert_eq!(
            code(&CheckInput {
                wrench: None,
                ..base
            }),
            Some((ViolationCode::MissingWrench, Reaction::Retract))
        );
        let old_j = js(0.9, q);
        assert_eq!(
            code(&CheckInput {
                puller: &old_j,
                ..base
            }),
            Some((ViolationCode::StaleJoints, Reaction::Stop))
        );
        assert_eq!(
            code(&CheckInput {
                vision_age_s: Some(0.6),
                ..base
            }),
            Some((ViolationCode::StaleVision, Reaction::Retract))
        );
        // a raw reading at the sensor's range (65 N on z) is saturated, whatever the bias
        let mut sat = w;
        sat.wrench_S[2] = -65.0;
        let v = s.violations(&CheckInput {
            wrench: Some(&sat),
            ..base
        });
        assert!(
            v.iter().any(
                |v| v.code == ViolationCode::SensorSaturated && v.reaction == Reaction::Retract
            ),
            "{v:?}"
        );
        let mut sat_t = w;
        sat_t.wrench_S[4] = plan.calibration.force_sensor.range_torque_nm;
        assert_eq!(
            code(&CheckInput {
                wrench: Some(&sat_t),
                ..base
            }),
            Some((ViolationCode::SensorSaturated, Reaction::Retract))
        );
        // NaN anywhere
        let mut nan = still;
        nan.qdot_cmd[6] = f64::NAN;
        assert_eq!(
            code(&CheckInput {
                command: &nan,
                ..base
            }),
            Some((ViolationCode::NonFinite, Reaction::Stop))
        );
        // workspace: a posture whose tool point is outside the +-6 cm box
        let mut q_out = q;
        q_out[0] += 0.4;
        let out_cmd = CutterCommand {
            q_cmd: q_out,
            qdot_cmd: Joints::zeros(),
        };
        let cut_out = js(1.0, q_out);
        assert!((fk_truth(&plan, &q_out) - fk_truth(&plan, &q)).norm() > 0.1);
        assert_eq!(
            code(&CheckInput {
                command: &out_cmd,
                cutter: &cut_out,
                ..base
            }),
            Some((ViolationCode::Workspace, Reaction::Hold))
        );
        // several at once: the most severe reaction wins
        assert_eq!(
            code(&CheckInput {
                command: &far,
                wrench: Some(&big),
                ..base
            })
            .map(|c| c.1),
            Some(Reaction::Stop)
        );
    }

    #[test]
    fn each_puller_limit_has_its_code_and_reaction() {
        let plan = plan_with_box();
        let s = Supervisor::new(&plan).expect("supervisor");
        let q_p = fixture::puller_q(&plan);
        let still = js(1.0, q_p);
        let cmd = crate::control::pulling::puller_command(
            &plan.pull,
            &plan.calibration.cell,
            &plan.object.X_WO,
            1.0,
        );
        // the KRC's estimate on the hooks: the reaction to the full pull (5 N)
        let w = WrenchSample {
            t_s: 1.0,
            wrench_S: Vector6::new(0.0, 5.0, 0.0, 0.0, 0.0, 0.0),
        };
        let base = PullerCheck {
            puller: &still,
            command: &cmd,
            wrench_G: Some(&w),
        };
        assert_eq!(s.puller_violations(&base), vec![]);
        let code = |i: &PullerCheck| s.puller_violations(i).first().map(|v| (v.code, v.reaction));
        // measured joints beyond the data sheet: emergency
        let mut q_far = q_p;
        q_far[3] = plan.calibration.puller.q_max[3] + 1e-6;
        let far = js(1.0, q_far);
        assert_eq!(
            code(&PullerCheck {
                puller: &far,
                ..base
            })
            .map(|c| c.0),
            Some(ViolationCode::PullerJointPosition)
        );
        assert_eq!(
            code(&PullerCheck {
                puller: &far,
                ..base
            })
            .map(|c| c.1),
            Some(Reaction::Stop)
        );
        // a joint faster than its data-sheet speed (not scaled: the puller is not planned)
        let mut fast = still;
        fast.qdot[1] = plan.calibration.puller.qd_max[1] * 1.01;
        assert_eq!(
            code(&PullerCheck {
                puller: &fast,
                ..base
            }),
            Some((ViolationCode::PullerJointVelocity, Reaction::Withdraw))
        );
        // a pull beyond the plan's f_p (5 N): 5.01 N
        let mut strong = cmd;
        strong.wrench_B *= 1.002;
        assert_eq!(
            code(&PullerCheck {
                command: &strong,
                ..base
            }),
            Some((ViolationCode::PullerCommand, Reaction::Withdraw))
        );
        // the ramp (less than f_p) is allowed
        let mut ramp = cmd;
        ramp.wrench_B *= 0.3;
        assert_eq!(
            s.puller_violations(&PullerCheck {
                command: &ramp,
                ..base
            }),
            vec![]
        );
        // stiffness not the plan's, damping outside the KRC's range
        let mut soft = cmd;
        soft.stiffness[1] = 799.0;
        assert_eq!(
            code(&PullerCheck {
                command: &soft,
                ..base
            })
            .map(|c| c.0),
            Some(ViolationCode::PullerCommand)
        );
        let mut undamped = cmd;
        undamped.damping[4] = 0.05;
        assert_eq!(
            code(&PullerCheck {
                command: &undamped,
                ..base
            })
            .map(|c| c.0),
            Some(ViolationCode::PullerCommand)
        );
        // a commanded grasp 1.5 mm off the plan's
        let mut off = cmd;
        off.X_BG.translation.vector.z += 1.5e-3;
        assert_eq!(
            code(&PullerCheck {
                command: &off,
                ..base
            }),
            Some((ViolationCode::PullerGrasp, Reaction::Withdraw))
        );
        // the measured hooks far from the grasp: beyond the give 5 N / 800 N/m + 10 mm
        let mut q_slip = q_p;
        q_slip[0] += 0.05;
        let slip = js(1.0, q_slip);
        let moved = (s.puller_base_to_hooks(&q_slip).translation.vector
            - s.puller_base_to_hooks(&q_p).translation.vector)
            .norm();
        assert!(moved > 5.0 / 800.0 + 0.01, "{moved}");
        assert_eq!(
            code(&PullerCheck {
                puller: &slip,
                ..base
            }),
            Some((ViolationCode::PullerGrasp, Reaction::Withdraw))
        );
        let mut q_give = q_p;
        q_give[0] += 0.005;
        let give = js(1.0, q_give);
        assert_eq!(
            s.puller_violations(&PullerCheck {
                puller: &give,
                ..base
            }),
            vec![]
        );
        // the KRC estimates 41 N on the hooks (limit 40 N)
        let big = WrenchSample {
            t_s: 1.0,
            wrench_S: Vector6::new(0.0, 41.0, 0.0, 0.0, 0.0, 0.0),
        };
        assert_eq!(
            code(&PullerCheck {
                wrench_G: Some(&big),
                ..base
            }),
            Some((ViolationCode::PullerForce, Reaction::Withdraw))
        );
        // the hold command passes every check
        let hold = s.puller_hold_command();
        assert_eq!(
            s.puller_violations(&PullerCheck {
                command: &hold,
                ..base
            }),
            vec![]
        );
        assert_eq!(hold.wrench_B, Vector6::zeros());
    }

    #[test]
    fn a_reading_stuck_at_one_value_is_caught_after_the_stuck_time() {
        let mut watch = RawWrenchWatch::new(0.05);
        let w = |t: f64, f: f64| WrenchSample {
            t_s: t,
            wrench_S: Vector6::new(f, 0.1, 0.2, 0.0, 0.0, 0.0),
        };
        // a live reading: every sample differs
        for k in 0..200 {
            let t = k as f64 * 1e-3;
            assert_eq!(watch.update(Some(&w(t, (k as f64 * 0.7).sin()))), None);
        }
        // from 0.2 s on the reading repeats: caught once it has repeated for more than 50 ms
        let mut caught = None;
        for k in 200..400 {
            let t = k as f64 * 1e-3;
            if let Some(v) = watch.update(Some(&w(t, 0.5))) {
                assert_eq!(v.code, ViolationCode::StuckWrench);
                assert_eq!(v.reaction, Reaction::Retract);
                caught.get_or_insert(t);
            }
        }
        let t = caught.expect("caught");
        assert!(
            t > 0.2 + STUCK_READING_S && t <= 0.2 + STUCK_READING_S + 1.5e-3,
            "{t}"
        );
        // it moves again: cleared
        assert_eq!(watch.update(Some(&w(0.5, 0.51))), None);
        // the same sample handed twice (no new time stamp) is not a repeat
        let mut watch = RawWrenchWatch::new(0.05);
        for _ in 0..100 {
            assert_eq!(watch.update(Some(&w(1.0, 0.5))), None);
        }
        // a noiseless (simulated) sensor may repeat
        let mut quiet = RawWrenchWatch::new(0.0);
        for k in 0..200 {
            assert_eq!(quiet.update(Some(&w(k as f64 * 1e-3, 0.5))), None);
        }
    }

    #[test]
    fn the_tip_never_goes_below_the_support_slot() {
        let mut plan = plan_with_box();
        let q = q_pref(&plan);
        let p = fk_truth(&plan, &q);
        // a box reaching 10 mm below the tool, a support slot of 3 mm below the tool
        plan.limits.workspace_min_O.z = p.z - 0.01;
        plan.object.X_WO.translation.vector.z += p.z - 0.003;
        plan.calibration.cell.support_slot_depth_m = 0.003 - 0.002;
        // in O the tool is now 3 mm above O's z = 0... shifted: recompute
        let z_O = fk_truth(&plan, &q).z;
        assert!((z_O - 0.003).abs() < 1e-9, "{z_O}");
        plan.limits.workspace_min_O.z = -0.01;
        let s = Supervisor::new(&plan).expect("supervisor");
        let cut = js(1.0, q);
        let w = WrenchSample {
            t_s: 1.0,
            wrench_S: plan.calibration.force_sensor.bias,
        };
        let zero = Joints::zeros();
        let at = |q_cmd: Joints| {
            let cmd = CutterCommand {
                q_cmd,
                qdot_cmd: Joints::zeros(),
            };
            s.violations(&CheckInput {
                t_s: 1.0,
                cutter: &cut,
                puller: &cut,
                command: &cmd,
                qdot_prev: &zero,
                q_ref: None,
                wrench: Some(&w),
                vision_age_s: None,
            })
            .iter()
            .any(|v| v.code == ViolationCode::Workspace)
        };
        assert!(!at(q), "3 mm above O: within the 1 mm slot");
        // move the tool down by joint 4 until it is 2 mm below O (1 mm below the slot)
        let mut q_down = q;
        let mut k = 0;
        while fk_truth(&plan, &q_down).z > -0.002 && k < 10_000 {
            q_down[3] -= 1e-5;
            k += 1;
        }
        let z = fk_truth(&plan, &q_down).z;
        assert!(z <= -0.002 && z > -0.0021, "{z}");
        assert!(
            at(q_down),
            "z = {z}: below the support's slot (the box alone allows -10 mm)"
        );
    }

    #[test]
    fn nan_limits_are_rejected_at_construction() {
        let mut plan = plan_with_box();
        plan.limits.max_force_n = f64::NAN;
        assert!(Supervisor::new(&plan).is_err());
        let mut plan = plan_with_box();
        plan.limits.workspace_max_O.x = plan.limits.workspace_min_O.x;
        assert!(Supervisor::new(&plan).is_err());
        let mut plan = plan_with_box();
        plan.vision.max_age_s = -1.0;
        assert!(Supervisor::new(&plan).is_err());
    }

    #[test]
    fn hold_command_decelerates_within_the_limits() {
        let plan = plan_with_box();
        let s = Supervisor::new(&plan).expect("supervisor");
        let q = q_pref(&plan);
        let dt = plan.calibration.cell.control_period_s;
        let prev = Joints::from_iterator((0..7).map(|j| if j % 2 == 0 { 0.3 } else { -0.0001 }));
        let c = s.hold_command(&q, &prev);
        for j in 0..7 {
            let a = s.qdd_max()[j] * dt;
            let expect = if prev[j] > 0.0 {
                (prev[j] - a).max(0.0)
            } else {
                (prev[j] + a).min(0.0)
            };
            assert!((c.qdot_cmd[j] - expect).abs() < 1e-15);
            assert!((c.q_cmd[j] - (q[j] + expect * dt)).abs() < 1e-15);
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(600))]
        /// The supervisor never passes a command that violates a limit computed independently, and
        /// never rejects one that respects them all. Half the cases respect every limit; the others
        /// break one chosen limit by a random amount (and random values may break others).
        #[test]
        fn never_lets_a_violating_command_through(
            dq in proptest::collection::vec(-0.02f64..0.02, 7),
            step in proptest::collection::vec(-0.99f64..0.99, 7),
            prev in proptest::collection::vec(-0.99f64..0.99, 7),
            f in proptest::collection::vec(-20.0f64..20.0, 3),
            ages in proptest::collection::vec(0.0f64..0.0099, 3),
            breach in 0usize..16,
            joint in 0usize..7,
            amount in 1.0001f64..3.0,
        ) {
            let plan = plan_with_box();
            let s = Supervisor::new(&plan).expect("supervisor");
            let dt = plan.calibration.cell.control_period_s;
            let r = &plan.calibration.cutter;
            let lim = &plan.limits;
            let mut q = q_pref(&plan) + Joints::from_iterator(dq.iter().copied());
            let vmax = Joints::from_iterator(r.qd_max.iter().map(|v| v * lim.velocity_scale));
            let amax = Joints::from_iterator(r.qdd_max.iter().copied());
            let mut step = Joints::from_iterator(step.iter().copied());
            let mut prev = Joints::from_iterator(prev.iter().copied());
            let mut f = Vector3::new(f[0], f[1], f[2]);
            let (mut wrench_age, mut joint_age, mut vision_age) = (ages[0], ages[1], ages[2] * 50.0);
            let mut implied_breach = false;
            match breach {
                8 => step[joint] = amount.min(1.5) * if step[joint] < 0.0 { -1.0 } else { 1.0 },
                9 => prev[joint] = amount * if prev[joint] < 0.0 { -1.0 } else { 1.0 },
                10 => implied_breach = true,
                11 => f *= lim.max_force_n * amount / f.norm().max(1e-9),
                12 => wrench_age = lim.max_sensor_age_s * amount,
                13 => joint_age = lim.max_sensor_age_s * amount,
                14 => vision_age = plan.vision.max_age_s * amount,
                15 => q[joint] += 0.1 * amount,
                _ => {}
            }
            let qdot = vmax.component_mul(&step);
            let qdot_prev = qdot - amax.component_mul(&prev) * dt;
            let mut q_cmd = q + qdot * dt;
            if implied_breach {
                // the position step implies a speed beyond the limit, whatever qdot_cmd says
                let sign = if step[joint] < 0.0 { -1.0 } else { 1.0 };
                q_cmd[joint] = q[joint] + sign * vmax[joint] * amount * dt;
            }
            let cmd = CutterCommand { q_cmd, qdot_cmd: qdot };
            let t = 2.0;
            let cut = js(t - joint_age, q);
            let bias = plan.calibration.force_sensor.bias;
            let w = WrenchSample { t_s: t - wrench_age, wrench_S: bias + Vector6::new(f.x, f.y, f.z, 0.3, -0.2, 0.1) };
            let i = CheckInput { t_s: t, cutter: &cut, puller: &cut, command: &cmd, qdot_prev: &qdot_prev, q_ref: None, wrench: Some(&w), vision_age_s: Some(vision_age) };
            let p = fk_truth(&plan, &q_cmd);
            let within = (0..7).all(|j| {
                let implied = (q_cmd[j] - q[j]) / dt;
                q_cmd[j] >= r.q_min[j] && q_cmd[j] <= r.q_max[j]
                    && qdot[j].abs() <= vmax[j] * (1.0 + 1e-9)
                    && implied.abs() <= vmax[j] * (1.0 + 1e-9)
                    && (qdot[j] - qdot_prev[j]).abs() <= amax[j] * dt * (1.0 + 1e-9)
            }) && (0..3).all(|k| p[k] >= lim.workspace_min_O[k] && p[k] <= lim.workspace_max_O[k])
                && f.norm() <= lim.max_force_n
                && wrench_age <= lim.max_sensor_age_s && joint_age <= lim.max_sensor_age_s
                && vision_age <= plan.vision.max_age_s;
            if breach < 8 {
                prop_assert!(within, "the generator must give a valid case here");
            } else if breach != 15 {
                prop_assert!(!within, "breach {} did not break a limit", breach);
            }
            let verdict = s.check(&i);
            prop_assert_eq!(verdict.is_ok(), within, "breach {} verdict {:?}", breach, verdict);
        }
    }
}
