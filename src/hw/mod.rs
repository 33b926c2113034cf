//! The real cell's protocol cores (issue 11): KUKA FRI for the two LWR 4 arms and the ATI Net F/T
//! RDT stream, written "sans-IO" (`../shared/notes/architecture-sketch.md`, "The real cell").
//!
//! Nothing in here touches a socket or a clock. Each protocol is a pair of
//! * a byte-exact codec (typed structs with SI units, decoders that return typed errors on any
//!   byte sequence and never panic or allocate), and
//! * a state machine fed with received bytes and the local time (`now_s`, any monotonic clock in
//!   seconds) that returns the bytes to send and [`fri::Event`]s / [`netft::Event`]s.
//!
//! The UDP loop around them is a few lines (see `tests/fri_udp.rs`, `tests/netft_udp.rs`) and is
//! the same for the real cell and for `softcut sim-cell`, whose peers are the sans-IO models
//! [`fri::KrcModel`] and [`netft::SensorModel`].
//!
//! Sources: `../shared/notes/fri-lwr4.md` (FRI, from friComm.h r1.17) and
//! `../shared/notes/netft-rdt.md` (RDT). Doc comments cite the note section they implement; where
//! a note is silent the choice made here is stated as such.

pub mod camera;
pub mod fri;
pub mod netft;
pub mod real_cell;
pub mod realtime;

pub use real_cell::{
    CellSockets, ConnectError, FriLink, NotReadyWhy, RealCell, RealCellConfig, RealCellStats,
    Timing,
};

/// Little-/big-endian field access on fixed-size buffers. Every offset used with these is a
/// compile-time constant checked against the buffer size (see the `const` asserts in the layout
/// modules), so indexing cannot fail.
pub(crate) mod wire {
    #[inline]
    pub fn le_u16<const N: usize>(b: &[u8; N], off: usize) -> u16 {
        u16::from_le_bytes([b[off], b[off + 1]])
    }
    #[inline]
    pub fn le_u32<const N: usize>(b: &[u8; N], off: usize) -> u32 {
        u32::from_le_bytes([b[off], b[off + 1], b[off + 2], b[off + 3]])
    }
    #[inline]
    pub fn le_i32<const N: usize>(b: &[u8; N], off: usize) -> i32 {
        le_u32(b, off) as i32
    }
    #[inline]
    pub fn le_f32<const N: usize>(b: &[u8; N], off: usize) -> f32 {
        f32::from_bits(le_u32(b, off))
    }
    #[inline]
    pub fn put_le_u16<const N: usize>(b: &mut [u8; N], off: usize, v: u16) {
        b[off..off + 2].copy_from_slice(&v.to_le_bytes());
    }
    #[inline]
    pub fn put_le_u32<const N: usize>(b: &mut [u8; N], off: usize, v: u32) {
        b[off..off + 4].copy_from_slice(&v.to_le_bytes());
    }
    #[inline]
    pub fn be_u16<const N: usize>(b: &[u8; N], off: usize) -> u16 {
        u16::from_be_bytes([b[off], b[off + 1]])
    }
    #[inline]
    pub fn be_u32<const N: usize>(b: &[u8; N], off: usize) -> u32 {
        u32::from_be_bytes([b[off], b[off + 1], b[off + 2], b[off + 3]])
    }
    #[inline]
    pub fn put_be_u16<const N: usize>(b: &mut [u8; N], off: usize, v: u16) {
        b[off..off + 2].copy_from_slice(&v.to_be_bytes());
    }
    #[inline]
    pub fn put_be_u32<const N: usize>(b: &mut [u8; N], off: usize, v: u32) {
        b[off..off + 4].copy_from_slice(&v.to_be_bytes());
    }
}
