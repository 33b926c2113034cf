//! `softcut sim-cell`: the dry run's simulated cell served behind the real protocols on
//! loopback (issue 11), so that `softcut run` rehearses a cut over the very sockets, datagrams
//! and handshakes it uses on the arms.
//!
//! # What is served
//! * two simulated KRCs speaking FRI ([`KrcModel`]: monitor mode until the answers come at
//!   quality PERFECT, then command mode; quality graded from missed answers; a joint step beyond
//!   the KRC's interpolation limit or a command outside the robot's joint range is a KRC error
//!   that drops it to monitor mode): the cutter in joint position mode, the puller in Cartesian
//!   impedance mode with its frames configured to softcut's (`KrcFrames::default()`: K = B2,
//!   T = G, A = T);
//! * a simulated ATI Net F/T ([`SensorModel`]), streaming one RDT record per cycle once asked to;
//! * the camera: the simulator's renderer, its frames sent on the camera stream of
//!   [`crate::hw::camera`] one camera period after their exposure, as the dry run delivers them.
//!
//! Behind them is [`SimCell`], the dry run's cell, built from the *world* plan of the
//! connection file (`simulated.world`): its object and calibrations as the simulator perturbs
//! them. Nothing here is shared with the controller on the other side of the sockets.
//!
//! # One cycle
//! measure the simulator -> faults of the dry run (`--fault`, at the edge, on what is sent) ->
//! Net F/T record -> camera frames due -> the puller's FRI datagram, then the cutter's -> the
//! answers -> what each KRC commands (the cutter's commanded joints; the puller's cartPos,
//! stiffness, damping and addTcpFT back in B2) -> the simulator advances one cycle.
//!
//! # Pacing
//! * [`Pacing::RealTime`]: one measurement per cycle on the wall clock, as a KRC sends them; an
//!   answer that misses its cycle is a missed answer.
//! * [`Pacing::LockStep`]: the next measurement as soon as both answers arrived (and, when a
//!   camera frame was sent, its detection acknowledged), simulated time advancing one cycle: a
//!   whole cut over the real protocols in about the dry run's time, and as repeatable. Until the
//!   first answer the KRCs send at the real-time rate; an answer that does not come within
//!   `simulated.answer_timeout` counts as missed.
//!
//! # The end
//! The run ends when the client leaves (it stops the Net F/T stream, or is silent for
//! [`ServeOptions::client_gone_s`] after it answered), when no client came within
//! [`ServeOptions::wait_client_s`], at the simulated time cap, or on a stop request; the
//! material's truth is then returned (`truth.json`).
#![allow(non_snake_case)]

use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Matrix3, Vector3, Vector6};
use serde::Serialize;

use crate::cell::{Cell, CutterCommand, Joints, Measurements, PullerCommand};
use crate::hw::fri::{CartFrame, ControlMode, FriState, KrcModel, KrcModelConfig, MSR_SIZE};
use crate::hw::netft::{Calibration, RdtCommand, SensorModel};
use crate::kinematics::Chain;
use crate::plan::connection::Connection;
use crate::plan::model::{Plan, DOF};
use crate::runner::faults::{FaultKind, FaultSpec};
use crate::runner::FaultState;
use crate::sim::{MismatchEntry, SimCell, SimOptions, SimTruth, World};

/// How the simulated KRCs pace their measurements.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pacing {
    RealTime,
    LockStep,
}

impl Pacing {
    pub fn as_str(self) -> &'static str {
        match self {
            Pacing::RealTime => "real-time",
            Pacing::LockStep => "lock-step",
        }
    }
}

/// A fault of the protocols themselves (on the cutter's FRI link unless named otherwise).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ProtocolFaultKind {
    /// This many consecutive measurement datagrams are not sent.
    Lost { datagrams: u32 },
    /// One measurement datagram is sent this late (wall time).
    Late { seconds: f64 },
    /// One measurement datagram is sent twice.
    Duplicated,
    /// Two successive measurement datagrams are sent in swapped order.
    Reordered,
    /// The KRC ignores the answers for this many cycles: its quality drops (two or more missed
    /// answers of the last ten: BAD, and the KRC falls back to monitor mode).
    QualityDrop { cycles: u32 },
    /// The KRC falls back to monitor mode (friStop, or the KRC's own supervision).
    Monitor,
    /// The Net F/T stops streaming.
    NetFtStop,
}

/// A protocol fault and when it starts (simulated time, s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProtocolFault {
    pub kind: ProtocolFaultKind,
    pub at_s: f64,
}

pub const PROTOCOL_KINDS: &str = "fri-lost (:N datagrams, default 3), fri-late (:MS, default 50 ms), fri-duplicate, fri-reorder, fri-quality (:N cycles, default 4), krc-monitor, netft-stop";

