//! The physical bounds of every quantity in plan and calibration files, in ONE table.
//!
//! Each row: file kind, field path, unit, min, max (both inclusive, in that unit) and why (the
//! device or material the bound comes from). The same table
//! - checks every value of a file ([`check`]: located error, the bound and why in the help), and
//! - gives the published JSON Schema its `minimum` / `maximum` ([`annotate_schema`]: on the number
//!   branch of a quantity, in SI; a string with a unit is range-checked by `softcut validate`).
//!
//! Paths: `a.b` a field, `a[]` every element of a list, `a[3]` one element (that row overrides the
//! `[]` row there; the schema keeps the `[]` row, which must cover it). Cross-field rules (a
//! depth within the block, the bias within the sensor's range...) are in `plan::rules`.

use std::sync::OnceLock;

use serde_json::{json, Value as Json};

use super::yaml::{Node, Value};
use super::{SchemaKind, Sink};
use crate::units::{self, Dimension};

/// One row of the table.
#[derive(Debug, Clone)]
pub struct Bound {
    pub kind: SchemaKind,
    /// Field path: `passages.feed`, `object.size[]`, `q_max[1]`.
    pub path: String,
    /// Dimension of a quantity; `None` for a plain number.
    pub dim: Option<Dimension>,
    /// Unit `min` and `max` are written in, and values are shown in ("" for a plain number).
    pub unit: &'static str,
    pub min: f64,
    pub max: f64,
    /// Where the bound comes from.
    pub why: String,
}

impl Bound {
    /// SI value of one `unit`.
    pub fn factor(&self) -> f64 {
        self.dim
            .and_then(|d| units::factor(d, self.unit))
            .unwrap_or(1.0)
    }
    pub fn min_si(&self) -> f64 {
        self.min * self.factor()
    }
    pub fn max_si(&self) -> f64 {
        self.max * self.factor()
    }
    /// `v` (SI) in this row's unit, as shown in messages: `1e-9 mm/s`.
    pub fn show_si(&self, v: f64) -> String {
        self.show(v / self.factor())
    }
    /// `v` in this row's unit: `12 N`.
    pub fn show(&self, v: f64) -> String {
        if self.unit.is_empty() {
            num(v)
        } else {
            format!("{} {}", num(v), self.unit)
        }
    }
    /// `1 mm/s to 100 mm/s`.
    pub fn allowed(&self) -> String {
        format!("{} to {}", self.show(self.min), self.show(self.max))
    }
    /// True for a row about one element (`q_max[1]`), which overrides the `[]` row.
    fn is_specific(&self) -> bool {
        segments(&self.path)
            .iter()
            .any(|s| matches!(s, Segment::Index(_)))
    }
}

/// A number as messages show it: 6 significant digits, exponent notation outside 1e-3..1e6.
pub fn num(x: f64) -> String {
    if x == 0.0 || !x.is_finite() {
        return format!("{}", if x == 0.0 { 0.0 } else { x });
    }
    let rounded: f64 = format!("{x:.5e}").parse().unwrap_or(x);
    if (1e-3..1e6).contains(&rounded.abs()) {
        format!("{rounded}")
    } else {
        format!("{rounded:e}")
    }
}

/// KUKA LWR 4+ data sheet (../shared/notes/kuka-lwr4.md): joint range (+-deg) and speed (deg/s).
pub const LWR4_RANGE_DEG: [f64; 7] = [170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 170.0];
pub const LWR4_SPEED_DEG_S: [f64; 7] = [110.0, 110.0, 128.0, 128.0, 204.0, 184.0, 184.0];

/// Fraction of the sensor's range a bias may take (`plan::rules::bias_within_range`).
pub const BIAS_FRACTION_OF_RANGE: f64 = 0.25;

/// The table (built once).
pub fn table() -> &'static [Bound] {
    static TABLE: OnceLock<Vec<Bound>> = OnceLock::new();
    TABLE.get_or_init(build)
}

