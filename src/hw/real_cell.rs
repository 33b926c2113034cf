//! The real cell's UDP edge (issue 11): [`RealCell`] implements [`Cell`] over three sockets,
//! the cutter's FRI (joint position mode), the puller's FRI (Cartesian impedance) and the Net F/T
//! (RDT real-time streaming), each driven through its sans-IO session ([`FriSession`],
//! [`NetFtSession`]).
//!
//! # One cycle
//! * [`Cell::measure`] blocks for the next cutter datagram: the KRC's cycle paces the loop. It
//!   then takes the puller's latest measurement (see below), drains the Net F/T's socket without
//!   blocking (the latest record wins), runs the sessions' timeouts, and returns the
//!   [`Measurements`]: joints from msrJntPos, qdot from successive msrJntPos over the KRC's
//!   sample time times the sequence step, the raw Net F/T reading in SI (bias not removed: the
//!   controller debiases) and the puller's estExtTcpFT moved into G (see [`RealCell`]'s docs).
//! * [`Cell::command`] answers the cutter's measurement with the joint command and makes the
//!   [`PullerCommand`] the puller's order.
//! * [`Cell::stop`] answers what is pending with the session's hold, then keeps holding for
//!   `stop_hold_cycles` cutter cycles.
//!
//! # The puller's thread
//! The two KRCs run at the same period but not in phase, so the puller cannot be answered from
//! the cutter's cycle: its answer would be late by up to a cycle, and a KRC grades late answers
//! as missed (quality BAD after two in ten: back to monitor mode). A thread of its own blocks on
//! the puller's socket and answers each measurement at once with the current order: the hold
//! until [`Cell::command`] gives a command, then [`cart_impedance`] of the latest
//! [`PullerCommand`] at *that* measurement's msrCartPos. The order is at most one cutter cycle
//! old. What the thread meets (an unfit measurement, a refused command, a socket error) is kept
//! for the control loop, which reports it at its next `measure` or `command`; from then on the
//! thread answers with the hold.
//!
//! # Fitness (safety)
//! The sessions enter readiness at quality PERFECT and keep it down to quality OK (one missed
//! answer in ten: the KRC stays in command mode; the miss is counted). Anything that makes an
//! arm not ready (KRC back to MON, quality below OK, drives off, a drive error, the wrong control
//! mode, silence for `fri_timeout_cycles`) and a command the session refuses (not ready, joint
//! step beyond `max_joint_step_rad`, non-finite, not expressible in the KRC's frames) is a
//! [`CellError`] (`Timeout` for silence, `Device` otherwise). The first one is **latched**: every
//! later `measure` / `command` fails with it (commands are answered with the hold), so a KRC that
//! comes back to CMD never resumes a cut without a new [`RealCell::connect`].
//!
//! The force sensor is different: its silence, a fault status or a failed restart is *not* a
//! cell error (the arms can still be commanded). The measurement then carries the last good
//! sample with its old time, or none, and the controller's supervisor reacts to the stale or
//! missing wrench by retracting and withdrawing the blade. The first such fault is kept
//! ([`RealCell::netft_fault`]).
//!
//! # Clocks
//! Every time in the [`Measurements`] is on the cell clock: the cutter KRC's timestamp of its
//! last measurement, and for the puller's and the sensor's data the local receipt time mapped
//! onto it ([`RealCell::cell_time`]). Timeouts are judged on the local monotonic clock.
//!
//! Until a session is ready it only mirrors (the session's rule): no cut command can leave before
//! the MON -> CMD handshake at PERFECT, which [`RealCell::connect`] waits for.
//!
//! # Known limits
//! The cutter's silence is detected through the socket's read timeout (SO_RCVTIMEO), which Linux
//! counts in kernel ticks: the `Timeout` comes up to one tick late (10 ms at HZ=100, 1 ms at
//! HZ=1000). Nothing is sent to either arm while the cell waits, so the delay only postpones the
//! loop's emergency path; the puller's and the Net F/T's timeouts are checked every cutter cycle.
//!
//! The puller's thread runs at the operating system's normal priority: on a loaded machine its
//! wake-up can be late. The statistics give its answer latency (receipt -> answer sent).
#![allow(non_snake_case)]

use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Vector6};

use super::fri::cart::{cart_impedance, CartImpedance, KrcFrames};
use super::fri::{
    Command, Event as FriEvent, FriConfig, FriSession, NotReady, Outcome, Quality, Received,
    SessionStats,
};
use super::netft::{
    Calibration, Event as NetFtEvent, NetFtConfig, NetFtSession, NetFtStats, Phase, Status,
};
use crate::cell::{
    Cell, CellError, CutterCommand, JointState, Joints, Measurements, PullerCommand, WrenchSample,
};

/// Device names used in [`CellError`] and [`ConnectError`].
pub const CUTTER: &str = "cutter FRI";
pub const PULLER: &str = "puller FRI";
pub const NETFT: &str = "Net F/T";

/// Datagrams read per drain at most (bounds the work of one cycle).
const MAX_DRAIN: usize = 64;
/// Receive buffer: larger than any valid datagram, so an oversized one is seen as such.
const BUF: usize = 2048;
/// How often the puller's thread, blocked on its socket, looks whether it should end.
const PULLER_WAKE: Duration = Duration::from_millis(2);

/// One FRI peer: where its datagrams arrive and who may send them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FriLink {
    /// Local address the KRC sends its measurements to.
    pub bind: SocketAddr,
    /// The KRC's address: only its datagrams are accepted, answers go there. `None`: accept any
    /// sender and answer the sender of each measurement.
    pub krc: Option<SocketAddr>,
}