impl ProtocolFault {
    /// `KIND@TIME[:VALUE]`, e.g. `fri-lost@5s:20`, `fri-late@3s:30ms`, `netft-stop@10s`.
    pub fn parse(spec: &str) -> Result<ProtocolFault, String> {
        let err = |m: String| format!("`{spec}`: {m}");
        let (kind, rest) = spec.split_once('@').ok_or_else(|| {
            err(format!(
                "expected KIND@TIME, with KIND one of {PROTOCOL_KINDS}"
            ))
        })?;
        let (time, value) = match rest.split_once(':') {
            Some((t, v)) => (t, Some(v)),
            None => (rest, None),
        };
        let at_s = parse_seconds(time)
            .filter(|t| (0.0..=86_400.0).contains(t))
            .ok_or_else(|| {
                err(format!(
                    "`{time}` is not a time in [0 s, 24 h], e.g. `5s` or `5.5`"
                ))
            })?;
        let count = |default: u32, max: u32| -> Result<u32, String> {
            match value {
                None => Ok(default),
                Some(v) => v
                    .parse::<u32>()
                    .ok()
                    .filter(|n| (1..=max).contains(n))
                    .ok_or_else(|| err(format!("`{v}` is not a count in [1, {max}]"))),
            }
        };
        let no_value = |k: ProtocolFaultKind| -> Result<ProtocolFaultKind, String> {
            match value {
                None => Ok(k),
                Some(v) => Err(err(format!("`{kind}` takes no value, got `:{v}`"))),
            }
        };
        let kind = match kind {
            "fri-lost" => ProtocolFaultKind::Lost {
                datagrams: count(3, 100_000)?,
            },
            "fri-late" => ProtocolFaultKind::Late {
                seconds: match value {
                    None => 0.050,
                    Some(v) => parse_seconds(v)
                        .filter(|s| *s > 0.0 && *s <= 10.0)
                        .ok_or_else(|| {
                            err(format!("`{v}` is not a delay in (0, 10 s], e.g. `30ms`"))
                        })?,
                },
            },
            "fri-duplicate" => no_value(ProtocolFaultKind::Duplicated)?,
            "fri-reorder" => no_value(ProtocolFaultKind::Reordered)?,
            "fri-quality" => ProtocolFaultKind::QualityDrop {
                cycles: count(4, 100_000)?,
            },
            "krc-monitor" => no_value(ProtocolFaultKind::Monitor)?,
            "netft-stop" => no_value(ProtocolFaultKind::NetFtStop)?,
            other => {
                return Err(err(format!(
                    "unknown protocol fault `{other}`: expected one of {PROTOCOL_KINDS}"
                )))
            }
        };
        Ok(ProtocolFault { kind, at_s })
    }
}

/// `5`, `5s`, `5.5 s`, `30ms`, `30 ms` in seconds.
fn parse_seconds(s: &str) -> Option<f64> {
    let s = s.trim();
    let (num, factor) = if let Some(n) = s.strip_suffix("ms") {
        (n, 1e-3)
    } else if let Some(n) = s.strip_suffix('s') {
        (n, 1.0)
    } else {
        (s, 1.0)
    };
    num.trim()
        .parse::<f64>()
        .ok()
        .filter(|v| v.is_finite())
        .map(|v| v * factor)
}

/// What `sim-cell` serves and how.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    pub pacing: Pacing,
    pub seed: u64,
    /// Whether the served cell differs from its calibrations (`sim::mismatch`, drawn from the
    /// seed); false serves the ideal cell (`--no-mismatch`).
    pub mismatch: bool,
    /// The dry run's faults, applied to what is sent (`stop` and `joint-freeze` are the client's
    /// and the dry run's only: refused by [`ServeOptions::check`]).
    pub faults: Vec<FaultSpec>,
    pub protocol_faults: Vec<ProtocolFault>,
    /// Longest wait for a client's first answer (wall s).
    pub wait_client_s: f64,
    /// Silence of a client that answered before, after which it is gone (wall s).
    pub client_gone_s: f64,
    /// Camera frames rendered and sent.
    pub camera: bool,
}

impl ServeOptions {
    /// Refuses the dry run's faults that have no meaning behind the protocols.
    pub fn check(&self) -> Result<(), String> {
        for f in &self.faults {
            match f.kind {
                FaultKind::OperatorStop => {
                    return Err("`stop` is the operator's: stop the client (Ctrl-C on `softcut run`)".into())
                }
                FaultKind::JointFreeze => {
                    return Err("`joint-freeze` is a dry-run fault: behind FRI, a KRC whose measurements stop is `fri-lost`".into())
                }
                _ => {}
            }
        }
        Ok(())
    }
}

/// Why the served run ended.
#[derive(Debug, Clone, PartialEq)]
pub enum EndWhy {
    /// The client stopped the Net F/T stream (it disconnected).
    ClientLeft,
    /// The client answered, then fell silent.
    ClientSilent { seconds: f64 },
    /// No client answered in time.
    NoClient { waited_s: f64 },
    /// The simulated time cap.
    TimeLimit { t_s: f64 },
    /// Ctrl-C / SIGTERM on sim-cell.
    Stopped,
    /// The simulator refused a command (non-finite) or failed.
    SimFailed(String),
}

impl EndWhy {
    pub fn describe(&self) -> String {
        match self {
            EndWhy::ClientLeft => "the client stopped the force sensor's stream and left".into(),
            EndWhy::ClientSilent { seconds } => {
                format!("the client was silent for {seconds:.1} s after it had answered")
            }
            EndWhy::NoClient { waited_s } => {
                format!("no client answered within {waited_s:.0} s")
            }
            EndWhy::TimeLimit { t_s } => format!("simulated time limit of {t_s:.0} s"),
            EndWhy::Stopped => "stopped (Ctrl-C / SIGTERM)".into(),
            EndWhy::SimFailed(m) => format!("the simulator failed: {m}"),
        }
    }
    /// A client came and the run was served.
    pub fn served(&self) -> bool {
        !matches!(self, EndWhy::NoClient { .. })
    }
}

