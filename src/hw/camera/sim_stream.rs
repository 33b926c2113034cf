//! The simulated cell's camera stream: `softcut sim-cell` serves the renderer's frames over TCP
//! ([`SimCameraServer`]), `softcut run` reads them ([`SimCameraFeed`], source
//! `softcut-sim://HOST:PORT`) through the same detection a real camera's frames go through.
//!
//! Designed here (no standard exists); all integers little-endian, no padding.
//!
//! **Frame**, server -> client: a 40-byte header, then the pixels.
//!
//! | offset | size | field | value |
//! |---|---|---|---|
//! | 0 | 4 | magic | `S C F R` (0x53 0x43 0x46 0x52) |
//! | 4 | 2 | version | u16 = 1 |
//! | 6 | 2 | pixel format | u16 = 1: 8-bit grey, row-major, no row padding |
//! | 8 | 8 | sequence | u64, 1 for the first frame of a connection, +1 per frame |
//! | 16 | 8 | exposure time | f64, seconds of the cell's clock, finite |
//! | 24 | 4 | width | u32 pixels, >= 1 |
//! | 28 | 4 | height | u32 pixels, >= 1 |
//! | 32 | 4 | payload length | u32 = width x height |
//! | 36 | 4 | reserved | u32 = 0 |
//! | 40 | width x height | pixels | row 0 first, each row left to right |
//!
//! **Ack**, client -> server, 16 bytes, sent after the frame's observation is readable by the
//! control loop (so a lock-step server that waits for it knows the loop's next cycle sees it):
//!
//! | offset | size | field | value |
//! |---|---|---|---|
//! | 0 | 4 | magic | `S C A K` (0x53 0x43 0x41 0x4B) |
//! | 4 | 2 | version | u16 = 1 |
//! | 6 | 2 | status | u16: 0 = dots detected, 1 = the pipeline refused the frame |
//! | 8 | 8 | sequence | u64, the frame's |
//!
//! The client refuses (typed [`ProtocolError`], the connection closed, the feed ended) a header
//! with another magic, version, pixel format or a non-zero reserved field, a sequence that does
//! not increase, a non-finite time, an empty frame, a frame wider or taller than the camera
//! calibration's (before reading its pixels), or a payload length other than width x height.
//! Every read is bounded: the wait for a frame's first byte polls the stop flag every
//! [`POLL`]; the rest of a frame (and an ack) must arrive within [`FRAME_TIMEOUT`].
#![allow(non_snake_case)]

use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream, ToSocketAddrs};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::{CameraError, Detected, EndGuard, FeedStats, Slot, Stamp, StopFlag};
use crate::cell::GrayImage;
use crate::runner::camera::{Seen, VisionFeed};
use crate::vision::DotDetector;

/// Frame header magic.
pub const FRAME_MAGIC: [u8; 4] = *b"SCFR";
/// Ack magic.
pub const ACK_MAGIC: [u8; 4] = *b"SCAK";
/// Protocol version.
pub const VERSION: u16 = 1;
/// Pixel format 1: 8-bit grey, row-major, no padding.
pub const GRAY8: u16 = 1;
/// Header and ack sizes (bytes).
pub const HEADER_LEN: usize = 40;
pub const ACK_LEN: usize = 16;
/// Largest side a server sends (the vision pipeline's own limit).
pub const MAX_SIDE_PX: u32 = 16_384;
/// The rest of a frame once its first byte arrived, an ack, or a write must take at most this.
pub const FRAME_TIMEOUT: Duration = Duration::from_secs(2);
/// How often a client waiting for the next frame looks at its stop flag.
pub const POLL: Duration = Duration::from_millis(100);

