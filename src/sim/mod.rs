//! (module under construction: see ARCHITECTURE.md)

pub mod camera;
