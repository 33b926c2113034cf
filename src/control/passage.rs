//! Passages (paper Section V): approach above the curve start, descend to the passage depth, cut
//! along the curve (slicing while the material resists), and when the tool point rises to within
//! [`SLICED_OUT_M`] of the top of the object or the cut has run out past the curve's end, retract
//! and return to the start for the next passage. The run-out ([`crate::trajectory::run_out`])
//! carries the tool point past the end along the end tangent until the whole tilted edge has left
//! the cut surface. Done when a passage completes its run-out at the final depth with less than
//! [`FINAL_DEPTH_TOL_M`] of lift (the edge then swept the whole cut surface in that one passage),
//! or after the maximum number of passages. Every transition is an [`Event`] with a reason.
//!
//! The machine produces the desired tool pose X_OT* (before the vision correction) and its
//! feed-forward twist V_ff in O. Slicing (eq. 16) is integrated into a lift along z_T of the tool:
//! `lift += zdot_T dt` with zdot_T <= 0, and z_T points down, so the blade rises; the lift is kept
//! for the rest of the passage (the blade never re-enters deeper within a passage).
#![allow(non_snake_case)]

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3, Vector6};
use serde::Serialize;

use crate::plan::model::{PassageSpec, Plan};
use crate::trajectory::{
    cut_frame, cut_interpolation, passage_s, run_in, Curve, Interpolation, TrajectoryError,
};

/// Distance of the tool point from a travel target under which the target counts as reached (m).
pub const ARRIVE_TOL_M: f64 = 2e-3;
/// Orientation error under which a travel target counts as reached (rad).
pub const ARRIVE_TOL_RAD: f64 = 0.02;
/// Depth of the tool point below the top under which the slice has carried the blade out of the
/// material and the passage retracts (m). Eq. 16 lifts only on a resistance beyond the sensor's
/// noise band, and the resistance falls with the engaged depth: a blade that tracks its set-point
/// approaches the top without ever passing it (it skimmed the rest of the curve 0.1 mm deep on the
/// paper's plan). Section V's "rises above the object" is this close to the top.
pub const SLICED_OUT_M: f64 = 5e-4;
/// Largest slicing lift at the end of the run-out for the passage to count as at the final depth (m).
pub const FINAL_DEPTH_TOL_M: f64 = 2e-3;
/// The phase shown as "slice" starts when the slicing speed of eq. 16 exceeds this (m/s) and ends
/// when it falls below [`SLICE_LEAVE_M_S`]: a hysteresis so that sensor noise does not toggle the
/// reported phase every few milliseconds. The slicing motion itself always follows eq. 16.
pub const SLICE_ENTER_M_S: f64 = 2e-4;
/// See [`SLICE_ENTER_M_S`].
pub const SLICE_LEAVE_M_S: f64 = 5e-5;

/// Phase of the passage machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    Approach,
    /// At rest above the curve start before each passage's descent, while the controller tares
    /// the force sensor (`control::force`): the blade touches nothing.
    Tare,
    Descend,
    Cut,
    Slice,
    Retract,
    Return,
    Done,
}

impl Phase {
    pub fn as_str(self) -> &'static str {
        match self {
            Phase::Approach => "approach",
            Phase::Tare => "tare",
            Phase::Descend => "descend",
            Phase::Cut => "cut",
            Phase::Slice => "slice",
            Phase::Retract => "retract",
            Phase::Return => "return",
            Phase::Done => "done",
        }
    }

    /// The blade may be in the material.
    pub fn in_material(self) -> bool {
        matches!(self, Phase::Descend | Phase::Cut | Phase::Slice)
    }

    /// Moving along the curve (vision required).
    pub fn cutting(self) -> bool {
        matches!(self, Phase::Cut | Phase::Slice)
    }
}

/// What happened.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum EventKind {
    /// The passage machine changed phase.
    Phase {
        passage: usize,
        from: Phase,
        to: Phase,
    },
    /// Vision stopped giving fresh corrections (the last one is held).
    VisionLost,
    /// Vision gives fresh corrections again.
    VisionRecovered,
    /// The supervisor reacted to a violation.
    Safety,
    /// The run is over.
    Finished { separated: bool },
}

/// One event.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Event {
    pub t_s: f64,
    pub kind: EventKind,
    pub reason: String,
}

/// How a run ended, as far as the arm is concerned.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FinishKind {
    /// The plan ran to its end (cut complete, or the last passage), the blade lifted out.
    Completed,
    /// Stopped before the end (a fault that outlasted its reaction, the operator), after the blade
    /// was lifted out of the material.
    Withdrawn,
    /// Emergency stop where the arm was: the blade may still be in the material.
    Emergency,
}

/// How the run ended.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Finish {
    pub separated: bool,
    pub kind: FinishKind,
    pub reason: String,
}

/// Largest lag of the tool behind the cut's set-point, along the path, before the passage clock
/// waits for it (m). The controller advances the clock at the QP's speed scale, so the set-point
/// follows the achieved progress near singularities; this bound holds it when anything else (a
/// joint bound of the QP, a slow arm) keeps the tool back: 0.5 s of the paper's 10 mm/s feed.
/// It is a guard against a set-point running away, not a throttle: the tool's ordinary tracking
/// error (about 1 mm along the path and 2 mm along z_T while the cut's feed and the slicing lift
/// start, on the paper's plan) stays below it. At 1 mm the clock waited on most ticks of the
/// paper's plan and its passages took 4 times as long.
pub const MAX_LAG_M: f64 = 5e-3;

