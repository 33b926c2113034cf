//! The command line: clap definitions, dispatch and exit codes (see ../shared/notes/cli-contract.md).
//! The only code that knows the terminal.

use std::process::ExitCode;

use clap::{Parser, Subcommand, ValueEnum};

pub mod schema;
pub mod validate;

/// Exit codes of the command-line contract.
pub mod exit {
    pub const OK: u8 = 0;
    pub const INVALID: u8 = 1;
    pub const USAGE: u8 = 2;
    pub const STOPPED: u8 = 3;
    pub const NOT_SEPARATED: u8 = 4;
}

/// Output format of results on stdout.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Default)]
pub enum Format {
    #[default]
    Text,
    Json,
}

#[derive(Debug, Parser)]
#[command(
    name = "softcut",
    version,
    about = "Force/vision robotic cutting of soft materials, from reviewed cut plans"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Check cut-plan files and the calibrations they reference.
    Validate(ValidateArgs),
    /// Print the JSON Schema (draft-07) of cut-plan files.
    Schema(SchemaArgs),
}

pub use schema::SchemaArgs;
pub use validate::ValidateArgs;

/// Parse the arguments, run the command, map the outcome to the contract's exit code.
pub fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            let code = if e.use_stderr() {
                exit::USAGE
            } else {
                exit::OK
            };
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    let code = match &cli.command {
        Command::Validate(args) => validate::run(args),
        Command::Schema(args) => schema::run(args),
    };
    ExitCode::from(code)
}
