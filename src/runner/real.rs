//! `softcut run` on a cell reached over the real protocols (issue 11): the two KUKA LWR 4 over
//! FRI and the ATI Net F/T ([`RealCell`]), or `softcut sim-cell` behind the same sockets.
//!
//! # The sequence
//! 1. Connect: both KRCs answered with the mirror until each is in command mode at quality
//!    PERFECT, the sensor streaming ([`RealCell::connect`]); nothing is commanded before.
//! 2. The start move ([`StartMove`]): the cutter from where it is measured to the plan's start
//!    configuration by a slow joint move (a cosine profile at most [`START_SPEED_FRACTION`] of
//!    each joint's data-sheet speed), refused before anything moves if the blade's path would come
//!    near the block or the table; the puller brought to its grasp by a slow Cartesian move of its
//!    impedance set-point (at most [`PULLER_SPEED_M_S`]). Every command is checked again before it
//!    leaves (joint range, step) independently of how it was made.
//! 3. The grasp: both arms held until the operator confirms the puller holds the block
//!    (`--confirm`, or typed on a terminal), within [`GRASP_CONFIRM_TIMEOUT_S`].
//! 4. The cut: [`super::drive`], the loop every cell shares, with the supervisor active; prepared
//!    ([`Drive::prepare`]: the controller, run.mcap) before step 1, so that no cycle waits on it.
//!
//! A stop (Ctrl-C, SIGTERM) or a cell error before the cut starts holds the arms where they are
//! (the blade is above the block: the start move keeps it there) and ends the run.
#![allow(non_snake_case)]

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector6};
use serde::Serialize;

use super::{camera::VisionFeed, start_configurations, Drive, Progress, RunError, RunOptions};
use crate::cell::{Cell, CutterCommand, Joints, PullerCommand};
use crate::hw::netft::Calibration;
use crate::hw::{FriLink, RealCell, RealCellConfig, RealCellStats, Timing};
use crate::kinematics::Chain;
use crate::plan::connection::Connection;
use crate::plan::model::{Plan, DOF};

/// The start move's joint speeds: this fraction of each joint's data-sheet speed at most.
pub const START_SPEED_FRACTION: f64 = 0.10;
/// The puller's approach to its grasp: at most this speed of its set-point (m/s) and
/// [`PULLER_TURN_RAD_S`] of its turn.
pub const PULLER_SPEED_M_S: f64 = 0.02;
pub const PULLER_TURN_RAD_S: f64 = 0.1;
/// Below this distance (m) and angle (rad) the puller is at its grasp: no move.
pub const GRASP_POSITION_TOL_M: f64 = 0.002;
pub const GRASP_ANGLE_TOL_RAD: f64 = 0.02;
/// Clearance the start move keeps between the blade's tip and the block's top (over the block
/// and this margin around it) and the table (m).
pub const START_CLEARANCE_M: f64 = 0.020;
/// The start move ends when every joint is within this of its target (rad) ...
pub const START_ARRIVAL_TOL_RAD: f64 = 0.002;
/// ... at most this long after its profile ended (s).
pub const START_SETTLE_S: f64 = 3.0;
/// Longest wait for the operator's grasp confirmation (s).
pub const GRASP_CONFIRM_TIMEOUT_S: f64 = 300.0;
/// Samples of the start move's path checked for clearance.
const PATH_SAMPLES: usize = 400;