/// A straight travel move at constant speed, orientation slerped with the same fraction.
#[derive(Debug, Clone, Copy)]
struct Segment {
    from: Vector3<f64>,
    to: Vector3<f64>,
    R_from: UnitQuaternion<f64>,
    R_to: UnitQuaternion<f64>,
    elapsed: f64,
}

impl Segment {
    fn fraction(&self, speed: f64) -> f64 {
        let len = (self.to - self.from).norm();
        if len <= 0.0 || speed <= 0.0 {
            1.0
        } else {
            (speed * self.elapsed / len).clamp(0.0, 1.0)
        }
    }

    fn pose(&self, speed: f64) -> Isometry3<f64> {
        let f = self.fraction(speed);
        let p = self.from + (self.to - self.from) * f;
        let R = self
            .R_from
            .try_slerp(&self.R_to, f, 1e-9)
            .unwrap_or(self.R_to);
        Isometry3::from_parts(Translation3::from(p), R)
    }

    fn velocity(&self, speed: f64) -> Vector6<f64> {
        let d = self.to - self.from;
        let len = d.norm();
        if self.fraction(speed) >= 1.0 || len <= 0.0 {
            return Vector6::zeros();
        }
        let v = d / len * speed;
        Vector6::new(v.x, v.y, v.z, 0.0, 0.0, 0.0)
    }
}

/// Output of one step of the machine.
#[derive(Debug, Clone)]
pub struct Setpoint {
    /// Desired tool pose in O (before vision).
    pub X_OT: Isometry3<f64>,
    /// Feed-forward twist in O (linear, angular).
    pub V_ff: Vector6<f64>,
    /// Arc length of the desired point along C (m).
    pub s_m: f64,
}

/// The passage state machine.
#[derive(Debug, Clone)]
pub struct PassageMachine {
    curve: Curve,
    interp: Interpolation,
    cut_interps: Vec<Interpolation>,
    theta: f64,
    h: f64,
    approach_z: f64,
    travel_speed: f64,
    last_depth_index: usize,
    max_passages: usize,
    spec: PassageSpec,
    last: Isometry3<f64>,
    phase: Phase,
    passage: usize,
    seg: Segment,
    cut_clock: f64,
    /// The cut's clock waited this step: the tool lags the set-point by more than [`MAX_LAG_M`].
    waiting: bool,
    lift: f64,
    s_m: f64,
    finish: Option<Finish>,
    /// The finish to declare when the retract under way reaches the approach height: the run
    /// ends with the blade out of the material.
    pending: Option<Finish>,
    /// Each passage's arrival above the curve start waits in [`Phase::Tare`] for
    /// [`PassageMachine::end_tare`].
    tare_pending: bool,
}

impl PassageMachine {
    pub fn new(plan: &Plan, curve: Curve) -> Result<Self, TrajectoryError> {
        let interp = Interpolation::new(
            plan.passages.interpolation,
            curve.length(),
            plan.passages.feed_m_s,
        )?;
        // r(t) of each scheduled depth's cut, run-out included (the last one repeats).
        let cut_interps = plan
            .passages
            .depths_m
            .iter()
            .map(|d| cut_interpolation(plan, &curve, *d))
            .collect::<Result<Vec<_>, _>>()?;
        let h = plan.object.size.z;
        let id = Isometry3::identity();
        Ok(Self {
            cut_interps,
            theta: plan.cutting_angle_rad,
            h,
            approach_z: h + plan.passages.approach_height_m,
            travel_speed: plan.passages.travel_speed_m_s,
            last_depth_index: plan.passages.depths_m.len().saturating_sub(1),
            max_passages: plan.passages.max_passages.max(1),
            spec: plan.passages.clone(),
            last: id,
            curve,
            interp,
            phase: Phase::Approach,
            passage: 0,
            seg: Segment {
                from: id.translation.vector,
                to: id.translation.vector,
                R_from: id.rotation,
                R_to: id.rotation,
                elapsed: 0.0,
            },
            cut_clock: 0.0,
            waiting: false,
            lift: 0.0,
            s_m: 0.0,
            finish: None,
            pending: None,
            tare_pending: true,
        })
    }

    pub fn curve(&self) -> &Curve {
        &self.curve
    }
    pub fn phase(&self) -> Phase {
        self.phase
    }
    pub fn passage(&self) -> usize {
        self.passage
    }
    pub fn lift(&self) -> f64 {
        self.lift
    }
    pub fn finish(&self) -> Option<&Finish> {
        self.finish.as_ref()
    }

    /// Where passage `k`'s cut begins, at height z: the start of its run-in
    /// ([`crate::trajectory::run_in`]), before the curve's start.
    fn start_pose(&self, z: f64, k: usize) -> Isometry3<f64> {
        let s = -run_in(self.depth(k), self.theta);
        cut_frame(&self.curve, s, z, self.theta).0
    }

    /// z of the current passage's cut.
    fn cut_z(&self, plan_depth: f64) -> f64 {
        self.h - plan_depth
    }

