//! The control loop shared by the dry run and the real run (Fig. 3):
//! cell -> vision pipeline -> controller -> independent supervisor check -> cell, feeding the recorder.
//!
//! The loop is the only place where the pure controller meets the edges (cell, OpenCV, MCAP). It
//! never waits on disk: records go through the recorder's bounded queue.
#![allow(non_snake_case)]

pub mod faults;
pub mod summary;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

pub use faults::{FaultKind, FaultSpec};
pub use summary::{Controllers, PassageSummary, PlanRef, Summary};

use crate::cli::exit;

/// How a dry run is to be carried out.
#[derive(Debug, Clone)]
pub struct RunOptions {
    pub seed: u64,
    pub force: bool,
    pub vision: bool,
    pub pull: bool,
    pub faults: Vec<FaultSpec>,
    pub out_dir: PathBuf,
    pub command_line: Vec<String>,
}

/// Progress of a run, for the terminal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    pub passage: usize,
    pub max_passages: usize,
    pub cut_fraction: f64,
    pub sim_time_s: f64,
    pub realtime_factor: f64,
}

/// Why a run could not be carried out.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("the plan cannot be run: {0}")]
    Infeasible(String),
    #[error("recording: {0}")]
    Record(String),
    #[error("simulator: {0}")]
    Sim(String),
}

impl RunError {
    pub fn exit_code(&self) -> u8 {
        match self {
            RunError::Infeasible(_) => exit::INVALID,
            RunError::Record(_) | RunError::Sim(_) => exit::USAGE,
        }
    }
}

/// Placeholder until the loop lands; see `dry_run` in the loop module.
pub fn dry_run(
    _plan: &crate::plan::model::Plan,
    _plan_path: &Path,
    _opts: &RunOptions,
    stop: &AtomicBool,
    _progress: &mut dyn FnMut(&Progress),
) -> Result<Summary, RunError> {
    let _ = stop.load(Ordering::SeqCst);
    let _ = Instant::now();
    Err(RunError::Sim("the dry-run loop is not built yet".into()))
}