/// The connection file and the plan's calibrations into the real cell's configuration.
pub fn real_config(conn: &Connection, plan: &Plan) -> Result<RealCellConfig, RunError> {
    let cal = &plan.calibration;
    let conn = conn
        .clone()
        .with_defaults(&cal.cell)
        .map_err(RunError::Cell)?;
    let fs = &cal.force_sensor;
    let counts = Calibration::new(fs.counts_per_force, fs.counts_per_torque)
        .map_err(|e| RunError::Cell(format!("the force sensor's counts: {e}")))?;
    let sensor = conn
        .netft_sensor
        .ok_or_else(|| RunError::Cell("no Net F/T address".into()))?;
    let mut c = RealCellConfig::new(
        FriLink {
            bind: conn.cutter.listen,
            krc: conn.cutter.krc,
        },
        FriLink {
            bind: conn.puller.listen,
            krc: conn.puller.krc,
        },
        conn.netft_listen,
        sensor,
        counts,
    );
    let dt = cal.cell.control_period_s;
    c.cycle_s = dt;
    let cycles = |s: f64| ((s / dt).ceil().max(2.0)).min(f64::from(u32::MAX)) as u32;
    c.fri_timeout_cycles = cycles(conn.fri_timeout_s);
    c.netft_timeout_cycles = cycles(conn.netft_timeout_s);
    // The KRC's joint step limit: the robot's fastest joint over one cycle, with a margin for
    // the measurement's jitter. The supervisor keeps each joint within its own speed.
    let qd = cal.cutter.qd_max.iter().copied().fold(0.0_f64, f64::max);
    c.max_joint_step_rad = 1.5 * qd * dt;
    Ok(c)
}

/// Protocol statistics and loop timing of a run on a cell (summary.json's `cell`).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct CellReport {
    pub connection: String,
    pub cycles: u64,
    /// Cutter measurements that came later than one cycle after the previous one (by their
    /// sequence counters: datagrams the KRC sent that never arrived, or arrived stale).
    pub missed_cycles: u64,
    pub cutter_sequence_gaps: u64,
    pub puller_sequence_gaps: u64,
    pub netft_sequence_gaps: u64,
    pub malformed_datagrams: u64,
    pub stale_datagrams: u64,
    pub foreign_datagrams: u64,
    pub answers_not_reflected: u64,
    pub puller_superseded: u64,
    /// Receipt of a cutter measurement -> its answer sent (us).
    pub answer_latency_us: TimingUs,
    pub puller_answer_latency_us: TimingUs,
    /// |interval between cutter measurements - their sequence step x cycle| (us).
    pub cycle_jitter_us: TimingUs,
    /// The force sensor's first fault, if it had one (the supervisor judged what followed).
    pub netft_fault: Option<String>,
    /// The start move: joint distance covered (rad, largest joint) and duration (s).
    pub start_move_rad: f64,
    pub start_move_s: f64,
    pub puller_move_m: f64,
}

/// Quantiles in microseconds.
#[derive(Debug, Clone, Copy, Serialize, PartialEq, Default)]
pub struct TimingUs {
    pub n: u64,
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

impl From<Timing> for TimingUs {
    fn from(t: Timing) -> Self {
        TimingUs {
            n: t.n,
            p50: t.p50_s * 1e6,
            p99: t.p99_s * 1e6,
            max: t.max_s * 1e6,
        }
    }
}

impl CellReport {
    fn new(conn: &Connection, s: &RealCellStats, netft_fault: Option<&str>, m: &Moves) -> Self {
        CellReport {
            connection: conn.file.display().to_string(),
            cycles: s.cycles,
            missed_cycles: s.cutter.missed,
            cutter_sequence_gaps: s.cutter_gaps,
            puller_sequence_gaps: s.puller_gaps,
            netft_sequence_gaps: s.netft_gaps,
            malformed_datagrams: s.cutter.malformed + s.puller.malformed,
            stale_datagrams: s.cutter.stale + s.puller.stale,
            foreign_datagrams: s.foreign,
            answers_not_reflected: s.not_reflected,
            puller_superseded: s.puller_superseded,
            answer_latency_us: s.cutter_answer_latency.into(),
            puller_answer_latency_us: s.puller_answer_latency.into(),
            cycle_jitter_us: s.cycle_jitter.into(),
            netft_fault: netft_fault.map(str::to_string),
            start_move_rad: m.cutter_rad,
            start_move_s: m.cutter_s,
            puller_move_m: m.puller_m,
        }
    }
}

/// The start move of the cutter: q(t) = q_from + (q_to - q_from) (1 - cos(pi t / T)) / 2, whose
/// largest joint speed pi |dq_j| / (2 T) is at most [`START_SPEED_FRACTION`] of qd_max_j.
#[derive(Debug, Clone, PartialEq)]
pub struct StartMove {
    pub q_from: Joints,
    pub q_to: Joints,
    pub duration_s: f64,
}

impl StartMove {
    pub fn new(q_from: Joints, q_to: Joints, qd_max: &[f64]) -> StartMove {
        let mut T = 0.0_f64;
        for j in 0..DOF {
            let v = START_SPEED_FRACTION * qd_max.get(j).copied().unwrap_or(0.1);
            T = T.max(std::f64::consts::FRAC_PI_2 * (q_to[j] - q_from[j]).abs() / v.max(1e-6));
        }
        StartMove {
            q_from,
            q_to,
            duration_s: T,
        }
    }

