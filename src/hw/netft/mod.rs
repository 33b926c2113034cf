//! ATI Net F/T over RDT (notes/netft-rdt.md): the request and record datagrams byte-exact,
//! counts to SI, the client session ([`NetFtSession`]: start with resends, gaps, status faults,
//! timeout, tare) and a sans-IO sensor model for tests and `sim-cell` ([`SensorModel`]). The
//! tool's weight in the sensor frame and the tare's arithmetic are `crate::tool_weight`'s
//! (re-exported here): the controller and the simulator use them without depending on `hw`.
//!
//! Everything on the wire is big-endian (network order, note line 1). Wrench order is softcut's and
//! the sensor's alike: (Fx, Fy, Fz, Tx, Ty, Tz) — unlike FRI's (Fx, Fy, Fz, Tz, Ty, Tx).
#![allow(non_snake_case)]

mod sensor;
mod session;

pub use sensor::SensorModel;
pub use session::{Event, NetFtConfig, NetFtSession, NetFtStats, Phase, Poll, Received, Sample};

use nalgebra::Vector6;

pub use crate::tool_weight::{
    environment_wrench_S, tool_weight_S, Tare, ToolMass, STANDARD_GRAVITY,
};

use super::wire::{be_u16, be_u32, put_be_u16, put_be_u32};

/// UDP port of the sensor box (note line 1).
pub const RDT_PORT: u16 = 49152;
/// Request datagram size (note: "Request, 8 bytes").
pub const REQUEST_SIZE: usize = 8;
/// Record datagram size (note: "Response record, 36 bytes"), real-time streaming: one per datagram.
pub const RECORD_SIZE: usize = 36;
/// The request header word (note: "u16 0x1234 (header)").
pub const REQUEST_HEADER: u16 = 0x1234;

/// Byte offsets (note "Request" and "Response record").
pub mod layout {
    pub const REQ_HEADER: usize = 0;
    pub const REQ_COMMAND: usize = 2;
    pub const REQ_SAMPLE_COUNT: usize = 4;
    pub const REC_RDT_SEQUENCE: usize = 0;
    pub const REC_FT_SEQUENCE: usize = 4;
    pub const REC_STATUS: usize = 8;
    /// Fx, Fy, Fz, Tx, Ty, Tz, i32 each.
    pub const REC_COUNTS: usize = 12;
    const _: () = {
        assert!(REQ_SAMPLE_COUNT + 4 == super::REQUEST_SIZE);
        assert!(REC_COUNTS + 6 * 4 == super::RECORD_SIZE);
    };
}

/// Why a datagram or a setting was refused. Carries no heap data.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum NetFtError {
    #[error("RDT datagram of {got} bytes, expected {expected}")]
    WrongLength { expected: usize, got: usize },
    #[error("RDT request header {got:#06x}, expected 0x1234")]
    Header { got: u16 },
    #[error("RDT command {got:#06x} unknown")]
    Command { got: u16 },
    #[error("RDT record {got} is not newer than {last} (duplicate or reordered)")]
    Stale { last: u32, got: u32 },
    #[error("RDT record while not streaming")]
    NotStreaming,
    #[error("Net F/T setting {field} must be finite and positive")]
    Setting { field: &'static str },
}

/// RDT commands (note: "Commands: ...").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RdtCommand {
    Stop,
    StartRealTime,
    StartBuffered,
    StartMultiUnit,
    ResetThresholdLatch,
    /// The box subtracts its own bias from then on. softcut tares in software instead
    /// ([`Tare`]); do not combine the two.
    SetSoftwareBias,
}

impl RdtCommand {
    pub fn code(self) -> u16 {
        match self {
            Self::Stop => 0x0000,
            Self::StartRealTime => 0x0002,
            Self::StartBuffered => 0x0003,
            Self::StartMultiUnit => 0x0004,
            Self::ResetThresholdLatch => 0x0041,
            Self::SetSoftwareBias => 0x0042,
        }
    }
    pub fn from_code(c: u16) -> Option<Self> {
        Some(match c {
            0x0000 => Self::Stop,
            0x0002 => Self::StartRealTime,
            0x0003 => Self::StartBuffered,
            0x0004 => Self::StartMultiUnit,
            0x0041 => Self::ResetThresholdLatch,
            0x0042 => Self::SetSoftwareBias,
            _ => return None,
        })
    }
}

/// A request: header 0x1234, command, sample count (0 = stream until stopped).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Request {
    pub command: RdtCommand,
    pub sample_count: u32,
}

impl Request {
    pub fn start(sample_count: u32) -> Self {
        Self {
            command: RdtCommand::StartRealTime,
            sample_count,
        }
    }
    pub fn stop() -> Self {
        Self {
            command: RdtCommand::Stop,
            sample_count: 0,
        }
    }
    pub fn bias() -> Self {
        Self {
            command: RdtCommand::SetSoftwareBias,
            sample_count: 0,
        }
    }

    pub fn encode(&self) -> [u8; REQUEST_SIZE] {
        let mut b = [0; REQUEST_SIZE];
        put_be_u16(&mut b, layout::REQ_HEADER, REQUEST_HEADER);
        put_be_u16(&mut b, layout::REQ_COMMAND, self.command.code());
        put_be_u32(&mut b, layout::REQ_SAMPLE_COUNT, self.sample_count);
        b
    }

