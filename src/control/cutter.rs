//! The cutter's controller (paper Fig. 3): trajectory generator + force correction + vision
//! correction -> Cartesian law -> bounded QP (J_O^+ of Section IV) -> joint position command, then
//! the independent supervisor; plus the puller's impedance command (eqs. 7-8).
//!
//! One [`CutterController::tick`] per control period dt (plan's cell period), one named step per
//! block of Fig. 3:
//! 1. `measure`, kinematics: X_OT = X_OW X_WT(q), J_O = blkdiag(R_OW, R_OW)
//!    J_W(q) (eq. 1);
//! 2. `force_term`: debias, the tool's weight removed, wrench to T, low-pass, the tare before each
//!    passage, zdot_T = min(0, k_z f_x) (eq. 16);
//! 3. `vision_term` (from the approach on, on a new image): eqs. 17-19 with the camera at
//!    X_OW X_WF(q) X_FC, q the measured joints closest to the exposure time (last 512 ticks
//!    kept); the deviation is held when too few dots are seen, and integrated into the path
//!    offset;
//! 4. `passage_term`, the passage machine: desired pose X_OT^d (eqs. 9-15, slicing lift along
//!    z_T) and V_ff, on a clock that follows the achieved progress;
//! 5. `cartesian_term`, Fig. 3's law: V* = V_ff + K dX(X_OT, X*), X* = vision offset applied to
//!    X_OT^d;
//! 6. `qp_term` (`qp::VelocityQp`, hard joint bounds): qdot, q_cmd = q_ref + qdot dt from the
//!    servo's set-point q_ref, the last command (`Supervisor::servo_base`) (FRI joint position
//!    mode);
//! 7. `supervise`: every limit re-checked; the reaction (hold / retract / withdraw / stop)
//!    replaces the command when needed, and the replacement is checked again.
#![allow(non_snake_case)]

use nalgebra::{Isometry3, SMatrix, Vector3, Vector6};

/// J_O of the cutter (eq. 1).
type Jac = SMatrix<f64, 6, DOF>;

use super::force::{ForceController, TareStatus};
use super::law::{cartesian_law, VisionOffset};
use super::opening::OpeningEstimate;
use super::passage::{Event, EventKind, Finish, FinishKind, PassageMachine, Phase, Setpoint};
use super::pulling::puller_command;
use super::supervisor::{
    CheckInput, PullerCheck, RawWrenchWatch, Reaction, Supervisor, Violation, ViolationCode,
};
use super::vision::{VisionCorrection, VisionGeometry};
use super::{ControlError, ControlTerms, QpTerms, SafetyEvent, TickInput, TickOutput, VisionTerms};
use crate::cell::{CutterCommand, Joints, PullerCommand};
use crate::kinematics::{jacobian_in, Chain};
use crate::plan::model::{CellCalibration, Plan, PullSpec, TrackingSpec, DOF};
use crate::qp::{Bound, JointLimits, QpInput, QpSettings, VelocityQp};
use crate::trajectory::Curve;

/// Joint history kept to place the camera at an image's exposure time (ticks).
pub const JOINT_HISTORY: usize = 512;

/// Time over which the pulling wrench f_p is ramped in from the start (s).
pub const PULL_RAMP_S: f64 = 1.0;
/// How long the supervisor may hold (after a hold reaction, or after a retract has taken the blade
/// out) while the fault persists before it stops the run (s). A fault that makes two passages in
/// a row retract stops the run as well.
pub const HOLD_ESCALATION_S: f64 = 2.0;

/// Weight of each new foot measurement in the smoothed blade offset (a first-order filter over
/// the frames that see the foot: about 3 frames, 0.1 s at 30 Hz; the offset it measures is the
/// cell's mounting error, constant over a run).
pub const FOOT_SMOOTHING: f64 = 0.3;

#[derive(Debug, Clone, Default)]
struct VisionState {
    last: Option<VisionCorrection>,
    /// The blade's seen-minus-kinematic lateral offset (m, along y_T), smoothed over the frames
    /// that saw the foot, and how many candidates the last of them kept; held while the foot is
    /// not seen.
    foot: Option<(f64, usize)>,
    /// Exposure time of the last fresh correction.
    t_valid: Option<f64>,
    lost: bool,
}

/// The output of a tick after the run's end: the arm held at rest, the finish reported.
fn finished_output(
    cmd: CutterCommand,
    puller: PullerCommand,
    terms: ControlTerms,
    events: Vec<Event>,
    f: Finish,
) -> TickOutput {
    TickOutput {
        cutter: cmd,
        puller,
        terms,
        events,
        safety: None,
        finished: Some(f),
    }
}

/// How the passage machine ended a tick early (step 4).
enum PassageEnd {
    /// The withdraw ran out of time: an emergency.
    Stop(Violation),
    /// The machine finished (in the phase given).
    Finished(Finish, Phase),
}

/// What the supervisor (step 7) judges: the tick's input, where the tool is, the nominal
/// command and the faults the earlier steps found.
struct Supervised<'a> {
    input: &'a TickInput,
    phase: Phase,
    X_OT: Isometry3<f64>,
    X_OT_planned: Isometry3<f64>,
    nominal: CutterCommand,
    qp_violation: Option<Violation>,
    tare_fault: Option<Violation>,
}

/// Which of the paper's controllers are on (`softcut dry-run --no-force/--no-vision/--no-pull`).
/// Switching one off removes its term from the loop; the supervisor's limits stay in force.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ControllerOptions {
    /// The force controller's slicing velocity (eq. 16).
    pub force: bool,
    /// The vision correction (eqs. 17-19) and the supervisor's stale-vision check.
    pub vision: bool,
    /// The pulling wrench f_p (eqs. 7-8); the puller still holds its grasp.
    pub pull: bool,
}

impl Default for ControllerOptions {
    fn default() -> Self {
        ControllerOptions {
            force: true,
            vision: true,
            pull: true,
        }
    }
}

/// The controller of both arms for one plan.
pub struct CutterController {
    options: ControllerOptions,
    dt: f64,
    chain: Chain<DOF>,
    qp: VelocityQp,
    q_preferred: Joints,
    X_OW: Isometry3<f64>,
    X_WO: Isometry3<f64>,
    X_FC: Isometry3<f64>,
    force: ForceController,
    /// The calibration's bias (the tare is checked against it).
    bias_calibrated_S: Vector6<f64>,
    /// The tare failed (reported once; the run withdraws).
    tare_failed: bool,
    vision: VisionGeometry,
    vision_state: VisionState,
    /// The cut's opening at the dots, from the depth the passages reached (step 3's model).
    opening: OpeningEstimate,
    k_p_vision: f64,
    k_r_vision: f64,
    offset: VisionOffset,
    tracking: TrackingSpec,
    pull: PullSpec,
    cell: CellCalibration,
    machine: PassageMachine,
    supervisor: Supervisor,
    qdot_prev: Joints,
    /// The QP's speed scale of the last command (1 far from singularities, 0 at one): the share
    /// of the period by which the passage clock advances, so that the set-point follows the
    /// progress the scaled command achieved instead of running away from the tool.
    progress_rate: f64,
    /// Recent measured cutter joints (time, q), oldest first.
    history: std::collections::VecDeque<(f64, Joints)>,
    /// The previous command's velocity as it was before the current tick (runner re-check).
    qdot_before_tick: Joints,
    /// The servo's set-point this tick's command steps from ([`Supervisor::servo_base`]):
    /// q_cmd = base + qdot dt, so that an arm that lags its commands still moves at qdot.
    base: Joints,
    last_cmd: Option<CutterCommand>,
    started: Option<f64>,
    holding: bool,
    /// Since when the supervisor has been holding without a break (s).
    hold_since: Option<f64>,
    /// The fault that last made a passage retract, and that passage.
    last_retract: Option<(ViolationCode, usize)>,
    t_cut_start: Option<f64>,
    stopped: Option<Finish>,
    /// The faults already recorded during the current retract or withdraw (which goes on
    /// regardless).
    noted_in_retract: Vec<ViolationCode>,
    /// The supervisor rejected the puller's command: from then on it only holds the grasp.
    puller_released: bool,
    /// The supervisor's watch on the raw force/torque reading (stuck at one value).
    raw_wrench: RawWrenchWatch,
    /// The reaction reported on the previous tick (a reaction that goes on is reported once).
    last_reported: Option<(ViolationCode, Reaction)>,
    /// Since when, and why, the run is being withdrawn (blade out, then the end).
    withdrawing: Option<(f64, String)>,
    /// Longest a withdraw may take before it becomes an emergency stop (s): the lift from the
    /// deepest cut to the approach height at the travel speed, twice over, plus two escalation
    /// periods.
    withdraw_budget_s: f64,
}

/// Name of an active QP bound as recorded ("velocity_upper", ...).
fn bound_name(b: Bound) -> String {
    match b {
        Bound::VelocityLower => "velocity_lower",
        Bound::VelocityUpper => "velocity_upper",
        Bound::PositionLower => "position_lower",
        Bound::PositionUpper => "position_upper",
        Bound::AccelerationLower => "acceleration_lower",
        Bound::AccelerationUpper => "acceleration_upper",
    }
    .to_string()
}

/// See `CutterController::withdraw_budget_s`.
fn withdraw_budget_s(plan: &Plan) -> f64 {
    let lift = plan.object.size.z + plan.passages.approach_height_m;
    let v = plan.passages.travel_speed_m_s;
    let travel = if v.is_finite() && v > 0.0 {
        lift / v
    } else {
        0.0
    };
    2.0 * travel + 2.0 * HOLD_ESCALATION_S + 1.0
}

fn finite_joints(j: &Joints) -> bool {
    j.iter().all(|v| v.is_finite())
}

fn arr3(v: &Vector3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}