    /// The set-point at `t` since the start (clamped to the ends).
    pub fn at(&self, t: f64) -> Joints {
        if self.duration_s <= 0.0 {
            return self.q_to;
        }
        let tau = (t / self.duration_s).clamp(0.0, 1.0);
        let s = 0.5 * (1.0 - (std::f64::consts::PI * tau).cos());
        self.q_from + (self.q_to - self.q_from) * s
    }

    /// Refuses a path whose blade tip comes within [`START_CLEARANCE_M`] of the block's top
    /// while over the block (widened by that margin), or of the table anywhere. `X_WO` the
    /// block's placement, `size` its size, `chain` the cutter's kinematics to the tip T.
    pub fn check_clear(
        &self,
        chain: &Chain<DOF>,
        X_WO: &Isometry3<f64>,
        size: &nalgebra::Vector3<f64>,
    ) -> Result<(), String> {
        let X_OW = X_WO.inverse();
        let m = START_CLEARANCE_M;
        for k in 0..=PATH_SAMPLES {
            let t = self.duration_s * k as f64 / PATH_SAMPLES as f64;
            let q = self.at(t);
            let p = X_OW * chain.fk(&q).translation.vector;
            let p = nalgebra::Point3::from(p);
            let over = p.x > -m && p.x < size.x + m && p.y > -m && p.y < size.y + m;
            if p.z < m || (over && p.z < size.z + m) {
                return Err(format!(
                    "the start move from the cutter's measured joints would bring the blade's tip to ({:.0}, {:.0}, {:.0}) mm in O at {:.0} % of the move, within {:.0} mm of the {}: jog the cutter above the block first",
                    p.x * 1e3,
                    p.y * 1e3,
                    p.z * 1e3,
                    100.0 * k as f64 / PATH_SAMPLES as f64,
                    m * 1e3,
                    if over { "block" } else { "table" }
                ));
            }
        }
        Ok(())
    }
}

/// What the moves before the cut did.
#[derive(Debug, Clone, Copy, Default)]
struct Moves {
    cutter_rad: f64,
    cutter_s: f64,
    puller_m: f64,
}

/// How the cut is to be run on a cell.
pub struct CellRun<'a> {
    pub opts: &'a RunOptions,
    pub connection: &'a Connection,
    /// Set when the operator confirmed that the puller holds the block.
    pub grasp_confirmed: &'a AtomicBool,
    /// Lines for the operator (the moves, the wait for the confirmation).
    pub say: &'a mut dyn FnMut(&str),
}

/// Independent re-check of a command before it leaves during the moves (the cut's commands
/// go through the supervisor's re-check in [`super::drive`]): inside the joint range and within
/// the joint speeds over one cycle.
fn check_move_command(
    robot: &crate::plan::model::RobotModel,
    q_prev: &Joints,
    q_cmd: &Joints,
    dt: f64,
) -> Result<(), String> {
    for j in 0..DOF {
        let q = q_cmd[j];
        if !q.is_finite() || q < robot.q_min[j] || q > robot.q_max[j] {
            return Err(format!(
                "joint {} command {q:.4} rad outside [{:.4}, {:.4}]",
                j + 1,
                robot.q_min[j],
                robot.q_max[j]
            ));
        }
        let v = (q - q_prev[j]).abs() / dt;
        if v > robot.qd_max[j] * 1.0001 {
            return Err(format!(
                "joint {} step {:.4} rad/s beyond {:.4}",
                j + 1,
                v,
                robot.qd_max[j]
            ));
        }
    }
    Ok(())
}

