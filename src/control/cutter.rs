//! The cutter's controller (paper Fig. 3): trajectory generator + force correction + vision
//! correction -> Cartesian law -> bounded QP (J_O^+ of Section IV) -> joint position command, then
//! the independent supervisor; plus the puller's impedance command (eqs. 7-8).
//!
//! One [`CutterController::tick`] per control period dt (plan's cell period):
//! 1. force: debias, wrench to T, low-pass, zdot_T = min(0, k_z f_x) (eq. 16);
//! 2. kinematics: X_OT = X_OW X_WT(q), J_O = blkdiag(R_OW, R_OW) J_W(q) (eq. 1);
//! 3. vision (while cutting, on a new image): eqs. 17-19 with the camera at X_OW X_WF(q) X_FC;
//!    the deviation is held when too few dots are seen, and integrated into the path offset;
//! 4. passage machine: desired pose X_OT^d (eqs. 9-15, slicing lift along z_T) and V_ff;
//! 5. Fig. 3's law: V* = V_ff + K dX(X_OT, X*), X* = vision offset applied to X_OT^d;
//! 6. QP: qdot (hard joint bounds), q_cmd = q + qdot dt (FRI joint position mode);
//! 7. supervisor: every limit re-checked; the reaction (hold / retract / stop) replaces the
//!    command when needed, and the replacement is checked again.
#![allow(non_snake_case)]

use nalgebra::{Isometry3, Vector3, Vector6};

use super::force::ForceController;
use super::law::{cartesian_law, VisionOffset};
use super::passage::{Event, EventKind, Finish, PassageMachine, Phase};
use super::pulling::puller_command;
use super::supervisor::{CheckInput, Reaction, Supervisor, Violation, ViolationCode};
use super::vision::{VisionCorrection, VisionGeometry};
use super::{ControlError, ControlTerms, QpTerms, SafetyEvent, TickInput, TickOutput, VisionTerms};
use crate::cell::{CutterCommand, Joints, PullerCommand};
use crate::kinematics::{jacobian_in, Chain};
use crate::plan::model::{CellCalibration, Plan, PullSpec, TrackingSpec, DOF};
use crate::qp::{JointLimits, QpInput, QpSettings, VelocityQp};
use crate::trajectory::Curve;

/// Time over which the pulling wrench f_p is ramped in from the start (s).
pub const PULL_RAMP_S: f64 = 1.0;

#[derive(Debug, Clone, Default)]
struct VisionState {
    last: Option<VisionCorrection>,
    /// Exposure time of the last fresh correction.
    t_valid: Option<f64>,
    lost: bool,
}