impl CutterController {
    /// Build everything the loop needs from a validated plan: the cutter's chain (X_WB_cutter,
    /// X_FT_cutter), the QP, filters, the passage machine, the supervisor.
    pub fn new(plan: &Plan) -> Result<Self, ControlError> {
        let cell = &plan.calibration.cell;
        let robot = &plan.calibration.cutter;
        let dt = cell.control_period_s;
        if !(dt.is_finite() && dt > 0.0) {
            return Err(ControlError::Plan(format!(
                "control period {dt} s must be > 0"
            )));
        }
        let chain = Chain::<DOF>::new(robot, cell.X_WB_cutter, cell.X_FT_cutter)
            .map_err(|e| ControlError::Kinematics(e.to_string()))?;
        let limits = JointLimits::from_model(robot, &plan.limits)
            .map_err(|e| ControlError::Qp(e.to_string()))?;
        let qp = VelocityQp::new(limits, QpSettings::default())
            .map_err(|e| ControlError::Qp(e.to_string()))?;
        if robot.q_preferred.len() != DOF {
            return Err(ControlError::Plan("q_preferred must have 7 entries".into()));
        }
        let q_preferred = Joints::from_iterator(robot.q_preferred.iter().copied());
        let curve = Curve::new(&plan.curve)?;
        let machine = PassageMachine::new(plan, curve)?;
        let supervisor = Supervisor::new(plan).map_err(ControlError::Supervisor)?;
        for (what, v) in [
            ("tracking.k_position", plan.tracking.k_position),
            ("tracking.k_orientation", plan.tracking.k_orientation),
            ("vision.k_p", plan.vision.k_p),
            ("vision.k_r", plan.vision.k_r),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(ControlError::Plan(format!(
                    "{what} = {v} must be finite and >= 0"
                )));
            }
        }
        Ok(Self {
            options: ControllerOptions::default(),
            dt,
            chain,
            qp,
            q_preferred,
            X_OW: plan.object.X_WO.inverse(),
            X_WO: plan.object.X_WO,
            X_FC: plan.calibration.camera.X_FC,
            force: ForceController::new(
                &plan.force,
                &plan.calibration.force_sensor,
                &cell.X_FT_cutter,
                dt,
            ),
            bias_calibrated_S: plan.calibration.force_sensor.bias,
            tare_failed: false,
            vision: VisionGeometry::new(plan),
            vision_state: VisionState::default(),
            opening: OpeningEstimate::new(plan, machine.curve().length()),
            k_p_vision: plan.vision.k_p,
            k_r_vision: plan.vision.k_r,
            offset: VisionOffset::default(),
            tracking: plan.tracking.clone(),
            pull: plan.pull.clone(),
            cell: cell.clone(),
            machine,
            supervisor,
            qdot_prev: Joints::zeros(),
            progress_rate: 1.0,
            history: std::collections::VecDeque::with_capacity(JOINT_HISTORY),
            qdot_before_tick: Joints::zeros(),
            base: Joints::zeros(),
            last_cmd: None,
            started: None,
            holding: false,
            hold_since: None,
            last_retract: None,
            t_cut_start: None,
            stopped: None,
            noted_in_retract: Vec::new(),
            puller_released: false,
            raw_wrench: RawWrenchWatch::new(plan.calibration.force_sensor.noise_n),
            last_reported: None,
            withdrawing: None,
            withdraw_budget_s: withdraw_budget_s(plan),
        })
    }

    /// Switch the paper's controllers on or off (all on by default).
    pub fn with_options(mut self, options: ControllerOptions) -> Self {
        self.options = options;
        self
    }

    /// Which controllers are on.
    pub fn options(&self) -> ControllerOptions {
        self.options
    }

    /// The supervisor, for the runner's independent re-check of the final command.
    pub fn supervisor(&self) -> &Supervisor {
        &self.supervisor
    }

    /// The cutting curve.
    pub fn curve(&self) -> &Curve {
        self.machine.curve()
    }

    /// Tool pose in O at q.
    pub fn tool_in_object(&self, q: &Joints) -> Isometry3<f64> {
        self.X_OW * self.chain.fk(q)
    }

    /// The calibrated hand-eye, the camera C in the flange F: `X_FC`.
    pub fn hand_eye(&self) -> Isometry3<f64> {
        self.X_FC
    }

    /// Begin (or restart) the plan from the measured joints `q0` at time `t_s`: the approach starts
    /// from the tool pose there. Called by the first tick when the caller did not.
    pub fn start(&mut self, t_s: f64, q0: &Joints) -> Vec<Event> {
        self.started = Some(t_s);
        self.qdot_prev = Joints::zeros();
        self.progress_rate = 1.0;
        self.holding = false;
        self.hold_since = None;
        self.last_retract = None;
        self.stopped = None;
        self.withdrawing = None;
        self.puller_released = false;
        self.noted_in_retract.clear();
        self.last_reported = None;
        self.offset = VisionOffset::default();
        self.vision_state = VisionState::default();
        self.tare_failed = false;
        self.history.clear();
        let X_OT0 = self.tool_in_object(q0);
        self.machine.start(t_s, &X_OT0)
    }

    /// The velocity of the last command that left [`CutterController::tick`].
    pub fn qdot_prev(&self) -> &Joints {
        &self.qdot_prev
    }

    /// End the run from outside the controller (the operator's stop, a recording that cannot be
    /// written, the run's time cap): the next ticks lift the blade out of the material, then the
    /// run finishes ([`FinishKind::Withdrawn`]). Idempotent: the first reason is kept.
    pub fn request_withdraw(&mut self, t_s: f64, reason: &str) {
        if self.withdrawing.is_none() && self.stopped.is_none() && self.machine.finish().is_none() {
            self.withdrawing = Some((t_s, reason.to_string()));
        }
    }

    /// A withdraw is under way.
    pub fn is_withdrawing(&self) -> bool {
        self.withdrawing.is_some()
    }

    /// The runner's independent re-check of the command of the last tick, just before it leaves:
    /// every command limit (finite, joint position, velocity, acceleration, workspace) with the
    /// supervisor's own kinematics. Sensor-state faults were already reacted to by the tick.
    /// A `Stop` output is not meant to be sent (the runner calls `Cell::stop`).
    pub fn recheck(&self, input: &TickInput, out: &TickOutput) -> Result<(), Violation> {
        let ci = CheckInput {
            t_s: input.t_s,
            cutter: &input.cutter,
            puller: &input.puller,
            command: &out.cutter,
            qdot_prev: &self.qdot_before_tick,
            q_ref: Some(&self.base),
            wrench: input.wrench.as_ref(),
            vision_age_s: None,
        };
        let puller = PullerCheck {
            puller: &input.puller,
            command: &out.puller,
            wrench_G: None,
        };
        match self
            .supervisor
            .violations(&ci)
            .into_iter()
            .find(|v| v.code.is_command_limit())
            .or_else(|| {
                self.supervisor
                    .puller_violations(&puller)
                    .into_iter()
                    .find(|v| {
                        v.code.is_puller_command_limit() || v.code == ViolationCode::NonFinite
                    })
            }) {
            None => Ok(()),
            Some(v) => Err(v),
        }
    }

    fn puller(&self, t_s: f64) -> PullerCommand {
        if self.puller_released {
            return self.supervisor.puller_hold_command();
        }
        let scale = match (self.options.pull, self.started) {
            (true, Some(t0)) => (t_s - t0) / PULL_RAMP_S,
            _ => 0.0,
        };
        puller_command(&self.pull, &self.cell, &self.X_WO, scale)
    }

    /// One control period. Pure: the same inputs in the same order give the same outputs.
    /// One named step per block of Fig. 3: `measure` (eq. 1), `force_term` (eq. 16),
    /// `vision_term` (eqs. 17-19), `passage_term` (Section V, the trajectory of eqs. 9-15),
    /// `cartesian_term` (Fig. 3's law), `qp_term` (Section IV's bounded J_O^+) and `supervise`.
    pub fn tick(&mut self, input: &TickInput) -> TickOutput {
        let t = input.t_s;
        let q = input.cutter.q;
        let mut events = Vec::new();
        self.qdot_before_tick = self.qdot_prev;
        if self.started.is_none() && finite_joints(&q) && t.is_finite() {
            events.extend(self.start(t, &q));
        }
        // Commands step from the last command (what the servo follows), not from the measured
        // joints that lag it: from the measured joints, an arm lagging by tau would realize only
        // 1 - exp(-dt/tau) of each step (18 % at 5 ms and 1 ms).
        self.base = self
            .supervisor
            .servo_base(&q, self.last_cmd.as_ref().map(|c| &c.q_cmd));
        let puller = self.puller(t);
        let mut terms = ControlTerms {
            t_s: t,
            passage: self.machine.passage(),
            phase: self.machine.phase().as_str().to_string(),
            ..ControlTerms::default()
        };
        // Already over: hold still, report the finish again.
        if let Some(f) = self
            .stopped
            .clone()
            .or_else(|| self.machine.finish().cloned())
        {
            let cmd = self.rest_command(&self.base);
            terms.phase = Phase::Done.as_str().into();
            return finished_output(cmd, puller, terms, events, f);
        }
        if !(finite_joints(&q) && finite_joints(&input.cutter.qdot) && t.is_finite()) {
            let v = Violation {
                code: ViolationCode::NonFinite,
                reaction: Reaction::Stop,
                reason: "measured cutter joints or tick time not finite".into(),
            };
            return self.stop_output(t, v, puller, terms, events);
        }

        let (X_WT, X_OT, J_O) = self.measure(&q, &mut terms);
        let (zdot, tare_fault) = self.force_term(t, input, &X_WT, &mut terms, &mut events);
        let fresh = self.vision_term(t, input, &q, &X_OT, &mut events);
        let (sp, phase, X_OT_planned) = match self.passage_term(t, &X_OT, zdot, &mut events) {
            Ok(step) => step,
            Err(PassageEnd::Stop(v)) => return self.stop_output(t, v, puller, terms, events),
            Err(PassageEnd::Finished(f, phase)) => {
                let cmd = self.rest_command(&self.base);
                self.commit(cmd);
                terms.phase = phase.as_str().into();
                return finished_output(cmd, puller, terms, events, f);
            }
        };
        let V_star = self.cartesian_term(t, &X_OT, &sp, phase, fresh, &mut terms);
        let (nominal, qp_violation) = self.qp_term(J_O, V_star, &mut terms);
        self.supervise(
            Supervised {
                input,
                phase,
                X_OT,
                X_OT_planned,
                nominal,
                qp_violation,
                tare_fault,
            },
            puller,
            terms,
            events,
        )
    }

    /// Step 1, the measurement (eq. 1): X_OT = X_OW X_WT(q) and J_O = blkdiag(R_OW, R_OW) J_W(q).
    fn measure(
        &self,
        q: &Joints,
        terms: &mut ControlTerms,
    ) -> (Isometry3<f64>, Isometry3<f64>, Jac) {
        let (X_WT, J_W) = self.chain.fk_jacobian(q);
        let X_OT = self.X_OW * X_WT;
        let J_O = jacobian_in(&self.X_OW.rotation, &J_W);
        terms.p_OT = arr3(&X_OT.translation.vector);
        (X_WT, X_OT, J_O)
    }

    /// Step 2, the force term (eq. 16): the wrench with the bias and the tool's weight at the
    /// measured orientation removed, moved to T and filtered; the tare above the curve start
    /// before each passage's descent; the slicing velocity zdot_T = min(0, k_z f_x) (0 with the
    /// force controller off). Returns zdot_T and the tare's fault, if any.
    fn force_term(
        &mut self,
        t: f64,
        input: &TickInput,
        X_WT: &Isometry3<f64>,
        terms: &mut ControlTerms,
        events: &mut Vec<Event>,
    ) -> (f64, Option<Violation>) {
        if let Some(w) = &input.wrench {
            self.force.update(w.t_s, &w.wrench_S, &X_WT.rotation);
        }
        let tare_fault = self.tare(t, input, &X_WT.rotation, events);
        let zdot = if self.options.force {
            self.force.slicing_velocity()
        } else {
            0.0
        };
        if let Some((_, w)) = self.force.filtered() {
            terms.wrench_T = [w[0], w[1], w[2], w[3], w[4], w[5]];
            terms.resistive_force_n = w[0];
        }
        terms.zdot_slice_m_s = zdot;
        (zdot, tare_fault)
    }

    /// Step 3, the vision term (eqs. 17-19): on a new image, the correction with the camera and
    /// the tool where they were at the exposure (the measured joints closest to it); the last
    /// correction held when too few dots are seen; integrated into the path offset. Vision
    /// corrects from the approach on, so that the blade enters the material already on the seen
    /// cut line. The dots beside the cut move with their side as the pull opens it: the depth
    /// the tip reached (X_OT, measured) feeds the opening model that moves them back
    /// ([`OpeningEstimate`]). Returns whether this tick brought a fresh correction.
    fn vision_term(
        &mut self,
        t: f64,
        input: &TickInput,
        q: &Joints,
        X_OT: &Isometry3<f64>,
        events: &mut Vec<Event>,
    ) -> bool {
        let q = *q;
        // The pull on the block: the reaction to the wrench on the puller's hooks, in O.
        if let Some(w) = &input.puller_wrench {
            let f_G = Vector3::new(w.wrench_S[0], w.wrench_S[1], w.wrench_S[2]);
            self.opening
                .measure_pull(&(self.pull.X_OG.rotation * -f_G), self.dt);
        }
        // The edge from the tip (T) up along -z_T to the top face.
        let (p_OT, z_T) = (X_OT.translation.vector, X_OT.rotation * Vector3::z());
        let depth = self.vision.top_height() - p_OT.z;
        if depth > 0.0 && z_T.z < -1e-6 {
            let top = p_OT - z_T * (depth / -z_T.z);
            let curve = self.machine.curve();
            self.opening
                .record_edge(curve.arc_length(p_OT.x), depth, curve.arc_length(top.x));
        }
        if self.history.len() >= JOINT_HISTORY {
            self.history.pop_front();
        }
        self.history.push_back((input.cutter.t_s, q));
        // Vision corrects the path from the approach on, so that the blade enters the material
        // already on the seen cut line (the dots ahead of the curve start are in view there).
        let cutting = matches!(
            self.machine.phase(),
            Phase::Approach | Phase::Tare | Phase::Descend | Phase::Cut | Phase::Slice
        );
        let mut fresh = false;
        if let (true, Some(obs)) = (cutting && self.options.vision, &input.vision) {
            let q_exp = self.joints_at(obs.t_s).unwrap_or(q);
            let (X_WT_exp, X_WF_exp) = self.chain.tool_and_flange(&q_exp);
            let X_OC = self.X_OW * X_WF_exp * self.X_FC;
            let X_OT_exp = self.X_OW * X_WT_exp;
            let x_exp = X_OT_exp.translation.x;
            let s_tool = self.machine.curve().arc_length(x_exp);
            if let Some(seen) = self.vision.foot_offset(&obs.foot_px, &X_OC, &X_OT_exp) {
                let smoothed = match self.vision_state.foot {
                    Some((b, _)) => b + FOOT_SMOOTHING * (seen.offset_m - b),
                    None => seen.offset_m,
                };
                self.vision_state.foot = Some((smoothed, seen.points));
            }
            let y_T = X_OT_exp.rotation * Vector3::y();
            let blade_shift = self.vision_state.foot.map(|(b, _)| y_T * b);
            match self.vision.correction(
                self.machine.curve(),
                obs.t_s,
                &obs.points_px,
                &X_OC,
                s_tool,
                blade_shift,
                Some((&self.opening, self.options.pull)),
            ) {
                Ok(c) => {
                    if self.vision_state.lost {
                        events.push(Event {
                            t_s: t,
                            kind: EventKind::VisionRecovered,
                            reason: format!("{} cut points seen", c.cut_points_O.len()),
                        });
                    }
                    self.vision_state.lost = false;
                    self.vision_state.t_valid = Some(obs.t_s);
                    self.vision_state.last = Some(c);
                    fresh = true;
                }
                Err(e) => {
                    if !self.vision_state.lost {
                        events.push(Event {
                            t_s: t,
                            kind: EventKind::VisionLost,
                            reason: format!("{e}: holding the last correction"),
                        });
                    }
                    self.vision_state.lost = true;
                }
            }
        }
        if cutting {
            if let Some(c) = &self.vision_state.last {
                self.offset
                    .update(c.dp_y, &c.dR, self.k_p_vision, self.k_r_vision, self.dt);
            }
        }
        fresh
    }

    /// Step 4, the passage machine (Section V; the trajectory of eqs. 9-15 with the slicing lift
    /// along z_T): the set-point, on a clock that follows the achieved progress, judged on the
    /// planned path (the vision offset taken out of the measured pose). Ends the tick when the
    /// withdraw ran out of time (an emergency) or the machine finished.
    fn passage_term(
        &mut self,
        t: f64,
        X_OT: &Isometry3<f64>,
        zdot: f64,
        events: &mut Vec<Event>,
    ) -> Result<(Setpoint, Phase, Isometry3<f64>), PassageEnd> {
        let phase_before = self.machine.phase();
        // The clock follows the achieved progress: it stops while the supervisor holds, and
        // otherwise advances by the share of the period that the last command's speed scale let
        // the tool move (0 at a singularity).
        let step_dt = if self.holding {
            0.0
        } else {
            self.dt * self.progress_rate
        };
        // The machine judges arrival and progress on the planned path: the vision offset that
        // the tool follows is taken out of the measured pose first.
        let X_OT_planned = self.offset.remove(X_OT);
        if let Some((since, reason)) = self.withdrawing.clone() {
            if t - since > self.withdraw_budget_s {
                let v = Violation {
                    code: ViolationCode::WithdrawTimeout,
                    reaction: Reaction::Stop,
                    reason: format!(
                        "the withdraw ({reason}) did not lift the blade out within {:.1} s",
                        self.withdraw_budget_s
                    ),
                };
                return Err(PassageEnd::Stop(v));
            }
            if !self.machine.withdrawing() {
                self.machine.withdraw(t, &X_OT_planned, &reason, events);
            }
        }
        let sp = self.machine.step(t, step_dt, &X_OT_planned, zdot, events);
        let phase = self.machine.phase();
        if phase.cutting() && !phase_before.cutting() {
            self.t_cut_start = Some(t);
        }
        if let Some(f) = self.machine.finish().cloned() {
            return Err(PassageEnd::Finished(f, phase));
        }
        Ok((sp, phase, X_OT_planned))
    }

    /// Step 5, Fig. 3's Cartesian law: V* = V_ff + K dX(X_OT, X*), X* the vision offset applied
    /// to the set-point X_OT^d.
    fn cartesian_term(
        &self,
        t: f64,
        X_OT: &Isometry3<f64>,
        sp: &Setpoint,
        phase: Phase,
        fresh: bool,
        terms: &mut ControlTerms,
    ) -> Vector6<f64> {
        let X_star = self.offset.apply(&sp.X_OT);
        let V_star = cartesian_law(
            X_OT,
            &X_star,
            &sp.V_ff,
            self.tracking.k_position,
            self.tracking.k_orientation,
        );
        terms.passage = self.machine.passage();
        terms.phase = phase.as_str().into();
        terms.s_m = sp.s_m;
        terms.p_OT_desired = arr3(&X_star.translation.vector);
        terms.lift_m = self.machine.lift();
        terms.V_star_O = [
            V_star[0], V_star[1], V_star[2], V_star[3], V_star[4], V_star[5],
        ];
        terms.vision = self.vision_terms(t, fresh, phase);
        V_star
    }

    /// Step 6, the bounded pseudo-inverse (Section IV, `qp::VelocityQp`, hard joint bounds): qdot
    /// and q_cmd = q_ref + qdot dt from the servo's set-point q_ref. A QP that fails holds, with
    /// its violation for the supervisor; the passage clock follows the speed scale.
    fn qp_term(
        &mut self,
        J: Jac,
        V_star: Vector6<f64>,
        terms: &mut ControlTerms,
    ) -> (CutterCommand, Option<Violation>) {
        let sol = self.qp.solve(&QpInput {
            J,
            V_star,
            weights: Vector6::repeat(1.0),
            // the joint bounds hold for the command, which steps from the servo's set-point
            q: self.base,
            qdot_prev: self.qdot_prev,
            q_preferred: self.q_preferred,
            dt: self.dt,
        });
        match sol {
            Ok(s) => {
                terms.qp = QpTerms {
                    status: format!("{:?}", s.status),
                    iterations: s.iterations,
                    active: s.active.iter().map(|a| a.map(bound_name)).collect(),
                    manipulability: s.manipulability,
                    condition_number: s.condition_number,
                    speed_scale: s.speed_scale,
                };
                self.progress_rate = if s.speed_scale.is_finite() {
                    s.speed_scale.clamp(0.0, 1.0)
                } else {
                    0.0
                };
                (
                    CutterCommand {
                        q_cmd: self.base + s.qdot * self.dt,
                        qdot_cmd: s.qdot,
                    },
                    None,
                )
            }
            Err(e) => {
                terms.qp.status = format!("error: {e}");
                self.progress_rate = 0.0;
                (
                    self.supervisor.hold_command(&self.base, &self.qdot_prev),
                    Some(Violation {
                        code: ViolationCode::QpFailure,
                        reaction: ViolationCode::QpFailure.reaction(),
                        reason: format!("QP failed: {e}"),
                    }),
                )
            }
        }
    }

    /// Step 7, the supervisor: every limit re-checked, independently of the QP; the reaction
    /// (hold, retract, withdraw, stop) replaces the command when needed, and the replacement is
    /// checked again; faults that outlast their reaction escalate.
    fn supervise(
        &mut self,
        step: Supervised,
        mut puller: PullerCommand,
        terms: ControlTerms,
        mut events: Vec<Event>,
    ) -> TickOutput {
        let Supervised {
            input,
            phase,
            X_OT,
            X_OT_planned,
            nominal,
            qp_violation,
            tare_fault,
        } = step;
        let t = input.t_s;
        // Vision is required while dots can lie ahead on the curve: within the last lookahead
        // distance of the end there are none, and the last correction is held without a fault.
        // "Ahead" is measured from the tool point, as the vision controller measures it: a slice
        // along the tilted z_T carries the tip ahead of the passage's arc length by lift sin(theta).
        let s_tool = self.machine.curve().arc_length(X_OT.translation.x);
        let dots_ahead = s_tool + self.vision.lookahead_max() < self.machine.curve().length();
        let vision_age = if phase.cutting() && dots_ahead && self.options.vision {
            let since = match (self.vision_state.t_valid, self.t_cut_start) {
                (Some(a), Some(b)) => a.max(b),
                (Some(a), None) => a,
                (None, Some(b)) => b,
                (None, None) => t,
            };
            Some(t - since)
        } else {
            None
        };
        let mut violations = {
            let ci = CheckInput {
                t_s: t,
                cutter: &input.cutter,
                puller: &input.puller,
                command: &nominal,
                qdot_prev: &self.qdot_prev,
                q_ref: Some(&self.base),
                wrench: input.wrench.as_ref(),
                vision_age_s: vision_age,
            };
            self.supervisor.violations(&ci)
        };
        if let Some(v) = qp_violation {
            violations.insert(0, v);
        }
        violations.extend(tare_fault);
        if let Some(v) = self.raw_wrench.update(input.wrench.as_ref()) {
            violations.push(v);
        }
        // The puller, checked like the cutter; on any fault of its the pull is released: it is
        // sent the command that only holds the grasp, for the rest of the run.
        let puller_violations = self.supervisor.puller_violations(&PullerCheck {
            puller: &input.puller,
            command: &puller,
            wrench_G: input.puller_wrench.as_ref(),
        });
        if !puller_violations.is_empty() {
            self.puller_released = true;
            puller = self.supervisor.puller_hold_command();
        }
        violations.extend(puller_violations);
        violations.sort_by_key(|v| std::cmp::Reverse(v.reaction));
        let (violations, notice) = self.while_reacting(phase, violations);
        let Some(worst) = violations.into_iter().next() else {
            self.holding = false;
            self.hold_since = None;
            self.last_reported = None;
            self.commit(nominal);
            if let Some(n) = &notice {
                events.push(Event {
                    t_s: t,
                    kind: EventKind::Safety,
                    reason: format!("{:?}: {}", n.code, n.reason),
                });
            }
            return TickOutput {
                cutter: nominal,
                puller,
                terms,
                events,
                safety: notice,
                finished: None,
            };
        };
        if worst.reaction == Reaction::Stop {
            return self.stop_output(t, worst, puller, terms, events);
        }
        let hold = self.supervisor.hold_command(&self.base, &self.qdot_prev);
        if worst.reaction == Reaction::Withdraw {
            self.begin_withdraw(t, &X_OT_planned, &worst, &mut events);
        }
        // Retract: the passage is abandoned and the machine leaves the material from the next
        // tick on; otherwise (hold, or a retract outside the material) the passage clock stops.
        // Retract from the planned pose: the command applies the vision offset again.
        let passage = self.machine.passage();
        let retracting = worst.reaction == Reaction::Retract
            && self
                .machine
                .abort(t, &X_OT_planned, &worst.reason, &mut events);
        self.holding = !retracting && worst.reaction != Reaction::Withdraw;
        let mut reported = worst.clone();
        // The same fault retracting the next passage too is not transient: end the run once
        // this retract has the blade out.
        if retracting {
            if let Some((code, p)) = self.last_retract {
                if code == worst.code && passage == p + 1 {
                    reported = Violation {
                        code: worst.code,
                        reaction: Reaction::Withdraw,
                        reason: format!(
                            "{} (it retracted passages {} and {} in a row)",
                            worst.reason, p, passage
                        ),
                    };
                    self.begin_withdraw(t, &X_OT_planned, &reported, &mut events);
                }
            }
            self.last_retract = Some((worst.code, passage));
        }
        // A fault that outlasts its reaction (the blade is out, or holding, and the fault is
        // still there) ends the run with the blade lifted out, instead of holding until the
        // operator notices; one that outlasts the withdraw too is an emergency.
        let since = *self.hold_since.get_or_insert(t);
        if self.holding && t - since > HOLD_ESCALATION_S {
            let what = format!(
                "{} (still there {:.1} s after the {:?} reaction)",
                worst.reason,
                t - since,
                worst.reaction
            );
            if self.withdrawing.is_some() {
                let v = Violation {
                    code: worst.code,
                    reaction: Reaction::Stop,
                    reason: format!("{what}, during the withdraw"),
                };
                return self.stop_output(t, v, puller, terms, events);
            }
            reported = Violation {
                code: worst.code,
                reaction: Reaction::Withdraw,
                reason: what,
            };
            self.hold_since = None;
            self.begin_withdraw(t, &X_OT_planned, &reported, &mut events);
        }
        // A reaction that goes on (a hold, tick after tick) is reported when it begins or
        // changes, not on every tick.
        let key = (reported.code, reported.reaction);
        let new_reaction = self.last_reported != Some(key);
        self.last_reported = Some(key);
        if new_reaction {
            events.push(Event {
                t_s: t,
                kind: EventKind::Safety,
                reason: format!("{:?}: {}", reported.code, reported.reason),
            });
        }
        // The replacement command must itself respect every command limit.
        let again = {
            let ci = CheckInput {
                t_s: t,
                cutter: &input.cutter,
                puller: &input.puller,
                command: &hold,
                qdot_prev: &self.qdot_prev,
                q_ref: Some(&self.base),
                wrench: input.wrench.as_ref(),
                vision_age_s: None,
            };
            self.supervisor
                .violations(&ci)
                .into_iter()
                .find(|v| v.code.is_command_limit() || v.reaction == Reaction::Stop)
        };
        if let Some(v) = again {
            return self.stop_output(t, v, puller, terms, events);
        }
        self.commit(hold);
        TickOutput {
            cutter: hold,
            puller,
            terms,
            events,
            safety: new_reaction.then_some(SafetyEvent {
                code: reported.code,
                reaction: reported.reaction,
                reason: reported.reason,
            }),
            finished: self.machine.finish().cloned(),
        }
    }

    /// The violations that still call for a reaction while one is under way, and the one to
    /// record this tick. Retracting, the retract is the reaction to the sensor faults, but the
    /// force limit stays in force: a blade that snags, or lifts the block, while it rises holds
    /// (and, if the force stays, the hold escalates). Withdrawing, the withdraw is the reaction to
    /// the faults that call for one. Each fault passed over is recorded once, on the tick it is
    /// detected.
    fn while_reacting(
        &mut self,
        phase: Phase,
        violations: Vec<Violation>,
    ) -> (Vec<Violation>, Option<SafetyEvent>) {
        let retracting = phase == Phase::Retract;
        let withdrawing = self.withdrawing.is_some();
        if !retracting && !withdrawing {
            self.noted_in_retract.clear();
            return (violations, None);
        }
        let mut kept = Vec::new();
        let mut notice = None;
        for v in violations {
            let passed_over = match v.reaction {
                Reaction::Retract if v.code == ViolationCode::ForceLimit && retracting => {
                    kept.push(Violation {
                        reaction: Reaction::Hold,
                        reason: format!("{} while retracting", v.reason),
                        ..v
                    });
                    continue;
                }
                Reaction::Retract => retracting,
                Reaction::Withdraw => withdrawing,
                _ => false,
            };
            if !passed_over {
                kept.push(v);
            } else if notice.is_none() && !self.noted_in_retract.contains(&v.code) {
                self.noted_in_retract.push(v.code);
                let what = if withdrawing { "withdraw" } else { "retract" };
                notice = Some(SafetyEvent {
                    code: v.code,
                    reaction: v.reaction,
                    reason: format!("{} while retracting: the {what} goes on", v.reason),
                });
            }
        }
        kept.sort_by_key(|v| std::cmp::Reverse(v.reaction));
        (kept, notice)
    }

    /// The `Withdraw` reaction: the machine lifts the blade out (or, above the block, ends now).
    fn begin_withdraw(
        &mut self,
        t: f64,
        X_OT_planned: &Isometry3<f64>,
        v: &Violation,
        events: &mut Vec<Event>,
    ) {
        let reason = format!("safety stop: {:?}: {}", v.code, v.reason);
        if self.withdrawing.is_none() {
            self.withdrawing = Some((t, reason.clone()));
        }
        self.machine.withdraw(t, X_OT_planned, &reason, events);
        // The lift must not wait on the hold that led here.
        self.holding = false;
    }

    /// The tare (while the machine waits in [`Phase::Tare`]): opened on the first tick there, fed
    /// every tick with the latest sample at the measured orientation R_WT. When it is taken the
    /// machine descends (its event says the bias found); a failed tare is returned as the
    /// violation to react to (a withdraw: the blade is above the block).
    fn tare(
        &mut self,
        t: f64,
        input: &TickInput,
        R_WT: &nalgebra::UnitQuaternion<f64>,
        events: &mut Vec<Event>,
    ) -> Option<Violation> {
        if self.machine.phase() != Phase::Tare || self.tare_failed {
            return None;
        }
        if !self.force.taring() {
            self.force.begin_tare(t);
        }
        match self.force.tare_step(t, input.wrench.as_ref(), R_WT) {
            TareStatus::Pending => None,
            TareStatus::Done { bias_S: b, samples } => {
                let d = b - self.bias_calibrated_S;
                let reason = format!(
                    "tared over {samples} samples: bias ({:.3}, {:.3}, {:.3}) N, ({:.4}, {:.4}, {:.4}) N m, {:.3} N and {:.4} N m from the calibration; eq. 16 noise band {:.3} N",
                    b[0],
                    b[1],
                    b[2],
                    b[3],
                    b[4],
                    b[5],
                    d.fixed_rows::<3>(0).norm(),
                    d.fixed_rows::<3>(3).norm(),
                    self.force.noise_band_n()
                );
                self.machine.end_tare(t, &reason, events);
                None
            }
            TareStatus::Fault(why) => {
                self.tare_failed = true;
                Some(Violation {
                    code: ViolationCode::TareFault,
                    reaction: ViolationCode::TareFault.reaction(),
                    reason: why,
                })
            }
        }
    }

    /// The measured joints closest in time to `t_s` (None before any, or for a NaN time).
    fn joints_at(&self, t_s: f64) -> Option<Joints> {
        if !t_s.is_finite() {
            return None;
        }
        self.history
            .iter()
            .min_by(|a, b| (a.0 - t_s).abs().total_cmp(&(b.0 - t_s).abs()))
            .map(|h| h.1)
    }

    fn commit(&mut self, cmd: CutterCommand) {
        self.qdot_prev = cmd.qdot_cmd;
        self.last_cmd = Some(cmd);
    }

    /// Decelerate to rest where the arm is (after the end, or while stopping).
    fn rest_command(&self, q: &Joints) -> CutterCommand {
        if finite_joints(q) && finite_joints(&self.qdot_prev) {
            self.supervisor.hold_command(q, &self.qdot_prev)
        } else {
            match self.last_cmd {
                Some(c) => CutterCommand {
                    q_cmd: c.q_cmd,
                    qdot_cmd: Joints::zeros(),
                },
                None => CutterCommand {
                    q_cmd: Joints::zeros(),
                    qdot_cmd: Joints::zeros(),
                },
            }
        }
    }

    fn stop_output(
        &mut self,
        t: f64,
        v: Violation,
        puller: PullerCommand,
        terms: ControlTerms,
        mut events: Vec<Event>,
    ) -> TickOutput {
        let finish = Finish {
            separated: false,
            kind: FinishKind::Emergency,
            reason: format!("emergency stop: {:?}: {}", v.code, v.reason),
        };
        events.push(Event {
            t_s: t,
            kind: EventKind::Safety,
            reason: format!("{:?}: {}", v.code, v.reason),
        });
        events.push(Event {
            t_s: t,
            kind: EventKind::Finished { separated: false },
            reason: finish.reason.clone(),
        });
        self.stopped = Some(finish.clone());
        let cmd = match self.last_cmd {
            Some(c) => CutterCommand {
                q_cmd: c.q_cmd,
                qdot_cmd: Joints::zeros(),
            },
            None => self.rest_command(&Joints::zeros()),
        };
        TickOutput {
            cutter: cmd,
            puller,
            terms,
            events,
            safety: Some(SafetyEvent {
                code: v.code,
                reaction: v.reaction,
                reason: v.reason,
            }),
            finished: Some(finish),
        }
    }

    fn vision_terms(&self, t: f64, fresh: bool, phase: Phase) -> VisionTerms {
        let st = &self.vision_state;
        let mut v = VisionTerms {
            valid: fresh,
            held: phase.cutting() && !fresh && st.last.is_some(),
            age_s: st.t_valid.map(|tv| t - tv).unwrap_or(0.0),
            offset_y_m: self.offset.y,
            offset_rotvec: arr3(&self.offset.rotvec),
            foot_offset_m: st.foot.map(|(b, _)| b),
            foot_points: st.foot.map_or(0, |(_, n)| n),
            ..VisionTerms::default()
        };
        if let Some(c) = &st.last {
            v.dp_y_m = c.dp_y;
            v.dR_rotvec = arr3(&c.dR);
            v.cut_points_O = c.cut_points_O.clone();
        }
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cell::{JointState, WrenchSample};
    use crate::control::vision::project;
    use crate::control::{fixture, VisionObservation};
    use crate::kinematics::pose_error;
    use crate::trajectory::desired_frame;
    use nalgebra::Point3;
    use proptest::prelude::*;

    fn short_plan() -> Plan {
        let mut plan = fixture::plan();
        plan.curve.x_start_m = 0.03;
        plan.curve.x_end_m = 0.09;
        plan.passages.feed_m_s = 0.02;
        plan.passages.interpolation =
            crate::plan::model::Interpolation::ConstantFeed { ramp_s: 0.1 };
        plan.passages.depths_m = vec![0.01];
        plan.passages.max_passages = 3;
        plan
    }

    /// Damped least-squares IK on the cutter's chain (test helper).
    fn ik(plan: &Plan, X_OT: &Isometry3<f64>) -> Joints {
        let cell = &plan.calibration.cell;
        let chain = Chain::<DOF>::new(&plan.calibration.cutter, cell.X_WB_cutter, cell.X_FT_cutter)
            .expect("chain");
        let target = plan.object.X_WO * X_OT;
        let mut q = Joints::from_row_slice(&[0.0, 0.7, 0.0, -1.3, 0.0, 1.1, 0.0]);
        for _ in 0..300 {
            let (X, J) = chain.fk_jacobian(&q);
            let e = pose_error(&X, &target);
            let JJt = J * J.transpose() + nalgebra::Matrix6::identity() * 1e-6;
            let dq = J.transpose() * JJt.cholesky().expect("spd").solve(&e);
            q += dq * 0.5;
            q = q.map(|v| v.sin().atan2(v.cos()));
        }
        let r = &plan.calibration.cutter;
        for j in 0..DOF {
            assert!(
                q[j] > r.q_min[j] + 0.1 && q[j] < r.q_max[j] - 0.1,
                "IK joint {} = {}",
                j + 1,
                q[j]
            );
        }
        let (X, _) = chain.fk_jacobian(&q);
        assert!(pose_error(&X, &target).norm() < 1e-8, "IK did not converge");
        q
    }

    /// The cutter's joints with the tool `above` metres over the curve start, oriented as the
    /// desired frame (where the closed-loop tests begin), and the puller's at its grasp.
    fn above_the_start(c: &CutterController, plan: &Plan, above: f64) -> (Joints, Joints) {
        let X0 = desired_frame(
            c.curve(),
            plan.curve.x_start_m,
            plan.object.size.z + above,
            plan.cutting_angle_rad,
        );
        (ik(plan, &X0), fixture::puller_q(plan))
    }

    /// One tick's input: both arms measured at rest at q and q_p, no puller wrench, the cutter's
    /// wrench sample and maybe an image.
    fn at_rest(
        t: f64,
        q: Joints,
        q_p: Joints,
        wrench: Option<WrenchSample>,
        vision: Option<VisionObservation>,
    ) -> TickInput {
        TickInput {
            t_s: t,
            cutter: state(t, q),
            puller: state(t, q_p),
            puller_wrench: None,
            wrench,
            vision,
        }
    }

    fn state(t: f64, q: Joints) -> JointState {
        JointState {
            t_s: t,
            q,
            qdot: Joints::zeros(),
        }
    }

    /// Dots of the real cut line y = C(x) + d, at the marker offset, seen by the camera at q.
    fn dots(c: &CutterController, plan: &Plan, q: &Joints, d: f64) -> Vec<[f64; 2]> {
        let X_OC = c.X_OW * c.chain.flange(q) * c.X_FC;
        let curve = c.curve();
        let cam = &plan.calibration.camera;
        let mut out = Vec::new();
        let mut x = plan.curve.x_start_m - 0.02;
        while x < plan.curve.x_end_m + 0.03 {
            let p = Vector3::new(x, curve.y(x) + d, plan.object.size.z)
                + curve.left_normal(x) * plan.object.markers.offset_m;
            let p_C = X_OC.inverse_transform_point(&Point3::from(p)).coords;
            if let Some([u, v]) = project(cam, &p_C) {
                if u >= 0.0 && v >= 0.0 && u < cam.width as f64 && v < cam.height as f64 {
                    out.push([u, v]);
                }
            }
            x += plan.object.markers.spacing_m / (1.0 + curve.slope(x).powi(2)).sqrt();
        }
        out
    }

    #[test]
    fn closed_loop_cut_follows_the_seen_line_and_separates() {
        let plan = short_plan();
        let mut c = CutterController::new(&plan).expect("controller");
        let h = plan.object.size.z;
        // start 3 cm above the approach point, oriented as the desired frame
        let (mut q, q_p) = above_the_start(&c, &plan, 0.05);
        let dt = plan.calibration.cell.control_period_s;
        let bias = plan.calibration.force_sensor.bias;
        let d = 0.003;
        let mut finished = None;
        let mut cut_samples = Vec::new();
        let mut dp_y_seen = Vec::new();
        let mut lost_at = Vec::new();
        // Images arrive 25 ms after their exposure (processing latency): the controller must place
        // the camera where it was at the exposure.
        let mut pending: std::collections::VecDeque<(usize, VisionObservation)> =
            Default::default();
        for k in 0..20_000 {
            let t = k as f64 * dt;
            if k % 33 == 0 {
                pending.push_back((
                    k + 25,
                    VisionObservation {
                        t_s: t,
                        points_px: dots(&c, &plan, &q, d),
                        foot_px: Vec::new(),
                    },
                ));
            }
            let vision = match pending.front() {
                Some((due, _)) if *due == k => pending.pop_front().map(|p| p.1),
                _ => None,
            };
            let out = c.tick(&TickInput {
                t_s: t,
                cutter: state(t, q),
                puller: state(t, q_p),
                puller_wrench: None,
                wrench: Some(WrenchSample {
                    t_s: t,
                    wrench_S: bias,
                }),
                vision,
            });
            assert!(out.safety.is_none(), "safety at t = {t}: {:?}", out.safety);
            if out.terms.phase == "cut" {
                cut_samples.push((out.terms.s_m, out.terms.p_OT));
                if out.terms.vision.valid {
                    dp_y_seen.push(out.terms.vision.dp_y_m);
                }
            }
            for e in &out.events {
                if e.kind == EventKind::VisionLost {
                    lost_at.push(out.terms.s_m);
                }
            }
            q = out.cutter.q_cmd;
            if let Some(f) = out.finished {
                finished = Some(f);
                break;
            }
        }
        let f = finished.expect("finished within 20 s");
        // Near the curve end fewer than 3 dots lie ahead: the correction is held (flagged by an
        // event), without a safety reaction.
        assert_eq!(lost_at.len(), 1, "{lost_at:?}");
        assert!(lost_at[0] > c.curve().length() - 0.04);
        assert!(f.separated, "{f:?}");
        assert!(cut_samples.len() > 2500, "{} cut ticks", cut_samples.len());
        // eq. 18: dp_y = p_y^d - p_y^v = -d on every fresh image
        assert!(dp_y_seen.len() > 50);
        for v in &dp_y_seen {
            assert!((v + d).abs() < 2e-4, "dp_y = {v}");
        }
        // the blade converged onto the real line (planned + d) at the passage depth
        let curve = c.curve();
        for (s, p) in &cut_samples {
            if *s > 0.045 {
                let y_true = curve.y(p[0]) + d;
                assert!(
                    (p[1] - y_true).abs() < 5e-4,
                    "s = {s}: y error {}",
                    p[1] - y_true
                );
                assert!((p[2] - (h - 0.01)).abs() < 1e-3, "z = {}", p[2]);
            }
        }
    }

    #[test]
    fn resisting_material_makes_the_blade_slice_up_and_retract() {
        let plan = short_plan();
        let mut c = CutterController::new(&plan).expect("controller");
        let h = plan.object.size.z;
        let (mut q, q_p) = above_the_start(&c, &plan, 0.03);
        let dt = plan.calibration.cell.control_period_s;
        let bias = plan.calibration.force_sensor.bias;
        let X_ST = (plan.calibration.cell.X_FT_cutter.inverse()
            * plan.calibration.force_sensor.X_FS)
            .inverse();
        let mut sliced = false;
        let mut events = Vec::new();
        for k in 0..8_000 {
            let t = k as f64 * dt;
            let X_OT = c.tool_in_object(&q);
            // resistive force: -15 N along x_T while the blade is in the material during a cut
            let f_x = if X_OT.translation.z < h && c.machine.phase().cutting() {
                -15.0
            } else {
                0.0
            };
            let w_T = Vector6::new(f_x, 0.0, 0.0, 0.0, 0.0, 0.0);
            let w_S = super::super::force::wrench_in_frame(&X_ST, &w_T) + bias;
            let out = c.tick(&at_rest(
                t,
                q,
                q_p,
                Some(WrenchSample {
                    t_s: t,
                    wrench_S: w_S,
                }),
                (k % 33 == 0).then(|| VisionObservation {
                    t_s: t,
                    points_px: dots(&c, &plan, &q, 0.0),
                    foot_px: Vec::new(),
                }),
            ));
            if out.terms.phase == "slice" {
                sliced = true;
                // eq. 16 on the filtered force
                let expect = (plan.force.k_z * out.terms.resistive_force_n)
                    .min(0.0)
                    .max(-plan.force.max_slice_speed_m_s);
                assert!((out.terms.zdot_slice_m_s - expect).abs() < 1e-12);
            }
            events.extend(out.events);
            q = out.cutter.q_cmd;
            if out.finished.is_some() {
                break;
            }
        }
        assert!(sliced);
        assert!(
            events
                .iter()
                .any(|e| e.reason.contains("rose out of the material")),
            "{events:?}"
        );
    }

    /// Near the end of the curve, fewer dots than `min_points` lie within the lookahead of the
    /// tool point and the controller holds its last correction without a fault. "Ahead" is
    /// measured from the tool point, as the vision controller measures it: a blade that sliced
    /// up along its tilted z_T has its tip lift sin(theta) ahead of the passage's arc length
    /// (5 mm here). Measured from the passage's arc length instead, the requirement outlived
    /// the dots by 0.25 s and a stale-vision fault retracted the passage (seed 0 of the paper's
    /// plan stopped in its first two passages).
    #[test]
    fn vision_is_required_while_dots_lie_ahead_of_the_lifted_tool_point() {
        let mut plan = short_plan();
        plan.passages.depths_m = vec![0.03];
        plan.vision.max_age_s = 0.1;
        let mut c = CutterController::new(&plan).expect("controller");
        let h = plan.object.size.z;
        let (mut q, q_p) = above_the_start(&c, &plan, 0.03);
        let dt = plan.calibration.cell.control_period_s;
        let bias = plan.calibration.force_sensor.bias;
        let X_ST = (plan.calibration.cell.X_FT_cutter.inverse()
            * plan.calibration.force_sensor.X_FS)
            .inverse();
        let length = c.curve().length();
        let look_max = c.vision.lookahead_max();
        let mut lead_at_end_of_vision = None;
        let mut finished = None;
        for k in 0..30_000 {
            let t = k as f64 * dt;
            let X_OT = c.tool_in_object(&q);
            // the material resists (-15 N along x_T) below 25 mm of lift: the blade slices up
            // to 5 mm under the top and cuts on there
            let deep = X_OT.translation.z < h - 0.005;
            let f_x = if deep && c.machine.phase().cutting() {
                -15.0
            } else {
                0.0
            };
            let w_T = Vector6::new(f_x, 0.0, 0.0, 0.0, 0.0, 0.0);
            let w_S = super::super::force::wrench_in_frame(&X_ST, &w_T) + bias;
            // images until the tool point is within the lookahead of the curve's end
            let s_tip = c.curve().arc_length(X_OT.translation.x);
            let in_view = s_tip + look_max < length;
            let out = c.tick(&at_rest(
                t,
                q,
                q_p,
                Some(WrenchSample {
                    t_s: t,
                    wrench_S: w_S,
                }),
                (in_view && k % 33 == 0).then(|| VisionObservation {
                    t_s: t,
                    points_px: dots(&c, &plan, &q, 0.0),
                    foot_px: Vec::new(),
                }),
            ));
            assert!(
                out.safety.is_none(),
                "t = {t}: s = {}, tool point at s = {s_tip}: {:?}",
                out.terms.s_m,
                out.safety
            );
            if !in_view && lead_at_end_of_vision.is_none() && out.terms.phase == "cut" {
                lead_at_end_of_vision = Some(s_tip - out.terms.s_m);
            }
            q = out.cutter.q_cmd;
            if out.finished.is_some() {
                finished = out.finished;
                break;
            }
        }
        let lead = lead_at_end_of_vision.expect("the lifted blade cut to the end of the dots");
        // the tip leads by the lift along the tilted z_T: 25 mm sin(0.2) = 5.0 mm
        let want = 0.025 * plan.cutting_angle_rad.sin();
        assert!((lead - want).abs() < 1e-3, "lead {lead} m, want {want} m");
        assert!(finished.is_some(), "the run finished");
    }

    /// A servo that lags its commands (a first-order lag of 5 ms on the joint positions, as
    /// `cell.joint_lag` says and `sim::arm` models) still moves at the commanded speed: each
    /// command steps from the previous one. Stepping from the measured joints, such an arm
    /// realizes 1 - exp(-1/5) = 18 % of each step and the tool lagged its set-point by
    /// centimetres (the approach took 5 times its planned time). The command never leads the
    /// measured joints by more than qd_max (MAX_FOLLOWING_S + dt).
    #[test]
    fn a_lagging_servo_moves_at_the_commanded_speed() {
        let plan = short_plan();
        let mut c = CutterController::new(&plan).expect("controller");
        let h = plan.object.size.z;
        // 80 mm beside the approach point: a travel at the plan's travel speed.
        let mut X0 = desired_frame(
            c.curve(),
            plan.curve.x_start_m,
            h + 0.03,
            plan.cutting_angle_rad,
        );
        X0.translation.vector.y += 0.08;
        let mut q = ik(&plan, &X0);
        let q_p = fixture::puller_q(&plan);
        let dt = plan.calibration.cell.control_period_s;
        let tau = 0.005;
        let a = 1.0 - (-dt / tau).exp();
        let bias = plan.calibration.force_sensor.bias;
        let vmax = *c.supervisor().qd_max();
        let v = plan.passages.travel_speed_m_s;
        let mut arrived = None;
        for k in 0..4_000 {
            let t = k as f64 * dt;
            let out = c.tick(&at_rest(
                t,
                q,
                q_p,
                Some(WrenchSample {
                    t_s: t,
                    wrench_S: bias,
                }),
                None,
            ));
            assert!(out.safety.is_none(), "t = {t}: {:?}", out.safety);
            for j in 0..DOF {
                let lead = (out.cutter.q_cmd[j] - q[j]).abs();
                assert!(
                    lead <= vmax[j]
                        * (crate::control::supervisor::MAX_FOLLOWING_S + dt)
                        * (1.0 + 1e-9),
                    "joint {j} leads by {lead}"
                );
            }
            if out.terms.phase != "approach" {
                arrived = Some(t);
                break;
            }
            // the servo: a first-order lag on the commanded positions
            q += (out.cutter.q_cmd - q) * a;
        }
        let t = arrived.expect("the approach ends");
        // 80 mm at the travel speed, plus the ramps and the arrival tolerance
        let planned = 0.08 / v;
        assert!(
            t < planned + 0.6,
            "approach took {t:.2} s, planned {planned:.2} s"
        );
    }

    /// A force-limit retract in the middle of a vision-corrected cut lifts the blade straight up
    /// from where it is: the vision offset (3 mm here) is applied once, not twice.
    #[test]
    fn a_safety_retract_rises_from_the_tool_without_a_sideways_jump() {
        let plan = short_plan();
        let mut c = CutterController::new(&plan).expect("controller");
        let h = plan.object.size.z;
        let (mut q, q_p) = above_the_start(&c, &plan, 0.03);
        let dt = plan.calibration.cell.control_period_s;
        let bias = plan.calibration.force_sensor.bias;
        let d = 0.003;
        let mut spike_at = None;
        let mut at_retract = None;
        let mut rising = Vec::new();
        for k in 0..20_000 {
            let t = k as f64 * dt;
            let vision = (k % 33 == 0).then(|| VisionObservation {
                t_s: t,
                points_px: dots(&c, &plan, &q, d),
                foot_px: Vec::new(),
            });
            // 60 N along the sensor's x once the cut is 30 mm along (limit 40 N)
            let spike = spike_at.is_none_or(|k0| k == k0);
            let mut w = bias;
            let p = c.tool_in_object(&q).translation.vector;
            let far_enough = c.curve().arc_length(p.x) > 0.03 && p.z < h - 0.005;
            if far_enough && spike {
                w[0] -= 60.0;
                spike_at = Some(k);
            }
            let out = c.tick(&TickInput {
                t_s: t,
                cutter: state(t, q),
                puller: state(t, q_p),
                puller_wrench: None,
                wrench: Some(WrenchSample {
                    t_s: t,
                    wrench_S: w,
                }),
                vision,
            });
            if out.safety.as_ref().map(|s| s.code) == Some(ViolationCode::ForceLimit) {
                at_retract = Some((p, out.terms.vision.offset_y_m));
            }
            if at_retract.is_some() && out.terms.phase == "retract" {
                rising.push((out.terms.p_OT_desired, out.terms.p_OT));
            }
            q = out.cutter.q_cmd;
            if out.terms.phase == "return" || out.finished.is_some() {
                break;
            }
        }
        let (p0, offset) = at_retract.expect("the spike retracted the passage");
        assert!(offset.abs() > 2e-3, "the vision offset is in use: {offset}");
        assert!(rising.len() > 100, "{} retract ticks", rising.len());
        for (desired, measured) in &rising {
            // straight above the point where the blade was: no jump of the offset sideways
            let lateral = ((desired[0] - p0.x).powi(2) + (desired[1] - p0.y).powi(2)).sqrt();
            assert!(lateral < 5e-4, "set-point {lateral} m beside the tool");
            let lateral = ((measured[0] - p0.x).powi(2) + (measured[1] - p0.y).powi(2)).sqrt();
            assert!(lateral < 5e-4, "tool {lateral} m beside where it was");
        }
        let top = rising.last().map(|r| r.1[2]).unwrap_or(0.0);
        assert!(top > h, "the blade rose out: z = {top}");
    }

    #[test]
    fn no_vision_during_the_cut_retracts_then_withdraws_when_the_next_passage_retracts_too() {
        let plan = short_plan();
        let mut c = CutterController::new(&plan).expect("controller");
        let h = plan.object.size.z;
        let (mut q, q_p) = above_the_start(&c, &plan, 0.03);
        let dt = plan.calibration.cell.control_period_s;
        let bias = plan.calibration.force_sensor.bias;
        let mut stale = Vec::new();
        let mut finish = None;
        for k in 0..30_000 {
            let t = k as f64 * dt;
            let out = c.tick(&at_rest(
                t,
                q,
                q_p,
                Some(WrenchSample {
                    t_s: t,
                    wrench_S: bias,
                }),
                None,
            ));
            if let Some(s) = &out.safety {
                assert_eq!(s.code, ViolationCode::StaleVision);
                stale.push((
                    out.terms.t_s,
                    s.reaction,
                    c.tool_in_object(&q).translation.z,
                ));
            }
            q = out.cutter.q_cmd;
            if out.finished.is_some() {
                finish = out.finished;
                break;
            }
        }
        let f = finish.expect("finished");
        assert!(!f.separated);
        assert_eq!(f.kind, FinishKind::Withdrawn);
        assert!(f.reason.contains("passages 0 and 1 in a row"), "{f:?}");
        // a stale-vision retract in the first passage, max_age after its cut began; the same
        // fault in the second passage withdraws: the retract finishes, then the run ends
        let reactions: Vec<Reaction> = stale.iter().map(|s| s.1).collect();
        assert_eq!(
            reactions,
            vec![Reaction::Retract, Reaction::Withdraw],
            "{stale:?}"
        );
        let depth_z = h - plan.passages.depths_m[0];
        assert!(
            (stale[1].2 - depth_z).abs() < 2e-3,
            "the withdraw began in the cut: {stale:?}"
        );
        let z_end = c.tool_in_object(&q).translation.z;
        let top = h + plan.passages.approach_height_m;
        assert!(
            (z_end - top).abs() <= crate::control::passage::ARRIVE_TOL_M,
            "ended at z = {z_end} m, approach height {top} m"
        );
    }

    /// The sensor of a real cell: the contact (none here), the tool's weight at the measured
    /// orientation, a bias `bias_true` and seeded Gaussian noise of `sigma`, sampled at 1 kHz.
    fn weighing_sensor(
        c: &CutterController,
        q: &Joints,
        t: f64,
        bias_true: &Vector6<f64>,
        sigma: f64,
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> WrenchSample {
        use rand::Rng;
        let plan = short_plan();
        let R_TS = (plan.calibration.cell.X_FT_cutter.inverse()
            * plan.calibration.force_sensor.X_FS)
            .rotation;
        let tool = crate::tool_weight::ToolMass {
            mass_kg: 0.3,
            c_S: Vector3::new(0.0, 0.0, 0.08),
        };
        let R_WS = c.chain.fk(q).rotation * R_TS;
        let mut w = crate::tool_weight::tool_weight_S(&tool, &R_WS) + bias_true;
        for v in w.iter_mut() {
            *v += sigma * rng.sample::<f64, _>(rand_distr::StandardNormal);
        }
        WrenchSample {
            t_s: t,
            wrench_S: w,
        }
    }

    /// A 0.3 kg tool, a sensor 0.3-0.4 N off its calibrated bias and 0.05 N of noise: the tare
    /// above the block finds the true bias, the weight is removed at every orientation, and the
    /// one final-depth passage (12 s through nothing) runs out lifted by less than 2 mm: the cut
    /// completes. Untared, the bias 0.3 N off in f_x alone would slice the blade up at
    /// 0.3 mm/s, 4 mm over the 13 s passage. A calibration that leaves the tool out is caught by the
    /// tare (2.9 N from the calibrated bias) and the run withdraws before the cut.
    #[test]
    fn a_weighing_tool_on_a_biased_noisy_sensor_still_completes_the_final_passage() {
        use rand::SeedableRng;
        let mut plan = short_plan();
        plan.passages.feed_m_s = 0.005;
        let fs = &mut plan.calibration.force_sensor;
        fs.tool_mass_kg = 0.3;
        fs.tool_com_S = Vector3::new(0.0, 0.0, 0.08);
        fs.noise_n = 0.05;
        let bias_true = fs.bias + Vector6::new(-0.3, -0.4, 0.35, 0.01, -0.005, 0.0);
        let run = |plan: &Plan| {
            let mut c = CutterController::new(plan).expect("controller");
            let (mut q, q_p) = above_the_start(&c, plan, 0.03);
            let dt = plan.calibration.cell.control_period_s;
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
            let mut events = Vec::new();
            let mut lift_at_end = None;
            for k in 0..40_000 {
                let t = k as f64 * dt;
                let out = c.tick(&at_rest(
                    t,
                    q,
                    q_p,
                    Some(weighing_sensor(&c, &q, t, &bias_true, 0.05, &mut rng)),
                    (k % 33 == 0).then(|| VisionObservation {
                        t_s: t,
                        points_px: dots(&c, plan, &q, 0.0),
                        foot_px: Vec::new(),
                    }),
                ));
                if out.terms.phase == "retract" && lift_at_end.is_none() {
                    lift_at_end = Some(c.machine.lift());
                }
                events.extend(out.events);
                q = out.cutter.q_cmd;
                if let Some(f) = out.finished {
                    return (f, events, lift_at_end, c.force.bias_S().clone_owned());
                }
            }
            panic!("not finished in 40 s: {events:?}");
        };
        let (f, events, lift, bias) = run(&plan);
        assert!(f.separated, "{f:?}");
        assert_eq!(f.kind, FinishKind::Completed);
        let lift = lift.expect("the passage ended");
        assert!(
            lift > -crate::control::passage::FINAL_DEPTH_TOL_M,
            "lift {lift}"
        );
        // the tare's mean: the true bias to within 5 standard errors (0.05 / sqrt(500) N)
        let se = 0.05 / 500f64.sqrt();
        for i in 0..3 {
            assert!(
                (bias[i] - bias_true[i]).abs() < 5.0 * se,
                "{bias} vs {bias_true}"
            );
        }
        assert!(
            events
                .iter()
                .any(|e| e.reason.contains("tared over 500 samples")),
            "{events:?}"
        );
        // The calibration without the tool: the tare sees the whole weight as bias.
        let mut light = plan.clone();
        light.calibration.force_sensor.tool_mass_kg = 0.0;
        let (f, events, lift, _) = run(&light);
        assert_eq!(f.kind, FinishKind::Withdrawn, "{f:?}");
        assert!(!f.separated);
        assert!(f.reason.contains("TareFault"), "{f:?}");
        assert!(lift.is_none(), "the blade never entered: {events:?}");
    }

    /// The sensor's bias moves between passages (a drift of 0.005 N/min over a run of minutes,
    /// here a step of 0.15 N against the feed once the first passage retracts). Each passage is
    /// tared above the curve start, so the final-depth passage sees no force through nothing and
    /// completes. Tared only before the first passage, eq. 16 turned the step into a slice of
    /// k_z 0.15 N = 0.9 mm/s, 12 mm over the 14 s passage: no passage ever reached the final
    /// depth (seed 3 of the paper's plan left its block uncut so, 40 passages stuck 3-4 mm up).
    #[test]
    fn every_passage_is_tared_so_a_bias_that_moved_does_not_lift_the_blade() {
        use rand::SeedableRng;
        let mut plan = short_plan();
        plan.passages.feed_m_s = 0.005;
        plan.passages.depths_m = vec![0.005, 0.01];
        plan.force.k_z = 0.006;
        // the tool that `weighing_sensor` weighs
        plan.calibration.force_sensor.tool_mass_kg = 0.3;
        plan.calibration.force_sensor.tool_com_S = Vector3::new(0.0, 0.0, 0.08);
        let mut c = CutterController::new(&plan).expect("controller");
        let (mut q, q_p) = above_the_start(&c, &plan, 0.03);
        let dt = plan.calibration.cell.control_period_s;
        let R_TS = (plan.calibration.cell.X_FT_cutter.inverse()
            * plan.calibration.force_sensor.X_FS)
            .rotation;
        let step_S = R_TS.inverse() * Vector3::new(-0.15, 0.0, 0.0);
        let mut bias_true = plan.calibration.force_sensor.bias;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut stepped = false;
        let mut tares = Vec::new();
        let mut lifts = Vec::new();
        let mut finished = None;
        for k in 0..60_000 {
            let t = k as f64 * dt;
            let out = c.tick(&at_rest(
                t,
                q,
                q_p,
                Some(weighing_sensor(&c, &q, t, &bias_true, 0.0, &mut rng)),
                (k % 33 == 0).then(|| VisionObservation {
                    t_s: t,
                    points_px: dots(&c, &plan, &q, 0.0),
                    foot_px: Vec::new(),
                }),
            ));
            assert!(out.safety.is_none(), "t = {t}: {:?}", out.safety);
            if out.terms.phase == "retract" {
                if lifts.len() == tares.len().saturating_sub(1) {
                    lifts.push(c.machine.lift());
                }
                if !stepped {
                    stepped = true;
                    let mut force = bias_true.fixed_rows_mut::<3>(0);
                    force += step_S;
                }
            }
            for e in &out.events {
                if e.reason.contains("tared over") {
                    tares.push(c.force.bias_S().clone_owned());
                }
            }
            q = out.cutter.q_cmd;
            if out.finished.is_some() {
                finished = out.finished;
                break;
            }
        }
        let f = finished.expect("finished within 60 s");
        assert!(f.separated, "{f:?}");
        assert_eq!(f.kind, FinishKind::Completed);
        assert_eq!(tares.len(), 2, "one tare per passage: {tares:?}");
        // the second tare found the bias where it had moved to
        let moved = tares[1] - tares[0];
        assert!(
            (moved.fixed_rows::<3>(0) - step_S).norm() < 1e-9,
            "the tares moved by {moved}, the bias by {step_S}"
        );
        // and the final-depth passage ran out at its depth
        assert_eq!(lifts.len(), 2, "{lifts:?}");
        assert!(lifts[1].abs() < 1e-3, "lifted {} m", lifts[1]);
    }

    /// Near a singularity the QP scales V* to 0 (`speed_scale`); here it is forced to 0 for
    /// 500 ticks (0.5 s) in the middle of the cut, by a QP whose slow-down begins at condition
    /// number 1. The passage clock follows the achieved progress: the set-point stays where it
    /// was (one tick of feed at most) instead of running 10 mm ahead at the 20 mm/s feed, and
    /// once the scale is back the cut goes on from there and completes. (The tool itself drifts
    /// about 2 mm in 0.3 s meanwhile: at scale 0 the QP's posture term still moves it.)
    #[test]
    fn the_passage_clock_waits_while_the_qp_scales_the_motion_to_zero() {
        let plan = short_plan();
        let mut c = CutterController::new(&plan).expect("controller");
        let limits = JointLimits::from_model(&plan.calibration.cutter, &plan.limits).expect("l");
        let qp = |settings: QpSettings| VelocityQp::new(limits.clone(), settings).expect("qp");
        let stalled = QpSettings {
            cond_slowdown: 1.0,
            cond_stop: 1.001,
            ..QpSettings::default()
        };
        let (mut q, q_p) = above_the_start(&c, &plan, 0.03);
        let dt = plan.calibration.cell.control_period_s;
        let v = plan.passages.feed_m_s;
        let bias = plan.calibration.force_sensor.bias;
        let n_stall = 500;
        // (tick of the stall's start, s and the set-point there)
        let mut stall: Option<(usize, f64, [f64; 3])> = None;
        let mut worst_sp: f64 = 0.0;
        let mut worst_ds: f64 = 0.0;
        let mut finished = None;
        for k in 0..20_000 {
            let t = k as f64 * dt;
            let out = c.tick(&at_rest(
                t,
                q,
                q_p,
                Some(WrenchSample {
                    t_s: t,
                    wrench_S: bias,
                }),
                (k % 33 == 0).then(|| VisionObservation {
                    t_s: t,
                    points_px: dots(&c, &plan, &q, 0.0),
                    foot_px: Vec::new(),
                }),
            ));
            assert!(out.safety.is_none(), "safety at t = {t}: {:?}", out.safety);
            match stall {
                None if out.terms.phase == "cut" && out.terms.s_m > 0.02 => {
                    stall = Some((k, out.terms.s_m, out.terms.p_OT_desired));
                    c.qp = qp(stalled.clone());
                }
                Some((k0, s0, pd0)) if k < k0 + n_stall => {
                    assert_eq!(out.terms.qp.speed_scale, 0.0);
                    worst_ds = worst_ds.max(out.terms.s_m - s0);
                    // the set-point stays where it was when the scale fell to 0
                    let d = (0..3)
                        .map(|i| (out.terms.p_OT_desired[i] - pd0[i]).powi(2))
                        .sum::<f64>();
                    worst_sp = worst_sp.max(d.sqrt());
                }
                Some((k0, ..)) if k == k0 + n_stall => c.qp = qp(QpSettings::default()),
                _ => {}
            }
            q = out.cutter.q_cmd;
            if let Some(f) = out.finished {
                finished = Some(f);
                break;
            }
        }
        assert!(stall.is_some(), "the cut began");
        // one tick of feed at most (the tick that met the first zero scale was set by the last
        // scale of 1), where the former clock ran n_stall dt v = 10 mm ahead
        assert!(
            worst_ds <= v * dt + 1e-9,
            "the set-point moved {worst_ds} m along C"
        );
        assert!(worst_sp < 1e-4, "the set-point moved {worst_sp} m");
        let f = finished.expect("finished within 20 s");
        assert!(f.separated && f.kind == FinishKind::Completed, "{f:?}");
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        /// Whatever the inputs (NaN, stale, huge forces, jumps), a command that leaves is either a
        /// Stop (the runner stops the arms) or within every command limit of the supervisor.
        #[test]
        fn no_tick_emits_a_limit_violating_command(
            seq in proptest::collection::vec((
                proptest::collection::vec(-0.05f64..0.05, 7),
                -80.0f64..80.0,
                0.0f64..0.03,
                proptest::bool::weighted(0.05),
                proptest::bool::weighted(0.1),
            ), 1..40)
        ) {
            let plan = short_plan();
            let mut c = CutterController::new(&plan).expect("controller");
            let (mut q, q_p) = above_the_start(&c, &plan, 0.03);
            let dt = plan.calibration.cell.control_period_s;
            let bias = plan.calibration.force_sensor.bias;
            let mut qdot_prev = Joints::zeros();
            let mut q_cmd_prev: Option<Joints> = None;
            for (k, (dq, f, age, nan, no_wrench)) in seq.iter().enumerate() {
                let t = k as f64 * dt;
                let mut qm = q + Joints::from_iterator(dq.iter().copied()) * 0.1;
                if *nan { qm[3] = f64::NAN; }
                let input = TickInput {
                    t_s: t,
                    cutter: state(t, qm),
                    puller: state(t - age, q_p),
                    puller_wrench: None,
                    wrench: (!no_wrench).then_some(WrenchSample { t_s: t - age, wrench_S: bias + Vector6::new(*f, 0.0, 0.0, 0.0, 0.0, 0.0) }),
                    vision: None,
                };
                let out = c.tick(&input);
                if out.safety.as_ref().is_some_and(|s| s.reaction == Reaction::Stop) {
                    prop_assert!(out.finished.is_some());
                    break;
                }
                let ci = CheckInput {
                    t_s: t,
                    cutter: &input.cutter,
                    puller: &input.puller,
                    command: &out.cutter,
                    qdot_prev: &qdot_prev,
                    // the servo's set-point, by the supervisor's own rule from the last command
                    q_ref: Some(&c.supervisor().servo_base(&qm, q_cmd_prev.as_ref())),
                    wrench: input.wrench.as_ref(),
                    vision_age_s: None,
                };
                let bad: Vec<_> = c.supervisor().violations(&ci).into_iter().filter(|v| v.code.is_command_limit()).collect();
                prop_assert!(bad.is_empty(), "tick {}: {:?}", k, bad);
                prop_assert_eq!(c.recheck(&input, &out), Ok(()));
                if out.finished.is_some() { break; }
                qdot_prev = out.cutter.qdot_cmd;
                q_cmd_prev = Some(out.cutter.q_cmd);
                q = out.cutter.q_cmd;
            }
        }
    }
}