/// Everything the real cell needs to know.
#[derive(Debug, Clone, PartialEq)]
pub struct RealCellConfig {
    pub cutter: FriLink,
    pub puller: FriLink,
    /// Local address for the Net F/T socket, and the sensor box (port 49152).
    pub netft_bind: SocketAddr,
    pub netft_addr: SocketAddr,
    /// Counts per N and per N m of this sensor (from its calibration file).
    pub netft_calibration: Calibration,
    /// The puller KRC's $STIFFNESS frames relative to softcut's B2 and G.
    pub puller_frames: KrcFrames,
    /// Cartesian stiffness and damping the puller holds with before its first command.
    pub puller_hold_stiffness: Vector6<f64>,
    pub puller_hold_damping: Vector6<f64>,
    /// The KRC cycle (s); a cycle below is this duration.
    pub cycle_s: f64,
    /// Cycles without an FRI datagram before [`CellError::Timeout`].
    pub fri_timeout_cycles: u32,
    /// Cycles without a Net F/T record before [`CellError::Timeout`].
    pub netft_timeout_cycles: u32,
    /// Net F/T start: re-send after this (s), give up after this many requests.
    pub netft_resend_after_s: f64,
    pub netft_max_start_attempts: u32,
    /// Largest joint step a cutter command may make from the KRC's commanded position (rad).
    pub max_joint_step_rad: f64,
    /// Cutter cycles [`Cell::stop`] keeps answering with the hold.
    pub stop_hold_cycles: u32,
    /// SCHED_FIFO priority for the puller's thread (`hw::realtime`), if any; refused quietly
    /// (the caller reports its own thread's priority).
    pub puller_priority: Option<i32>,
}

impl RealCellConfig {
    /// Defaults: KRC frames = softcut's, hold at 1000 N/m / 100 N m/rad with damping 0.7, 1 ms
    /// cycle, 10 cycles FRI timeout, 20 cycles Net F/T timeout, start re-sent every 50 ms up to
    /// 10 times, 3 mrad joint step (3 rad/s at 1 ms), 20 hold cycles on stop, the puller's thread
    /// at normal priority.
    pub fn new(
        cutter: FriLink,
        puller: FriLink,
        netft_bind: SocketAddr,
        netft_addr: SocketAddr,
        netft_calibration: Calibration,
    ) -> Self {
        Self {
            cutter,
            puller,
            netft_bind,
            netft_addr,
            netft_calibration,
            puller_frames: KrcFrames::default(),
            puller_hold_stiffness: Vector6::new(1000.0, 1000.0, 1000.0, 100.0, 100.0, 100.0),
            puller_hold_damping: Vector6::repeat(0.7),
            cycle_s: 0.001,
            fri_timeout_cycles: 10,
            netft_timeout_cycles: 20,
            netft_resend_after_s: 0.05,
            netft_max_start_attempts: 10,
            max_joint_step_rad: 0.003,
            stop_hold_cycles: 20,
            puller_priority: None,
        }
    }

    fn check(&self) -> Result<(), ConnectError> {
        let bad = |what: &str| Err(ConnectError::Config(what.to_string()));
        if !(self.cycle_s.is_finite() && self.cycle_s > 0.0 && self.cycle_s <= 1.0) {
            return bad("cycle_s must be in (0, 1] s");
        }
        if self.fri_timeout_cycles == 0 || self.netft_timeout_cycles == 0 {
            return bad("timeouts must be at least one cycle");
        }
        if !(self.max_joint_step_rad.is_finite() && self.max_joint_step_rad > 0.0) {
            return bad("max_joint_step_rad must be finite and positive");
        }
        Ok(())
    }

    fn fri(&self, mut c: FriConfig, connect_timeout_s: f64) -> FriConfig {
        c.timeout_cycles = self.fri_timeout_cycles;
        c.default_cycle_s = self.cycle_s;
        c.connect_timeout_s = connect_timeout_s;
        // Command mode is entered at PERFECT only; once in it, a single missed or late answer
        // (quality OK, the KRC stays in command mode) is counted, not a fault. Below OK the
        // KRC itself falls back to monitor mode.
        c.enter_quality = Quality::Perfect;
        c.keep_quality = Quality::Ok;
        c.max_joint_step_rad = Some(self.max_joint_step_rad);
        c
    }
}

/// The three sockets, bound. Bind first to learn the local addresses (port 0), then
/// [`RealCell::connect_with`].
#[derive(Debug)]
pub struct CellSockets {
    pub cutter: UdpSocket,
    pub puller: UdpSocket,
    pub netft: UdpSocket,
}

impl CellSockets {
    pub fn bind(config: &RealCellConfig) -> Result<Self, ConnectError> {
        let bind = |device: &'static str, addr: SocketAddr| {
            UdpSocket::bind(addr).map_err(|source| ConnectError::Bind {
                device,
                addr,
                source,
            })
        };
        Ok(Self {
            cutter: bind(CUTTER, config.cutter.bind)?,
            puller: bind(PULLER, config.puller.bind)?,
            netft: bind(NETFT, config.netft_bind)?,
        })
    }
}

/// Why a device is not ready at the end of [`RealCell::connect`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum NotReadyWhy {
    /// The FRI session's reason (no datagram, state, quality, drives, mode, ...).
    Fri(NotReady),
    /// No record after this many start requests.
    NetFtNoRecord { start_requests: u64 },
    /// The sensor streams a non-zero status.
    NetFtFault(Status),
}

impl std::fmt::Display for NotReadyWhy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Fri(why) => f.write_str(&describe(why)),
            Self::NetFtNoRecord { start_requests } => {
                write!(f, "no record after {start_requests} start requests")
            }
            Self::NetFtFault(s) => write!(f, "status {:#010x}", s.0),
        }
    }
}

/// Why [`RealCell::connect`] failed.
#[derive(Debug, thiserror::Error)]
pub enum ConnectError {
    #[error("invalid real-cell configuration: {0}")]
    Config(String),
    #[error("cannot bind the {device} socket to {addr}: {source}")]
    Bind {
        device: &'static str,
        addr: SocketAddr,
        #[source]
        source: io::Error,
    },
    #[error("I/O error talking to {device}: {source}")]
    Io {
        device: &'static str,
        #[source]
        source: io::Error,
    },
    #[error(transparent)]
    Cell(#[from] CellError),
    #[error("{device} not ready after {waited_s:.3} s: {why}")]
    NotReady {
        device: &'static str,
        why: NotReadyWhy,
        waited_s: f64,
    },
}

/// Latency quantiles (s).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Timing {
    pub n: u64,
    pub p50_s: f64,
    pub p99_s: f64,
    pub max_s: f64,
}

/// A fixed histogram: 1 us bins up to 20 ms and an overflow count; no allocation after
/// creation. Quantiles are bin upper edges (overflow: the max).
#[derive(Debug, Clone)]
struct Histogram {
    bins: Vec<u32>,
    over: u64,
    n: u64,
    max_s: f64,
}

