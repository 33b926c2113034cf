//! The file formats as written (version 1): what the JSON Schemas are generated from and what the
//! checked YAML tree is deserialized into. Quantities are SI numbers or strings with a unit; they
//! are converted to SI on deserialization. Nothing outside `plan` sees these types.
#![allow(non_snake_case)]

use std::borrow::Cow;

use schemars::{json_schema, JsonSchema, Schema, SchemaGenerator};
use serde::{Deserialize, Deserializer};

use crate::units::{self, Dimension};

macro_rules! quantity {
    ($(#[$doc:meta])* $name:ident, $dim:expr) => {
        $(#[$doc])*
        #[derive(Debug, Clone, Copy, PartialEq)]
        pub struct $name(pub f64);

        impl $name {
            pub const DIM: Dimension = $dim;
        }

        impl JsonSchema for $name {
            fn schema_name() -> Cow<'static, str> {
                Cow::Borrowed(stringify!($name))
            }
            fn json_schema(_: &mut SchemaGenerator) -> Schema {
                quantity_schema($dim)
            }
        }

        impl<'de> Deserialize<'de> for $name {
            fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                deserialize_quantity(d, $dim).map($name)
            }
        }
    };
}

/// Schema of a quantity: a number (SI) or a string with one of the dimension's units.
fn quantity_schema(d: Dimension) -> Schema {
    let description = units::help_for(d);
    json_schema!({
        "description": description,
        "x-unit": d.name(),
        "anyOf": [
            { "type": "number" },
            { "type": "string", "pattern": d.pattern() }
        ]
    })
}

fn deserialize_quantity<'de, D: Deserializer<'de>>(d: D, dim: Dimension) -> Result<f64, D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum NumOrStr {
        Num(f64),
        Str(String),
    }
    let v = match NumOrStr::deserialize(d)? {
        NumOrStr::Num(x) if x.is_finite() => Ok(x),
        NumOrStr::Num(_) => Err(units::UnitError::NotFinite),
        NumOrStr::Str(s) => units::parse(&s, dim),
    };
    v.map_err(serde::de::Error::custom)
}

quantity!(
    /// A length (m, mm, cm).
    Length, Dimension::Length);
quantity!(
    /// An angle (rad, deg).
    Angle, Dimension::Angle);
quantity!(
    /// A speed (m/s, mm/s).
    Speed, Dimension::Speed);
quantity!(
    /// A force (N).
    Force, Dimension::Force);
quantity!(
    /// A torque (N m).
    Torque, Dimension::Torque);
quantity!(
    /// A linear stiffness (N/m, N/mm).
    Stiffness, Dimension::Stiffness);
quantity!(
    /// An angular stiffness (N m/rad).
    AngularStiffness, Dimension::AngularStiffness);
quantity!(
    /// A frequency (Hz).
    Frequency, Dimension::Frequency);
quantity!(
    /// A duration (s, ms).
    Time, Dimension::Time);
quantity!(
    /// A fracture toughness (N/m = J/m^2).
    Toughness, Dimension::Toughness);
quantity!(
    /// A pressure / shear stress (Pa, kPa).
    Pressure, Dimension::Pressure);
quantity!(
    /// Force per engaged edge length per indentation (N/m^2).
    StiffnessPerLength, Dimension::StiffnessPerLength);
quantity!(
    /// Slicing speed per newton ((m/s)/N).
    SpeedPerForce, Dimension::SpeedPerForce);
quantity!(
    /// A rate / gain (1/s).
    Rate, Dimension::Rate);
quantity!(
    /// A joint speed (rad/s, deg/s).
    AngularSpeed, Dimension::AngularSpeed);
quantity!(
    /// A joint acceleration (rad/s^2, deg/s^2).
    AngularAcceleration, Dimension::AngularAcceleration);

/// The file format version: always 1.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct Version(pub u32);

impl JsonSchema for Version {
    fn schema_name() -> Cow<'static, str> {
        Cow::Borrowed("Version")
    }
    fn json_schema(_: &mut SchemaGenerator) -> Schema {
        json_schema!({ "description": "File format version (this is version 1).", "type": "integer", "enum": [1] })
    }
}

/// A rigid pose: translation then rotation R = Rz(yaw) Ry(pitch) Rx(roll).
#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Pose {
    /// Position [x, y, z] of the child frame's origin in the parent frame.
    pub translation: [Length; 3],
    /// Roll, pitch, yaw [rx, ry, rz]: R = Rz(yaw) Ry(pitch) Rx(roll).
    #[serde(default = "zero_rpy")]
    pub rpy: [Angle; 3],
}

fn zero_rpy() -> [Angle; 3] {
    [Angle(0.0); 3]
}

/// A 3-vector of lengths [x, y, z].
pub type Length3 = [Length; 3];

