//! `softcut report RUN.mcap [--out DIR]`: the paper's figures of a recorded run.

use std::path::PathBuf;

use super::exit;

#[derive(Debug, clap::Args)]
#[command(after_help = super::help::after_help(super::help::REPORT_EXAMPLES))]
pub struct ReportArgs {
    /// A recording written by `softcut dry-run` or `softcut run`.
    pub run: PathBuf,
    /// Output directory [default: a `report` directory beside the recording].
    #[arg(long)]
    pub out: Option<PathBuf>,
}

pub fn run(args: &ReportArgs) -> u8 {
    let out = args.out.clone().unwrap_or_else(|| {
        args.run
            .parent()
            .map(|p| p.join("report"))
            .unwrap_or_else(|| PathBuf::from("report"))
    });
    match crate::report::write(&args.run, &out) {
        Ok(files) => {
            for f in [&files.fig5, &files.fig6, &files.fig7, &files.index] {
                println!("{}", f.display());
            }
            exit::OK
        }
        Err(e) => {
            eprintln!("error: {e}");
            exit::USAGE
        }
    }
}