const HIST_BIN_S: f64 = 1e-6;
const HIST_BINS: usize = 20_000;

impl Histogram {
    fn new() -> Self {
        Self {
            bins: vec![0; HIST_BINS],
            over: 0,
            n: 0,
            max_s: 0.0,
        }
    }
    fn record(&mut self, s: f64) {
        let s = if s.is_finite() { s.max(0.0) } else { 0.0 };
        let i = (s / HIST_BIN_S) as usize;
        match self.bins.get_mut(i) {
            Some(b) => *b = b.saturating_add(1),
            None => self.over += 1,
        }
        self.n += 1;
        self.max_s = self.max_s.max(s);
    }
    fn quantile(&self, q: f64) -> f64 {
        let rank = ((self.n as f64) * q).ceil().max(1.0) as u64;
        let mut seen = 0u64;
        for (i, b) in self.bins.iter().enumerate() {
            seen += u64::from(*b);
            if seen >= rank {
                return ((i + 1) as f64 * HIST_BIN_S).min(self.max_s);
            }
        }
        self.max_s
    }
    fn timing(&self) -> Timing {
        if self.n == 0 {
            return Timing::default();
        }
        Timing {
            n: self.n,
            p50_s: self.quantile(0.5),
            p99_s: self.quantile(0.99),
            max_s: self.max_s,
        }
    }
}

/// Statistics of the run so far, for the summary.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RealCellStats {
    /// Successful measure() calls.
    pub cycles: u64,
    /// The sessions' counters (received, malformed, stale, missed, answered, refused, timeouts).
    pub cutter: SessionStats,
    pub puller: SessionStats,
    pub netft: NetFtStats,
    /// Sequence gaps (events; `missed` above counts the datagrams).
    pub cutter_gaps: u64,
    pub puller_gaps: u64,
    pub netft_gaps: u64,
    /// Answers the KRC did not reflect (both arms).
    pub not_reflected: u64,
    /// Puller measurements replaced by a newer one before they were answered.
    pub puller_superseded: u64,
    /// Cycles in which the puller had no new measurement to answer.
    pub puller_idle_cycles: u64,
    /// Datagrams from an address other than the configured peer.
    pub foreign: u64,
    /// Receipt of a measurement -> its answer sent.
    pub cutter_answer_latency: Timing,
    pub puller_answer_latency: Timing,
    /// |time between successive cutter datagrams - their sequence step x cycle|.
    pub cycle_jitter: Timing,
}

/// One arm's FRI link.
#[derive(Debug)]
struct Arm {
    name: &'static str,
    sock: UdpSocket,
    krc: Option<SocketAddr>,
    reply_to: Option<SocketAddr>,
    session: FriSession,
    cycle_s: f64,
    /// Local receipt time of the last accepted measurement.
    rx_s: Option<f64>,
    /// The KRC's timestamp of the last accepted measurement (s): the cell clock.
    krc_ts: Option<f64>,
    /// The last accepted measurement awaits its answer.
    pending: bool,
    prev: Option<(u16, Joints)>,
    qdot: Joints,
    gaps: u64,
    not_reflected: u64,
    superseded: u64,
    foreign: u64,
    latency: Histogram,
    jitter: Histogram,
}

/// A timed FRI read that ended without a datagram: its timeout; an ICMP "port unreachable" of
/// an earlier answer (the KRC not listening yet); or a signal (Ctrl-C), which ends a socket read
/// that has a timeout (the kernel never restarts those: the loop looks at the stop flag).
fn nothing_read(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::WouldBlock
            | io::ErrorKind::TimedOut
            | io::ErrorKind::ConnectionRefused
            | io::ErrorKind::Interrupted
    )
}

fn io_err(device: &'static str) -> impl Fn(io::Error) -> CellError {
    move |source| CellError::Io { device, source }
}

fn device(device: &'static str, message: String) -> CellError {
    CellError::Device { device, message }
}

/// A session's not-ready reason in words.
pub fn describe(why: &NotReady) -> String {
    match why {
        NotReady::NoMeasurement => "no datagram received".into(),
        NotReady::TimedOut => "timed out".into(),
        NotReady::State(s) => format!("KRC in state {s:?}, not Command"),
        NotReady::Quality(q) => format!("quality {q:?}, below Perfect"),
        NotReady::DrivesOff { power } => format!("drives off (power {power:#06x})"),
        NotReady::DriveError { error } => format!("drive error {error:#06x}"),
        NotReady::Mode { expected, got } => {
            format!("KRC control mode {got:?}, expected {expected:?}")
        }
    }
}

impl Arm {
    fn new(name: &'static str, sock: UdpSocket, link: &FriLink, session: FriSession) -> Self {
        let cycle_s = session.config().default_cycle_s;
        Self {
            name,
            sock,
            krc: link.krc,
            reply_to: link.krc,
            session,
            cycle_s,
            rx_s: None,
            krc_ts: None,
            pending: false,
            prev: None,
            qdot: Joints::zeros(),
            gaps: 0,
            not_reflected: 0,
            superseded: 0,
            foreign: 0,
            latency: Histogram::new(),
            jitter: Histogram::new(),
        }
    }

    /// Feeds one datagram; `Some` if it is the new measurement to answer. Foreign, malformed
    /// and stale datagrams are counted and dropped.
    fn accept(&mut self, bytes: &[u8], from: SocketAddr, now: f64) -> Option<Received> {
        if self.krc.is_some_and(|k| k != from) {
            self.foreign += 1;
            return None;
        }
        let r = self.session.receive(bytes, now).ok()?;
        if self.pending {
            self.superseded += 1;
        }
        self.pending = true;
        self.reply_to = Some(from);
        let m = self.session.measurement()?;
        let cycle = match m.intf.desired_msr_sample_time_s {
            c if c > 0.0 && c <= 1.0 => c,
            _ => self.cycle_s,
        };
        let q = m.data.msr_jnt_pos;
        if let Some((seq, q_prev)) = self.prev {
            let steps = f64::from(r.seq.wrapping_sub(seq));
            self.qdot = (q - q_prev) / (steps * cycle);
            if let Some(t) = self.rx_s {
                self.jitter.record((now - t - steps * cycle).abs());
            }
        }
        self.prev = Some((r.seq, q));
        self.rx_s = Some(now);
        self.krc_ts = Some(m.intf.timestamp_s);
        for e in &r.events {
            match e {
                FriEvent::SequenceGap { .. } => self.gaps += 1,
                FriEvent::AnswerNotReflected { .. } => self.not_reflected += 1,
                _ => {}
            }
        }
        Some(r)
    }