/// Counters of what was served.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct ServeStats {
    pub cycles: u64,
    pub cutter_commands_applied: u64,
    pub puller_commands_applied: u64,
    pub cutter_interpolation_errors: u32,
    pub puller_interpolation_errors: u32,
    pub netft_records: u64,
    pub camera_frames: u64,
    pub missed_answers: u64,
    /// Cycles the simulated KRCs spent in command mode.
    pub command_mode_cycles: u64,
}

/// The end of a served run: what the material did, and why it ended.
#[derive(Debug, Clone)]
pub struct ServeEnd {
    pub why: EndWhy,
    pub truth: SimTruth,
    /// How the served cell differed from its calibrations (empty with `--no-mismatch`).
    pub model_mismatch: Vec<MismatchEntry>,
    /// The cut surface left uncut (mm^2), measured in the material.
    pub uncut_area_mm2: f64,
    /// The area cut beside the surface that goes farthest (mm^2), measured in the material.
    pub side_cut_area_mm2: f64,
    pub stats: ServeStats,
    /// Where the real (world) blade tip ended, in the world's O (m).
    pub final_tool_z_m: f64,
    pub blade_in_material_at_end: bool,
}

/// Why the cell could not be served at all.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error("the simulated world: {0}")]
    World(String),
    #[error("cannot bind {what} to {addr}: {source}")]
    Bind {
        what: &'static str,
        addr: SocketAddr,
        #[source]
        source: io::Error,
    },
    #[error("{what}: {source}")]
    Io {
        what: &'static str,
        #[source]
        source: io::Error,
    },
    #[error("{0}")]
    Options(String),
}

/// The simulated camera stream, as `sim-cell` needs it (served by
/// [`crate::hw::camera::SimCameraServer`]; a trait so that the loop can be tested without TCP).
pub trait FrameStream {
    /// Sends a frame exposed at `t_s` (cell clock) and returns its sequence; `Ok(None)` when no
    /// client is connected (frames are not queued for a client that comes later).
    fn send(&mut self, t_s: f64, image: &crate::cell::GrayImage) -> Result<Option<u64>, String>;
    /// Waits until frame `seq` is acknowledged (its dots detected and stored by the client) or
    /// `timeout` passes (`Ok(false)`).
    fn wait_ack(&mut self, seq: u64, timeout: Duration) -> Result<bool, String>;
}

impl FrameStream for crate::hw::camera::SimCameraServer {
    fn send(&mut self, t_s: f64, image: &crate::cell::GrayImage) -> Result<Option<u64>, String> {
        crate::hw::camera::SimCameraServer::send(self, t_s, image).map_err(|e| e.to_string())
    }
    fn wait_ack(&mut self, seq: u64, timeout: Duration) -> Result<bool, String> {
        crate::hw::camera::SimCameraServer::wait_ack(self, seq, timeout).map_err(|e| e.to_string())
    }
}

/// One simulated KRC and its socket.
struct Krc {
    name: &'static str,
    sock: UdpSocket,
    /// Where the measurements go (softcut's listen address).
    client: SocketAddr,
    model: KrcModel,
    q_min: Joints,
    q_max: Joints,
    /// Answers to ignore (the quality-drop fault).
    ignore_answers: u32,
    /// A measurement held back (the reorder fault).
    held: Option<[u8; MSR_SIZE]>,
    answered_ever: bool,
}

impl Krc {
    fn send(&self, bytes: &[u8]) {
        // A client not yet listening gets nothing: what a KRC does too.
        let _ = self.sock.send_to(bytes, self.client);
    }

    /// Reads what arrived; true once the current measurement is answered.
    fn receive(&mut self, buf: &mut [u8]) -> io::Result<bool> {
        loop {
            match self.sock.recv_from(buf) {
                Ok((n, from)) => {
                    if from != self.client {
                        continue;
                    }
                    if self.ignore_answers > 0 {
                        continue;
                    }
                    let bytes = buf.get(..n).unwrap_or(&[]);
                    // A malformed answer is what a KRC ignores too (and counts as missed).
                    if self.model.on_command(bytes).is_ok() && self.model.is_answered() {
                        self.answered_ever = true;
                    }
                }
                Err(e)
                    if e.kind() == io::ErrorKind::WouldBlock
                        || e.kind() == io::ErrorKind::TimedOut =>
                {
                    return Ok(self.model.is_answered());
                }
                Err(e)
                    if e.kind() == io::ErrorKind::ConnectionRefused
                        || e.kind() == io::ErrorKind::Interrupted =>
                {
                    continue
                }
                Err(e) => return Err(e),
            }
            if self.model.is_answered() {
                return Ok(true);
            }
        }
    }

