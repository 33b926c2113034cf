//! The cutting controller (paper Sections III-V): force, vision geometry, pulling, passages,
//! supervisor, and their combination into the cutter's velocity command (Fig. 3).
//!
//! Pure and deterministic: measurements in, commands out; no I/O, no clocks.
#![allow(non_snake_case)]

pub mod force;
pub mod pulling;
pub mod vision;