    /// Whether the arm is fit to command: the session ready, no drive error or mode change.
    fn fit(&self, r: &Received) -> Result<(), CellError> {
        for e in &r.events {
            match e {
                FriEvent::DriveError { error } => {
                    return Err(device(self.name, format!("drive error {error:#06x}")));
                }
                FriEvent::ControlMode { expected, got } => {
                    return Err(device(
                        self.name,
                        format!("KRC control mode {got:?}, expected {expected:?}"),
                    ));
                }
                _ => {}
            }
        }
        self.session
            .not_ready()
            .map_err(|why| device(self.name, format!("not fit to command: {}", describe(&why))))
    }

    /// The session's timeout, as an error.
    fn poll(&mut self, now: f64) -> Result<(), CellError> {
        match self.session.poll(now) {
            Some(FriEvent::Timeout { silent_s }) => Err(CellError::Timeout {
                device: self.name,
                age_s: silent_s,
            }),
            _ if !self.session.is_ready()
                && self.session.not_ready() == Err(NotReady::TimedOut) =>
            {
                Err(CellError::Timeout {
                    device: self.name,
                    age_s: self.rx_s.map_or(f64::INFINITY, |t| now - t),
                })
            }
            _ => Ok(()),
        }
    }

    /// Whether [`Self::poll`] at `now` would report the silence timeout.
    fn poll_would_time_out(&self, now: f64) -> bool {
        let timeout_s = f64::from(self.session.config().timeout_cycles) * self.cycle_s;
        self.rx_s.is_some_and(|t| now - t >= timeout_s)
    }

    /// Reads what is queued without blocking until a new measurement (checked fit): `Ok(true)`,
    /// or none is left: `Ok(false)`.
    fn read_queued(&mut self, clock: &Instant, buf: &mut [u8]) -> Result<bool, CellError> {
        self.sock.set_nonblocking(true).map_err(io_err(self.name))?;
        let mut found = None;
        for _ in 0..MAX_DRAIN {
            let Ok((n, from)) = self.sock.recv_from(buf) else {
                break;
            };
            let now = clock.elapsed().as_secs_f64();
            if let Some(r) = self.accept(buf.get(..n).unwrap_or(&[]), from, now) {
                found = Some(r);
                break;
            }
        }
        self.sock
            .set_nonblocking(false)
            .map_err(io_err(self.name))?;
        match found {
            Some(r) => self.fit(&r).map(|()| true),
            None => Ok(false),
        }
    }

    /// Blocks for the next measurement up to the session's timeout (`running`: checked for
    /// fitness). Returns `Ok(false)` on a timeout when not running.
    fn wait(&mut self, clock: &Instant, running: bool, max_wait_s: f64) -> Result<bool, CellError> {
        let mut buf = [0u8; BUF];
        let t_start = clock.elapsed().as_secs_f64();
        loop {
            let now = clock.elapsed().as_secs_f64();
            if running {
                // Silence is the KRC's only if nothing is queued: a loop that came late (a
                // stalled process) reads what was sent meanwhile, and the session judges that.
                if self.poll_would_time_out(now) && self.read_queued(clock, &mut buf)? {
                    return Ok(true);
                }
                self.poll(now)?;
            } else if now - t_start >= max_wait_s {
                return Ok(false);
            }
            let wait = match (running, self.rx_s) {
                (true, Some(t)) => {
                    t + f64::from(self.session.config().timeout_cycles) * self.cycle_s - now
                }
                _ => max_wait_s - (now - t_start),
            };
            let wait = wait.clamp(0.0, 1.0) + 100e-6;
            self.sock
                .set_read_timeout(Some(Duration::from_secs_f64(wait)))
                .map_err(io_err(self.name))?;
            match self.sock.recv_from(&mut buf) {
                Ok((n, from)) => {
                    let now = clock.elapsed().as_secs_f64();
                    if let Some(r) = self.accept(&buf[..n], from, now) {
                        if running {
                            self.fit(&r)?;
                        }
                        return Ok(true);
                    }
                }
                Err(e) if nothing_read(&e) => {
                    if !running {
                        self.session.poll(clock.elapsed().as_secs_f64());
                    }
                }
                Err(e) => return Err(io_err(self.name)(e)),
            }
        }
    }

    /// Answers the pending measurement and sends the datagram.
    fn answer(&mut self, cmd: &Command, clock: &Instant) -> Result<Outcome, CellError> {
        let a = self
            .session
            .answer(cmd)
            .map_err(|e| device(self.name, format!("cannot answer: {e}")))?;
        self.pending = false;
        let to = self
            .reply_to
            .ok_or_else(|| device(self.name, "no KRC address to answer".into()))?;
        self.sock
            .send_to(&a.datagram, to)
            .map_err(io_err(self.name))?;
        if let Some(t) = self.rx_s {
            self.latency.record(clock.elapsed().as_secs_f64() - t);
        }
        Ok(a.outcome)
    }

    /// Answers a pending measurement with the hold (no-op when nothing is pending).
    fn hold(&mut self, clock: &Instant) -> Result<(), CellError> {
        if self.pending {
            self.answer(&Command::Hold, clock)?;
        }
        Ok(())
    }

    fn commanded(&self, outcome: Outcome) -> Result<(), CellError> {
        match outcome {
            Outcome::Commanded => Ok(()),
            Outcome::Held => Err(device(self.name, "held instead of commanded".into())),
            Outcome::Refused(r) => Err(device(self.name, format!("command refused: {r:?}"))),
        }
    }
}

/// The Net F/T link.
#[derive(Debug)]
struct Sensor {
    sock: UdpSocket,
    addr: SocketAddr,
    session: NetFtSession,
    gaps: u64,
    foreign: u64,
}

impl Sensor {
    fn send(&self, bytes: &[u8]) -> Result<(), CellError> {
        self.sock
            .send_to(bytes, self.addr)
            .map(|_| ())
            .map_err(io_err(NETFT))
    }