    /// Begin with the approach from the current tool pose X_OT0.
    pub fn start(&mut self, t_s: f64, X_OT0: &Isometry3<f64>) -> Vec<Event> {
        let target = self.start_pose(self.approach_z, self.passage);
        self.seg = Segment {
            from: X_OT0.translation.vector,
            to: target.translation.vector,
            R_from: X_OT0.rotation,
            R_to: target.rotation,
            elapsed: 0.0,
        };
        self.phase = Phase::Approach;
        self.passage = 0;
        self.finish = None;
        self.pending = None;
        self.tare_pending = true;
        vec![Event {
            t_s,
            kind: EventKind::Phase {
                passage: 0,
                from: Phase::Approach,
                to: Phase::Approach,
            },
            reason: format!(
                "approach to {:.1} mm above the curve start",
                (self.approach_z - self.h) * 1e3
            ),
        }]
    }

    fn go(&mut self, t_s: f64, to: Phase, reason: String, events: &mut Vec<Event>) {
        events.push(Event {
            t_s,
            kind: EventKind::Phase {
                passage: self.passage,
                from: self.phase,
                to,
            },
            reason,
        });
        self.phase = to;
    }

    fn travel(&mut self, from: &Isometry3<f64>, to: &Isometry3<f64>) {
        self.seg = Segment {
            from: from.translation.vector,
            to: to.translation.vector,
            R_from: from.rotation,
            R_to: to.rotation,
            elapsed: 0.0,
        };
    }

    fn arrived(&self, X_OT: &Isometry3<f64>) -> bool {
        let dp = (X_OT.translation.vector - self.seg.to).norm();
        let dR = (self.seg.R_to * X_OT.rotation.inverse()).angle();
        self.seg.fraction(self.travel_speed) >= 1.0 && dp < ARRIVE_TOL_M && dR < ARRIVE_TOL_RAD
    }

    /// How far the tool `X_OT` lags the last set-point along the path: the distance from the
    /// tool to the set-point along the horizontal part of x_T (the curve's tangent s, since
    /// x_T = cos(theta) s + sin(theta) a); negative when the tool is ahead.
    fn lag(&self, X_OT: &Isometry3<f64>) -> f64 {
        let x_T = self.last.rotation * Vector3::x();
        let s = Vector3::new(x_T.x, x_T.y, 0.0);
        let n = s.norm();
        if !n.is_finite() || n <= 1e-9 {
            return 0.0;
        }
        (self.last.translation.vector - X_OT.translation.vector).dot(&s) / n
    }

    /// Abandon the passage now (the supervisor's Retract reaction): go straight up to the approach
    /// height from `current`, the tool's pose on the planned path (the vision offset the tool
    /// follows removed: the command applies it again). Returns true when a retract was started
    /// (the blade was in, or going into, the material).
    pub fn abort(
        &mut self,
        t_s: f64,
        current: &Isometry3<f64>,
        reason: &str,
        events: &mut Vec<Event>,
    ) -> bool {
        if !self.phase.in_material() {
            return false;
        }
        self.begin_retract(t_s, current, format!("safety: {reason}"), events);
        true
    }

    /// End the run with the blade out of the material (the `Withdraw` reaction): with the tip
    /// above the block's top, finish now; in the material, retract from `current` (planned path,
    /// as for [`PassageMachine::abort`]) and finish at the approach height; already retracting,
    /// finish when the retract arrives.
    pub fn withdraw(
        &mut self,
        t_s: f64,
        current: &Isometry3<f64>,
        reason: &str,
        events: &mut Vec<Event>,
    ) {
        if self.finish.is_some() {
            return;
        }
        let finish = Finish {
            separated: false,
            kind: FinishKind::Withdrawn,
            reason: reason.to_string(),
        };
        // With the tip above the top, the whole edge (which rises from the tip) is out.
        if current.translation.vector.z > self.h && self.phase != Phase::Done {
            let separated = self.pending.as_ref().is_some_and(|p| p.separated);
            self.pending = None;
            return self.end(
                t_s,
                Finish {
                    separated,
                    ..finish
                },
                events,
            );
        }
        match self.phase {
            Phase::Descend | Phase::Cut | Phase::Slice => {
                self.pending = Some(finish);
                self.begin_retract(t_s, current, format!("withdraw: {reason}"), events);
            }
            Phase::Retract => {
                // A cut that completed keeps its verdict: the withdraw only ends the run sooner.
                let separated = self.pending.as_ref().is_some_and(|p| p.separated);
                self.pending = Some(Finish {
                    separated,
                    ..finish
                });
            }
            Phase::Approach | Phase::Tare | Phase::Return | Phase::Done => {
                self.end(t_s, finish, events)
            }
        }
    }

    /// The tare is over (taken, or failed and the run withdraws): from [`Phase::Tare`], descend
    /// for the first cut. `reason` says what the tare found.
    pub fn end_tare(&mut self, t_s: f64, reason: &str, events: &mut Vec<Event>) {
        self.tare_pending = false;
        if self.phase == Phase::Tare {
            self.begin_descend_because(t_s, reason, events);
        }
    }

    fn begin_descend(&mut self, t_s: f64, events: &mut Vec<Event>) {
        self.begin_descend_because(t_s, "above the curve start", events);
    }

