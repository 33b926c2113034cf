//! Cut-plan and calibration files: the only code that knows YAML.
pub mod model;