// ----------------------------------------------------------------------------------------------
// Cut plan

/// A softcut cut plan (version 1). Object frame O: origin at a bottom corner of the block, x along
/// its length, y across, z up; the top surface is z = height.
#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
#[schemars(title = "softcut cut plan")]
pub struct PlanFile {
    pub version: Version,
    /// Free text shown in reports.
    #[serde(default)]
    pub description: Option<String>,
    pub object: ObjectFile,
    pub curve: CurveFile,
    pub passages: PassagesFile,
    /// Cutting angle theta about y_T, fixed for the whole cut (eq. 11).
    pub cutting_angle: Angle,
    pub force: ForceFile,
    pub vision: VisionFile,
    pub tracking: TrackingFile,
    pub pull: PullFile,
    pub limits: LimitsFile,
    pub calibration: CalibrationRefs,
}

/// The block to cut.
#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ObjectFile {
    /// Block size [length x, width y, height z].
    pub size: Length3,
    /// Pose of the object frame O in the world W (X_WO).
    pub pose: Pose,
    pub markers: MarkersFile,
    pub material: MaterialFile,
}

/// Marker dots glued beside the cut line.
#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct MarkersFile {
    /// Signed lateral distance of the dot row from the curve along its left normal (+y at zero slope).
    pub offset: Length,
    /// Spacing of the dots along the curve.
    pub spacing: Length,
    /// Dot diameter.
    pub diameter: Length,
}

/// The simulated material: used only by `softcut dry-run`.
#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct MaterialFile {
    /// Fracture toughness R (eq. 4).
    pub toughness: Toughness,
    /// Stretches along x of O with another toughness.
    #[serde(default)]
    pub regions: Vec<RegionFile>,
    /// Pre-rupture stiffness per engaged edge length (F = k w delta).
    pub stiffness: StiffnessPerLength,
    /// Shear stress tau_f on the blade faces (eq. 6).
    pub friction_shear: Pressure,
    /// Contact length L of each blade face without pulling (eq. 6).
    pub contact_length: Length,
    /// Thickness of the blade behind its edge: the faces of the cut rub on the blade where the
    /// pull opens the cut by less than this (the friction of eq. 6 follows from that contact)
    /// [default: 0.5 mm].
    #[serde(default)]
    pub blade_thickness: Option<Length>,
    /// No longer used, and ignored with a warning: the friction inside the cut now follows from
    /// the opening that the pull and the stiffness give against blade_thickness.
    #[serde(default)]
    pub pull_contact_reduction: Option<f64>,
    /// Indentation beyond which the whole block deforms.
    pub deformation_tolerance: Length,
    /// Lateral displacement of the cut line at full pull.
    pub pull_deformation: Length,
    /// The pull force at which pull_deformation is stated: a property
    /// of the material, so that a plan pulling harder or softer opens the cut and shifts the block
    /// more or less [default: the plan's own pull, |pull.force|, with which a change of the pull
    /// changes nothing in the simulated material].
    #[serde(default)]
    pub pull_reference: Option<Force>,
    /// Where the real block sits relative to the plan's pose (object frame).
    pub placement_error: PlacementErrorFile,
}

#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RegionFile {
    /// Start of the region along x of O.
    pub from: Length,
    /// End of the region along x of O.
    pub to: Length,
    pub toughness: Toughness,
}

#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PlacementErrorFile {
    pub dx: Length,
    pub dy: Length,
    pub yaw: Angle,
}

/// Order in which the polynomial coefficients are written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum CoefficientOrder {
    /// [a0, a1, ..., an]: the k-th coefficient multiplies x^k.
    Ascending,
    /// [an, ..., a1, a0]: highest power first (numpy.polyfit order).
    Descending,
}

/// The cutting curve C: y = a0 + a1 x + ... + an x^n in O (metres), x from start b to end a (eqs. 9-10).
#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct CurveFile {
    /// Which order `coefficients` is written in: ascending (a0 first) or descending (an first).
    pub order: CoefficientOrder,
    /// Polynomial coefficients, x and y in metres (so a_k has unit m^(1-k)); degree 1 to 7.
    pub coefficients: Vec<f64>,
    /// Extremity b: x of O where the cut starts.
    pub start: Length,
    /// Extremity a: x of O where the cut ends.
    pub end: Length,
}

/// Trajectory interpolation r(t) (eq. 9).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum InterpolationKind {
    /// Constant feed with a short ramp at both ends.
    ConstantFeed,
    /// Quintic 10t^3 - 15t^4 + 6t^5.
    Quintic,
}

#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct InterpolationFile {
    pub kind: InterpolationKind,
    /// Acceleration ramp at both ends (constant_feed only).
    #[serde(default)]
    pub ramp: Option<Time>,
}