    fn begin_descend_because(&mut self, t_s: f64, why: &str, events: &mut Vec<Event>) {
        let depth = self.depth(self.passage);
        let target = self.start_pose(self.cut_z(depth), self.passage);
        let from = self.seg.pose(self.travel_speed);
        self.travel(&from, &target);
        self.go(
            t_s,
            Phase::Descend,
            format!("{why}: descend to depth {:.1} mm", depth * 1e3),
            events,
        );
    }

    /// A withdraw is under way (the run ends when the retract arrives at the top).
    pub fn withdrawing(&self) -> bool {
        self.pending
            .as_ref()
            .is_some_and(|p| p.kind == FinishKind::Withdrawn)
    }

    fn end(&mut self, t_s: f64, finish: Finish, events: &mut Vec<Event>) {
        self.go(t_s, Phase::Done, finish.reason.clone(), events);
        events.push(Event {
            t_s,
            kind: EventKind::Finished {
                separated: finish.separated,
            },
            reason: finish.reason.clone(),
        });
        self.finish = Some(finish);
    }

    fn begin_retract(
        &mut self,
        t_s: f64,
        from: &Isometry3<f64>,
        reason: String,
        events: &mut Vec<Event>,
    ) {
        let mut top = *from;
        top.translation.vector.z = self.approach_z.max(from.translation.vector.z);
        self.travel(from, &top);
        self.go(t_s, Phase::Retract, reason, events);
    }

    fn cut_pose(&self, depth: f64) -> (Isometry3<f64>, Vector6<f64>, f64) {
        let s = passage_s(self.interp.distance(self.cut_clock), depth, self.theta);
        let (mut X, x) = cut_frame(&self.curve, s, self.cut_z(depth), self.theta);
        let z_T = X.rotation * Vector3::z();
        X.translation.vector += z_T * self.lift;
        let speed = self.interp.speed(self.cut_clock);
        let t = self.curve.tangent(x);
        let w_z = if (0.0..self.curve.length()).contains(&s) {
            let d1 = self.curve.slope(x);
            let n = (1.0 + d1 * d1).sqrt();
            speed * self.curve.second_derivative(x) / (n * n * n)
        } else {
            0.0 // the run-out is straight
        };
        let v = t * speed;
        (X, Vector6::new(v.x, v.y, v.z, 0.0, 0.0, w_z), s)
    }

    /// Advance the clocks by `dt` (0 while the supervisor holds; the controller passes the
    /// period times the QP's speed scale, so that the set-point follows the achieved progress)
    /// with the measured tool pose `X_OT`, the slicing velocity `zdot_T` of eq. 16 and the depth
    /// schedule of `plan`. In the cut the clock also waits while the tool lags the set-point by
    /// more than [`MAX_LAG_M`] along the path.
    pub fn step(
        &mut self,
        t_s: f64,
        dt: f64,
        X_OT: &Isometry3<f64>,
        zdot_T: f64,
        events: &mut Vec<Event>,
    ) -> Setpoint {
        let sp = self.step_inner(t_s, dt, X_OT, zdot_T, events);
        self.last = sp.X_OT;
        sp
    }

    /// Depth below the top of passage k (the schedule's last entry repeating).
    pub fn depth(&self, k: usize) -> f64 {
        self.spec.depth(k)
    }