fn build() -> Vec<Bound> {
    use Dimension::*;
    use SchemaKind::{Camera, Cell, ForceSensor, Plan, Robot};
    let mut t: Vec<Bound> = Vec::new();
    let mut add = |kind: SchemaKind,
                   path: &str,
                   dim: Option<Dimension>,
                   unit: &'static str,
                   min: f64,
                   max: f64,
                   why: &str| {
        t.push(Bound {
            kind,
            path: path.to_string(),
            dim,
            unit,
            min,
            max,
            why: why.to_string(),
        })
    };
    const TURN: &str = "one turn either way";
    const CELL: &str = "inside the two-arm cell: each LWR 4+ reaches about 0.8 m from its shoulder";

    // ---- cut plan
    let p = Plan;
    add(
        p,
        "object.size[]",
        Some(Length),
        "mm",
        10.0,
        1000.0,
        "a block the two arms can reach around and the blade can cut into",
    );
    add(
        p,
        "object.pose.translation[]",
        Some(Length),
        "m",
        -2.0,
        2.0,
        CELL,
    );
    add(
        p,
        "object.pose.rpy[]",
        Some(Angle),
        "deg",
        -360.0,
        360.0,
        TURN,
    );
    add(
        p,
        "object.markers.offset",
        Some(Length),
        "mm",
        -100.0,
        100.0,
        "beside the cut line, inside the view of the camera ahead of the blade",
    );
    add(
        p,
        "object.markers.spacing",
        Some(Length),
        "mm",
        1.0,
        100.0,
        "several dots within the 10-40 mm look-ahead",
    );
    add(
        p,
        "object.markers.diameter",
        Some(Length),
        "mm",
        0.5,
        20.0,
        "a dot the camera resolves, smaller than the spacing",
    );
    add(
        p,
        "object.material.toughness",
        Some(Toughness),
        "N/m",
        1.0,
        1e5,
        "soft materials: foams about 100-1000 N/m, soft tissue up to about 1e4 N/m",
    );
    add(
        p,
        "object.material.regions[].from",
        Some(Length),
        "mm",
        0.0,
        1000.0,
        "along the block (at most 1 m)",
    );
    add(
        p,
        "object.material.regions[].to",
        Some(Length),
        "mm",
        0.0,
        1000.0,
        "along the block (at most 1 m)",
    );
    add(
        p,
        "object.material.regions[].toughness",
        Some(Toughness),
        "N/m",
        1.0,
        1e5,
        "soft materials: foams about 100-1000 N/m, soft tissue up to about 1e4 N/m",
    );
    add(
        p,
        "object.material.stiffness",
        Some(StiffnessPerLength),
        "kPa",
        0.1,
        1e6,
        "soft materials: foams tens of kPa, rubber a few MPa",
    );
    add(
        p,
        "object.material.friction_shear",
        Some(Pressure),
        "kPa",
        0.0,
        1000.0,
        "shear on the blade faces of a soft material",
    );
    add(
        p,
        "object.material.contact_length",
        Some(Length),
        "mm",
        0.0,
        100.0,
        "the blade's faces are a few cm long",
    );
    add(
        p,
        "object.material.blade_thickness",
        Some(Length),
        "mm",
        0.05,
        5.0,
        "from a razor blade (0.1 mm) to a slicing knife's spine (a few mm)",
    );
    add(
        p,
        "object.material.pull_reference",
        Some(Force),
        "N",
        0.1,
        200.0,
        "a pull the puller can apply and the sensor measure",
    );
    add(
        p,
        "object.material.deformation_tolerance",
        Some(Length),
        "mm",
        0.1,
        100.0,
        "an indentation within the block",
    );
    add(
        p,
        "object.material.pull_deformation",
        Some(Length),
        "mm",
        0.0,
        50.0,
        "a soft block's lateral give under a few newtons",
    );
    add(
        p,
        "object.material.placement_error.dx",
        Some(Length),
        "mm",
        -50.0,
        50.0,
        "a block placed by hand within a few cm; vision corrects mm",
    );
    add(
        p,
        "object.material.placement_error.dy",
        Some(Length),
        "mm",
        -50.0,
        50.0,
        "a block placed by hand within a few cm; vision corrects mm",
    );
    add(
        p,
        "object.material.placement_error.yaw",
        Some(Angle),
        "deg",
        -10.0,
        10.0,
        "a block placed by hand within a few degrees",
    );
    add(
        p,
        "curve.coefficients[]",
        None,
        "",
        -1e6,
        1e6,
        "a curve on a face of at most 1 m needs no larger coefficient (x, y in m)",
    );
    add(
        p,
        "curve.start",
        Some(Length),
        "mm",
        0.0,
        1000.0,
        "on the block (at most 1 m long)",
    );
    add(
        p,
        "curve.end",
        Some(Length),
        "mm",
        0.0,
        1000.0,
        "on the block (at most 1 m long)",
    );
    add(p, "passages.feed", Some(Speed), "mm/s", 1.0, 100.0, "what the LWR 4+ blade cuts foam at: slower stalls (a 1 m curve already takes 17 min at 1 mm/s), faster tears");
    add(
        p,
        "passages.interpolation.ramp",
        Some(Time),
        "s",
        0.0,
        5.0,
        "a ramp within a passage of seconds to minutes",
    );
    add(
        p,
        "passages.depths[]",
        Some(Length),
        "mm",
        0.1,
        1030.0,
        "below the top of a block of at most 1 m, into a slot of at most 30 mm",
    );
    add(
        p,
        "passages.max_passages",
        None,
        "",
        1.0,
        1000.0,
        "the paper's experiment used about 20 passages",
    );
    add(
        p,
        "passages.approach_height",
        Some(Length),
        "mm",
        5.0,
        300.0,
        "clear of the top surface, within the arm's reach above the block",
    );
    add(
        p,
        "passages.travel_speed",
        Some(Speed),
        "mm/s",
        1.0,
        250.0,
        "the LWR 4+ moves a hand-held blade at up to a few hundred mm/s near a block",
    );
    add(p, "cutting_angle", Some(Angle), "deg", 0.0, 60.0, "theta rotates the blade about y_T, the top of the edge leading; steeper, it leads the tip by more than 1.7 x the depth (the paper's plan uses 5 deg)");
    add(
        p,
        "force.k_z",
        Some(SpeedPerForce),
        "(mm/s)/N",
        0.01,
        100.0,
        "eq. 16: the slicing speed per newton of resistance (the paper's plan: 6 (mm/s)/N)",
    );
    add(
        p,
        "force.filter_cutoff",
        Some(Frequency),
        "Hz",
        0.1,
        500.0,
        "below the Nyquist frequency of the 1 kHz loop",
    );
    add(
        p,
        "force.max_slice_speed",
        Some(Speed),
        "mm/s",
        1.0,
        100.0,
        "what the LWR 4+ blade slices at",
    );
    add(
        p,
        "vision.k_p",
        Some(Rate),
        "1/s",
        0.01,
        50.0,
        "a correction slower than the 30 Hz camera",
    );
    add(
        p,
        "vision.k_r",
        Some(Rate),
        "1/s",
        0.01,
        50.0,
        "a correction slower than the 30 Hz camera",
    );
    add(
        p,
        "vision.lookahead[]",
        Some(Length),
        "mm",
        1.0,
        200.0,
        "ahead of the blade, inside the camera's view",
    );
    add(
        p,
        "vision.min_points",
        None,
        "",
        3.0,
        100.0,
        "the line fit of eq. 18 needs at least 3 points",
    );
    add(
        p,
        "vision.camera_rate",
        Some(Frequency),
        "Hz",
        1.0,
        1000.0,
        "what a camera delivers; faster than the 1 kHz loop is useless",
    );
    add(
        p,
        "vision.max_age",
        Some(Time),
        "ms",
        1.0,
        2000.0,
        "a correction at most 2 s old (at least one control period)",
    );
    add(
        p,
        "tracking.k_position",
        Some(Rate),
        "1/s",
        0.1,
        100.0,
        "a tracking gain well below the 1 kHz loop rate",
    );
    add(
        p,
        "tracking.k_orientation",
        Some(Rate),
        "1/s",
        0.1,
        100.0,
        "a tracking gain well below the 1 kHz loop rate",
    );
    add(
        p,
        "pull.force[]",
        Some(Force),
        "N",
        -30.0,
        30.0,
        "the paper pulls with a few newtons; more tears the block",
    );
    add(
        p,
        "pull.torque[]",
        Some(Torque),
        "Nm",
        -5.0,
        5.0,
        "usually zero; the hooks hold a few N m",
    );
    add(
        p,
        "pull.stiffness.linear[]",
        Some(Stiffness),
        "N/m",
        1.0,
        5000.0,
        "the LWR 4+'s Cartesian impedance: up to 5000 N/m",
    );
    add(
        p,
        "pull.stiffness.angular[]",
        Some(AngularStiffness),
        "Nm/rad",
        0.1,
        300.0,
        "the LWR 4+'s Cartesian impedance: up to 300 N m/rad",
    );
    add(
        p,
        "pull.damping_ratio",
        None,
        "",
        0.1,
        1.0,
        "the LWR 4+'s Cartesian damping: 0.1 to 1",
    );
    add(
        p,
        "pull.grasp.translation[]",
        Some(Length),
        "mm",
        -100.0,
        1100.0,
        "on a block of at most 1 m",
    );
    add(
        p,
        "pull.grasp.rpy[]",
        Some(Angle),
        "deg",
        -360.0,
        360.0,
        TURN,
    );
    add(p, "limits.max_force", Some(Force), "N", 1.0, 150.0, "a soft material cuts at a few to tens of newtons; the LWR 4+ arm and the blade holder take far less than its 150 N");
    add(
        p,
        "limits.joint_margin",
        Some(Angle),
        "deg",
        0.0,
        30.0,
        "a margin within the LWR 4+'s joint ranges (+-120 deg at least)",
    );
    add(
        p,
        "limits.velocity_scale",
        None,
        "",
        0.01,
        1.0,
        "a fraction of the data sheet's joint speed",
    );
    add(
        p,
        "limits.workspace.min[]",
        Some(Length),
        "mm",
        -1000.0,
        2000.0,
        "around a block of at most 1 m, in O",
    );
    add(
        p,
        "limits.workspace.max[]",
        Some(Length),
        "mm",
        -1000.0,
        2000.0,
        "around a block of at most 1 m, in O",
    );
    add(
        p,
        "limits.max_sensor_age",
        Some(Time),
        "ms",
        1.0,
        100.0,
        "FRI's cycle is 1 to 100 ms; an older measurement is no measurement",
    );

    // ---- cell
    let c = Cell;
    for arm in ["cutter_base", "puller_base"] {
        add(
            c,
            &format!("{arm}.translation[]"),
            Some(Length),
            "m",
            -3.0,
            3.0,
            "on the cell's table: the bases are about 1.2 m apart",
        );
        add(
            c,
            &format!("{arm}.rpy[]"),
            Some(Angle),
            "deg",
            -360.0,
            360.0,
            TURN,
        );
    }
    for tool in ["cutter_tool", "puller_tool"] {
        add(
            c,
            &format!("{tool}.translation[]"),
            Some(Length),
            "mm",
            -500.0,
            500.0,
            "a tool on the flange: its point within 0.5 m of the flange on every axis",
        );
        add(
            c,
            &format!("{tool}.rpy[]"),
            Some(Angle),
            "deg",
            -360.0,
            360.0,
            TURN,
        );
    }
    add(
        c,
        "control_period",
        Some(Time),
        "ms",
        1.0,
        100.0,
        "FRI's cycle: 1 to 100 ms",
    );
    add(
        c,
        "joint_lag",
        Some(Time),
        "ms",
        0.0,
        100.0,
        "the KRC's joint position controller settles within a few cycles",
    );
    add(c, "support.slot_depth", Some(Length), "mm", 0.0, 30.0, "a slot milled in the support under the cut; deeper, the blade holder could reach the support");

    // ---- robot (KUKA LWR 4+ data sheet, ../shared/notes/kuka-lwr4.md)
    let r = Robot;
    for off in ["base_offset", "flange_offset"] {
        add(
            r,
            &format!("{off}.translation[]"),
            Some(Length),
            "mm",
            -500.0,
            500.0,
            "a fixed offset of the arm's structure (LWR 4+: 310.5 mm, 78 mm)",
        );
        add(
            r,
            &format!("{off}.rpy[]"),
            Some(Angle),
            "deg",
            -360.0,
            360.0,
            TURN,
        );
    }
    add(
        r,
        "joints[].alpha",
        Some(Angle),
        "deg",
        -180.0,
        180.0,
        "a twist between joint axes",
    );
    add(
        r,
        "joints[].theta",
        Some(Angle),
        "deg",
        -180.0,
        180.0,
        "a joint's zero offset",
    );
    add(
        r,
        "joints[].d",
        Some(Length),
        "mm",
        -600.0,
        600.0,
        "a link of an arm whose longest link is 400 mm",
    );
    add(
        r,
        "joints[].r",
        Some(Length),
        "mm",
        -600.0,
        600.0,
        "a link of an arm whose longest link is 400 mm",
    );
    let range = LWR4_RANGE_DEG[0];
    let speed = LWR4_SPEED_DEG_S[4];
    let envelope = "KUKA LWR 4+ data sheet (each joint's own row is stricter)";
    add(r, "q_min[]", Some(Angle), "deg", -range, range, envelope);
    add(r, "q_max[]", Some(Angle), "deg", -range, range, envelope);
    add(
        r,
        "q_preferred[]",
        Some(Angle),
        "deg",
        -range,
        range,
        envelope,
    );
    add(
        r,
        "qd_max[]",
        Some(AngularSpeed),
        "deg/s",
        1.0,
        speed,
        envelope,
    );
    add(r, "qdd_max[]", Some(AngularAcceleration), "deg/s^2", 1.0, 1000.0, "not on the data sheet; above what the LWR 4+'s joint torques (38-176 N m) give a loaded arm");
    for (j, (&range, &speed)) in LWR4_RANGE_DEG.iter().zip(&LWR4_SPEED_DEG_S).enumerate() {
        let why = format!(
            "KUKA LWR 4+ data sheet: joint {} moves within +-{range} deg",
            j + 1
        );
        add(
            r,
            &format!("q_min[{j}]"),
            Some(Angle),
            "deg",
            -range,
            range,
            &why,
        );
        add(
            r,
            &format!("q_max[{j}]"),
            Some(Angle),
            "deg",
            -range,
            range,
            &why,
        );
        add(
            r,
            &format!("q_preferred[{j}]"),
            Some(Angle),
            "deg",
            -range,
            range,
            &why,
        );
        let why = format!(
            "KUKA LWR 4+ data sheet: joint {} turns at most {speed} deg/s",
            j + 1
        );
        add(
            r,
            &format!("qd_max[{j}]"),
            Some(AngularSpeed),
            "deg/s",
            1.0,
            speed,
            &why,
        );
    }

    // ---- camera
    let k = Camera;
    add(
        k,
        "image.width",
        None,
        "px",
        1.0,
        10_000.0,
        "an industrial camera's sensor",
    );
    add(
        k,
        "image.height",
        None,
        "px",
        1.0,
        10_000.0,
        "an industrial camera's sensor",
    );
    add(
        k,
        "intrinsics.fx",
        None,
        "px",
        10.0,
        1e5,
        "a lens from fisheye to telephoto on such a sensor",
    );
    add(
        k,
        "intrinsics.fy",
        None,
        "px",
        10.0,
        1e5,
        "a lens from fisheye to telephoto on such a sensor",
    );
    add(
        k,
        "intrinsics.cx",
        None,
        "px",
        0.0,
        10_000.0,
        "in the image",
    );
    add(
        k,
        "intrinsics.cy",
        None,
        "px",
        0.0,
        10_000.0,
        "in the image",
    );
    add(
        k,
        "distortion[]",
        None,
        "",
        -10.0,
        10.0,
        "OpenCV's coefficients of a real lens",
    );
    add(
        k,
        "hand_eye.translation[]",
        Some(Length),
        "mm",
        -500.0,
        500.0,
        "a camera mounted on the flange: within 0.5 m of it on every axis",
    );
    add(k, "hand_eye.rpy[]", Some(Angle), "deg", -360.0, 360.0, TURN);
    add(
        k,
        "source",
        None,
        "",
        0.0,
        99.0,
        "a device index: /dev/video0 to /dev/video99",
    );
    add(
        k,
        "latency",
        Some(Time),
        "ms",
        0.0,
        1000.0,
        "exposure to frame in memory: a camera delivers within a few frame times",
    );

    // ---- force sensor (ATI Net F/T, ../shared/notes/netft-rdt.md)
    let f = ForceSensor;
    add(
        f,
        "mounting.translation[]",
        Some(Length),
        "mm",
        -200.0,
        200.0,
        "a sensor mounted on the flange (30 mm)",
    );
    add(f, "mounting.rpy[]", Some(Angle), "deg", -360.0, 360.0, TURN);
    add(
        f,
        "counts_per_force",
        None,
        "",
        1.0,
        1e9,
        "Net F/T counts per newton (usually 1e6)",
    );
    add(
        f,
        "counts_per_torque",
        None,
        "",
        1.0,
        1e9,
        "Net F/T counts per newton-metre (usually 1e6)",
    );
    add(f, "range.force", Some(Force), "N", 10.0, 2500.0, "ATI transducers on a Net F/T: Nano17 (12 N) to Omega160 (2500 N); the Gamma SI-65-5 is 65 N");
    add(f, "range.torque", Some(Torque), "Nm", 0.1, 400.0, "ATI transducers on a Net F/T: Nano17 (0.12 N m) to Omega160 (400 N m); the Gamma SI-65-5 is 5 N m");
    let bias = "a fraction of the largest range (each axis at most 1/4 of this sensor's own range)";
    add(f, "bias.force[]", Some(Force), "N", -625.0, 625.0, bias);
    add(f, "bias.torque[]", Some(Torque), "Nm", -100.0, 100.0, bias);
    add(
        f,
        "noise",
        Some(Force),
        "N",
        0.0,
        1.0,
        "a Net F/T's noise is a few hundredths of a newton; 1 N would hide the cutting force",
    );
    add(
        f,
        "tool_mass_kg",
        None,
        "",
        0.0,
        10.0,
        "a blade with its holder (and a camera) weighs a few hundred grams; the LWR 4 carries 7 kg",
    );
    add(
        f,
        "tool_com_m[]",
        None,
        "",
        -0.5,
        0.5,
        "the tool's centre of mass in S, metres: within 0.5 m of the sensor",
    );
    add(
        f,
        "rate",
        Some(Frequency),
        "Hz",
        1.0,
        7000.0,
        "the Net F/T streams at up to 7000 Hz",
    );

    // ---- cell connection
    let n = SchemaKind::Connection;
    add(
        n,
        "camera",
        None,
        "",
        0.0,
        99.0,
        "a device index: /dev/video0 to /dev/video99",
    );
    add(
        n,
        "timeouts.fri",
        Some(Time),
        "ms",
        2.0,
        1000.0,
        "at least two FRI cycles of 1 ms; a link silent for a second is lost",
    );
    add(
        n,
        "timeouts.netft",
        Some(Time),
        "ms",
        2.0,
        1000.0,
        "the Net F/T streams at up to 7 kHz: silence of a second is a lost sensor",
    );
    add(
        n,
        "timeouts.connect",
        Some(Time),
        "s",
        0.1,
        600.0,
        "the KRCs' start-up: friOpen, quality PERFECT, friStart take seconds, not minutes",
    );
    add(
        n,
        "simulated.answer_timeout",
        Some(Time),
        "ms",
        1.0,
        10000.0,
        "a lock-step cycle waits for the answers at most this long (wall time)",
    );

    t
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Segment<'a> {
    Key(&'a str),
    Every,
    Index(usize),
}

fn segments(path: &str) -> Vec<Segment<'_>> {
    let mut out = Vec::new();
    for part in path.split('.') {
        let (name, rest) = part.split_at(part.find('[').unwrap_or(part.len()));
        if !name.is_empty() {
            out.push(Segment::Key(name));
        }
        for idx in rest.split('[').filter(|s| !s.is_empty()) {
            let idx = idx.trim_end_matches(']');
            out.push(match idx.parse() {
                Ok(i) => Segment::Index(i),
                Err(_) => Segment::Every,
            });
        }
    }
    out
}