fn interpolate(a: &Isometry3<f64>, b: &Isometry3<f64>, s: f64) -> Isometry3<f64> {
    let p = a.translation.vector.lerp(&b.translation.vector, s);
    let r: UnitQuaternion<f64> = a.rotation.slerp(&b.rotation, s);
    Isometry3::from_parts(Translation3::from(p), r)
}

/// Connect, move to the start, wait for the grasp, cut: see the module docs. The summary is the
/// dry run's (the measured values: a real cell has no material truth) with `cell` filled.
pub fn run_on_cell(
    plan: &Plan,
    plan_path: &Path,
    run: CellRun,
    eyes: &mut dyn VisionFeed,
    stop: &AtomicBool,
    progress: &mut dyn FnMut(&Progress),
) -> Result<super::Summary, RunError> {
    let wall0 = Instant::now();
    let cal = &plan.calibration;
    let dt = cal.cell.control_period_s;
    let mut config = real_config(run.connection, plan)?;
    config.puller_priority = Some(crate::hw::realtime::CONTROL_PRIORITY + 1);
    let (q_start, q_grasp) = start_configurations(plan)?;
    let infeasible = |e: crate::kinematics::KinematicsError| RunError::Infeasible(e.to_string());
    let cutter_chain = Chain::cutter(cal).map_err(infeasible)?;
    let puller_chain = Chain::puller(cal).map_err(infeasible)?;
    let X_BW = cal.cell.X_WB_puller.inverse();
    let X_BG_grasp = X_BW * puller_chain.fk(&q_grasp);
    let hold_stiffness = config.puller_hold_stiffness;
    let hold_damping = config.puller_hold_damping;
    let hold = |X_BG: Isometry3<f64>| PullerCommand {
        X_BG,
        stiffness: hold_stiffness,
        damping: hold_damping,
        wrench_B: Vector6::zeros(),
    };

    // The loop is built before the arms are connected: from the handshake on, every cycle must
    // be answered in time.
    let cut = Drive::prepare(plan, plan_path, run.opts)?;
    // This thread answers the cutter's KRC from now on (and its puller thread, started by the
    // connect, the puller's KRC).
    let priority = crate::hw::realtime::CONTROL_PRIORITY;
    match crate::hw::realtime::raise_current_thread(priority) {
        Ok(()) => (run.say)(&format!(
            "real-time priority: SCHED_FIFO {priority} for the control loop, {} for the puller's thread",
            priority + 1
        )),
        Err(e) => (run.say)(&format!(
            "warning: normal priority, not real-time (SCHED_FIFO refused: {e}); on a loaded machine a late answer can drop a KRC to monitor mode: see README, \"Real-time priority\""
        )),
    }
    (run.say)(&format!(
        "connecting: cutter KRC {}, puller KRC {}, Net F/T {} (waiting up to {:.0} s for command mode at quality PERFECT)",
        fmt_addr(config.cutter.krc),
        fmt_addr(config.puller.krc),
        config.netft_addr,
        run.connection.connect_timeout_s
    ));
    let mut cell = RealCell::connect(
        config,
        Duration::from_secs_f64(run.connection.connect_timeout_s),
    )
    .map_err(|e| RunError::Cell(format!("cannot connect to the cell: {e}")))?;
    let mut moves = Moves::default();
    let before_cut = |cell: &mut RealCell, why: String| -> RunError {
        let _ = cell.stop();
        RunError::Stopped(why)
    };

    // 2. The start move, checked before anything moves.
    let m0 = cell
        .measure()
        .map_err(|e| before_cut(&mut cell, format!("emergency stop: cell: {e}")))?;
    let mv = StartMove::new(m0.cutter.q, q_start, &cal.cutter.qd_max);
    if let Err(e) = mv.check_clear(&cutter_chain, &plan.object.X_WO, &plan.object.size) {
        let _ = cell.stop();
        return Err(RunError::Infeasible(e));
    }
    let X_BG_0 = X_BW * puller_chain.fk(&m0.puller.q);
    let d_p = (X_BG_grasp.translation.vector - X_BG_0.translation.vector).norm();
    let d_r = X_BG_0.rotation.angle_to(&X_BG_grasp.rotation);
    let puller_T = if d_p <= GRASP_POSITION_TOL_M && d_r <= GRASP_ANGLE_TOL_RAD {
        0.0
    } else {
        (d_p / PULLER_SPEED_M_S).max(d_r / PULLER_TURN_RAD_S)
    };
    (run.say)(&format!(
        "start move: cutter {:.3} rad (largest joint) in {:.1} s at most {:.0} % of the joint speeds; puller {:.1} mm to its grasp in {:.1} s",
        (mv.q_to - mv.q_from).abs().max(),
        mv.duration_s,
        START_SPEED_FRACTION * 100.0,
        d_p * 1e3,
        puller_T
    ));
    let t0 = m0.t_s;
    let mut q_prev = m0.cutter.q;
    let mut m = m0;
    let T_all = mv.duration_s.max(puller_T);
    loop {
        if stop.load(Ordering::SeqCst) {
            return Err(before_cut(
                &mut cell,
                "operator stop (Ctrl-C / SIGTERM) during the start move: the arms were held where they were, above the block".into(),
            ));
        }
        let t = m.t_s - t0;
        let q_cmd = mv.at(t);
        if let Err(e) = check_move_command(&cal.cutter, &q_prev, &q_cmd, dt) {
            return Err(before_cut(
                &mut cell,
                format!(
                    "emergency stop: the start move's command was refused by its re-check: {e}"
                ),
            ));
        }
        let s = if puller_T > 0.0 {
            let tau = (t / puller_T).clamp(0.0, 1.0);
            0.5 * (1.0 - (std::f64::consts::PI * tau).cos())
        } else {
            1.0
        };
        let X_BG = if puller_T > 0.0 {
            interpolate(&X_BG_0, &X_BG_grasp, s)
        } else {
            X_BG_0
        };
        let cmd = CutterCommand {
            q_cmd,
            qdot_cmd: (q_cmd - q_prev) / dt,
        };
        q_prev = q_cmd;
        cell.command(&cmd, &hold(X_BG)).map_err(|e| {
            before_cut(
                &mut cell,
                format!("emergency stop: the cell refused the start move's command: {e}"),
            )
        })?;
        m = cell
            .measure()
            .map_err(|e| before_cut(&mut cell, format!("emergency stop: cell: {e}")))?;
        let arrived = (m.cutter.q - mv.q_to).abs().max() <= START_ARRIVAL_TOL_RAD;
        let t = m.t_s - t0;
        if t >= T_all && arrived {
            break;
        }
        if t > T_all + START_SETTLE_S {
            return Err(before_cut(
                &mut cell,
                format!(
                    "emergency stop: the cutter did not reach its start configuration within {START_SETTLE_S:.0} s of the move's end (largest joint error {:.4} rad)",
                    (m.cutter.q - mv.q_to).abs().max()
                ),
            ));
        }
    }
    moves.cutter_rad = (mv.q_to - mv.q_from).abs().max();
    moves.cutter_s = m.t_s - t0;
    moves.puller_m = d_p;

    // 3. The grasp: hold until the operator confirms.
    let X_BG_held = if puller_T > 0.0 { X_BG_grasp } else { X_BG_0 };
    if !run.grasp_confirmed.load(Ordering::SeqCst) {
        (run.say)("the arms are at the start: confirm that the puller holds the block (type `yes`), or stop with Ctrl-C");
    }
    let t_wait = m.t_s;
    while !run.grasp_confirmed.load(Ordering::SeqCst) {
        if stop.load(Ordering::SeqCst) {
            return Err(before_cut(
                &mut cell,
                "operator stop while waiting for the grasp confirmation: nothing was cut".into(),
            ));
        }
        if m.t_s - t_wait > GRASP_CONFIRM_TIMEOUT_S {
            return Err(before_cut(
                &mut cell,
                format!(
                    "no grasp confirmation within {GRASP_CONFIRM_TIMEOUT_S:.0} s: nothing was cut"
                ),
            ));
        }
        let cmd = CutterCommand {
            q_cmd: q_prev,
            qdot_cmd: Joints::zeros(),
        };
        cell.command(&cmd, &hold(X_BG_held)).map_err(|e| {
            before_cut(
                &mut cell,
                format!("emergency stop: cell refused the hold: {e}"),
            )
        })?;
        m = cell
            .measure()
            .map_err(|e| before_cut(&mut cell, format!("emergency stop: cell: {e}")))?;
    }
    // The measurement read last is answered by the loop's first command: the loop measures
    // again, so answer it with the hold first.
    let cmd = CutterCommand {
        q_cmd: q_prev,
        qdot_cmd: Joints::zeros(),
    };
    cell.command(&cmd, &hold(X_BG_held)).map_err(|e| {
        before_cut(
            &mut cell,
            format!("emergency stop: cell refused the hold: {e}"),
        )
    })?;
    (run.say)("cutting");

    // 4. The cut.
    let end = cut.run(&mut cell, eyes, q_prev, stop, progress)?;
    let mut summary = end.summary(run.opts, wall0.elapsed().as_secs_f64());
    summary.cell = Some(CellReport::new(
        run.connection,
        &cell.stats(),
        cell.netft_fault(),
        &moves,
    ));
    Ok(summary)
}

