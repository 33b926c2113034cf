//! softcut: the force/vision cutting controller of Long, Khalil & Martinet,
//! "Force/vision control for robotic cutting of soft materials" (IROS 2014).
//!
//! See ARCHITECTURE.md for the module map and the invariants between modules.

pub mod blade_foot;
pub mod build_info;
pub mod cell;
pub mod cli;
pub mod control;
pub mod cut_opening;
pub mod diff;
pub mod feasibility;
pub mod hw;
pub mod ik;
pub mod kinematics;
pub mod lock;
pub mod plan;
pub mod qp;
pub mod record;
pub mod report;
pub mod runner;
pub mod sim;
pub mod sim_cell;
pub mod testing;
pub mod tool_weight;
pub mod trajectory;
pub mod tune;
pub mod units;
pub mod urdf;
pub mod vision;