/// Every node of `tree` a path matches, with its concrete path (`object.size[2]`).
fn matches<'t>(tree: &'t Node, path: &str) -> Vec<(String, &'t Node)> {
    let mut found = vec![(String::new(), tree)];
    for seg in segments(path) {
        let mut next = Vec::new();
        for (p, node) in found {
            match (seg, &node.value) {
                (Segment::Key(k), Value::Map(entries)) => {
                    if let Some((_, child)) = entries.iter().find(|(key, _)| key.name == k) {
                        let p = if p.is_empty() {
                            k.to_string()
                        } else {
                            format!("{p}.{k}")
                        };
                        next.push((p, child));
                    }
                }
                (Segment::Every, Value::Seq(items)) => {
                    for (i, child) in items.iter().enumerate() {
                        next.push((format!("{p}[{i}]"), child));
                    }
                }
                (Segment::Index(i), Value::Seq(items)) => {
                    if let Some(child) = items.get(i) {
                        next.push((format!("{p}[{i}]"), child));
                    }
                }
                _ => {}
            }
        }
        found = next;
    }
    found
}

/// The SI value of a node; `None` when it is not a readable number (the structural check
/// reports that).
fn value_si(node: &Node, dim: Option<Dimension>) -> Option<f64> {
    match (super::check::to_json(node), dim) {
        (Json::Number(n), _) => n.as_f64(),
        (Json::String(s), Some(d)) => units::parse(&s, d).ok(),
        _ => None,
    }
}