    /// The KRC's own supervision: commanded joints outside the robot's range are a drive error
    /// (the KRC drops to monitor mode and stays there).
    fn supervise(&mut self) -> Option<String> {
        let q = self.model.commanded_jnt_pos();
        let beyond = (0..DOF).any(|j| q[j] < self.q_min[j] || q[j] > self.q_max[j]);
        if beyond && self.model.measurement().robot.error == 0 {
            self.model.set_error(0x0001);
            return Some(format!(
                "{}: commanded joints outside the robot's range: drive error, monitor mode",
                self.name
            ));
        }
        None
    }
}

fn bind(what: &'static str, addr: SocketAddr) -> Result<UdpSocket, ServeError> {
    UdpSocket::bind(addr).map_err(|source| ServeError::Bind { what, addr, source })
}

/// R of an FRI frame's rotation part times a diagonal, back to a diagonal in the other frame.
fn diag_rotated(R_BA: &Matrix3<f64>, d_A: &Vector3<f64>) -> Vector3<f64> {
    let K_B = R_BA * Matrix3::from_diagonal(d_A) * R_BA.transpose();
    Vector3::new(K_B[(0, 0)], K_B[(1, 1)], K_B[(2, 2)])
}

/// What the puller's KRC commands, back in softcut's B2 (its frames are softcut's: K = B2,
/// T = G, A = T): the inverse of `hw::fri::cart::cart_impedance` with those frames. The wrench
/// is addTcpFT turned from A (= G at the measured pose) into B2; it acts at G.
pub fn puller_command_in_B(
    cmd: &crate::hw::fri::RobotCommand,
    X_BG_msr: &Isometry3<f64>,
) -> Option<PullerCommand> {
    let X_BG = cmd.cart_pos.to_isometry().ok()?;
    let R_BA = X_BG_msr.rotation.to_rotation_matrix().into_inner();
    let w = cmd.add_tcp_ft;
    let f_B = R_BA * Vector3::new(w[0], w[1], w[2]);
    let m_B = R_BA * Vector3::new(w[3], w[4], w[5]);
    let s = cmd.cart_stiffness;
    let k_t = diag_rotated(&R_BA, &Vector3::new(s[0], s[1], s[2]));
    let k_r = diag_rotated(&R_BA, &Vector3::new(s[3], s[4], s[5]));
    let d = cmd.cart_damping;
    let d_t = diag_rotated(&R_BA, &Vector3::new(d[0], d[1], d[2]));
    let d_r = diag_rotated(&R_BA, &Vector3::new(d[3], d[4], d[5]));
    Some(PullerCommand {
        X_BG,
        stiffness: Vector6::new(k_t.x, k_t.y, k_t.z, k_r.x, k_r.y, k_r.z),
        damping: Vector6::new(d_t.x, d_t.y, d_t.z, d_r.x, d_r.y, d_r.z),
        wrench_B: Vector6::new(f_B.x, f_B.y, f_B.z, m_B.x, m_B.y, m_B.z),
    })
}

/// The cutter's start in the simulated world: above the block, the approach pose raised by
/// this much, as an operator would leave the arm (`softcut run` brings it down to the plan's
/// start by its joint move).
pub const PARKED_ABOVE_M: f64 = 0.08;

/// The arms' initial joints in the world: the cutter parked [`PARKED_ABOVE_M`] above the plan's
/// approach pose, the puller at its grasp (jogged there by the operator).
pub fn initial_joints(world: &Plan) -> Result<(Joints, Joints), String> {
    let mut raised = world.clone();
    raised.passages.approach_height_m += PARKED_ABOVE_M;
    let (q_c, _) = crate::runner::start_configurations(&raised).map_err(|e| e.to_string())?;
    let (_, q_p) = crate::runner::start_configurations(world).map_err(|e| e.to_string())?;
    Ok((q_c, q_p))
}

