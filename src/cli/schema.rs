//! `softcut schema`.

#[derive(Debug, clap::Args)]
pub struct SchemaArgs {}

pub fn run(_args: &SchemaArgs) -> u8 {
    eprintln!("softcut schema: not built yet");
    super::exit::USAGE
}