/// The bounded values of a tree of a file of `kind`: each concrete path once, with its row (a
/// row about one element, `q_max[1]`, overrides the `[]` row) and its node.
fn chosen(tree: &Node, kind: SchemaKind) -> Vec<(String, &'static Bound, &Node)> {
    let mut chosen: Vec<(String, &Bound, &Node)> = Vec::new();
    // Where each path is in `chosen` (a file may have many values: no scan per value).
    let mut index: std::collections::HashMap<String, usize> = std::collections::HashMap::new();
    for b in table().iter().filter(|b| b.kind == kind) {
        for (p, node) in matches(tree, &b.path) {
            match index.get(&p).and_then(|&i| chosen.get_mut(i)) {
                Some(entry) if b.is_specific() => entry.1 = b,
                Some(_) => {}
                None => {
                    index.insert(p.clone(), chosen.len());
                    chosen.push((p, b, node));
                }
            }
        }
    }
    chosen
}

/// Every bounded quantity of a file of `kind` that reads as a number: its concrete path
/// (`pull.force[1]`), SI value and row (unit, dimension). `softcut diff` compares files by these.
pub fn quantities(tree: &Node, kind: SchemaKind) -> Vec<(String, f64, &'static Bound)> {
    chosen(tree, kind)
        .into_iter()
        .filter_map(|(p, b, node)| value_si(node, b.dim).map(|v| (p, v, b)))
        .collect()
}