/// Serve the simulated cell of `world` at the addresses of `conn` until the run ends.
#[allow(clippy::too_many_arguments)]
pub fn serve(
    world: &Plan,
    conn: &Connection,
    opts: &ServeOptions,
    camera: Option<Box<dyn FrameStream>>,
    stop: &AtomicBool,
    log: &mut dyn FnMut(&str),
) -> Result<ServeEnd, ServeError> {
    opts.check().map_err(ServeError::Options)?;
    // The cell as it really is (model mismatch drawn from the seed), not its calibration files.
    let real = World::of_run(world, opts.mismatch, opts.seed)
        .map_err(|e| ServeError::World(e.to_string()))?;
    let cal = &real.calibration;
    let dt = cal.cell.control_period_s;
    let (q0_c, q0_p) = initial_joints(world).map_err(ServeError::World)?;
    let sim_opts = SimOptions {
        seed: opts.seed,
        camera: opts.camera && camera.is_some(),
        ..SimOptions::default()
    };
    let mut sim = SimCell::in_world(world, &real, sim_opts, q0_c, q0_p)
        .map_err(|e| ServeError::World(e.to_string()))?;
    let mut frames = if opts.camera && camera.is_some() {
        let thread = crate::runner::camera::CameraThread::attach(&mut sim, &real, world, opts.seed)
            .map_err(|e| ServeError::World(e.to_string()))?;
        Some(thread)
    } else {
        None
    };
    let mut camera = camera;
    let puller_chain: Chain<DOF> =
        Chain::new(&cal.puller, cal.cell.X_WB_puller, cal.cell.X_FG_puller)
            .map_err(|e| ServeError::World(e.to_string()))?;
    let X_BW_p = cal.cell.X_WB_puller.inverse();
    let X_BG_of = |q: &Joints| X_BW_p * puller_chain.fk(q);

    let krc = |name: &'static str,
               control: ControlMode,
               bind_at: Option<SocketAddr>,
               client: SocketAddr,
               q0: &Joints,
               robot: &crate::plan::model::RobotModel|
     -> Result<Krc, ServeError> {
        let at = bind_at.ok_or_else(|| {
            ServeError::Options(format!(
                "{} gives no {name} KRC address to serve at (`krc:`)",
                conn.file.display()
            ))
        })?;
        let sock = bind(name, at)?;
        let cfg = KrcModelConfig {
            control,
            cycle_s: dt,
            ..KrcModelConfig::default()
        };
        Ok(Krc {
            name,
            sock,
            client,
            model: KrcModel::new(cfg, q0),
            q_min: Joints::from_iterator(robot.q_min.iter().copied()),
            q_max: Joints::from_iterator(robot.q_max.iter().copied()),
            ignore_answers: 0,
            held: None,
            answered_ever: false,
        })
    };
    let mut cutter = krc(
        "the cutter's KRC",
        ControlMode::Position,
        conn.cutter.krc,
        conn.cutter.listen,
        &q0_c,
        &cal.cutter,
    )?;
    let mut puller = krc(
        "the puller's KRC",
        ControlMode::CartImpedance,
        conn.puller.krc,
        conn.puller.listen,
        &q0_p,
        &cal.puller,
    )?;
    puller
        .model
        .set_cart_pos(CartFrame::from_isometry(&X_BG_of(&q0_p)));
    let netft_at = conn.netft_sensor.ok_or_else(|| {
        ServeError::Options(format!(
            "{} gives no Net F/T address to serve at (`netft.sensor:`)",
            conn.file.display()
        ))
    })?;
    let netft_sock = bind("the Net F/T", netft_at)?;
    let nonblocking = |s: &UdpSocket, what: &'static str| {
        s.set_nonblocking(true)
            .map_err(|source| ServeError::Io { what, source })
    };
    nonblocking(&netft_sock, "the Net F/T socket")?;
    let fs = &cal.force_sensor;
    let counts = Calibration::new(fs.counts_per_force, fs.counts_per_torque)
        .map_err(|e| ServeError::World(format!("force sensor counts: {e}")))?;
    let mut sensor = SensorModel::new(counts);
    let mut netft_client: Option<SocketAddr> = None;

    let mut faults = FaultState::new(opts.faults.clone());
    let mut stats = ServeStats::default();
    let wall0 = Instant::now();
    let mut last_answer = Instant::now();
    let mut buf = [0u8; 2048];
    let t_cap = world.duration_cap_s() + 600.0;
    let mut next_deadline = Instant::now();
    let mut lost_left = 0u32;
    let mut fired = vec![false; opts.protocol_faults.len()];
    let mut q_prev_cmd = q0_c;
    let mut X_BG_hold = X_BG_of(&q0_p);
    let mut why: Option<EndWhy> = None;
    let mut netft_stopped = false;
    let mut announced_cmd = false;
    if opts.pacing == Pacing::RealTime {
        // Below the client's priority (a KRC's cycle is the hardware's, not a process's): on a
        // machine where both run, the client is not held up by its simulator.
        let priority = crate::hw::realtime::CONTROL_PRIORITY - 10;
        match crate::hw::realtime::raise_current_thread(priority) {
            Ok(()) => log(&format!("real-time priority: SCHED_FIFO {priority}")),
            Err(e) => log(&format!("normal priority (SCHED_FIFO refused: {e})")),
        }
    }

    while why.is_none() {
        if stop.load(Ordering::SeqCst) {
            why = Some(EndWhy::Stopped);
            break;
        }
        let connected = cutter.answered_ever || puller.answered_ever;
        let lock_step = opts.pacing == Pacing::LockStep && connected;
        if !lock_step {
            pace_until(next_deadline);
            next_deadline += Duration::from_secs_f64(dt);
            // A real-time server that fell far behind (a stalled machine) does not burst.
            if Instant::now() > next_deadline + Duration::from_millis(50) {
                next_deadline = Instant::now();
            }
        }
        let mut m: Measurements = match sim.measure() {
            Ok(m) => m,
            Err(e) => {
                why = Some(EndWhy::SimFailed(e.to_string()));
                break;
            }
        };
        let t = m.t_s;
        let captured = m.frame.as_ref().map(|f| f.t_s);
        // The dry run's faults, on what the devices send. (No operator stop here: refused.)
        let _ = faults.apply(&mut m);
        if let (Some(t_f), Some(th)) = (captured, frames.as_mut()) {
            th.captured(t_f, m.frame.is_some());
        }
        for (k, f) in opts.protocol_faults.iter().enumerate() {
            if fired[k] || t + 1e-9 < f.at_s {
                continue;
            }
            fired[k] = true;
            log(&format!("{t:>9.3} s  protocol fault: {:?}", f.kind));
            match f.kind {
                ProtocolFaultKind::Lost { datagrams } => lost_left = datagrams,
                ProtocolFaultKind::QualityDrop { cycles } => cutter.ignore_answers = cycles,
                ProtocolFaultKind::Monitor => cutter.model.fri_stop(),
                ProtocolFaultKind::NetFtStop => netft_stopped = true,
                ProtocolFaultKind::Late { .. }
                | ProtocolFaultKind::Duplicated
                | ProtocolFaultKind::Reordered => {}
            }
        }

        // The force sensor: requests, then this cycle's record.
        loop {
            match netft_sock.recv_from(&mut buf) {
                Ok((n, from)) => {
                    let bytes = buf.get(..n).unwrap_or(&[]);
                    if let Ok(req) = sensor.on_request(bytes) {
                        netft_client = Some(from);
                        if req.command == RdtCommand::Stop && connected {
                            why = Some(EndWhy::ClientLeft);
                        }
                    }
                }
                Err(e)
                    if e.kind() == io::ErrorKind::WouldBlock
                        || e.kind() == io::ErrorKind::ConnectionRefused =>
                {
                    break
                }
                Err(source) => {
                    return Err(ServeError::Io {
                        what: "the Net F/T socket",
                        source,
                    })
                }
            }
        }
        if why.is_some() {
            break;
        }
        if let (Some(w), Some(to), false) = (m.wrench, netft_client, netft_stopped) {
            if let Some(rec) = sensor.record(&w.wrench_S) {
                let _ = netft_sock.send_to(&rec, to);
                stats.netft_records += 1;
            }
        }

        // The camera: frames due one camera period after exposure.
        let mut sent_frame: Option<u64> = None;
        if let (Some(th), Some(cam)) = (frames.as_mut(), camera.as_mut()) {
            for (t_f, image) in th.deliver(t) {
                match cam.send(t_f, &image) {
                    Ok(Some(seq)) => {
                        stats.camera_frames += 1;
                        sent_frame = Some(seq);
                    }
                    Ok(None) => {}
                    Err(e) => log(&format!("camera stream: {e}")),
                }
            }
        }
        if let (Some(seq), Some(cam), true) = (sent_frame, camera.as_mut(), lock_step) {
            let wait = Duration::from_secs_f64(
                conn.simulated
                    .as_ref()
                    .map(|s| s.answer_timeout_s)
                    .unwrap_or(1.0),
            );
            if let Ok(false) | Err(_) = cam.wait_ack(seq, wait) {
                log(&format!("{t:>9.3} s  camera frame {seq} not acknowledged"));
            }
        }

        // The puller's measurement, then the cutter's.
        puller.model.set_msr_jnt_pos(&m.puller.q);
        let X_BG_msr = X_BG_of(&m.puller.q);
        puller
            .model
            .set_cart_pos(CartFrame::from_isometry(&X_BG_msr));
        if let Some(w) = m.puller_wrench {
            puller.model.set_est_ext_tcp_ft(w.wrench_S);
        }
        cutter.model.set_msr_jnt_pos(&m.cutter.q);
        for k in [&mut cutter, &mut puller] {
            k.ignore_answers = k.ignore_answers.saturating_sub(1);
        }
        let p_bytes = puller.model.next_measurement();
        let c_bytes = cutter.model.next_measurement();
        let (Ok(p_bytes), Ok(c_bytes)) = (p_bytes, c_bytes) else {
            why = Some(EndWhy::SimFailed(
                "a measurement could not be encoded".into(),
            ));
            break;
        };
        puller.send(&p_bytes);
        let mut this_fault: Option<ProtocolFaultKind> = None;
        for (k, f) in opts.protocol_faults.iter().enumerate() {
            if fired[k] && (t - f.at_s).abs() < dt * 0.5 {
                this_fault = Some(f.kind);
            }
        }
        // Whether the cutter's measurement of this cycle left (the client answers only one).
        let mut sent = true;
        if lost_left > 0 {
            lost_left -= 1;
            sent = false;
        } else {
            match this_fault {
                Some(ProtocolFaultKind::Late { seconds }) => {
                    std::thread::sleep(Duration::from_secs_f64(seconds));
                    cutter.send(&c_bytes);
                }
                Some(ProtocolFaultKind::Duplicated) => {
                    cutter.send(&c_bytes);
                    cutter.send(&c_bytes);
                }
                Some(ProtocolFaultKind::Reordered) => {
                    cutter.held = Some(c_bytes);
                    sent = false;
                }
                _ => {
                    cutter.send(&c_bytes);
                    if let Some(old) = cutter.held.take() {
                        cutter.send(&old);
                    }
                }
            }
        }

        // The answers. A cycle whose cutter measurement did not leave gets none: it lasts one
        // cycle of wall time, as on a KRC.
        let answered = if lock_step && !sent {
            pace_until(Instant::now() + Duration::from_secs_f64(dt));
            Ok(false)
        } else if lock_step {
            let timeout = conn
                .simulated
                .as_ref()
                .map(|s| s.answer_timeout_s)
                .unwrap_or(1.0);
            wait_answers(
                &mut cutter,
                &mut puller,
                &mut buf,
                Duration::from_secs_f64(timeout),
            )
        } else {
            wait_answers_until(&mut cutter, &mut puller, &mut buf, next_deadline)
        }
        .map_err(|source| ServeError::Io {
            what: "an FRI socket",
            source,
        })?;
        if answered {
            last_answer = Instant::now();
        } else {
            stats.missed_answers += 1;
        }
        if connected && last_answer.elapsed().as_secs_f64() > opts.client_gone_s {
            why = Some(EndWhy::ClientSilent {
                seconds: last_answer.elapsed().as_secs_f64(),
            });
        }
        if !connected && wall0.elapsed().as_secs_f64() > opts.wait_client_s {
            why = Some(EndWhy::NoClient {
                waited_s: opts.wait_client_s,
            });
        }
        if let Some(msg) = cutter.supervise() {
            log(&format!("{t:>9.3} s  {msg}"));
        }
        let in_cmd =
            cutter.model.state() == FriState::Command && puller.model.state() == FriState::Command;
        if in_cmd {
            stats.command_mode_cycles += 1;
            if !announced_cmd {
                announced_cmd = true;
                log(&format!("{t:>9.3} s  both KRCs in command mode"));
            }
        }

        // What the KRCs command, into the simulator.
        let q_cmd = cutter.model.commanded_jnt_pos();
        let cut_cmd = CutterCommand {
            q_cmd,
            qdot_cmd: (q_cmd - q_prev_cmd) / dt,
        };
        q_prev_cmd = q_cmd;
        let pull_cmd = match (puller.model.state(), puller.model.last_command()) {
            (FriState::Command, Some(c)) => puller_command_in_B(c, &X_BG_msr),
            _ => None,
        };
        let pull_cmd = match pull_cmd {
            Some(c) => {
                X_BG_hold = c.X_BG;
                c
            }
            // Monitor mode: the KRC holds where it was last commanded, stiffly, adding nothing.
            None => PullerCommand {
                X_BG: X_BG_hold,
                stiffness: Vector6::new(2000.0, 2000.0, 2000.0, 200.0, 200.0, 200.0),
                damping: Vector6::repeat(0.7),
                wrench_B: Vector6::zeros(),
            },
        };
        if let Err(e) = sim.command(&cut_cmd, &pull_cmd) {
            why = Some(EndWhy::SimFailed(e.to_string()));
        }
        if sim.t_s() > t_cap {
            why = Some(EndWhy::TimeLimit { t_s: t_cap });
        }
        stats.cycles += 1;
    }
    let _ = sim.stop();
    stats.cutter_commands_applied = cutter.model.commands_applied();
    stats.puller_commands_applied = puller.model.commands_applied();
    stats.cutter_interpolation_errors = cutter.model.interpolation_errors();
    stats.puller_interpolation_errors = puller.model.interpolation_errors();
    // Where the real blade ended, in the real (deformed, placed) block's frame.
    let X_OT = sim.X_MT();
    let blade = crate::runner::BladeAtEnd::new(world, &X_OT);
    Ok(ServeEnd {
        why: why.unwrap_or(EndWhy::Stopped),
        truth: sim.truth(),
        model_mismatch: real.drawn,
        uncut_area_mm2: sim.uncut_area_mm2(),
        side_cut_area_mm2: sim.side_cut_area_mm2(),
        stats,
        final_tool_z_m: blade.z_m,
        blade_in_material_at_end: blade.in_material,
    })
}