/// Bytes that are not the protocol.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProtocolError {
    #[error("bad magic {found:02x?} (expected {expected:02x?})")]
    BadMagic { found: [u8; 4], expected: [u8; 4] },
    #[error("unsupported protocol version {0} (this is version 1)")]
    UnsupportedVersion(u16),
    #[error("unsupported pixel format {0} (1 = 8-bit grey)")]
    UnsupportedFormat(u16),
    #[error("reserved header field is {0:#x}, must be 0")]
    ReservedNotZero(u32),
    #[error("frame sequence {got} after {previous}: it must increase")]
    SequenceNotIncreasing { previous: u64, got: u64 },
    #[error("exposure time {0} is not finite")]
    NonFiniteTime(f64),
    #[error("empty frame {width}x{height}")]
    EmptyFrame { width: u32, height: u32 },
    #[error("frame {width}x{height} is larger than the camera's {max_width}x{max_height}")]
    TooLarge {
        width: u32,
        height: u32,
        max_width: u32,
        max_height: u32,
    },
    #[error("payload length {len} is not {width}x{height}")]
    LengthMismatch { width: u32, height: u32, len: u32 },
    #[error("ack status {0} is not 0 or 1")]
    BadStatus(u16),
    #[error("ack for frame {seq}, but the last frame sent is {last_sent}")]
    AckNotSent { seq: u64, last_sent: u64 },
    #[error("ack for frame {got} after the ack for {previous}: acks must increase")]
    AckNotIncreasing { previous: u64, got: u64 },
    #[error("the peer closed the stream in the middle of a {what} ({got} of {want} bytes)")]
    Truncated {
        what: &'static str,
        got: usize,
        want: usize,
    },
    #[error(
        "the rest of a {what} did not arrive within {FRAME_TIMEOUT:?} ({got} of {want} bytes)"
    )]
    Stalled {
        what: &'static str,
        got: usize,
        want: usize,
    },
}

/// The 40-byte frame header.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameHeader {
    pub seq: u64,
    pub t_exposure_s: f64,
    pub width: u32,
    pub height: u32,
}

fn u16_at(b: &[u8], off: usize) -> u16 {
    let mut a = [0u8; 2];
    a.copy_from_slice(&b[off..off + 2]);
    u16::from_le_bytes(a)
}
fn u32_at(b: &[u8], off: usize) -> u32 {
    let mut a = [0u8; 4];
    a.copy_from_slice(&b[off..off + 4]);
    u32::from_le_bytes(a)
}
fn u64_at(b: &[u8], off: usize) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[off..off + 8]);
    u64::from_le_bytes(a)
}
fn magic_at(b: &[u8]) -> [u8; 4] {
    [b[0], b[1], b[2], b[3]]
}

impl FrameHeader {
    /// The header bytes (payload length width x height).
    pub fn encode(&self) -> [u8; HEADER_LEN] {
        let mut b = [0u8; HEADER_LEN];
        b[0..4].copy_from_slice(&FRAME_MAGIC);
        b[4..6].copy_from_slice(&VERSION.to_le_bytes());
        b[6..8].copy_from_slice(&GRAY8.to_le_bytes());
        b[8..16].copy_from_slice(&self.seq.to_le_bytes());
        b[16..24].copy_from_slice(&self.t_exposure_s.to_le_bytes());
        b[24..28].copy_from_slice(&self.width.to_le_bytes());
        b[28..32].copy_from_slice(&self.height.to_le_bytes());
        let len = self.width.wrapping_mul(self.height);
        b[32..36].copy_from_slice(&len.to_le_bytes());
        b
    }

    /// A header checked against the layout and the largest frame (`max`: width, height) the
    /// reader accepts.
    pub fn decode(b: &[u8; HEADER_LEN], max: (u32, u32)) -> Result<FrameHeader, ProtocolError> {
        let magic = magic_at(b);
        if magic != FRAME_MAGIC {
            return Err(ProtocolError::BadMagic {
                found: magic,
                expected: FRAME_MAGIC,
            });
        }
        let version = u16_at(b, 4);
        if version != VERSION {
            return Err(ProtocolError::UnsupportedVersion(version));
        }
        let format = u16_at(b, 6);
        if format != GRAY8 {
            return Err(ProtocolError::UnsupportedFormat(format));
        }
        let reserved = u32_at(b, 36);
        if reserved != 0 {
            return Err(ProtocolError::ReservedNotZero(reserved));
        }
        let h = FrameHeader {
            seq: u64_at(b, 8),
            t_exposure_s: f64::from_bits(u64_at(b, 16)),
            width: u32_at(b, 24),
            height: u32_at(b, 28),
        };
        if !h.t_exposure_s.is_finite() {
            return Err(ProtocolError::NonFiniteTime(h.t_exposure_s));
        }
        if h.width == 0 || h.height == 0 {
            return Err(ProtocolError::EmptyFrame {
                width: h.width,
                height: h.height,
            });
        }
        if h.width > max.0 || h.height > max.1 {
            return Err(ProtocolError::TooLarge {
                width: h.width,
                height: h.height,
                max_width: max.0,
                max_height: max.1,
            });
        }
        let len = u32_at(b, 32);
        if u64::from(len) != u64::from(h.width) * u64::from(h.height) {
            return Err(ProtocolError::LengthMismatch {
                width: h.width,
                height: h.height,
                len,
            });
        }
        Ok(h)
    }
}