/// Check every bounded value of a file of `kind` (located in the sink's tree): one error per
/// value outside its row, naming the bound, what is allowed and why.
pub(crate) fn check(s: &mut Sink, kind: SchemaKind) {
    let Some(tree) = s.tree else {
        return;
    };
    let chosen = chosen(tree, kind);
    for (p, b, node) in chosen {
        let Some(v) = value_si(node, b.dim) else {
            continue;
        };
        let tol = 1e-12 * b.min_si().abs().max(b.max_si().abs());
        let side = if v < b.min_si() - tol {
            format!("below the lower bound {}", b.show(b.min))
        } else if v > b.max_si() + tol {
            format!("above the upper bound {}", b.show(b.max))
        } else {
            continue;
        };
        s.error(
            &p,
            format!("{p} = {} is {side}", b.show_si(v)),
            format!("allowed: {} ({})", b.allowed(), b.why),
        );
    }
}

/// Replace a `$ref` (or an `allOf` of one `$ref`) by a copy of its definition, keeping the
/// node's own keys (its description), so a bound can be set on this use only.
fn inline(node: &mut Json, defs: &Json) {
    for _ in 0..8 {
        let target = match node.get("$ref").and_then(Json::as_str) {
            Some(r) => r.to_string(),
            None => match node.get("allOf").and_then(Json::as_array) {
                Some(all) if all.len() == 1 => {
                    match all
                        .first()
                        .and_then(|a| a.get("$ref"))
                        .and_then(Json::as_str)
                    {
                        Some(r) => r.to_string(),
                        None => return,
                    }
                }
                _ => return,
            },
        };
        let name = target.trim_start_matches("#/definitions/");
        let Some(mut def) = defs.get(name).cloned() else {
            return;
        };
        if let (Json::Object(d), Json::Object(own)) = (&mut def, &*node) {
            for (k, v) in own {
                if k != "$ref" && k != "allOf" {
                    d.insert(k.clone(), v.clone());
                }
            }
        }
        *node = def;
    }
}