/// The controller of both arms for one plan.
pub struct CutterController {
    dt: f64,
    chain: Chain<DOF>,
    qp: VelocityQp,
    q_preferred: Joints,
    X_OW: Isometry3<f64>,
    X_WO: Isometry3<f64>,
    X_FC: Isometry3<f64>,
    force: ForceController,
    vision: VisionGeometry,
    vision_state: VisionState,
    k_p_vision: f64,
    k_r_vision: f64,
    offset: VisionOffset,
    tracking: TrackingSpec,
    pull: PullSpec,
    cell: CellCalibration,
    machine: PassageMachine,
    supervisor: Supervisor,
    qdot_prev: Joints,
    last_cmd: Option<CutterCommand>,
    started: Option<f64>,
    holding: bool,
    t_cut_start: Option<f64>,
    stopped: Option<Finish>,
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
            ),
            vision: VisionGeometry::new(plan),
            vision_state: VisionState::default(),
            k_p_vision: plan.vision.k_p,
            k_r_vision: plan.vision.k_r,
            offset: VisionOffset::default(),
            tracking: plan.tracking.clone(),
            pull: plan.pull.clone(),
            cell: cell.clone(),
            machine,
            supervisor,
            qdot_prev: Joints::zeros(),
            last_cmd: None,
            started: None,
            holding: false,
            t_cut_start: None,
            stopped: None,
        })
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

    /// Begin (or restart) the plan from the measured joints `q0` at time `t_s`: the approach starts
    /// from the tool pose there. Called by the first tick when the caller did not.
    pub fn start(&mut self, t_s: f64, q0: &Joints) -> Vec<Event> {
        self.started = Some(t_s);
        self.qdot_prev = Joints::zeros();
        self.holding = false;
        self.stopped = None;
        self.offset = VisionOffset::default();
        self.vision_state = VisionState::default();
        let X_OT0 = self.tool_in_object(q0);
        self.machine.start(t_s, &X_OT0)
    }

    /// The velocity previously commanded (for the runner's re-check).
    pub fn qdot_prev(&self) -> &Joints {
        &self.qdot_prev
    }

    fn puller(&self, t_s: f64) -> PullerCommand {
        let scale = match self.started {
            Some(t0) => (t_s - t0) / PULL_RAMP_S,
            None => 0.0,
        };
        puller_command(&self.pull, &self.cell, &self.X_WO, scale)
    }

    /// One control period. Pure: the same inputs in the same order give the same outputs.
    pub fn tick(&mut self, input: &TickInput) -> TickOutput {
        let t = input.t_s;
        let q = input.cutter.q;
        let mut events = Vec::new();
        if self.started.is_none() && finite_joints(&q) && t.is_finite() {
            events.extend(self.start(t, &q));
        }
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
            let cmd = self.rest_command(&q);
            terms.phase = Phase::Done.as_str().into();
            return TickOutput {
                cutter: cmd,
                puller,
                terms,
                events,
                safety: None,
                finished: Some(f),
            };
        }
        if !(finite_joints(&q) && finite_joints(&input.cutter.qdot) && t.is_finite()) {
            let v = Violation {
                code: ViolationCode::NonFinite,
                reaction: Reaction::Stop,
                reason: "measured cutter joints or tick time not finite".into(),
            };
            return self.stop_output(t, v, puller, terms, events);
        }

        // 1. force (eq. 16)
        if let Some(w) = &input.wrench {
            self.force.update(w.t_s, &w.wrench_S);
        }
        let zdot = self.force.slicing_velocity();
        if let Some((_, w)) = self.force.filtered() {
            terms.wrench_T = [w[0], w[1], w[2], w[3], w[4], w[5]];
            terms.resistive_force_n = w[0];
        }
        terms.zdot_slice_m_s = zdot;

        // 2. kinematics (eq. 1)
        let (X_WT, J_W) = self.chain.fk_jacobian(&q);
        let X_OT = self.X_OW * X_WT;
        let J_O = jacobian_in(&self.X_OW.rotation, &J_W);
        terms.p_OT = arr3(&X_OT.translation.vector);

        // 3. vision (eqs. 17-19)
        let cutting = self.machine.phase().cutting();
        let mut fresh = false;
        if let (true, Some(obs)) = (cutting, &input.vision) {
            let X_OC = self.X_OW * self.chain.flange(&q) * self.X_FC;
            let s_tool = self.machine.curve().arc_length(X_OT.translation.x);
            match self.vision.correction(
                self.machine.curve(),
                obs.t_s,
                &obs.points_px,
                &X_OC,
                s_tool,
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

        // 4. passage machine
        let phase_before = self.machine.phase();
        let step_dt = if self.holding { 0.0 } else { self.dt };
        let sp = self.machine.step(t, step_dt, &X_OT, zdot, &mut events);
        let phase = self.machine.phase();
        if phase.cutting() && !phase_before.cutting() {
            self.t_cut_start = Some(t);
        }
        if let Some(f) = self.machine.finish().cloned() {
            let cmd = self.rest_command(&q);
            self.commit(cmd);
            terms.phase = phase.as_str().into();
            return TickOutput {
                cutter: cmd,
                puller,
                terms,
                events,
                safety: None,
                finished: Some(f),
            };
        }

        // 5. Fig. 3 law
        let X_star = self.offset.apply(&sp.X_OT);
        let V_star = cartesian_law(
            &X_OT,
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

        // 6. QP
        let sol = self.qp.solve(&QpInput {
            J: J_O,
            V_star,
            weights: Vector6::repeat(1.0),
            q,
            qdot_prev: self.qdot_prev,
            q_preferred: self.q_preferred,
            dt: self.dt,
        });
        let (nominal, qp_violation) = match sol {
            Ok(s) => {
                terms.qp = QpTerms {
                    status: format!("{:?}", s.status),
                    iterations: s.iterations as u32,
                    active: s
                        .active
                        .iter()
                        .map(|a| a.map(|b| format!("{b:?}")))
                        .collect(),
                    manipulability: s.manipulability,
                    condition_number: s.condition_number,
                    speed_scale: s.speed_scale,
                };
                (
                    CutterCommand {
                        q_cmd: q + s.qdot * self.dt,
                        qdot_cmd: s.qdot,
                    },
                    None,
                )
            }
            Err(e) => {
                terms.qp.status = format!("error: {e}");
                (
                    self.supervisor.hold_command(&q, &self.qdot_prev),
                    Some(Violation {
                        code: ViolationCode::QpFailure,
                        reaction: ViolationCode::QpFailure.reaction(),
                        reason: format!("QP failed: {e}"),
                    }),
                )
            }
        };

        // 7. supervisor
        let vision_age = if phase.cutting() {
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
                wrench: input.wrench.as_ref(),
                vision_age_s: vision_age,
            };
            self.supervisor.violations(&ci)
        };
        if let Some(v) = qp_violation {
            violations.insert(0, v);
            violations.sort_by(|a, b| b.reaction.cmp(&a.reaction));
        }
        // Already leaving the material: the retract itself is the reaction to retract-class faults.
        if phase == Phase::Retract {
            violations.retain(|v| v.reaction != Reaction::Retract);
        }
        let Some(worst) = violations.into_iter().next() else {
            self.holding = false;
            self.commit(nominal);
            return TickOutput {
                cutter: nominal,
                puller,
                terms,
                events,
                safety: None,
                finished: None,
            };
        };
        if worst.reaction == Reaction::Stop {
            return self.stop_output(t, worst, puller, terms, events);
        }
        let hold = self.supervisor.hold_command(&q, &self.qdot_prev);
        if worst.reaction == Reaction::Retract
            && self.machine.abort(t, &X_OT, &worst.reason, &mut events)
        {
            self.holding = false;
        } else {
            self.holding = true;
        }
        events.push(Event {
            t_s: t,
            kind: EventKind::Safety,
            reason: format!("{:?}: {}", worst.code, worst.reason),
        });
        // The replacement command must itself respect every command limit.
        let again = {
            let ci = CheckInput {
                t_s: t,
                cutter: &input.cutter,
                puller: &input.puller,
                command: &hold,
                qdot_prev: &self.qdot_prev,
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
            safety: Some(SafetyEvent {
                code: worst.code,
                reaction: worst.reaction,
                reason: worst.reason,
            }),
            finished: None,
        }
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
            reason: format!("safety stop: {:?}: {}", v.code, v.reason),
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