    /// Reads what is queued; with `running`, a fault status is an error.
    fn drain(&mut self, clock: &Instant, running: bool) -> Result<(), CellError> {
        let mut buf = [0u8; BUF];
        for _ in 0..MAX_DRAIN {
            match self.sock.recv_from(&mut buf) {
                Ok((n, from)) => {
                    if from != self.addr {
                        self.foreign += 1;
                        continue;
                    }
                    let now = clock.elapsed().as_secs_f64();
                    let Ok(r) = self.session.receive(&buf[..n], now) else {
                        continue;
                    };
                    for e in &r.events {
                        match e {
                            NetFtEvent::Gap { .. } => self.gaps += 1,
                            NetFtEvent::Fault { status } if running => {
                                return Err(device(
                                    NETFT,
                                    format!("sensor fault, status {:#010x}", status.0),
                                ));
                            }
                            _ => {}
                        }
                    }
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => continue,
                Err(e) => return Err(io_err(NETFT)(e)),
            }
        }
        Ok(())
    }

    /// Resends and timeouts; with `running`, silence or a failed start is an error.
    fn poll(&mut self, now: f64, running: bool) -> Result<(), CellError> {
        let p = self.session.poll(now);
        if let Some(bytes) = p.send {
            self.send(&bytes)?;
        }
        match p.event {
            Some(NetFtEvent::StartFailed { attempts }) => Err(device(
                NETFT,
                format!("no record after {attempts} start requests"),
            )),
            Some(NetFtEvent::Timeout { silent_s }) if running => Err(CellError::Timeout {
                device: NETFT,
                age_s: silent_s,
            }),
            _ if running && self.session.phase() != Phase::Streaming => Err(device(
                NETFT,
                format!("not streaming ({:?})", self.session.phase()),
            )),
            _ => Ok(()),
        }
    }

    fn healthy(&self) -> Result<(), NotReadyWhy> {
        match (self.session.phase(), self.session.latest()) {
            (Phase::Streaming, Some(s)) if s.status.is_ok() => Ok(()),
            (Phase::Streaming, Some(s)) => Err(NotReadyWhy::NetFtFault(s.status)),
            _ => Err(NotReadyWhy::NetFtNoRecord {
                start_requests: self.session.stats().start_requests,
            }),
        }
    }
}

/// What the puller's thread answers each measurement with.
#[derive(Debug, Clone, Copy)]
enum PullerOrder {
    /// The session's hold (the mirror until the session is ready).
    Hold,
    /// [`cart_impedance`] of this command at each measurement's msrCartPos.
    Command(PullerCommand),
}

/// The puller's link, shared between the control loop and the thread that answers it.
#[derive(Debug)]
struct PullerShared {
    arm: Arm,
    order: PullerOrder,
    /// Each measurement is checked for fitness (set once connected).
    running: bool,
    frames: KrcFrames,
    /// The first error the thread met, until the control loop takes it.
    fault: Option<CellError>,
    /// Measurements accepted so far.
    accepted: u64,
    /// Cutter measurements accepted so far (the control loop counts them) ...
    cutter_count: Arc<AtomicU64>,
    /// ... and their number when the latest puller measurement was accepted.
    cutter_count_at_rx: u64,
}

/// The lock, even if a thread panicked while holding it (the state is counters and the
/// session, each update of which is complete before the lock is released).
fn lock(m: &Mutex<PullerShared>) -> MutexGuard<'_, PullerShared> {
    m.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

impl PullerShared {
    /// One datagram from the puller's socket: accepted, checked, answered at once.
    fn on_datagram(&mut self, bytes: &[u8], from: SocketAddr, clock: &Instant) {
        let now = clock.elapsed().as_secs_f64();
        let Some(r) = self.arm.accept(bytes, from, now) else {
            return;
        };
        self.accepted += 1;
        self.cutter_count_at_rx = self.cutter_count.load(Ordering::Acquire);
        if self.running && self.fault.is_none() {
            if let Err(e) = self.arm.fit(&r) {
                self.fail(e);
            }
        }
        let answered = match self.order {
            PullerOrder::Hold => self.arm.hold(clock),
            PullerOrder::Command(p) => self.command(&p, clock),
        };
        if let Err(e) = answered {
            self.fail(e);
            // Still answered within the cycle, if the socket allows: the hold.
            let _ = self.arm.hold(clock);
        }
    }

    /// Keeps the first error and answers with the hold from now on.
    fn fail(&mut self, e: CellError) {
        self.fault.get_or_insert(e);
        self.order = PullerOrder::Hold;
    }

    /// The Cartesian impedance command at the latest measurement's msrCartPos.
    fn impedance(&self, p: &PullerCommand) -> Result<CartImpedance, CellError> {
        let m = self
            .arm
            .session
            .measurement()
            .ok_or_else(|| device(PULLER, "no measurement".into()))?;
        let X_KT_msr = m
            .data
            .msr_cart_pos
            .to_isometry()
            .map_err(|e| device(PULLER, format!("msrCartPos: {e}")))?;
        cart_impedance(p, &self.frames, &X_KT_msr)
            .map_err(|e| device(PULLER, format!("Cartesian command: {e}")))
    }