/// The node with its `$ref` inlined, or, for an optional struct or list (`anyOf` of it and
/// `null`), its one non-null branch, inlined: where a path's next key or item is found.
fn optional_inner<'a>(node: &'a mut Json, defs: &Json) -> &'a mut Json {
    inline(node, defs);
    if node.get("properties").is_some() || node.get("items").is_some() {
        return node;
    }
    let branch = node.get("anyOf").and_then(Json::as_array).and_then(|a| {
        let real: Vec<usize> = (0..a.len())
            .filter(|&i| a[i].get("type").and_then(Json::as_str) != Some("null"))
            .collect();
        (real.len() == 1).then(|| real[0])
    });
    match branch {
        Some(i) => {
            let b = &mut node["anyOf"][i];
            inline(b, defs);
            b
        }
        None => node,
    }
}

fn json_number(x: f64) -> Json {
    if x.fract() == 0.0 && x.abs() < 1e15 {
        json!(x as i64)
    } else {
        json!(x)
    }
}

/// Set `minimum`/`maximum` on every number-typed branch of a leaf (a quantity's number branch,
/// an optional quantity's, a plain number).
fn set_range(node: &mut Json, defs: &Json, min: f64, max: f64) {
    inline(node, defs);
    if let Some(branches) = node.get_mut("anyOf").and_then(Json::as_array_mut) {
        for b in branches {
            set_range(b, defs, min, max);
        }
        return;
    }
    let numeric = matches!(
        node.get("type").and_then(Json::as_str),
        Some("number") | Some("integer")
    );
    if numeric {
        if let Json::Object(o) = node {
            o.insert("minimum".into(), json_number(min));
            o.insert("maximum".into(), json_number(max));
        }
        return;
    }
    // A string with a unit: its value is range-checked by `softcut validate`; the schema can
    // still refuse a sign the bound excludes (`camera_rate: "-30 Hz"`).
    if min >= 0.0 {
        if let Some(Json::String(p)) = node.get_mut("pattern") {
            if let Some(rest) = p.strip_prefix(SIGNED_NUMBER) {
                *p = format!("{UNSIGNED_NUMBER}{rest}");
            }
        }
    }
}

/// How a quantity's pattern begins (`units::Dimension::pattern`), and that start without `-`.
const SIGNED_NUMBER: &str = r"^\s*[-+]?";
const UNSIGNED_NUMBER: &str = r"^\s*\+?";

fn annotate(root: &mut Json, defs: &Json, b: &Bound) {
    let mut node = root;
    for seg in segments(&b.path) {
        node = optional_inner(node, defs);
        let next = match seg {
            Segment::Key(k) => node.get_mut("properties").and_then(|p| p.get_mut(k)),
            Segment::Every => node.get_mut("items"),
            Segment::Index(_) => None,
        };
        match next {
            Some(n) => node = n,
            None => return,
        }
    }
    set_range(node, defs, b.min_si(), b.max_si());
    let text = match b.dim {
        Some(d) => format!(
            "Allowed: {} ({}); as a number in {}: {} to {}. Written as {}.",
            b.allowed(),
            b.why,
            d.si_unit(),
            num(b.min_si()),
            num(b.max_si()),
            units::help_for(d)
        ),
        None => format!("Allowed: {} ({}).", b.allowed(), b.why),
    };
    if let Json::Object(o) = node {
        let d = match o.get("description").and_then(Json::as_str) {
            Some(d) if d.ends_with('.') => format!("{d} {text}"),
            Some(d) => format!("{d}. {text}"),
            None => text,
        };
        o.insert("description".into(), Json::String(d));
    }
}

fn refs_in(v: &Json, out: &mut Vec<String>) {
    match v {
        Json::Object(o) => {
            for (k, x) in o {
                match (k.as_str(), x) {
                    ("$ref", Json::String(r)) => {
                        out.push(r.trim_start_matches("#/definitions/").to_string())
                    }
                    ("definitions", _) => {}
                    _ => refs_in(x, out),
                }
            }
        }
        Json::Array(a) => a.iter().for_each(|x| refs_in(x, out)),
        _ => {}
    }
}

/// Drop the definitions nothing refers to any more (their uses were inlined).
fn drop_unused_definitions(schema: &mut Json) {
    let defs = schema.get("definitions").cloned().unwrap_or(Json::Null);
    let mut used: Vec<String> = Vec::new();
    let mut todo = Vec::new();
    refs_in(schema, &mut todo);
    while let Some(name) = todo.pop() {
        if used.contains(&name) {
            continue;
        }
        if let Some(d) = defs.get(&name) {
            refs_in(d, &mut todo);
        }
        used.push(name);
    }
    if let Some(Json::Object(d)) = schema.get_mut("definitions") {
        d.retain(|name, _| used.contains(name));
    }
}

/// Give the schema of `kind` the table's ranges (`minimum`/`maximum` in SI on the number
/// branch of each bounded field, and the bound in its description).
pub(crate) fn annotate_schema(kind: SchemaKind, schema: &mut Json) {
    let defs = schema.get("definitions").cloned().unwrap_or(Json::Null);
    for b in table()
        .iter()
        .filter(|b| b.kind == kind && !b.is_specific())
    {
        annotate(schema, &defs, b);
    }
    for (k, path, text, default) in FIELD_HELP {
        if *k != kind {
            continue;
        }
        let Some(node) = node_at(schema, &defs, path) else {
            continue;
        };
        inline(node, &defs);
        if let Json::Object(o) = node {
            let d = match o.get("description").and_then(Json::as_str) {
                Some(d) if text.is_empty() => d.to_string(),
                Some(d) => format!("{text} {d}"),
                None => (*text).to_string(),
            };
            o.insert("description".into(), Json::String(d));
            if let Some(v) = default.and_then(|t| serde_json::from_str::<Json>(t).ok()) {
                o.insert("default".into(), v);
            }
        }
    }
    drop_unused_definitions(schema);
    if let Json::Object(o) = schema {
        // An identity of its own, so that an editor keeps the schema of a plan copied out of
        // the repository (a URN: no server is implied).
        o.insert(
            "$id".into(),
            Json::String(format!("urn:softcut:schema:{}:1", kind.name())),
        );
    }
}