    fn step_inner(
        &mut self,
        t_s: f64,
        dt: f64,
        X_OT: &Isometry3<f64>,
        zdot_T: f64,
        events: &mut Vec<Event>,
    ) -> Setpoint {
        let dt = if dt.is_finite() && dt > 0.0 { dt } else { 0.0 };
        let depth = self.depth(self.passage);
        match self.phase {
            Phase::Approach | Phase::Return => {
                self.seg.elapsed += dt;
                if self.arrived(X_OT) {
                    if self.tare_pending {
                        self.go(
                            t_s,
                            Phase::Tare,
                            "above the curve start: tare the force sensor".into(),
                            events,
                        );
                    } else {
                        self.begin_descend(t_s, events);
                    }
                }
            }
            Phase::Tare => {}
            Phase::Descend => {
                self.seg.elapsed += dt;
                if self.arrived(X_OT) {
                    self.cut_clock = 0.0;
                    self.lift = 0.0;
                    // The cut runs along C and on past its end by the run-out.
                    let k = self.passage.min(self.cut_interps.len().saturating_sub(1));
                    if let Some(interp) = self.cut_interps.get(k) {
                        self.interp = *interp;
                    }
                    self.go(
                        t_s,
                        Phase::Cut,
                        format!("at depth {:.1} mm: cut along the curve", depth * 1e3),
                        events,
                    );
                }
            }
            Phase::Cut | Phase::Slice => {
                let zdot = if zdot_T.is_finite() {
                    zdot_T.min(0.0)
                } else {
                    0.0
                };
                self.waiting = dt > 0.0 && self.lag(X_OT) > MAX_LAG_M;
                if dt > 0.0 && !self.waiting {
                    self.cut_clock += dt;
                    self.lift += zdot * dt;
                }
                if self.phase == Phase::Cut && zdot < -SLICE_ENTER_M_S {
                    self.go(
                        t_s,
                        Phase::Slice,
                        format!("material resists: slicing at {:.2} mm/s", -zdot * 1e3),
                        events,
                    );
                } else if self.phase == Phase::Slice && zdot > -SLICE_LEAVE_M_S {
                    self.go(
                        t_s,
                        Phase::Cut,
                        "resistance gone: pressing only".into(),
                        events,
                    );
                }
                let (X_d, _, _) = self.cut_pose(depth);
                if X_OT.translation.z > self.h - SLICED_OUT_M {
                    self.begin_retract(
                        t_s,
                        &X_d,
                        format!(
                            "tool point rose out of the material (z = {:.1} mm, within {:.1} mm of the top h = {:.1} mm)",
                            X_OT.translation.z * 1e3,
                            SLICED_OUT_M * 1e3,
                            self.h * 1e3
                        ),
                        events,
                    );
                } else if self.cut_clock >= self.interp.duration() {
                    let final_depth = self.passage >= self.last_depth_index;
                    if final_depth && self.lift > -FINAL_DEPTH_TOL_M {
                        // The cut is complete; the run ends once the blade is lifted out.
                        self.pending = Some(Finish {
                            separated: true,
                            kind: FinishKind::Completed,
                            reason: format!(
                                "passage {} cut past the curve end at the final depth {:.1} mm",
                                self.passage,
                                depth * 1e3
                            ),
                        });
                        self.begin_retract(
                            t_s,
                            &X_d,
                            "run-out past the curve end reached at the final depth: lift out"
                                .into(),
                            events,
                        );
                    } else {
                        self.begin_retract(
                            t_s,
                            &X_d,
                            format!(
                                "past the curve end at depth {:.1} mm (lifted {:.1} mm): next passage",
                                (depth + self.lift) * 1e3,
                                -self.lift * 1e3
                            ),
                            events,
                        );
                    }
                }
            }
            Phase::Retract => {
                self.seg.elapsed += dt;
                if self.arrived(X_OT) {
                    if let Some(f) = self.pending.take() {
                        self.end(t_s, f, events);
                    } else if self.passage + 1 >= self.max_passages {
                        let reason = format!("maximum of {} passages reached", self.max_passages);
                        let f = Finish {
                            separated: false,
                            kind: FinishKind::Completed,
                            reason,
                        };
                        self.end(t_s, f, events);
                    } else {
                        let from = self.seg.pose(self.travel_speed);
                        let to = self.start_pose(self.approach_z, self.passage + 1);
                        self.travel(&from, &to);
                        self.passage += 1;
                        // Every passage is tared above the curve start: over a run of minutes
                        // the sensor's bias drifts (0.005 N/min gives 0.08 N in the paper's
                        // plan), and eq. 16 turns such a bias into a lift of k_z f_x.
                        self.tare_pending = true;
                        self.go(
                            t_s,
                            Phase::Return,
                            format!("return to the start for passage {}", self.passage),
                            events,
                        );
                    }
                }
            }
            Phase::Done => {}
        }
        match self.phase {
            Phase::Cut | Phase::Slice => {
                let (X, mut V, s) = self.cut_pose(self.depth(self.passage));
                let z_T = X.rotation * Vector3::z();
                let zdot = if zdot_T.is_finite() {
                    zdot_T.min(0.0)
                } else {
                    0.0
                };
                V.fixed_rows_mut::<3>(0).add_assign(&(z_T * zdot));
                // a set-point that waits does not move: no feed-forward
                if dt <= 0.0 || self.waiting {
                    V = Vector6::zeros();
                }
                self.s_m = s;
                Setpoint {
                    X_OT: X,
                    V_ff: V,
                    s_m: s,
                }
            }
            Phase::Done => Setpoint {
                X_OT: self.last,
                V_ff: Vector6::zeros(),
                s_m: self.s_m,
            },
            _ => {
                let V = if dt > 0.0 {
                    self.seg.velocity(self.travel_speed)
                } else {
                    Vector6::zeros()
                };
                if matches!(
                    self.phase,
                    Phase::Approach | Phase::Tare | Phase::Return | Phase::Descend
                ) {
                    self.s_m = 0.0;
                }
                Setpoint {
                    X_OT: self.seg.pose(self.travel_speed),
                    V_ff: V,
                    s_m: self.s_m,
                }
            }
        }
    }
}