    fn command(&mut self, p: &PullerCommand, clock: &Instant) -> Result<(), CellError> {
        let ci = self.impedance(p)?;
        let outcome = self.arm.answer(&Command::CartImpedance(ci), clock)?;
        self.arm.commanded(outcome)
    }
}

/// Starts the thread that answers the puller: it blocks on `rx` (a handle of the puller's
/// socket) and wakes every [`PULLER_WAKE`] to look at `quit`.
fn spawn_puller(
    shared: Arc<Mutex<PullerShared>>,
    rx: UdpSocket,
    clock: Instant,
    quit: Arc<AtomicBool>,
    priority: Option<i32>,
) -> io::Result<JoinHandle<()>> {
    rx.set_nonblocking(false)?;
    rx.set_read_timeout(Some(PULLER_WAKE))?;
    std::thread::Builder::new()
        .name("softcut-puller-fri".into())
        .spawn(move || {
            if let Some(p) = priority {
                // Best effort: the control loop reports whether real-time priority was granted.
                let _ = super::realtime::raise_current_thread(p);
            }
            let mut buf = [0u8; BUF];
            while !quit.load(Ordering::Acquire) {
                match rx.recv_from(&mut buf) {
                    Ok((n, from)) => {
                        lock(&shared).on_datagram(buf.get(..n).unwrap_or(&[]), from, &clock)
                    }
                    Err(e) if nothing_read(&e) => {}
                    Err(e) => {
                        // A broken socket: the control loop learns it at its next cycle.
                        lock(&shared).fail(io_err(PULLER)(e));
                        return;
                    }
                }
            }
        })
}

/// The real cell: two KRCs over FRI and a Net F/T over RDT. See the module docs.
///
/// `puller_wrench` is estExtTcpFT (the KRC's estimate of the external wrench on its tool, in the
/// task frame A about A's origin, `hw::fri` "Orders" and [`super::fri::cart`]) moved into G:
/// with X_GA = X_GT X_TA, f_G = R_GA f_A and m_G = R_GA m_A + p_GA x f_G (about G's origin).
/// Its sign is KUKA's: the wrench the environment exerts on the tool, as `Measurements` wants.
#[derive(Debug)]
pub struct RealCell {
    config: RealCellConfig,
    clock: Instant,
    cutter: Arm,
    /// The puller's link, answered by its own thread (see the module docs).
    puller: Arc<Mutex<PullerShared>>,
    puller_quit: Arc<AtomicBool>,
    puller_thread: Option<JoinHandle<()>>,
    /// The puller's accepted measurements at the last `measure`.
    puller_seen: u64,
    /// Cutter measurements taken by `measure`, shared with the puller's thread.
    cutter_count: Arc<AtomicU64>,
    netft: Sensor,
    fault: Option<(&'static str, String)>,
    /// The force sensor's first fault (silence, a fault status, a failed restart): not a cell
    /// error, the supervisor judges the wrench it then does not get.
    netft_fault: Option<String>,
    cycles: u64,
    puller_idle: u64,
}

impl RealCell {
    /// Binds the sockets and [`Self::connect_with`].
    pub fn connect(config: RealCellConfig, deadline: Duration) -> Result<Self, ConnectError> {
        config.check()?;
        let sockets = CellSockets::bind(&config)?;
        Self::connect_with(sockets, config, deadline)
    }

    /// Starts the Net F/T stream (re-sending the start request), and answers both KRCs with the
    /// mirror until each is ready (state CMD, quality PERFECT, drives on, its mode) and the
    /// sensor streams with status 0, or the deadline passes: then the error names the first
    /// device not ready (cutter, puller, Net F/T) and why.
    pub fn connect_with(
        sockets: CellSockets,
        config: RealCellConfig,
        deadline: Duration,
    ) -> Result<Self, ConnectError> {
        config.check()?;
        let deadline_s = deadline.as_secs_f64();
        let cfg_err = |e: &dyn std::fmt::Display| ConnectError::Config(e.to_string());
        let cutter_s = FriSession::new(config.fri(FriConfig::cutter(), deadline_s), 0.0)
            .map_err(|e| cfg_err(&e))?;
        let puller_s = FriSession::new(
            config.fri(
                FriConfig::puller(config.puller_hold_stiffness, config.puller_hold_damping),
                deadline_s,
            ),
            0.0,
        )
        .map_err(|e| cfg_err(&e))?;
        let mut nc = NetFtConfig::new(config.netft_calibration);
        nc.resend_after_s = config.netft_resend_after_s;
        nc.max_start_attempts = config.netft_max_start_attempts;
        nc.timeout_s = f64::from(config.netft_timeout_cycles) * config.cycle_s;
        let netft_s = NetFtSession::new(nc).map_err(|e| cfg_err(&e))?;
        let io = |device: &'static str| move |source| ConnectError::Io { device, source };
        sockets.netft.set_nonblocking(true).map_err(io(NETFT))?;
        let clock = Instant::now();
        let puller_rx = sockets.puller.try_clone().map_err(io(PULLER))?;
        let cutter_count = Arc::new(AtomicU64::new(0));
        let puller = Arc::new(Mutex::new(PullerShared {
            arm: Arm::new(PULLER, sockets.puller, &config.puller, puller_s),
            order: PullerOrder::Hold,
            running: false,
            frames: config.puller_frames,
            fault: None,
            accepted: 0,
            cutter_count: cutter_count.clone(),
            cutter_count_at_rx: 0,
        }));
        let puller_quit = Arc::new(AtomicBool::new(false));
        let puller_thread = spawn_puller(
            puller.clone(),
            puller_rx,
            clock,
            puller_quit.clone(),
            config.puller_priority,
        )
        .map_err(io(PULLER))?;
        let mut cell = Self {
            cutter: Arm::new(CUTTER, sockets.cutter, &config.cutter, cutter_s),
            puller,
            puller_quit,
            puller_thread: Some(puller_thread),
            puller_seen: 0,
            cutter_count,
            netft: Sensor {
                sock: sockets.netft,
                addr: config.netft_addr,
                session: netft_s,
                gaps: 0,
                foreign: 0,
            },
            config,
            clock,
            fault: None,
            netft_fault: None,
            cycles: 0,
            puller_idle: 0,
        };
        let start = cell.netft.session.start(0.0);
        cell.netft.send(&start)?;
        loop {
            let now = cell.now();
            let left = deadline_s - now;
            if left <= 0.0 {
                break;
            }
            if cell.cutter.wait(&cell.clock, false, left.min(0.002))? {
                cell.cutter.hold(&cell.clock)?;
            }
            if let Some(e) = lock(&cell.puller).fault.take() {
                return Err(e.into());
            }
            cell.netft.drain(&cell.clock, false)?;
            let now = cell.now();
            match cell.netft.poll(now, false) {
                Err(CellError::Io { device, source }) => {
                    return Err(ConnectError::Io { device, source })
                }
                // The start failed. While a KRC is still starting, the sensor gets a fresh
                // budget of requests (a cell that comes up slowly, e.g. a loaded machine, is
                // not a silent sensor); once both KRCs are ready it is reported below.
                Err(_) => {
                    let krcs_ready =
                        cell.cutter.session.is_ready() && lock(&cell.puller).arm.session.is_ready();
                    if krcs_ready {
                        break;
                    }
                    let start = cell.netft.session.start(now);
                    cell.netft.send(&start)?;
                }
                Ok(()) => {}
            }
            if cell.cutter.session.is_ready() && cell.netft.healthy().is_ok() {
                let mut p = lock(&cell.puller);
                if p.arm.session.is_ready() {
                    p.running = true;
                    drop(p);
                    return Ok(cell);
                }
            }
        }
        let waited_s = cell.now();
        let not_ready = |device, why| ConnectError::NotReady {
            device,
            why,
            waited_s,
        };
        if let Err(why) = cell.cutter.session.not_ready() {
            return Err(not_ready(CUTTER, NotReadyWhy::Fri(why)));
        }
        if let Err(why) = lock(&cell.puller).arm.session.not_ready() {
            return Err(not_ready(PULLER, NotReadyWhy::Fri(why)));
        }
        let why = cell
            .netft
            .healthy()
            .err()
            .unwrap_or(NotReadyWhy::NetFtNoRecord {
                start_requests: cell.netft.session.stats().start_requests,
            });
        Err(not_ready(NETFT, why))
    }

