//! `softcut validate`.
use std::path::PathBuf;

use super::Format;

#[derive(Debug, clap::Args)]
pub struct ValidateArgs {
    /// Cut-plan files (tasks/*.yaml).
    #[arg(required = true)]
    pub plans: Vec<PathBuf>,
    #[arg(long, value_enum, default_value_t = Format::Text)]
    pub format: Format,
}

pub fn run(_args: &ValidateArgs) -> u8 {
    eprintln!("softcut validate: not built yet");
    super::exit::USAGE
}