/// Sleeps until `deadline` (the last 200 us spun, for a real-time cycle). Also what
/// `benches/real_time.rs` measures the machine with.
pub fn pace_until(deadline: Instant) {
    loop {
        let now = Instant::now();
        if now >= deadline {
            return;
        }
        let left = deadline - now;
        if left > Duration::from_micros(300) {
            std::thread::sleep(left - Duration::from_micros(200));
        } else {
            std::hint::spin_loop();
        }
    }
}

/// Lock-step: the cutter's answer, then the puller's (softcut answers in that order), each
/// within `timeout`.
fn wait_answers(
    cutter: &mut Krc,
    puller: &mut Krc,
    buf: &mut [u8],
    timeout: Duration,
) -> io::Result<bool> {
    let deadline = Instant::now() + timeout;
    let mut ok = true;
    for k in [cutter, puller] {
        k.sock.set_nonblocking(false)?;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                ok = false;
                break;
            }
            k.sock
                .set_read_timeout(Some(left.max(Duration::from_micros(100))))?;
            if k.receive(buf)? {
                break;
            }
        }
    }
    Ok(ok)
}

/// Real time: whatever answers arrive before the next cycle's deadline.
fn wait_answers_until(
    cutter: &mut Krc,
    puller: &mut Krc,
    buf: &mut [u8],
    deadline: Instant,
) -> io::Result<bool> {
    cutter.sock.set_nonblocking(true)?;
    puller.sock.set_nonblocking(true)?;
    loop {
        let c = cutter.receive(buf)?;
        let p = puller.receive(buf)?;
        if c && p {
            return Ok(true);
        }
        let now = Instant::now();
        if now + Duration::from_micros(60) >= deadline {
            return Ok(false);
        }
        std::thread::sleep(Duration::from_micros(20));
    }
}