    /// Decodes (the sensor side: [`SensorModel`], fuzzing).
    pub fn decode(bytes: &[u8]) -> Result<Self, NetFtError> {
        let b: &[u8; REQUEST_SIZE] = bytes.try_into().map_err(|_| NetFtError::WrongLength {
            expected: REQUEST_SIZE,
            got: bytes.len(),
        })?;
        let h = be_u16(b, layout::REQ_HEADER);
        if h != REQUEST_HEADER {
            return Err(NetFtError::Header { got: h });
        }
        let c = be_u16(b, layout::REQ_COMMAND);
        Ok(Self {
            command: RdtCommand::from_code(c).ok_or(NetFtError::Command { got: c })?,
            sample_count: be_u32(b, layout::REQ_SAMPLE_COUNT),
        })
    }
}

/// The record's status word. The note says only "0 = OK" and "a non-zero status is a sensor
/// fault (saturation, etc.)"; it does not map the bits, so none are named here: the raw word
/// and the numbers of its set bits are reported, and any non-zero word is a fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Status(pub u32);

impl Status {
    pub fn is_ok(self) -> bool {
        self.0 == 0
    }
    /// Numbers (0 = least significant) of the set bits.
    pub fn set_bits(self) -> impl Iterator<Item = u32> {
        (0..32).filter(move |i| self.0 & (1 << i) != 0)
    }
}

/// One RDT record (note: "Response record, 36 bytes").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Record {
    /// Sequence number of the RDT packet, from 1, u32, wraps. Gaps = lost records.
    pub rdt_sequence: u32,
    /// The sensor's internal sample number (skips when RDT sends slower than the sensor samples:
    /// not a loss).
    pub ft_sequence: u32,
    pub status: Status,
    /// Fx, Fy, Fz, Tx, Ty, Tz in counts.
    pub counts: [i32; 6],
}

impl Record {
    /// Decodes. Every 36-byte sequence is a record (all fields are integers); any other length
    /// is an error.
    pub fn decode(bytes: &[u8]) -> Result<Self, NetFtError> {
        let b: &[u8; RECORD_SIZE] = bytes.try_into().map_err(|_| NetFtError::WrongLength {
            expected: RECORD_SIZE,
            got: bytes.len(),
        })?;
        let mut counts = [0; 6];
        for (i, c) in counts.iter_mut().enumerate() {
            *c = be_u32(b, layout::REC_COUNTS + 4 * i) as i32;
        }
        Ok(Self {
            rdt_sequence: be_u32(b, layout::REC_RDT_SEQUENCE),
            ft_sequence: be_u32(b, layout::REC_FT_SEQUENCE),
            status: Status(be_u32(b, layout::REC_STATUS)),
            counts,
        })
    }

    pub fn encode(&self) -> [u8; RECORD_SIZE] {
        let mut b = [0; RECORD_SIZE];
        put_be_u32(&mut b, layout::REC_RDT_SEQUENCE, self.rdt_sequence);
        put_be_u32(&mut b, layout::REC_FT_SEQUENCE, self.ft_sequence);
        put_be_u32(&mut b, layout::REC_STATUS, self.status.0);
        for (i, c) in self.counts.iter().enumerate() {
            put_be_u32(&mut b, layout::REC_COUNTS + 4 * i, *c as u32);
        }
        b
    }
}

/// Counts per newton and per newton-metre (note: "Force = counts / counts_per_force, torque =
/// counts / counts_per_torque"; the box's cfgcpf / cfgcpt are per its configured units, which
/// may be lbf and lbf-in: convert them to N and N m before they get here).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calibration {
    pub counts_per_force: f64,
    pub counts_per_torque: f64,
}

impl Calibration {
    pub fn new(counts_per_force: f64, counts_per_torque: f64) -> Result<Self, NetFtError> {
        for (field, v) in [
            ("counts_per_force", counts_per_force),
            ("counts_per_torque", counts_per_torque),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(NetFtError::Setting { field });
            }
        }
        Ok(Self {
            counts_per_force,
            counts_per_torque,
        })
    }

    /// Counts -> (N, N m), in the sensor frame S.
    pub fn to_si(&self, counts: &[i32; 6]) -> Vector6<f64> {
        let f = self.counts_per_force;
        let t = self.counts_per_torque;
        Vector6::new(
            f64::from(counts[0]) / f,
            f64::from(counts[1]) / f,
            f64::from(counts[2]) / f,
            f64::from(counts[3]) / t,
            f64::from(counts[4]) / t,
            f64::from(counts[5]) / t,
        )
    }

    /// (N, N m) -> counts, rounded, saturated to i32 (NaN gives 0). For [`SensorModel`].
    pub fn to_counts(&self, w: &Vector6<f64>) -> [i32; 6] {
        let mut c = [0; 6];
        for (i, ci) in c.iter_mut().enumerate() {
            let per = if i < 3 {
                self.counts_per_force
            } else {
                self.counts_per_torque
            };
            // `as` saturates and maps NaN to 0.
            *ci = (w[i] * per).round() as i32;
        }
        c
    }
}

#[cfg(test)]
mod tests;