/// The 16-byte ack.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Ack {
    pub seq: u64,
    /// True when the frame's dots were detected (status 0), false when the pipeline refused
    /// the frame (status 1).
    pub detected: bool,
}

impl Ack {
    pub fn encode(&self) -> [u8; ACK_LEN] {
        let mut b = [0u8; ACK_LEN];
        b[0..4].copy_from_slice(&ACK_MAGIC);
        b[4..6].copy_from_slice(&VERSION.to_le_bytes());
        let status: u16 = if self.detected { 0 } else { 1 };
        b[6..8].copy_from_slice(&status.to_le_bytes());
        b[8..16].copy_from_slice(&self.seq.to_le_bytes());
        b
    }

    pub fn decode(b: &[u8; ACK_LEN]) -> Result<Ack, ProtocolError> {
        let magic = magic_at(b);
        if magic != ACK_MAGIC {
            return Err(ProtocolError::BadMagic {
                found: magic,
                expected: ACK_MAGIC,
            });
        }
        let version = u16_at(b, 4);
        if version != VERSION {
            return Err(ProtocolError::UnsupportedVersion(version));
        }
        let detected = match u16_at(b, 6) {
            0 => true,
            1 => false,
            s => return Err(ProtocolError::BadStatus(s)),
        };
        Ok(Ack {
            seq: u64_at(b, 8),
            detected,
        })
    }
}

fn io(context: &'static str) -> impl FnOnce(std::io::Error) -> CameraError {
    move |error| CameraError::Io { context, error }
}

/// The peer closed or reset the connection.
fn gone(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        ErrorKind::ConnectionReset | ErrorKind::ConnectionAborted | ErrorKind::BrokenPipe
    )
}

/// A read that ended without data: its timeout, or a signal (Ctrl-C), which ends a socket read
/// that has a timeout (the kernel never restarts those). The caller tries again or gives up by
/// its own deadline.
fn timed_out(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted
    )
}

// ---------------------------------------------------------------------------------------------
// Server

struct Client {
    stream: TcpStream,
    ack: [u8; ACK_LEN],
    ack_len: usize,
}

/// The sim-cell side: listens, accepts one client (a new one replaces it, and the sequence
/// restarts at 1), sends frames and reads their acks. Nothing here blocks longer than the
/// timeout it is given ([`FRAME_TIMEOUT`] for a write). `send` takes a waiting client itself:
/// a caller needs only [`Self::bind`], [`Self::send`] and [`Self::wait_ack`].
pub struct SimCameraServer {
    listener: TcpListener,
    client: Option<Client>,
    last_sent: u64,
    last_acked: u64,
    refused: u64,
    buf: Vec<u8>,
}

impl SimCameraServer {
    /// Listens on `addr` (e.g. "127.0.0.1:0" for any free port).
    pub fn bind(addr: impl ToSocketAddrs) -> Result<SimCameraServer, CameraError> {
        let listener = TcpListener::bind(addr).map_err(io("bind"))?;
        listener.set_nonblocking(true).map_err(io("bind"))?;
        Ok(SimCameraServer {
            listener,
            client: None,
            last_sent: 0,
            last_acked: 0,
            refused: 0,
            buf: Vec::new(),
        })
    }

    pub fn local_addr(&self) -> Result<SocketAddr, CameraError> {
        self.listener.local_addr().map_err(io("local address"))
    }