/// The passages (Section V).
#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PassagesFile {
    /// Constant tangential speed along the curve.
    pub feed: Speed,
    pub interpolation: InterpolationFile,
    /// Depth below the top surface of each passage (positive down, non-decreasing); the last repeats.
    pub depths: Vec<Length>,
    /// Hard cap on the number of passages.
    pub max_passages: u32,
    /// Height above the top surface for the approach and return moves.
    pub approach_height: Length,
    /// Speed of approach, descent, retract and return.
    pub travel_speed: Speed,
}

/// Force controller (eq. 16): zdot_T = min(0, k_z f_x).
#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ForceFile {
    /// k_z > 0, slicing speed per newton of resistive force.
    pub k_z: SpeedPerForce,
    /// First-order low-pass cutoff on the measured wrench.
    pub filter_cutoff: Frequency,
    /// Upper bound on the slicing speed.
    pub max_slice_speed: Speed,
}

/// Vision controller (eqs. 17-19).
#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct VisionFile {
    /// Gain on the lateral correction dp_y.
    pub k_p: Rate,
    /// Gain on the orientation correction dR.
    pub k_r: Rate,
    /// Distances ahead of the tool point along the curve where markers are used.
    pub lookahead: Vec<Length>,
    /// Minimum number of points for the line fit (>= 3).
    pub min_points: u32,
    /// Camera frame rate.
    pub camera_rate: Frequency,
    /// Oldest usable correction.
    pub max_age: Time,
}

/// Cartesian tracking V* = V_ff + K (X* - X) (Fig. 3).
#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TrackingFile {
    pub k_position: Rate,
    pub k_orientation: Rate,
}

/// The pulling robot (eqs. 7-8).
#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PullFile {
    /// Pulling force f_p [x, y, z] in O.
    pub force: [Force; 3],
    /// Pulling torque [x, y, z] in O.
    #[serde(default = "zero_torque")]
    pub torque: [Torque; 3],
    /// Diagonal Cartesian stiffness k_p.
    pub stiffness: PullStiffnessFile,
    /// Damping ratio of the Cartesian impedance.
    pub damping_ratio: f64,
    /// Pose of the hooks G in O at the grasp (X_OG).
    pub grasp: Pose,
}

fn zero_torque() -> [Torque; 3] {
    [Torque(0.0); 3]
}

#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PullStiffnessFile {
    pub linear: [Stiffness; 3],
    pub angular: [AngularStiffness; 3],
}

/// Safety limits.
#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct LimitsFile {
    /// Largest allowed measured force at the tool.
    pub max_force: Force,
    /// Margin kept from each joint's position limit.
    pub joint_margin: Angle,
    /// Fraction (0, 1] of the data-sheet joint speed the QP may use.
    pub velocity_scale: f64,
    /// Box in O the tool point must stay inside.
    pub workspace: WorkspaceFile,
    /// Oldest usable joint / wrench measurement.
    pub max_sensor_age: Time,
}

#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct WorkspaceFile {
    pub min: Length3,
    pub max: Length3,
}

/// Calibration files, relative to the plan file.
#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct CalibrationRefs {
    pub cell: String,
    pub cutter: String,
    pub puller: String,
    pub camera: String,
    pub force_sensor: String,
}

// ----------------------------------------------------------------------------------------------
// Calibrations

/// One joint's Khalil-Kleinfinger MDH row: RotX(alpha) TransX(d) RotZ(theta + q) TransZ(r).
#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct MdhFile {
    pub alpha: Angle,
    pub d: Length,
    #[serde(default)]
    pub theta: Option<Angle>,
    pub r: Length,
}

/// A serial robot: MDH table and joint limits.
#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
#[schemars(title = "softcut robot model")]
pub struct RobotFile {
    pub version: Version,
    pub name: String,
    /// Mounting base to frame 0 (X_B0).
    pub base_offset: Pose,
    pub joints: Vec<MdhFile>,
    /// Last joint frame to flange (X_NF).
    pub flange_offset: Pose,
    pub q_min: Vec<Angle>,
    pub q_max: Vec<Angle>,
    pub qd_max: Vec<AngularSpeed>,
    pub qdd_max: Vec<AngularAcceleration>,
    pub q_preferred: Vec<Angle>,
}

/// Network addresses of the real cell ("host:port").
#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct NetworkFile {
    pub cutter_fri: String,
    pub puller_fri: String,
    pub netft: String,
}

