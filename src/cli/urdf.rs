//! `softcut urdf PLAN`: the cell's two arms as a URDF on stdout, for Foxglove's 3D panel.

use std::path::PathBuf;

#[derive(Debug, clap::Args)]
#[command(after_help = super::help::after_help(super::help::URDF_EXAMPLES))]
pub struct UrdfArgs {
    /// Cut-plan file: the URDF is made from the calibrations it references (robots' MDH tables
    /// and limits, the cell layout, the blade's point, the camera's mounting).
    pub plan: PathBuf,
}

pub fn run(args: &UrdfArgs) -> u8 {
    let plan = match super::load_plan(&args.plan) {
        Ok(p) => p,
        Err(code) => return code,
    };
    super::help::write_stdout(crate::urdf::cell_urdf(&plan.calibration).as_bytes())
}