/// truth.json: what only the simulator knows, with the dry run's field names.
#[derive(Debug, Clone, Serialize)]
pub struct TruthFile {
    pub world: String,
    pub seed: u64,
    pub pacing: &'static str,
    pub end: String,
    pub client_came: bool,
    pub separated: bool,
    pub sim_time_s: f64,
    pub global_deformation_events: usize,
    pub cut_deviation_rms_mm: f64,
    pub cut_deviation_max_mm: f64,
    pub peak_resistive_force_n: f64,
    pub peak_friction_force_n: f64,
    pub mean_friction_force_n: f64,
    pub reached_s_m: f64,
    pub final_tool_z_m: f64,
    pub blade_in_material_at_end: bool,
    pub uncut_area_mm2: f64,
    pub side_cut_area_mm2: f64,
    pub model_mismatch: Vec<MismatchEntry>,
    pub served: ServeStats,
}

impl TruthFile {
    pub fn new(world: &std::path::Path, opts: &ServeOptions, end: &ServeEnd) -> Self {
        let m = &end.truth.material;
        TruthFile {
            world: world.display().to_string(),
            seed: opts.seed,
            pacing: opts.pacing.as_str(),
            end: end.why.describe(),
            client_came: end.why.served(),
            separated: m.separated,
            sim_time_s: m.t_s,
            global_deformation_events: m.global_deformation_events,
            cut_deviation_rms_mm: m.cut_deviation_rms_mm,
            cut_deviation_max_mm: m.cut_deviation_max_mm,
            peak_resistive_force_n: m.peak_resistive_force_n,
            peak_friction_force_n: m.peak_friction_force_n,
            mean_friction_force_n: m.mean_friction_force_n,
            reached_s_m: m.reached_s_m,
            final_tool_z_m: end.final_tool_z_m,
            blade_in_material_at_end: end.blade_in_material_at_end,
            uncut_area_mm2: end.uncut_area_mm2,
            side_cut_area_mm2: end.side_cut_area_mm2,
            model_mismatch: end.model_mismatch.clone(),
            served: end.stats,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hw::fri::cart::{cart_impedance, KrcFrames};
    use crate::hw::fri::RobotCommand;
    use nalgebra::UnitQuaternion;

    #[test]
    fn protocol_faults_parse_with_their_values_and_refuse_what_is_not_one() {
        let p = |s: &str| ProtocolFault::parse(s);
        assert_eq!(
            p("fri-lost@5s:20"),
            Ok(ProtocolFault {
                kind: ProtocolFaultKind::Lost { datagrams: 20 },
                at_s: 5.0
            })
        );
        assert_eq!(
            p("fri-lost@1.5").map(|f| f.kind),
            Ok(ProtocolFaultKind::Lost { datagrams: 3 })
        );
        assert_eq!(
            p("fri-late@3s:30ms").map(|f| f.kind),
            Ok(ProtocolFaultKind::Late { seconds: 0.030 })
        );
        assert_eq!(
            p("fri-quality@2s:7").map(|f| f.kind),
            Ok(ProtocolFaultKind::QualityDrop { cycles: 7 })
        );
        assert_eq!(p("netft-stop@0s").map(|f| f.at_s), Ok(0.0));
        for bad in [
            "fri-lost",
            "fri-lost@-1s",
            "fri-lost@5s:0",
            "fri-late@5s:20s",
            "fri-duplicate@5s:2",
            "krc-sleep@5s",
            "fri-lost@nan",
        ] {
            let e = p(bad).expect_err(bad);
            assert!(e.contains(bad), "{bad}: {e}");
        }
    }

    /// The sim KRC's reading of a Cartesian impedance command is the inverse of the client's
    /// conversion with softcut's frames: a PullerCommand in B2 -> cart_impedance -> the FRI
    /// fields -> puller_command_in_B gives the command back (pose, per-block isotropic stiffness
    /// and damping, the wrench at G).
    #[test]
    fn the_puller_command_round_trips_through_the_krc_fields() {
        let X_BG = Isometry3::from_parts(
            nalgebra::Translation3::new(-0.42, 0.11, 0.23),
            UnitQuaternion::from_euler_angles(0.3, -0.7, 2.1),
        );
        let p = PullerCommand {
            X_BG,
            stiffness: Vector6::new(800.0, 800.0, 800.0, 60.0, 60.0, 60.0),
            damping: Vector6::new(0.7, 0.7, 0.7, 0.5, 0.5, 0.5),
            wrench_B: Vector6::new(3.0, -8.0, 1.5, 0.2, -0.1, 0.05),
        };
        let ci = cart_impedance(&p, &KrcFrames::default(), &X_BG).expect("expressible");
        let cmd = RobotCommand {
            cart_pos: CartFrame::from_isometry(&ci.X_KT),
            cart_stiffness: ci.stiffness,
            cart_damping: ci.damping,
            add_tcp_ft: ci.wrench_A,
            ..RobotCommand::default()
        };
        let back = puller_command_in_B(&cmd, &X_BG).expect("decodes");
        // CartFrame is f32 on the wire: 1e-6 of the values.
        assert!((back.X_BG.translation.vector - X_BG.translation.vector).norm() < 1e-6);
        assert!(back.X_BG.rotation.angle_to(&X_BG.rotation) < 1e-5);
        assert!((back.stiffness - p.stiffness).abs().max() < 1e-6);
        assert!((back.damping - p.damping).abs().max() < 1e-9);
        assert!(
            (back.wrench_B - p.wrench_B).abs().max() < 1e-9,
            "{:?}",
            back.wrench_B
        );
    }
}