use std::ops::AddAssign;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::fixture;

    struct Run {
        events: Vec<Event>,
        setpoints: Vec<(f64, Phase, Setpoint)>,
        /// The lift when each passage's cut ended (at the start of its retract).
        lifts: Vec<f64>,
        m: PassageMachine,
    }

    /// Perfect tracking: the tool is where the previous setpoint was. `zdot` as a function of
    /// (phase, s).
    fn run(plan: &Plan, zdot: &dyn Fn(Phase, f64) -> f64, max_t: f64) -> Run {
        let curve = Curve::new(&plan.curve).expect("curve");
        let mut m = PassageMachine::new(plan, curve).expect("machine");
        let X0 = Isometry3::from_parts(
            Translation3::new(0.05, 0.05, 0.2),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 3.0),
        );
        let mut events = m.start(0.0, &X0);
        let mut X = X0;
        let dt = 0.01;
        let mut setpoints = Vec::new();
        let mut lifts = Vec::new();
        let mut t = 0.0;
        while t < max_t && m.finish().is_none() {
            t += dt;
            let z = zdot(m.phase(), m.s_m);
            let before = m.phase();
            if before == Phase::Tare {
                m.end_tare(t, "tared", &mut events);
            }
            let sp = m.step(t, dt, &X, z, &mut events);
            if before.cutting() && !m.phase().cutting() {
                lifts.push(m.lift());
            }
            X = sp.X_OT;
            setpoints.push((t, m.phase(), sp));
        }
        Run {
            events,
            setpoints,
            lifts,
            m,
        }
    }

    fn phases(events: &[Event]) -> Vec<Phase> {
        events
            .iter()
            .filter_map(|e| match e.kind {
                EventKind::Phase { to, .. } => Some(to),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn two_depth_schedule_separates_on_the_second_passage() {
        let plan = fixture::plan();
        let r = run(&plan, &|_, _| 0.0, 200.0);
        use Phase::*;
        assert_eq!(
            phases(&r.events),
            vec![Approach, Tare, Descend, Cut, Retract, Return, Tare, Descend, Cut, Retract, Done]
        );
        let f = r.m.finish().expect("finished");
        assert!(f.separated, "{f:?}");
        assert_eq!(f.kind, FinishKind::Completed);
        // The finished cut ends with the blade lifted to the approach height.
        let (_, last_phase, last) = r.setpoints.last().expect("setpoints");
        assert_eq!(*last_phase, Done);
        let top = plan.object.size.z + plan.passages.approach_height_m;
        // (within one travel step of 0.5 mm: the test's tool follows the set-point one step late)
        let z = last.X_OT.translation.z;
        assert!(
            (z - top).abs() <= 0.05 * 0.01 + 1e-12,
            "ended at z = {z}, top {top}"
        );
        assert_eq!(r.m.passage(), 1);
        // During the cuts the desired point is on C at the passage depth (plus the lift 0).
        let curve = Curve::new(&plan.curve).expect("curve");
        let h = plan.object.size.z;
        let mut n_cut = 0;
        let D = curve.length();
        let x_end = plan.curve.x_end_m;
        let (p_end, t_end) = (
            Vector3::new(x_end, curve.y(x_end), 0.0),
            curve.tangent(x_end),
        );
        let x_start = plan.curve.x_start_m;
        let (p_start, t_start) = (
            Vector3::new(x_start, curve.y(x_start), 0.0),
            curve.tangent(x_start),
        );
        let mut beyond = 0;
        let mut before = 0;
        for (_, ph, sp) in &r.setpoints {
            if ph.cutting() {
                n_cut += 1;
                let p = sp.X_OT.translation.vector;
                if sp.s_m < 0.0 {
                    // the run-in: on the start tangent, -s before the start
                    before += 1;
                    let d = Vector3::new(p.x, p.y, 0.0) - p_start;
                    assert!((d - t_start * sp.s_m).norm() < 1e-12, "{d}");
                } else if sp.s_m <= D {
                    // on C
                    assert!((p.y - curve.y(p.x)).abs() < 1e-12);
                    assert!((curve.arc_length(p.x) - sp.s_m).abs() < 1e-9);
                } else {
                    // the run-out: on the end tangent, s - D past the end
                    beyond += 1;
                    let d = Vector3::new(p.x, p.y, 0.0) - p_end;
                    assert!((d - t_end * (sp.s_m - D)).norm() < 1e-12, "{d}");
                }
                let z1 = h - 0.01;
                let z2 = h - 0.02;
                assert!(
                    (p.z - z1).abs() < 1e-12 || (p.z - z2).abs() < 1e-12,
                    "z = {}",
                    p.z
                );
            }
        }
        assert!(beyond > 0 && before > 0);
        // two passages, each over the run-in (depth tan(theta) + 5 mm), D and the run-out (5 mm:
        // the top of the tilted edge leads the tip, the last to leave the cut) at 10 mm/s plus
        // the ramp, dt = 0.01
        let theta = plan.cutting_angle_rad;
        let expect: f64 = [0.01, 0.02]
            .iter()
            .map(|depth| {
                let run_in = depth * theta.tan() + 0.005;
                Interpolation::new(plan.passages.interpolation, run_in + D + 0.005, 0.01)
                    .expect("i")
                    .duration()
                    / 0.01
            })
            .sum();
        assert!((n_cut as f64 - expect).abs() <= 4.0, "{n_cut} vs {expect}");
    }

    /// The Withdraw reaction: from a cut it lifts the blade to the approach height and only then
    /// ends the run; above the block it ends at once; a finished cut keeps its verdict.
    #[test]
    fn withdraw_lifts_the_blade_out_before_the_run_ends() {
        let plan = fixture::plan();
        let top = plan.object.size.z + plan.passages.approach_height_m;
        let curve = Curve::new(&plan.curve).expect("curve");
        let mut m = PassageMachine::new(&plan, curve).expect("machine");
        let X0 = m.start_pose(top, 0);
        let mut events = m.start(0.0, &X0);
        let mut X = X0;
        let dt = 0.01;
        let mut t = 0.0;
        // cut for 3 s, then withdraw
        while !(m.phase().cutting() && m.s_m > 0.02) {
            t += dt;
            if m.phase() == Phase::Tare {
                m.end_tare(t, "tared", &mut events);
            }
            X = m.step(t, dt, &X, 0.0, &mut events).X_OT;
            assert!(t < 60.0);
        }
        let z_cut = X.translation.z;
        assert!(z_cut < plan.object.size.z - 0.005);
        m.withdraw(t, &X, "operator stop", &mut events);
        let t_withdraw = t;
        assert_eq!(m.phase(), Phase::Retract);
        assert!(m.withdrawing());
        let (x0, y0) = (X.translation.x, X.translation.y);
        while m.finish().is_none() {
            t += dt;
            let sp = m.step(t, dt, &X, 0.0, &mut events);
            // straight up
            assert!((sp.X_OT.translation.x - x0).abs() < 1e-12);
            assert!((sp.X_OT.translation.y - y0).abs() < 1e-12);
            X = sp.X_OT;
            assert!(t < 60.0);
        }
        let f = m.finish().expect("finished");
        assert_eq!(f.kind, FinishKind::Withdrawn);
        assert!(!f.separated);
        assert_eq!(f.reason, "operator stop");
        assert!(
            (X.translation.z - top).abs() <= 0.05 * dt + 1e-12,
            "z = {}",
            X.translation.z
        );
        // the retract took (top - z_cut) / travel speed (to a step)
        let lift_s = (top - z_cut) / plan.passages.travel_speed_m_s;
        assert!(
            (t - t_withdraw - lift_s).abs() <= 2.0 * dt + 1e-9,
            "{} vs {lift_s}",
            t - t_withdraw
        );
        assert!(events
            .iter()
            .any(|e| matches!(e.kind, EventKind::Finished { separated: false })));

        // above the block (approach): ends now, where it is
        let curve = Curve::new(&plan.curve).expect("curve");
        let mut m = PassageMachine::new(&plan, curve).expect("machine");
        let mut events = m.start(0.0, &X0);
        m.withdraw(0.0, &X0, "operator stop", &mut events);
        assert_eq!(m.finish().map(|f| f.kind), Some(FinishKind::Withdrawn));
        assert_eq!(m.phase(), Phase::Done);
    }

    #[test]
    fn cut_feed_forward_is_the_derivative_of_the_setpoint() {
        let plan = fixture::plan();
        let r = run(
            &plan,
            &|ph, s| {
                if ph.cutting() && s > 0.05 && s < 0.06 {
                    -0.002
                } else {
                    0.0
                }
            },
            30.0,
        );
        let sps: Vec<_> = r
            .setpoints
            .iter()
            .filter(|(_, ph, _)| ph.cutting())
            .collect();
        assert!(sps.len() > 100);
        let mut checked = 0;
        for w in sps.windows(3) {
            let (a, b, c) = (&w[0].2, &w[1].2, &w[2].2);
            if (w[2].0 - w[0].0 - 0.02).abs() > 1e-9 {
                continue;
            }
            // skip the corners of the speed profile (ramp ends), where no derivative exists
            let kink = a.V_ff + c.V_ff - b.V_ff * 2.0;
            if kink.norm() > 1e-5 {
                continue;
            }
            let fd = (c.X_OT.translation.vector - a.X_OT.translation.vector) / 0.02;
            let v = Vector3::new(b.V_ff[0], b.V_ff[1], b.V_ff[2]);
            // lift integrates the slicing speed one step behind: allow one step of zdot
            assert!((fd - v).norm() < 2.5e-3 * 0.5 + 1e-5, "fd {fd} v {v}");
            let wz = (c.X_OT.rotation * a.X_OT.rotation.inverse())
                .scaled_axis()
                .z
                / 0.02;
            assert!(
                (wz - b.V_ff[5]).abs() < 1e-4,
                "{wz} vs {} at s {} t {}",
                b.V_ff[5],
                b.s_m,
                w[1].0
            );
            checked += 1;
        }
        assert!(checked > 100);
        // slicing went along -z_T: the desired point rose by 0.002 m/s over 0.01 m of arc
        let lift = r.lifts[0];
        assert!(lift < -0.0015 && lift > -0.0025, "lift {lift}");
    }

    #[test]
    fn rising_above_the_top_retracts_and_max_passages_ends_unseparated() {
        let plan = fixture::plan();
        // strong slicing: the blade rises above h before the curve end on every passage
        let r = run(
            &plan,
            &|ph, _| if ph.cutting() { -0.02 } else { 0.0 },
            300.0,
        );
        let f = r.m.finish().expect("finished");
        assert!(!f.separated);
        assert!(f.reason.contains("maximum of 4"));
        let rose = r
            .events
            .iter()
            .filter(|e| e.reason.contains("rose out of the material"))
            .count();
        assert_eq!(rose, 4);
        assert!(r.events.iter().any(|e| matches!(
            e.kind,
            EventKind::Phase {
                to: Phase::Slice,
                ..
            }
        )));
        // every retract goes straight up to the approach height
        for w in r.setpoints.windows(2) {
            if w[1].1 == Phase::Retract && w[0].1 == Phase::Retract {
                let d = w[1].2.X_OT.translation.vector - w[0].2.X_OT.translation.vector;
                assert!(d.x.abs() < 1e-12 && d.y.abs() < 1e-12 && d.z >= 0.0);
            }
        }
    }

    /// Eq. 5 on the set-point the controller follows: in the cut, the machine's feed-forward
    /// twist expressed in the set-point's own T has xi = |v_z| / v_x = tan(theta) + |zdot_T| /
    /// (v cos(theta)) (the fixture's theta = 0.2, feed v = 10 mm/s, zdot_T of eq. 16 growing with
    /// the resistive force from 0 at the curve start). xi grows with the force law from the first
    /// tick of resistance: with the former RotY(+theta) the feed's v sin(theta) along +z_T made
    /// it fall first, to 0 at |zdot_T| = v sin(theta) = 2 mm/s.
    #[test]
    fn the_force_law_raises_xi_from_the_start_of_the_cut() {
        let plan = fixture::plan();
        let theta = plan.cutting_angle_rad;
        let v = plan.passages.feed_m_s;
        // zdot_T = k_z f_x with f_x growing linearly with s over the first 40 mm, then constant
        let zdot = |ph: Phase, s: f64| {
            if ph.cutting() {
                -0.004 * (s / 0.04).min(1.0)
            } else {
                0.0
            }
        };
        let r = run(&plan, &zdot, 20.0);
        let mut last_xi = f64::NEG_INFINITY;
        let mut max_xi = 0.0f64;
        let mut checked = 0;
        for w in r.setpoints.windows(2) {
            let ((_, ph0, prev), (_, ph, sp)) = (&w[0], &w[1]);
            // the feed at its constant speed, on the curve itself (not the run-out)
            let v_O = Vector3::new(sp.V_ff[0], sp.V_ff[1], sp.V_ff[2]);
            let v_T = sp.X_OT.rotation.inverse() * v_O;
            if !ph0.cutting() {
                last_xi = f64::NEG_INFINITY;
            }
            // on the curve itself: not the run-in, not the run-out
            if !(ph0.cutting() && ph.cutting())
                || prev.s_m < 0.0
                || sp.s_m > r.m.curve().length()
                || (v_T.x - v * theta.cos()).abs() > 1e-12
            {
                continue;
            }
            // the slicing speed this step was given (run() evaluates it before the step)
            let z = zdot(*ph0, prev.s_m);
            let xi = v_T.z.abs() / v_T.x;
            let want = theta.tan() + z.abs() / (v * theta.cos());
            assert!(
                v_T.z < 0.0,
                "the feed and the slice both move the edge along -z_T"
            );
            assert!((xi - want).abs() < 1e-9, "s {} xi {xi} want {want}", sp.s_m);
            assert!(
                xi >= theta.tan() - 1e-12 && xi >= last_xi - 1e-12,
                "xi fell at s {}",
                sp.s_m
            );
            last_xi = xi;
            max_xi = max_xi.max(xi);
            checked += 1;
        }
        assert!(checked > 100, "{checked}");
        // and it rose by the force law's share: at |zdot_T| = 4 mm/s, tan(0.2) + 0.4 / cos(0.2)
        let top = theta.tan() + 0.004 / (v * theta.cos());
        assert!((max_xi - top).abs() < 1e-9, "{max_xi} vs {top}");
    }

    /// A tool that stops in the middle of the cut (a QP bound, a stalled arm: anything but the
    /// speed scale the controller already passes in): the passage clock runs on only until the
    /// set-point leads the tool by MAX_LAG_M along the path, then waits; the set-point's
    /// feed-forward is zero while it waits, and the cut resumes when the tool catches up. The
    /// former clock ran 300 x 0.01 s x 10 mm/s = 30 mm ahead, off the curve's end.
    #[test]
    fn the_cut_set_point_waits_for_a_tool_that_lags() {
        let plan = fixture::plan();
        let curve = Curve::new(&plan.curve).expect("curve");
        let mut m = PassageMachine::new(&plan, curve).expect("machine");
        let X0 = m.start_pose(m.approach_z, 0);
        let mut events = m.start(0.0, &X0);
        let dt = 0.01;
        let mut X = X0;
        let mut t = 0.0;
        // perfect tracking until 20 mm into the first cut
        while !(m.phase().cutting() && m.s_m > 0.02) {
            t += dt;
            if m.phase() == Phase::Tare {
                m.end_tare(t, "tared", &mut events);
            }
            X = m.step(t, dt, &X, 0.0, &mut events).X_OT;
            assert!(t < 60.0, "{events:?}");
        }
        let stuck = X;
        let s0 = m.s_m;
        let mut waited = 0;
        for _ in 0..300 {
            t += dt;
            let sp = m.step(t, dt, &stuck, 0.0, &mut events);
            assert!(m.phase().cutting());
            assert!(m.lag(&stuck) <= MAX_LAG_M + 0.01 * dt + 1e-6);
            if m.waiting {
                assert_eq!(sp.V_ff, Vector6::zeros());
                waited += 1;
            }
        }
        // 5 mm at 10 mm/s: the clock runs for 50 ticks of 10 ms, then waits
        assert!(waited > 200, "{waited}");
        assert!(
            m.s_m - s0 < MAX_LAG_M + 0.01 * dt + 1e-6,
            "{} m",
            m.s_m - s0
        );
        // the tool catches up: the cut goes on to its end and the run completes
        X = m.last;
        while m.finish().is_none() && t < 200.0 {
            t += dt;
            if m.phase() == Phase::Tare {
                m.end_tare(t, "tared", &mut events);
            }
            X = m.step(t, dt, &X, 0.0, &mut events).X_OT;
        }
        assert!(m.finish().is_some_and(|f| f.separated), "{events:?}");
    }
}