    /// Takes a waiting connection, never blocking; true when a client is connected.
    pub fn accept(&mut self) -> Result<bool, CameraError> {
        match self.listener.accept() {
            Ok((stream, _)) => {
                stream.set_nonblocking(false).map_err(io("accept"))?;
                stream.set_nodelay(true).map_err(io("accept"))?;
                stream
                    .set_write_timeout(Some(FRAME_TIMEOUT))
                    .map_err(io("accept"))?;
                self.client = Some(Client {
                    stream,
                    ack: [0; ACK_LEN],
                    ack_len: 0,
                });
                self.last_sent = 0;
                self.last_acked = 0;
                Ok(true)
            }
            Err(e) if timed_out(&e) => Ok(self.client.is_some()),
            Err(e) => Err(io("accept")(e)),
        }
    }

    pub fn is_connected(&self) -> bool {
        self.client.is_some()
    }

    /// Sequence of the last frame sent and of the last one acknowledged (0: none yet).
    pub fn last_sent(&self) -> u64 {
        self.last_sent
    }
    pub fn last_acked(&self) -> u64 {
        self.last_acked
    }
    /// Acks that said the client's pipeline refused the frame.
    pub fn refused(&self) -> u64 {
        self.refused
    }

    /// Sends one frame exposed at `t_exposure_s` (cell clock) and returns its sequence; first
    /// takes a waiting connection (as [`Self::accept`]), and sends nothing (`Ok(None)`) when no
    /// client is connected. A frame the protocol cannot carry is refused before anything is
    /// sent; a write that fails or takes longer than [`FRAME_TIMEOUT`] drops the client
    /// ([`CameraError::Disconnected`] when it closed or reset the connection).
    pub fn send(
        &mut self,
        t_exposure_s: f64,
        image: &GrayImage,
    ) -> Result<Option<u64>, CameraError> {
        let (w, h) = (image.width, image.height);
        if !t_exposure_s.is_finite() {
            return Err(ProtocolError::NonFiniteTime(t_exposure_s).into());
        }
        if w == 0 || h == 0 {
            return Err(ProtocolError::EmptyFrame {
                width: w,
                height: h,
            }
            .into());
        }
        if w > MAX_SIDE_PX || h > MAX_SIDE_PX {
            return Err(ProtocolError::TooLarge {
                width: w,
                height: h,
                max_width: MAX_SIDE_PX,
                max_height: MAX_SIDE_PX,
            }
            .into());
        }
        if image.data.len() as u64 != u64::from(w) * u64::from(h) {
            return Err(ProtocolError::LengthMismatch {
                width: w,
                height: h,
                len: u32::try_from(image.data.len()).unwrap_or(u32::MAX),
            }
            .into());
        }
        self.accept()?;
        let Some(client) = self.client.as_mut() else {
            return Ok(None);
        };
        let seq = self.last_sent + 1;
        let header = FrameHeader {
            seq,
            t_exposure_s,
            width: w,
            height: h,
        };
        self.buf.clear();
        self.buf.extend_from_slice(&header.encode());
        self.buf.extend_from_slice(&image.data);
        let sent = client
            .stream
            .set_nonblocking(false)
            .and_then(|_| client.stream.write_all(&self.buf));
        if let Err(e) = sent {
            self.client = None;
            return Err(if gone(&e) {
                CameraError::Disconnected
            } else {
                io("send")(e)
            });
        }
        self.last_sent = seq;
        Ok(Some(seq))
    }