/// Descriptions (with the unit) and defaults of the fields whose type says nothing by itself:
/// (kind, path, description, default as JSON). Prepended to what the type and the bound say.
const FIELD_HELP: &[(SchemaKind, &str, &str, Option<&str>)] = &[
    (SchemaKind::Plan, "version", "File format version: 1.", None),
    (SchemaKind::Robot, "version", "File format version: 1.", None),
    (SchemaKind::Cell, "version", "File format version: 1.", None),
    (SchemaKind::Camera, "version", "File format version: 1.", None),
    (SchemaKind::ForceSensor, "version", "File format version: 1.", None),
    (SchemaKind::Plan, "calibration", "The calibration files this plan uses, as paths relative to the plan file.", None),
    (SchemaKind::Plan, "calibration.cell", "Cell calibration file (bases, tools, control period, addresses): a path relative to the plan.", None),
    (SchemaKind::Plan, "calibration.cutter", "Robot file (MDH table, limits) of the arm carrying the blade: a path relative to the plan.", None),
    (SchemaKind::Plan, "calibration.puller", "Robot file (MDH table, limits) of the pulling arm: a path relative to the plan.", None),
    (SchemaKind::Plan, "calibration.camera", "Camera calibration file (intrinsics, distortion, hand-eye pose): a path relative to the plan.", None),
    (SchemaKind::Plan, "calibration.force_sensor", "Force sensor calibration file (mounting, counts, bias, range): a path relative to the plan.", None),
    (SchemaKind::Plan, "limits.workspace.min", "Lower corner [x, y, z] of the box in O the tool point must stay inside (lengths: m, or strings in m, mm, cm).", None),
    (SchemaKind::Plan, "limits.workspace.max", "Upper corner [x, y, z] of the box in O the tool point must stay inside (lengths: m, or strings in m, mm, cm).", None),
    (SchemaKind::Plan, "passages.interpolation", "How the tool moves along the curve in time, r(t) of eq. 9.", None),
    (SchemaKind::Plan, "passages.interpolation.kind", "`constant_feed` (the feed with a ramp at both ends) or `quintic` (no unit).", None),
    (SchemaKind::Plan, "pull.stiffness.linear", "Translational stiffness [x, y, z] of the pulling impedance in O (N/m, or strings in N/m, N/mm).", None),
    (SchemaKind::Plan, "pull.stiffness.angular", "Rotational stiffness [x, y, z] of the pulling impedance in O (N m/rad, or strings in Nm/rad).", None),
    (SchemaKind::Plan, "pull.torque", "", Some("[0, 0, 0]")),
    (SchemaKind::Plan, "object.material.regions", "", Some("[]")),
    (SchemaKind::Robot, "name", "The arm's model name, shown in reports (no unit).", None),
    (SchemaKind::Robot, "joints", "One Khalil-Kleinfinger MDH row per joint, base to flange (7 for the LWR 4+).", None),
    (SchemaKind::Robot, "q_min", "Lower joint position limits, one per joint (angles: rad, or strings in rad, deg).", None),
    (SchemaKind::Robot, "q_max", "Upper joint position limits, one per joint (angles: rad, or strings in rad, deg).", None),
    (SchemaKind::Robot, "qd_max", "Joint speed limits, one per joint (rad/s, or strings in rad/s, deg/s).", None),
    (SchemaKind::Robot, "qdd_max", "Joint acceleration limits, one per joint (rad/s^2, or strings in rad/s^2, deg/s^2).", None),
    (SchemaKind::Robot, "q_preferred", "Preferred posture, one angle per joint: the redundancy task's target and the IK seed (rad, or strings in rad, deg).", None),
    (SchemaKind::Cell, "network", "Addresses of the real cell, each \"host:port\" (UDP).", None),
    (SchemaKind::Cell, "network.cutter_fri", "The cutter's KUKA FRI address, \"host:port\".", None),
    (SchemaKind::Cell, "network.puller_fri", "The puller's KUKA FRI address, \"host:port\".", None),
    (SchemaKind::Cell, "network.netft", "The ATI Net F/T's RDT address, \"host:port\".", None),
    (SchemaKind::Cell, "support", "", Some("{\"slot_depth\": 0}")),
    (SchemaKind::Camera, "image", "Image size in pixels.", None),
    (SchemaKind::Camera, "image.width", "Image width (pixels).", None),
    (SchemaKind::Camera, "image.height", "Image height (pixels).", None),
    (SchemaKind::Camera, "intrinsics.fx", "Focal length along x (pixels).", None),
    (SchemaKind::Camera, "intrinsics.fy", "Focal length along y (pixels).", None),
    (SchemaKind::Camera, "intrinsics.cx", "Principal point x (pixels).", None),
    (SchemaKind::Camera, "intrinsics.cy", "Principal point y (pixels).", None),
    (SchemaKind::ForceSensor, "bias", "The reading at zero load, in the sensor frame S.", None),
    (SchemaKind::ForceSensor, "bias.force", "Force bias [x, y, z] in S (N, or strings in N).", None),
    (SchemaKind::ForceSensor, "bias.torque", "Torque bias [x, y, z] in S (N m, or strings in N m).", None),
    (SchemaKind::ForceSensor, "range", "", Some("{\"force\": 65, \"torque\": 5}")),
];