    fn now(&self) -> f64 {
        self.clock.elapsed().as_secs_f64()
    }

    pub fn config(&self) -> &RealCellConfig {
        &self.config
    }

    /// The latched fault, if any: (device, message).
    pub fn fault(&self) -> Option<(&'static str, &str)> {
        self.fault.as_ref().map(|(d, m)| (*d, m.as_str()))
    }

    pub fn stats(&self) -> RealCellStats {
        let p = lock(&self.puller);
        RealCellStats {
            cycles: self.cycles,
            cutter: self.cutter.session.stats(),
            puller: p.arm.session.stats(),
            netft: self.netft.session.stats(),
            cutter_gaps: self.cutter.gaps,
            puller_gaps: p.arm.gaps,
            netft_gaps: self.netft.gaps,
            not_reflected: self.cutter.not_reflected + p.arm.not_reflected,
            puller_superseded: p.arm.superseded,
            puller_idle_cycles: self.puller_idle,
            foreign: self.cutter.foreign + p.arm.foreign + self.netft.foreign,
            cutter_answer_latency: self.cutter.latency.timing(),
            puller_answer_latency: p.arm.latency.timing(),
            cycle_jitter: self.cutter.jitter.timing(),
        }
    }

    /// Keeps the first error; the error returned is the latched one's equal.
    fn latch(&mut self, e: CellError) -> CellError {
        lock(&self.puller).order = PullerOrder::Hold;
        if self.fault.is_none() {
            let dev = match &e {
                CellError::Timeout { device, .. }
                | CellError::Device { device, .. }
                | CellError::Io { device, .. } => *device,
            };
            self.fault = Some((dev, e.to_string()));
        }
        e
    }

    fn latched(&self) -> Option<CellError> {
        self.fault.as_ref().map(|(d, m)| CellError::Device {
            device: d,
            message: format!("latched fault: {m}"),
        })
    }

    /// Answers what is pending on the cutter with the hold and makes the hold the puller's
    /// order; the cutter's error.
    fn hold_both(&mut self) -> Result<(), CellError> {
        lock(&self.puller).order = PullerOrder::Hold;
        self.cutter.hold(&self.clock)
    }

    fn puller_wrench(&self, p: &PullerShared) -> Option<WrenchSample> {
        let m = p.arm.session.measurement()?;
        let f = &self.config.puller_frames;
        let X_GA: Isometry3<f64> = f.X_GT * f.X_TA;
        let w = m.data.est_ext_tcp_ft;
        let f_G = X_GA.rotation * w.fixed_rows::<3>(0).into_owned();
        let m_G =
            X_GA.rotation * w.fixed_rows::<3>(3).into_owned() + X_GA.translation.vector.cross(&f_G);
        Some(WrenchSample {
            t_s: self.puller_time(p, p.arm.rx_s.unwrap_or(0.0)),
            wrench_S: Vector6::new(f_G.x, f_G.y, f_G.z, m_G.x, m_G.y, m_G.z),
        })
    }

    /// The cell clock at a local time: the cutter KRC's timestamp of its last measurement plus
    /// the local time since it arrived. Every time in [`Measurements`] is on this clock (the
    /// puller's KRC and the sensor have clocks of their own, not synchronised with it).
    pub fn cell_time(&self, local_s: f64) -> f64 {
        match (self.cutter.krc_ts, self.cutter.rx_s) {
            (Some(ts), Some(rx)) => ts + (local_s - rx),
            _ => local_s,
        }
    }

    /// The time of the puller's latest measurement on the cell clock: its receipt, mapped as
    /// [`Self::cell_time`] does, but never older than the cutter cycles that passed since it came
    /// (a cutter cycle is a KRC's cycle even when the cell is paced slower than wall time, as
    /// `sim-cell --pacing lock-step` is).
    fn puller_time(&self, p: &PullerShared, rx_p: f64) -> f64 {
        let (Some(ts), Some(rx_c)) = (self.cutter.krc_ts, self.cutter.rx_s) else {
            return rx_p;
        };
        let cycles = self
            .cutter_count
            .load(Ordering::Acquire)
            .saturating_sub(p.cutter_count_at_rx);
        let wall_age = (rx_c - rx_p).max(0.0);
        ts - wall_age.min(cycles as f64 * self.config.cycle_s)
    }

    /// The cell clock now.
    pub fn now_cell(&self) -> f64 {
        self.cell_time(self.now())
    }

    /// The force sensor's first fault, if any.
    pub fn netft_fault(&self) -> Option<&str> {
        self.netft_fault.as_deref()
    }