    /// Waits up to `timeout` (zero: only what already arrived) until frame `seq` is
    /// acknowledged. `Ok(false)` when it was not in time; an ack that is not the protocol, or
    /// a client that closed, is an error (and drops the client); with no client connected,
    /// [`CameraError::NotConnected`].
    pub fn wait_ack(&mut self, seq: u64, timeout: Duration) -> Result<bool, CameraError> {
        if seq <= self.last_acked {
            return Ok(true);
        }
        if seq > self.last_sent {
            return Err(ProtocolError::AckNotSent {
                seq,
                last_sent: self.last_sent,
            }
            .into());
        }
        let deadline = Instant::now() + timeout;
        loop {
            let result = self.read_ack(deadline);
            match result {
                Ok(Some(ack)) => {
                    if ack.seq > self.last_sent {
                        self.client = None;
                        return Err(ProtocolError::AckNotSent {
                            seq: ack.seq,
                            last_sent: self.last_sent,
                        }
                        .into());
                    }
                    if ack.seq <= self.last_acked {
                        self.client = None;
                        return Err(ProtocolError::AckNotIncreasing {
                            previous: self.last_acked,
                            got: ack.seq,
                        }
                        .into());
                    }
                    self.last_acked = ack.seq;
                    if !ack.detected {
                        self.refused += 1;
                    }
                    if ack.seq >= seq {
                        return Ok(true);
                    }
                }
                Ok(None) => return Ok(false),
                Err(e) => {
                    self.client = None;
                    return Err(e);
                }
            }
        }
    }