/// The node at a field path (`a.b`, `a[]`), inlining references on the way.
fn node_at<'a>(root: &'a mut Json, defs: &Json, path: &str) -> Option<&'a mut Json> {
    let mut node = root;
    for seg in segments(path) {
        inline(node, defs);
        node = match seg {
            Segment::Key(k) => node.get_mut("properties")?.get_mut(k)?,
            Segment::Every => node.get_mut("items")?,
            Segment::Index(_) => return None,
        };
    }
    Some(node)
}

/// The numeric leaves of a schema as table paths (`object.size[]`): quantities and plain
/// numbers, not enums.
pub fn numeric_leaves(schema: &Json) -> Vec<String> {
    fn resolve<'a>(root: &'a Json, mut node: &'a Json) -> &'a Json {
        for _ in 0..8 {
            let r = node.get("$ref").and_then(Json::as_str).or_else(|| {
                node.get("allOf")
                    .and_then(Json::as_array)
                    .filter(|a| a.len() == 1)
                    .and_then(|a| a.first())
                    .and_then(|a| a.get("$ref"))
                    .and_then(Json::as_str)
            });
            match r.and_then(|r| root.pointer(r.trim_start_matches('#'))) {
                Some(t) => node = t,
                None => break,
            }
        }
        node
    }
    fn numeric(root: &Json, node: &Json) -> bool {
        let node = resolve(root, node);
        if node.get("enum").is_some() || node.get("const").is_some() {
            return false;
        }
        if node.get("x-unit").is_some() {
            return true;
        }
        if let Some(branches) = node.get("anyOf").and_then(Json::as_array) {
            return branches.iter().any(|b| numeric(root, b));
        }
        matches!(
            node.get("type").and_then(Json::as_str),
            Some("number") | Some("integer")
        )
    }
    fn walk(root: &Json, node: &Json, path: &str, out: &mut Vec<String>) {
        let node = resolve(root, node);
        if numeric(root, node) {
            out.push(path.to_string());
            return;
        }
        let branches = node.get("anyOf").and_then(Json::as_array);
        for b in branches.into_iter().flatten() {
            walk(root, b, path, out);
        }
        if let Some(props) = node.get("properties").and_then(Json::as_object) {
            for (k, v) in props {
                let p = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                walk(root, v, &p, out);
            }
        }
        if let Some(items) = node.get("items") {
            walk(root, items, &format!("{path}[]"), out);
        }
    }
    let mut out = Vec::new();
    walk(schema, schema, "", &mut out);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_quantity_of_every_file_kind_has_a_bound() {
        for kind in SchemaKind::ALL {
            let leaves = numeric_leaves(&super::super::structural_schema(kind));
            let rows: Vec<&str> = table()
                .iter()
                .filter(|b| b.kind == kind && !b.is_specific())
                .map(|b| b.path.as_str())
                .collect();
            for leaf in &leaves {
                if leaf == "version" {
                    continue;
                }
                assert!(
                    rows.contains(&leaf.as_str()),
                    "{}: `{leaf}` has no bound",
                    kind.name()
                );
            }
            for row in &rows {
                assert!(
                    leaves.iter().any(|l| l == row),
                    "{}: the row `{row}` names no numeric field",
                    kind.name()
                );
            }
        }
    }

    #[test]
    fn rows_are_consistent() {
        for b in table() {
            assert!(b.min < b.max, "{}: {} !< {}", b.path, b.min, b.max);
            assert!(b.min.is_finite() && b.max.is_finite());
            if let Some(d) = b.dim {
                assert!(
                    units::factor(d, b.unit).is_some(),
                    "{}: `{}` is not a {} unit",
                    b.path,
                    b.unit,
                    d.name()
                );
            }
            assert!(!b.why.is_empty());
            // A row for one element lies inside the `[]` row the schema publishes.
            if b.is_specific() {
                let generic: String = segments(&b.path)
                    .iter()
                    .map(|s| match s {
                        Segment::Key(k) => format!(".{k}"),
                        _ => "[]".to_string(),
                    })
                    .collect::<String>()
                    .trim_start_matches('.')
                    .to_string();
                let g = table()
                    .iter()
                    .find(|g| g.kind == b.kind && g.path == generic)
                    .unwrap_or_else(|| panic!("{} has no `{generic}` row", b.path));
                assert!(
                    g.min_si() <= b.min_si() && b.max_si() <= g.max_si(),
                    "{}",
                    b.path
                );
            }
        }
        // No path twice for one kind.
        for (i, a) in table().iter().enumerate() {
            for b in table().iter().skip(i + 1) {
                assert!(!(a.kind == b.kind && a.path == b.path), "{} twice", a.path);
            }
        }
    }

    #[test]
    fn numbers_are_shown_short() {
        assert_eq!(num(1e-9), "1e-9");
        assert_eq!(num(1.0000000000000002e-9), "1e-9");
        assert_eq!(num(0.1), "0.1");
        assert_eq!(num(65.0), "65");
        assert_eq!(num(1e20), "1e20");
        assert_eq!(num(-30.0), "-30");
        assert_eq!(num(0.0), "0");
        assert_eq!(num(123456.7), "123457");
    }

    #[test]
    fn paths_match_every_element_or_one() {
        let tree = super::super::yaml::parse(b"a: [1, 2, 3]\nb: { c: [ {d: 1}, {d: 2} ] }\n")
            .unwrap_or_else(|e| panic!("{e:?}"));
        let got: Vec<String> = matches(&tree, "a[]").into_iter().map(|m| m.0).collect();
        assert_eq!(got, vec!["a[0]", "a[1]", "a[2]"]);
        let got: Vec<String> = matches(&tree, "b.c[].d").into_iter().map(|m| m.0).collect();
        assert_eq!(got, vec!["b.c[0].d", "b.c[1].d"]);
        let got: Vec<(String, usize)> = matches(&tree, "a[1]")
            .into_iter()
            .map(|m| (m.0, m.1.column))
            .collect();
        assert_eq!(got, vec![("a[1]".to_string(), 8)]);
        assert!(matches(&tree, "z.y").is_empty());
    }
}