/// The cell: arm bases in the world, tools, timing, addresses.
#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
#[schemars(title = "softcut cell calibration")]
pub struct CellFile {
    pub version: Version,
    /// X_WB1: cutter base in the world.
    pub cutter_base: Pose,
    /// X_WB2: puller base in the world.
    pub puller_base: Pose,
    /// X_FT: blade cutting point in the cutter's flange.
    pub cutter_tool: Pose,
    /// X_FG: hooks in the puller's flange.
    pub puller_tool: Pose,
    /// FRI cycle of both arms.
    pub control_period: Time,
    /// First-order lag of the KRC's joint position controller (the simulator's arm model).
    pub joint_lag: Time,
    pub network: NetworkFile,
    /// The support the block stands on (default: flat, no slot).
    #[serde(default)]
    pub support: SupportFile,
}

/// The support (table) the block stands on, its top at z = 0 of O.
#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SupportFile {
    /// Depth of the slot in the support under the cut, into which the blade tip may go
    /// (0 = a flat support: the tip never goes below z = 0 of O).
    pub slot_depth: Length,
}

impl Default for SupportFile {
    fn default() -> Self {
        SupportFile {
            slot_depth: Length(0.0),
        }
    }
}

#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ImageSizeFile {
    pub width: u32,
    pub height: u32,
}

/// Pinhole intrinsics in pixels.
#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct IntrinsicsFile {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

/// The eye-in-hand camera.
#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
#[schemars(title = "softcut camera calibration")]
pub struct CameraFile {
    pub version: Version,
    pub image: ImageSizeFile,
    pub intrinsics: IntrinsicsFile,
    /// OpenCV order k1, k2, p1, p2, k3.
    pub distortion: [f64; 5],
    /// X_FC: camera frame (z forward, x right, y down) in the cutter's flange.
    pub hand_eye: Pose,
    /// Where `softcut run` reads frames from (default: device 0).
    #[serde(default)]
    pub source: CameraSourceFile,
    /// Exposure to frame available in memory (default 30 ms): the observation's time stamp is
    /// the frame's arrival minus this.
    #[serde(default = "default_camera_latency")]
    pub latency: Time,
}

fn default_camera_latency() -> Time {
    Time(0.03)
}

/// The camera's frame source as written: a device index, or a text that is a video file path
/// (relative to the calibration file), a URL or the simulated cell's stream.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(untagged)]
pub enum CameraSourceFile {
    /// A device index (OpenCV `VideoCapture(index)`).
    Device(i64),
    /// A video file, an image sequence, a URL or `softcut-sim://HOST:PORT`.
    Text(String),
}

impl Default for CameraSourceFile {
    fn default() -> Self {
        CameraSourceFile::Device(0)
    }
}

impl JsonSchema for CameraSourceFile {
    fn schema_name() -> Cow<'static, str> {
        Cow::Borrowed("CameraSource")
    }
    fn json_schema(_: &mut SchemaGenerator) -> Schema {
        json_schema!({
            "description": "Where `softcut run` reads frames from: a device index (0), a video file or image sequence (`frame_%04d.png`) relative to this file, a URL (rtsp://, rtsps://, http://, https://), or softcut-sim://HOST:PORT (the simulated cell's camera stream). Default: 0.",
            "anyOf": [
                { "type": "integer" },
                { "type": "string" }
            ]
        })
    }
}

#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct BiasFile {
    pub force: [Force; 3],
    pub torque: [Torque; 3],
}

/// Measuring range of a force/torque transducer (each axis, +-).
#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RangeFile {
    /// Force range of each axis.
    pub force: Force,
    /// Torque range of each axis.
    pub torque: Torque,
}

impl Default for RangeFile {
    /// ATI Gamma SI-65-5: +-65 N (Fx, Fy, Fz), +-5 N m (Tx, Ty, Tz).
    fn default() -> Self {
        RangeFile {
            force: Force(65.0),
            torque: Torque(5.0),
        }
    }
}

/// The force/torque sensor on the cutter.
#[derive(Debug, Clone, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
#[schemars(title = "softcut force sensor calibration")]
pub struct ForceSensorFile {
    pub version: Version,
    /// X_FS: sensor frame in the cutter's flange.
    pub mounting: Pose,
    /// Raw counts per newton.
    pub counts_per_force: f64,
    /// Raw counts per newton-metre.
    pub counts_per_torque: f64,
    pub bias: BiasFile,
    /// Measuring range of the transducer (default: ATI Gamma SI-65-5, 65 N and 5 N m).
    #[serde(default)]
    pub range: RangeFile,
    /// Measurement noise standard deviation (dry-run only).
    pub noise: Force,
    pub rate: Frequency,
    /// Mass of everything below the sensor (blade, holder, camera if mounted there), kg; its
    /// weight is compensated in the force path (default 0: no tool weight).
    #[serde(default)]
    pub tool_mass_kg: f64,
    /// Centre of mass of that tool in the sensor frame S, metres (default the origin of S).
    #[serde(default)]
    pub tool_com_m: [f64; 3],
}
