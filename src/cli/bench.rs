//! `softcut bench`: this machine against the control cycle.

use std::path::PathBuf;

use super::{exit, Format};

#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// The plan whose trajectory the tick is measured on.
    #[arg(long, default_value = "tasks/foam-block.yaml")]
    pub plan: PathBuf,
    #[arg(long, value_enum, default_value_t = Format::Text)]
    pub format: Format,
}

pub fn run(_args: &BenchArgs) -> u8 {
    eprintln!("softcut bench: not built yet");
    exit::USAGE
}