    fn measure_inner(&mut self) -> Result<Measurements, CellError> {
        self.cutter.wait(&self.clock, true, f64::INFINITY)?;
        self.cutter_count.fetch_add(1, Ordering::AcqRel);
        let now = self.now();
        let (puller, puller_wrench) = {
            let mut p = lock(&self.puller);
            if let Some(e) = p.fault.take() {
                return Err(e);
            }
            p.arm.poll(now)?;
            p.arm
                .session
                .not_ready()
                .map_err(|why| device(PULLER, format!("not fit to command: {}", describe(&why))))?;
            let m = p
                .arm
                .session
                .measurement()
                .ok_or_else(|| device(PULLER, "no measurement".into()))?;
            let state = JointState {
                t_s: self.puller_time(&p, p.arm.rx_s.unwrap_or(now)),
                q: m.data.msr_jnt_pos,
                qdot: p.arm.qdot,
            };
            let idle = p.accepted == self.puller_seen;
            let accepted = p.accepted;
            let wrench = self.puller_wrench(&p);
            drop(p);
            self.puller_seen = accepted;
            self.puller_idle += u64::from(idle);
            (state, wrench)
        };
        // The force sensor: silence, a fault status or a failed restart is not a cell error.
        // The wrench is then stale or missing, and the supervisor reacts to that (retract,
        // withdraw), which needs the arms still commanded. Socket errors are cell errors.
        let netft = self
            .netft
            .drain(&self.clock, true)
            .and_then(|()| self.netft.poll(now, true));
        match netft {
            Err(e @ CellError::Io { .. }) => return Err(e),
            Err(e) => {
                self.netft_fault.get_or_insert_with(|| e.to_string());
            }
            Ok(()) => {}
        }
        let wrench = match self.netft.session.latest() {
            Some(s) if s.status.is_ok() => Some(WrenchSample {
                t_s: self.cell_time(s.t_s),
                wrench_S: s.wrench_S,
            }),
            Some(s) => {
                self.netft_fault
                    .get_or_insert_with(|| format!("sensor fault, status {:#010x}", s.status.0));
                None
            }
            None => None,
        };
        let m = self
            .cutter
            .session
            .measurement()
            .ok_or_else(|| device(CUTTER, "no measurement".into()))?;
        let cutter = JointState {
            t_s: self.cutter.krc_ts.unwrap_or(now),
            q: m.data.msr_jnt_pos,
            qdot: self.cutter.qdot,
        };
        self.cycles += 1;
        Ok(Measurements {
            t_s: cutter.t_s,
            cutter,
            puller,
            wrench,
            puller_wrench,
            frame: None,
        })
    }

    fn command_inner(&mut self, c: &CutterCommand, p: &PullerCommand) -> Result<(), CellError> {
        let outcome = self
            .cutter
            .answer(&Command::JointPosition(c.q_cmd), &self.clock)?;
        self.cutter.commanded(outcome)?;
        let mut s = lock(&self.puller);
        if let Some(e) = s.fault.take() {
            return Err(e);
        }
        // Checked here, so that a command the KRC cannot take fails this cycle, not the thread.
        s.impedance(p)?;
        s.order = PullerOrder::Command(*p);
        Ok(())
    }
}

impl Cell for RealCell {
    fn measure(&mut self) -> Result<Measurements, CellError> {
        if let Some(e) = self.latched() {
            return Err(e);
        }
        match self.measure_inner() {
            Ok(m) => Ok(m),
            Err(e) => {
                // The KRCs get their answer within the cycle even so: the hold.
                let _ = self.hold_both();
                Err(self.latch(e))
            }
        }
    }

    fn command(&mut self, cutter: &CutterCommand, puller: &PullerCommand) -> Result<(), CellError> {
        if let Some(e) = self.latched() {
            let _ = self.hold_both();
            return Err(e);
        }
        match self.command_inner(cutter, puller) {
            Ok(()) => Ok(()),
            Err(e) => {
                // Whatever was not answered gets the hold before the error goes up.
                let _ = self.hold_both();
                Err(self.latch(e))
            }
        }
    }

    /// Holds: answers what is pending, then `stop_hold_cycles` more cutter cycles with the hold
    /// (the puller's thread answers with the hold from now on), or until the cutter is silent
    /// for its timeout. Fails if no hold could be sent at all.
    fn stop(&mut self) -> Result<(), CellError> {
        let mut first = self.hold_both().err();
        let mut held = first.is_none();
        let timeout_s = f64::from(self.config.fri_timeout_cycles) * self.config.cycle_s;
        for _ in 0..self.config.stop_hold_cycles {
            match self.cutter.wait(&self.clock, false, timeout_s) {
                Ok(true) => {}
                Ok(false) => break,
                Err(e) => {
                    first.get_or_insert(e);
                    break;
                }
            }
            match self.hold_both() {
                Ok(()) => held = true,
                Err(e) => {
                    first.get_or_insert(e);
                }
            }
        }
        match first {
            Some(e) if !held => Err(e),
            _ => Ok(()),
        }
    }
}

impl Drop for RealCell {
    /// Ends the puller's thread (within [`PULLER_WAKE`]) and stops the Net F/T stream (best
    /// effort: the box also stops on its own without a client).
    fn drop(&mut self) {
        self.puller_quit.store(true, Ordering::Release);
        if let Some(t) = self.puller_thread.take() {
            let _ = t.join();
        }
        let bytes = self.netft.session.stop();
        let _ = self.netft.send(&bytes);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_quantiles_are_bin_upper_edges_capped_by_the_max() {
        let mut h = Histogram::new();
        assert_eq!(h.timing(), Timing::default());
        for i in 0..100 {
            h.record(f64::from(i) * 1e-5); // 0, 10 us, ..., 990 us
        }
        h.record(0.5); // beyond the bins: the overflow, and the max
        h.record(f64::NAN); // counted as 0
        let t = h.timing();
        assert_eq!(t.n, 102);
        assert!((t.p50_s - 491e-6).abs() < 1e-9, "{t:?}");
        assert!((t.p99_s - 991e-6).abs() < 1e-9, "{t:?}");
        assert_eq!(t.max_s, 0.5);
    }

    #[test]
    fn config_refuses_zero_timeouts_and_bad_cycles() {
        let lo: SocketAddr = "127.0.0.1:0".parse().unwrap();
        let link = FriLink {
            bind: lo,
            krc: None,
        };
        let cal = Calibration::new(1e6, 1e6).unwrap();
        let mut c = RealCellConfig::new(link, link, lo, lo, cal);
        assert!(c.check().is_ok());
        c.fri_timeout_cycles = 0;
        assert!(matches!(c.check(), Err(ConnectError::Config(_))));
        c.fri_timeout_cycles = 10;
        c.cycle_s = f64::NAN;
        assert!(matches!(
            RealCell::connect(c, Duration::from_millis(1)),
            Err(ConnectError::Config(_))
        ));
    }
}
