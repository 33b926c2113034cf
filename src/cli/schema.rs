//! `softcut schema [--kind K]`: the draft-07 JSON Schema of plan or calibration files.
use crate::plan::{self, SchemaKind};

#[derive(Debug, clap::Args)]
#[command(after_help = super::help::after_help(super::help::SCHEMA_EXAMPLES))]
pub struct SchemaArgs {
    /// Which file kind: plan (default), robot, cell, camera, force-sensor, connection.
    #[arg(long, default_value = "plan", value_parser = ["plan", "robot", "cell", "camera", "force-sensor", "connection"])]
    pub kind: String,
}

pub fn run(args: &SchemaArgs) -> u8 {
    let Some(kind) = SchemaKind::from_name(&args.kind) else {
        eprintln!("softcut schema: unknown kind `{}`", args.kind);
        return super::exit::USAGE;
    };
    match serde_json::to_string_pretty(&plan::schema_json(kind)) {
        Ok(text) => {
            println!("{text}");
            super::exit::OK
        }
        Err(e) => {
            eprintln!("softcut schema: {e}");
            super::exit::USAGE
        }
    }
}