    /// One ack if it completes before `deadline` (`None` at the deadline); a partial ack stays
    /// buffered for the next call.
    fn read_ack(&mut self, deadline: Instant) -> Result<Option<Ack>, CameraError> {
        let Some(c) = self.client.as_mut() else {
            return Err(CameraError::NotConnected);
        };
        loop {
            let now = Instant::now();
            let remaining = deadline.saturating_duration_since(now);
            let mode = if remaining.is_zero() {
                c.stream.set_nonblocking(true)
            } else {
                c.stream
                    .set_nonblocking(false)
                    .and_then(|_| c.stream.set_read_timeout(Some(remaining)))
            };
            mode.map_err(io("ack"))?;
            match c.stream.read(&mut c.ack[c.ack_len..]) {
                Ok(0) if c.ack_len == 0 => return Err(CameraError::Disconnected),
                Ok(0) => {
                    return Err(ProtocolError::Truncated {
                        what: "ack",
                        got: c.ack_len,
                        want: ACK_LEN,
                    }
                    .into())
                }
                Ok(n) => {
                    c.ack_len += n;
                    if c.ack_len == ACK_LEN {
                        c.ack_len = 0;
                        return Ok(Some(Ack::decode(&c.ack)?));
                    }
                }
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) if timed_out(&e) => {
                    if Instant::now() >= deadline {
                        return Ok(None);
                    }
                }
                Err(e) if gone(&e) => return Err(CameraError::Disconnected),
                Err(e) => return Err(io("ack")(e)),
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Client feed

/// The run's side of the stream: a thread reads each frame, detects its dots, puts the
/// observation where the loop takes it, THEN acknowledges the frame. Observations carry the
/// frame's exposure time (already cell time) and the image (for the recording's JPEGs).
pub struct SimCameraFeed {
    slot: Slot,
    stop: StopFlag,
    _thread: JoinHandle<()>,
}

impl SimCameraFeed {
    /// Connects to `addr` (`host:port`), retrying until `deadline` has passed (the simulated
    /// cell may still be starting). Frames wider or taller than `max` (the camera
    /// calibration's width and height) are refused.
    pub fn connect(
        addr: &str,
        detector: DotDetector,
        max: (u32, u32),
        deadline: Duration,
    ) -> Result<SimCameraFeed, CameraError> {
        let connect_error = |reason: String| CameraError::Connect {
            addr: addr.to_string(),
            reason,
        };
        let until = Instant::now() + deadline;
        let stream = loop {
            let attempt = addr
                .to_socket_addrs()
                .map_err(|e| e.to_string())
                .and_then(|mut a| a.next().ok_or_else(|| "no address".to_string()))
                .and_then(|sa| {
                    let left = until
                        .saturating_duration_since(Instant::now())
                        .clamp(Duration::from_millis(10), Duration::from_millis(500));
                    TcpStream::connect_timeout(&sa, left).map_err(|e| e.to_string())
                });
            match attempt {
                Ok(s) => break s,
                Err(e) if Instant::now() >= until => return Err(connect_error(e)),
                Err(_) => std::thread::sleep(Duration::from_millis(20)),
            }
        };
        let setup = stream
            .set_nodelay(true)
            .and_then(|_| stream.set_read_timeout(Some(POLL)))
            .and_then(|_| stream.set_write_timeout(Some(FRAME_TIMEOUT)));
        setup.map_err(|e| connect_error(e.to_string()))?;
        let slot = Slot::default();
        let stop = StopFlag::default();
        let thread = {
            let (slot, stop) = (slot.clone(), stop.clone());
            std::thread::Builder::new()
                .name("softcut-sim-camera".into())
                .spawn(move || read_loop(stream, detector, max, slot, stop))
                .map_err(|e| CameraError::Thread(e.to_string()))?
        };
        Ok(SimCameraFeed {
            slot,
            stop,
            _thread: thread,
        })
    }
}

impl super::CameraFeed for SimCameraFeed {
    fn stats(&self) -> FeedStats {
        self.slot.stats()
    }
    fn ended(&self) -> bool {
        self.slot.ended()
    }
}

impl Drop for SimCameraFeed {
    fn drop(&mut self) {
        self.stop.stop();
    }
}

impl VisionFeed for SimCameraFeed {
    /// The simulated cell's frames arrive by the stream: its capture events are not used.
    fn captured(&mut self, _t_s: f64, _kept: bool) {}

    fn ready(&mut self, t_s: f64) -> Vec<Result<Seen, String>> {
        self.slot.take(t_s, 0.0)
    }
}

/// Fills `buf` from the stream. While nothing of it has arrived and `idle` is true, timeouts
/// only look at the stop flag (`Ok(false)` when stopped or the peer closed between frames);
/// once a byte arrived the rest must come within [`FRAME_TIMEOUT`].
fn read_full(
    stream: &mut TcpStream,
    buf: &mut [u8],
    what: &'static str,
    idle: bool,
    stop: &StopFlag,
) -> Result<bool, CameraError> {
    let mut got = 0;
    let mut started = if idle { None } else { Some(Instant::now()) };
    while got < buf.len() {
        if stop.is_set() {
            return Ok(false);
        }
        match stream.read(&mut buf[got..]) {
            Ok(0) if got == 0 && idle => return Ok(false),
            Ok(0) => {
                return Err(ProtocolError::Truncated {
                    what,
                    got,
                    want: buf.len(),
                }
                .into())
            }
            Ok(n) => {
                got += n;
                started.get_or_insert_with(Instant::now);
            }
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(e) if timed_out(&e) => {
                if started.is_some_and(|t| t.elapsed() > FRAME_TIMEOUT) {
                    return Err(ProtocolError::Stalled {
                        what,
                        got,
                        want: buf.len(),
                    }
                    .into());
                }
            }
            Err(e) => return Err(io("read")(e)),
        }
    }
    Ok(true)
}

fn read_loop(
    mut stream: TcpStream,
    mut detector: DotDetector,
    max: (u32, u32),
    slot: Slot,
    stop: StopFlag,
) {
    let mut guard = EndGuard {
        slot: slot.clone(),
        reason: "stopped".into(),
    };
    let mut header = [0u8; HEADER_LEN];
    let mut previous = 0u64;
    loop {
        let frame = read_frame(&mut stream, &mut header, max, previous, &stop);
        let (h, data) = match frame {
            Ok(Some(f)) => f,
            Ok(None) => {
                if !stop.is_set() {
                    guard.reason = "the simulated cell closed the camera stream".into();
                }
                return;
            }
            Err(e) => {
                guard.reason = e.to_string();
                return;
            }
        };
        previous = h.seq;
        let image = GrayImage {
            width: h.width,
            height: h.height,
            data,
        };
        let (result, detected) = match detector.detect(&image) {
            Ok(points_px) => (
                Ok(Detected {
                    stamp: Stamp::Cell(h.t_exposure_s),
                    points_px,
                    foot_px: crate::blade_foot::detect(&image, &Default::default()),
                    image,
                }),
                true,
            ),
            Err(e) => (Err(format!("frame {}: {e}", h.seq)), false),
        };
        // The observation is readable by the loop before the server hears of it.
        slot.put(result);
        let ack = Ack {
            seq: h.seq,
            detected,
        };
        if let Err(e) = stream.write_all(&ack.encode()) {
            guard.reason = io("ack")(e).to_string();
            return;
        }
    }
}

/// The next frame (`None`: stopped, or the server closed between frames).
fn read_frame(
    stream: &mut TcpStream,
    header: &mut [u8; HEADER_LEN],
    max: (u32, u32),
    previous: u64,
    stop: &StopFlag,
) -> Result<Option<(FrameHeader, Vec<u8>)>, CameraError> {
    if !read_full(stream, header, "frame header", true, stop)? {
        return Ok(None);
    }
    let h = FrameHeader::decode(header, max)?;
    if h.seq <= previous {
        return Err(ProtocolError::SequenceNotIncreasing {
            previous,
            got: h.seq,
        }
        .into());
    }
    // Bounded by the calibration's size, checked by decode.
    let mut data = vec![0u8; (h.width as usize) * (h.height as usize)];
    if !read_full(stream, &mut data, "frame's pixels", false, stop)? {
        return Ok(None);
    }
    Ok(Some((h, data)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_and_ack_round_trip_and_refuse_every_bad_field() {
        let h = FrameHeader {
            seq: 7,
            t_exposure_s: 1.25,
            width: 640,
            height: 480,
        };
        let b = h.encode();
        assert_eq!(FrameHeader::decode(&b, (640, 480)), Ok(h));
        let edit = |off: usize, bytes: &[u8]| {
            let mut c = b;
            c[off..off + bytes.len()].copy_from_slice(bytes);
            FrameHeader::decode(&c, (640, 480))
        };
        assert!(matches!(
            edit(0, b"SCAK"),
            Err(ProtocolError::BadMagic { .. })
        ));
        assert_eq!(
            edit(4, &2u16.to_le_bytes()),
            Err(ProtocolError::UnsupportedVersion(2))
        );
        assert_eq!(
            edit(6, &3u16.to_le_bytes()),
            Err(ProtocolError::UnsupportedFormat(3))
        );
        assert_eq!(
            edit(36, &1u32.to_le_bytes()),
            Err(ProtocolError::ReservedNotZero(1))
        );
        assert!(matches!(
            edit(16, &f64::NAN.to_le_bytes()),
            Err(ProtocolError::NonFiniteTime(_))
        ));
        assert!(matches!(
            edit(24, &0u32.to_le_bytes()),
            Err(ProtocolError::EmptyFrame { .. })
        ));
        assert!(matches!(
            edit(24, &641u32.to_le_bytes()),
            Err(ProtocolError::TooLarge { width: 641, .. })
        ));
        assert!(matches!(
            edit(28, &u32::MAX.to_le_bytes()),
            Err(ProtocolError::TooLarge { .. })
        ));
        assert_eq!(
            edit(32, &(640u32 * 480 - 1).to_le_bytes()),
            Err(ProtocolError::LengthMismatch {
                width: 640,
                height: 480,
                len: 640 * 480 - 1
            })
        );
        let a = Ack {
            seq: 9,
            detected: false,
        };
        assert_eq!(Ack::decode(&a.encode()), Ok(a));
        let mut bad = a.encode();
        bad[6] = 2;
        assert_eq!(Ack::decode(&bad), Err(ProtocolError::BadStatus(2)));
    }

    #[test]
    fn arbitrary_bytes_never_panic_and_a_decoded_header_is_within_bounds() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let template = FrameHeader {
            seq: 1,
            t_exposure_s: 0.0,
            width: 64,
            height: 48,
        }
        .encode();
        for i in 0..20_000 {
            let mut b = [0u8; HEADER_LEN];
            rng.fill(&mut b[..]);
            if i % 2 == 0 {
                // keep a valid prefix so the later checks are reached
                b[..8].copy_from_slice(&template[..8]);
                b[36..].copy_from_slice(&[0; 4]);
            }
            if let Ok(h) = FrameHeader::decode(&b, (64, 48)) {
                assert!(h.width >= 1 && h.width <= 64 && h.height >= 1 && h.height <= 48);
                assert!(h.t_exposure_s.is_finite());
            }
            let mut a = [0u8; ACK_LEN];
            rng.fill(&mut a[..]);
            let _ = Ack::decode(&a);
        }
    }
}