fn fmt_addr(a: Option<std::net::SocketAddr>) -> String {
    a.map(|a| a.to_string()).unwrap_or_else(|| "(any)".into())
}

/// A camera feed that sees nothing (a run with `--no-vision` on a cell without a camera).
pub struct NoCamera;

impl VisionFeed for NoCamera {
    fn captured(&mut self, _t_s: f64, _kept: bool) {}
    fn ready(&mut self, _t_s: f64) -> Vec<Result<super::camera::Seen, String>> {
        Vec::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_start_move_keeps_every_joint_within_its_speed_fraction_and_ends_at_rest() {
        let from = Joints::from_column_slice(&[0.0, 0.5, 0.0, -1.0, 0.0, 0.3, 0.0]);
        let to = Joints::from_column_slice(&[0.4, 0.2, -0.1, -1.6, 0.05, 0.9, 0.2]);
        let qd = [1.9, 1.9, 2.2, 2.2, 2.2, 3.1, 3.1];
        let mv = StartMove::new(from, to, &qd);
        // Closed form: T = max_j pi |dq_j| / (2 * 0.1 * qd_j); joint 4: pi * 0.6 / 0.44.
        let expect = (0..DOF)
            .map(|j| std::f64::consts::PI * (to[j] - from[j]).abs() / (2.0 * 0.1 * qd[j]))
            .fold(0.0, f64::max);
        assert!((mv.duration_s - expect).abs() < 1e-12);
        assert_eq!(mv.at(0.0), from);
        assert!((mv.at(mv.duration_s) - to).abs().max() < 1e-12);
        // Finite differences: no joint faster than 10 % of its speed (+ the FD error).
        let h = 1e-3;
        let mut t = 0.0;
        while t < mv.duration_s {
            let v = (mv.at(t + h) - mv.at(t)) / h;
            for j in 0..DOF {
                assert!(
                    v[j].abs() <= 0.1 * qd[j] * 1.001,
                    "joint {j} at {t}: {}",
                    v[j]
                );
            }
            t += h * 7.0;
        }
        // At rest at both ends.
        assert!(((mv.at(h) - mv.at(0.0)) / h).abs().max() < 1e-3);
    }
}
