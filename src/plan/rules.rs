//! The cross-field rules of plan and calibration files: what one field's bound cannot say alone
//! (every single value is bounded by `plan::bounds`). Each rule is one function, named for what
//! it keeps true, taking SI values and reporting located errors into the sink.
#![allow(non_snake_case)]

use nalgebra::Vector3;

use super::bounds::{num, BIAS_FRACTION_OF_RANGE};
use super::model::{self, CurveSpec, PassageSpec, DOF, MAX_RUN_S};
use super::raw::CameraSourceFile;
use super::Sink;

/// Shortest curve a plan may cut (m): the vision look-ahead and the run-out are millimetres to
/// centimetres; a shorter "cut" ends (and "separates") before anything was measured.
pub const MIN_CURVE_LENGTH_M: f64 = 0.010;
/// Largest polynomial degree of the curve.
pub const MAX_DEGREE: usize = 7;
/// Most entries of the depth schedule (as many as passages may run).
pub const MAX_SCHEDULE: usize = 1000;
/// Most look-ahead distances and toughness regions.
pub const MAX_LOOKAHEAD: usize = 20;
pub const MAX_REGIONS: usize = 100;
/// Largest pulling force and torque magnitude (N, N m).
pub const MAX_PULL_FORCE_N: f64 = 30.0;
pub const MAX_PULL_TORQUE_NM: f64 = 5.0;
/// How far the grasp point may lie off the block (m).
pub const GRASP_TOLERANCE_M: f64 = 0.02;
/// Largest raw count of the Net F/T's RDT records (i32).
pub const MAX_COUNTS: f64 = i32::MAX as f64;

/// Evaluate y(x) = sum c_k x^k (ascending coefficients), Horner.
fn poly(c: &[f64], x: f64) -> f64 {
    c.iter().rev().fold(0.0, |acc, &a| acc * x + a)
}

fn mm(x: f64) -> String {
    format!("{} mm", num(x * 1e3))
}

/// The marker dots sit beside the cut line, not on it.
pub(crate) fn markers_beside_the_curve(s: &mut Sink, offset_m: f64, diameter_m: f64) {
    if offset_m.abs() <= diameter_m {
        s.error(
            "object.markers.offset",
            format!(
                "marker offset {} puts the dots on the cut line (dot diameter {})",
                mm(offset_m),
                mm(diameter_m)
            ),
            "the dots sit beside the cut line: |offset| must exceed the dot diameter",
        );
    }
}

/// The dot row lies on the camera's side of the blade: the camera sees the blade's foot from
/// there (`control::vision`), and on the far side the plate stands between the camera and the
/// dots. `offset_m` is along the curve's left normal, which is -y_T; `camera_y_T_m` is the
/// camera's position along y_T of the blade (its hand-eye through the cell's X_FT).
pub(crate) fn markers_on_the_cameras_side(s: &mut Sink, offset_m: f64, camera_y_T_m: f64) {
    if offset_m * -camera_y_T_m < 0.0 {
        let side = |v: f64| if v > 0.0 { "left" } else { "right" };
        s.warning(
            "object.markers.offset",
            format!(
                "the dot row ({}) lies on the curve's {} of the blade, the camera on its {} \
                 ({} from the blade's plane, calibration.camera hand_eye): the plate may hide \
                 dots, and the camera sees the blade's foot only from its side",
                mm(offset_m),
                side(offset_m),
                side(-camera_y_T_m),
                mm(camera_y_T_m.abs())
            ),
            "put the dots on the camera's side of the curve (flip the offset's sign), or mount \
             the camera on the dots' side",
        );
    }
}

/// Each toughness region is a stretch of the block: from < to, within 0..length.
pub(crate) fn regions_on_the_block(
    s: &mut Sink,
    regions: &[(f64, f64)],
    length_m: f64,
    object_ok: bool,
) {
    if regions.len() > MAX_REGIONS {
        s.error(
            "object.material.regions",
            format!("{} regions, more than {MAX_REGIONS}", regions.len()),
            format!("give at most {MAX_REGIONS} regions"),
        );
    }
    for (i, &(from, to)) in regions.iter().enumerate() {
        let p = format!("object.material.regions[{i}]");
        if from >= to {
            s.error(
                &format!("{p}.to"),
                format!("region ends ({}) before it starts ({})", mm(to), mm(from)),
                "`to` must be greater than `from`",
            );
        } else if object_ok && to > length_m {
            s.error(
                &p,
                "region lies outside the block",
                format!("keep from/to within 0..{} (block length)", mm(length_m)),
            );
        }
    }
}

/// The curve is a polynomial of degree 0 to [`MAX_DEGREE`].
pub(crate) fn curve_degree(s: &mut Sink, curve: &CurveSpec) -> bool {
    let n = curve.coefficients.len();
    if n == 0 || n > MAX_DEGREE + 1 {
        s.error(
            "curve.coefficients",
            format!("{n} coefficients: the degree must be 0 to {MAX_DEGREE}"),
            format!("give between 1 and {} coefficients", MAX_DEGREE + 1),
        );
        return false;
    }
    curve.coefficients.iter().all(|c| c.is_finite())
}

/// The cut runs from b to a with 0 <= b < a <= block length.
pub(crate) fn curve_extremities(
    s: &mut Sink,
    curve: &CurveSpec,
    length_m: f64,
    object_ok: bool,
) -> bool {
    let (b, a) = (curve.x_start_m, curve.x_end_m);
    if b >= a {
        s.error(
            "curve.end",
            format!("end a = {} is not after start b = {}", mm(a), mm(b)),
            "the cut runs from b to a with b < a",
        );
        return false;
    }
    if object_ok && a > length_m {
        s.error(
            "curve.end",
            format!(
                "end a = {} is beyond the block length {}",
                mm(a),
                mm(length_m)
            ),
            "0 <= b < a <= block length",
        );
    }
    true
}

/// The curve stays on the block's top face (0 <= y <= width) from b to a; warns when the marker
/// row leaves it.
pub(crate) fn curve_on_the_top_face(
    s: &mut Sink,
    curve: &CurveSpec,
    order: &str,
    width_m: f64,
    marker_offset_m: f64,
) {
    let (b, a) = (curve.x_start_m, curve.x_end_m);
    let c = &curve.coefficients;
    let n = 400;
    let mut marker_warned = false;
    for k in 0..=n {
        let x = b + (a - b) * k as f64 / n as f64;
        let y = poly(c, x);
        if !(0.0..=width_m).contains(&y) {
            s.error(
                "curve.coefficients",
                format!("the curve leaves the block's top face at x = {x:.4} m (y = {y:.4} m, face spans 0..{width_m} m)"),
                format!("check the coefficients and their order ({order}); y must stay within 0..{width_m} m between b and a"),
            );
            return;
        }
        if !marker_warned && !(0.0..=width_m).contains(&(y + marker_offset_m)) {
            marker_warned = true;
            s.warning(
                "object.markers.offset",
                format!("the marker row leaves the top face at x = {x:.4} m"),
                "move the dots to the other side of the curve or closer to it",
            );
        }
    }
}

/// The curve is at least [`MIN_CURVE_LENGTH_M`] long.
pub(crate) fn curve_long_enough(s: &mut Sink, curve: &CurveSpec) {
    let length = curve.arc_length_m();
    if length.is_nan() || length < MIN_CURVE_LENGTH_M {
        s.error(
            "curve.end",
            format!(
                "the curve from b to a is {} long, shorter than the {} minimum",
                mm(length),
                mm(MIN_CURVE_LENGTH_M)
            ),
            format!(
                "cut a curve of at least {}: move a (curve.end) away from b (curve.start)",
                mm(MIN_CURVE_LENGTH_M)
            ),
        );
    }
}

/// The depth schedule has 1 to [`MAX_SCHEDULE`] entries and never gets shallower.
pub(crate) fn depth_schedule(s: &mut Sink, depths_m: &[f64]) {
    if depths_m.is_empty() {
        s.error(
            "passages.depths",
            "the depth schedule is empty",
            "list the depth of each passage, e.g. [\"5 mm\", \"10 mm\"]",
        );
    }
    if depths_m.len() > MAX_SCHEDULE {
        s.error(
            "passages.depths",
            format!("{} depths, more than {MAX_SCHEDULE}", depths_m.len()),
            format!("give at most {MAX_SCHEDULE} depths (the last one repeats)"),
        );
    }
    let mut prev = 0.0;
    for (i, &d) in depths_m.iter().enumerate() {
        if d < prev {
            s.error(
                &format!("passages.depths[{i}]"),
                format!(
                    "depth {} is shallower than the previous passage's {}",
                    mm(d),
                    mm(prev)
                ),
                "the depth schedule must be non-decreasing",
            );
        }
        prev = f64::max(prev, d);
    }
}

/// Warns when `max_passages` cannot reach the end of the schedule.
pub(crate) fn max_passages_cover_the_schedule(s: &mut Sink, passages: &PassageSpec) {
    if passages.max_passages < passages.depths_m.len() {
        s.warning(
            "passages.max_passages",
            format!(
                "only {} of the {} scheduled depths can be used",
                passages.max_passages,
                passages.depths_m.len()
            ),
            "raise max_passages or shorten the schedule",
        );
    }
}

/// The whole run's cap ([`model::duration_cap_s`]) is at most [`MAX_RUN_S`].
pub(crate) fn run_duration_capped(
    s: &mut Sink,
    curve: &CurveSpec,
    passages: &PassageSpec,
    theta: f64,
) {
    let cap = model::duration_cap_s(curve, passages, theta);
    if cap.is_nan() || cap > MAX_RUN_S {
        let longest = (cap - model::DURATION_CAP_EXTRA_S)
            / (model::DURATION_CAP_FACTOR * passages.max_passages as f64);
        s.error(
            "passages.max_passages",
            format!(
                "{} passages of up to {} s each may take {} h (x{} margin), more than the {} h a run may last",
                passages.max_passages,
                num(longest),
                num(cap / 3600.0),
                num(model::DURATION_CAP_FACTOR),
                num(MAX_RUN_S / 3600.0)
            ),
            "lower max_passages, shorten the curve or raise the feed and the travel speed",
        );
    }
}

/// The look-ahead list has 1 to [`MAX_LOOKAHEAD`] distances.
pub(crate) fn lookahead_listed(s: &mut Sink, lookahead: usize) {
    if lookahead == 0 {
        s.error(
            "vision.lookahead",
            "no look-ahead points",
            "give the distances ahead of the blade, e.g. [\"10 mm\", \"20 mm\", \"30 mm\"]",
        );
    } else if lookahead > MAX_LOOKAHEAD {
        s.error(
            "vision.lookahead",
            format!("{lookahead} look-ahead points, more than {MAX_LOOKAHEAD}"),
            format!("give at most {MAX_LOOKAHEAD} distances"),
        );
    }
}

/// A vision correction may be at least one camera frame old.
pub(crate) fn vision_age_covers_a_frame(s: &mut Sink, camera_rate_hz: f64, max_age_s: f64) {
    if camera_rate_hz > 0.0 && max_age_s < 1.0 / camera_rate_hz {
        s.error(
            "vision.max_age",
            format!(
                "max_age {} s is shorter than one camera frame ({:.4} s)",
                num(max_age_s),
                1.0 / camera_rate_hz
            ),
            "allow at least one frame period",
        );
    }
}

/// The pull is at most [`MAX_PULL_FORCE_N`] and the force limit, its torque at most
/// [`MAX_PULL_TORQUE_NM`].
pub(crate) fn pull_within_limits(
    s: &mut Sink,
    force: &Vector3<f64>,
    torque: &Vector3<f64>,
    max_force_n: Option<f64>,
) {
    let f = force.norm();
    if s.has_error_under("pull.force") {
    } else if f > MAX_PULL_FORCE_N {
        s.error(
            "pull.force",
            format!("pull magnitude {f:.2} N exceeds {MAX_PULL_FORCE_N} N"),
            "the paper pulls with a few newtons",
        );
    } else if let Some(limit) = max_force_n.filter(|l| f > *l) {
        s.error(
            "pull.force",
            format!(
                "pull magnitude {f:.2} N exceeds limits.max_force {} N",
                num(limit)
            ),
            "lower the pull or raise limits.max_force",
        );
    }
    let t = torque.norm();
    if !s.has_error_under("pull.torque") && t > MAX_PULL_TORQUE_NM {
        s.error(
            "pull.torque",
            format!("pull torque {t:.2} N m exceeds {MAX_PULL_TORQUE_NM} N m"),
            "usually zero",
        );
    }
}

/// The hooks grasp the block: the grasp point within its size (+- [`GRASP_TOLERANCE_M`]).
pub(crate) fn grasp_on_the_block(s: &mut Sink, g: &Vector3<f64>, size: &Vector3<f64>) {
    let tol = GRASP_TOLERANCE_M;
    if (0..3).any(|i| g[i] < -tol || g[i] > size[i] + tol) {
        s.error(
            "pull.grasp.translation",
            format!(
                "grasp point ({:.3}, {:.3}, {:.3}) m is not on the block",
                g.x, g.y, g.z
            ),
            "the hooks grasp the block: keep the point within its size (object frame)",
        );
    }
}

/// The workspace box's max exceeds its min on every axis.
pub(crate) fn workspace_box_ordered(
    s: &mut Sink,
    wmin: &Vector3<f64>,
    wmax: &Vector3<f64>,
) -> bool {
    let mut ok = true;
    for i in 0..3 {
        if wmin[i] >= wmax[i] {
            ok = false;
            s.error(
                &format!("limits.workspace.max[{i}]"),
                "workspace max is not above min on this axis",
                "max must exceed min on every axis",
            );
        }
    }
    ok
}

/// The workspace box holds the cut: the approach above the curve's start, the deepest passage at
/// the curve's end and its run-out past it along the end tangent (`trajectory::run_out`).
pub(crate) fn workspace_holds_the_cut(
    s: &mut Sink,
    curve: &CurveSpec,
    passages: &PassageSpec,
    height_m: f64,
    theta: f64,
    wmin: &Vector3<f64>,
    wmax: &Vector3<f64>,
) {
    let approach_m = passages.approach_height_m;
    let deepest_m = passages.depths_m.iter().copied().fold(0.0, f64::max);
    let c = &curve.coefficients;
    let (b, a) = (curve.x_start_m, curve.x_end_m);
    // The unit tangent of the curve at x (dy/dx from the coefficients).
    let tangent = |x: f64| {
        let slope: f64 = c
            .iter()
            .enumerate()
            .skip(1)
            .map(|(k, c)| k as f64 * c * x.powi(k as i32 - 1))
            .sum();
        Vector3::new(1.0, slope, 0.0) / (1.0 + slope * slope).sqrt()
    };
    let run_out = crate::trajectory::run_out(deepest_m, theta);
    let run_in = crate::trajectory::run_in(deepest_m, theta);
    let end = Vector3::new(a, poly(c, a), height_m - deepest_m);
    let corners = [
        Vector3::new(b, poly(c, b), height_m + approach_m) - tangent(b) * run_in,
        end,
        end + tangent(a) * run_out,
    ];
    if corners
        .iter()
        .any(|p| (0..3).any(|i| !(p[i] >= wmin[i] && p[i] <= wmax[i])))
    {
        s.error("limits.workspace", "the cut (from the approach height above its run-in down to the deepest passage, and its run-out past the curve's end) leaves the workspace box", "widen the box or move the curve");
    }
}

/// The workspace box does not reach below the support: min z >= -slot depth.
pub(crate) fn workspace_above_the_support(s: &mut Sink, wmin_z: f64, slot_depth_m: f64) {
    if wmin_z < -slot_depth_m - 1e-12 {
        s.error(
            "limits.workspace.min[2]",
            format!(
                "the workspace box reaches z = {}, below the support the block stands on (its slot is {} deep)",
                mm(wmin_z),
                mm(slot_depth_m)
            ),
            format!(
                "min z must be at least {} (-support.slot_depth of the cell calibration; 0 mm on a flat support)",
                mm(-slot_depth_m)
            ),
        );
    }
}

/// Every passage's tip (h - depth) stays above the bottom of the support's slot.
pub(crate) fn tips_above_the_support(
    s: &mut Sink,
    depths_m: &[f64],
    height_m: f64,
    slot_depth_m: f64,
) {
    let deepest_allowed = height_m + slot_depth_m;
    if let Some((i, &d)) = depths_m
        .iter()
        .enumerate()
        .find(|(_, d)| **d > deepest_allowed + 1e-12)
    {
        s.error(
            &format!("passages.depths[{i}]"),
            format!(
                "depth {} puts the blade tip at z = {}, below the support (block height {}, slot {} deep)",
                mm(d),
                mm(height_m - d),
                mm(height_m),
                mm(slot_depth_m)
            ),
            format!(
                "depths at most {} (the block height plus the support's slot depth)",
                mm(deepest_allowed)
            ),
        );
    }
}

/// The force limit is within what the force sensor can measure.
pub(crate) fn max_force_within_sensor_range(s: &mut Sink, max_force_n: f64, range_n: f64) {
    if max_force_n > range_n {
        s.error(
            "limits.max_force",
            format!(
                "limits.max_force {} N is beyond the force sensor's range {} N: the sensor saturates before the limit trips",
                num(max_force_n),
                num(range_n)
            ),
            format!(
                "at most {} N (range.force of the force-sensor calibration)",
                num(range_n)
            ),
        );
    }
}

/// A robot has [`DOF`] joints and one limit per joint in each vector.
pub(crate) fn joints_listed(s: &mut Sink, joints: usize, vectors: &[(&str, usize)]) {
    if joints != DOF {
        s.error(
            "joints",
            format!("{joints} joints, softcut drives {DOF}-joint arms"),
            "give one MDH row per joint",
        );
    }
    for (name, n) in vectors {
        if *n != joints {
            s.error(
                name,
                format!("{n} values for {joints} joints"),
                "give one value per joint",
            );
        }
    }
}

/// q_min < q_max for every joint, the preferred posture between them.
pub(crate) fn joint_limits_ordered(
    s: &mut Sink,
    q_min: &[f64],
    q_max: &[f64],
    q_preferred: &[f64],
) {
    for (i, (lo, hi)) in q_min.iter().zip(q_max).enumerate() {
        if lo >= hi {
            s.error(
                &format!("q_max[{i}]"),
                "upper joint limit is not above the lower one",
                "q_min < q_max for every joint",
            );
        } else if let Some(&p) = q_preferred.get(i) {
            if p < *lo || p > *hi {
                s.error(
                    &format!("q_preferred[{i}]"),
                    "preferred posture outside the joint limits",
                    "keep q_min <= q_preferred <= q_max",
                );
            }
        }
    }
}

/// The principal point lies in the image.
pub(crate) fn principal_point_in_the_image(
    s: &mut Sink,
    cx: f64,
    cy: f64,
    width: u32,
    height: u32,
) {
    for (path, v, size, what) in [
        ("intrinsics.cx", cx, width, "width"),
        ("intrinsics.cy", cy, height, "height"),
    ] {
        if !s.has_error_under(path) && v > f64::from(size) {
            s.error(
                path,
                format!(
                    "principal point {path} = {} px is outside the image ({what} {size} px)",
                    num(v)
                ),
                format!("use a value in [0, {size}] px"),
            );
        }
    }
}

/// Each bias component is at most [`BIAS_FRACTION_OF_RANGE`] of the sensor's range: a bias that
/// large is a broken or overloaded transducer, and removing it would blind the force limit.
pub(crate) fn bias_within_range(
    s: &mut Sink,
    force: &[f64; 3],
    torque: &[f64; 3],
    range: (f64, f64),
) {
    for (name, values, r, unit) in [
        ("bias.force", force, range.0, "N"),
        ("bias.torque", torque, range.1, "N m"),
    ] {
        let allowed = BIAS_FRACTION_OF_RANGE * r;
        for (i, v) in values.iter().enumerate() {
            let p = format!("{name}[{i}]");
            if !s.has_error_under(&p) && v.abs() > allowed {
                s.error(
                    &p,
                    format!(
                        "bias {} {unit} is more than {} % of the sensor's range {} {unit} ({} {unit})",
                        num(*v),
                        num(BIAS_FRACTION_OF_RANGE * 100.0),
                        num(r),
                        num(allowed)
                    ),
                    format!(
                        "|bias| at most {} {unit}: re-bias (tare) the sensor, or give its range (range.{})",
                        num(allowed),
                        name.trim_start_matches("bias.")
                    ),
                );
            }
        }
    }
}

/// The tool's weight m g is at most [`BIAS_FRACTION_OF_RANGE`] of the sensor's force range, and
/// its moment about S, m g |c_S|, of the torque range: with the bias (held to the same share) a
/// quarter each, half the range is left to the contact, and a plan's force limit stays
/// measurable.
pub(crate) fn tool_weight_within_range(
    s: &mut Sink,
    mass_kg: f64,
    com_m: &[f64; 3],
    range: (f64, f64),
) {
    let g = crate::tool_weight::STANDARD_GRAVITY;
    let weight = mass_kg * g;
    let lever = Vector3::from(*com_m).norm();
    for (path, v, r, unit, what) in [
        ("tool_mass_kg", weight, range.0, "N", "weight m g"),
        (
            "tool_com_m",
            weight * lever,
            range.1,
            "N m",
            "moment m g |c|",
        ),
    ] {
        let allowed = BIAS_FRACTION_OF_RANGE * r;
        if v > allowed {
            s.error(
                path,
                format!(
                    "the tool's {what} {} {unit} is more than {} % of the sensor's range {} {unit}",
                    num(v),
                    num(BIAS_FRACTION_OF_RANGE * 100.0),
                    num(r)
                ),
                format!(
                    "at most {} {unit} (tool_mass_kg {} kg with its centre of mass {} m from S): \
                     a lighter tool, a centre of mass nearer the sensor, or a larger sensor",
                    num(allowed),
                    num(mass_kg),
                    num(lever)
                ),
            );
        }
    }
}

/// The raw counts of a full-range reading fit the RDT record's i32: otherwise the sensor's
/// output wraps or clips below its range and a limit is blind beyond that.
pub(crate) fn counts_cover_the_range(
    s: &mut Sink,
    per_force: f64,
    per_torque: f64,
    range: (f64, f64),
) {
    for (path, per, r, unit) in [
        ("counts_per_force", per_force, range.0, "N"),
        ("counts_per_torque", per_torque, range.1, "N m"),
    ] {
        if !s.has_error_under(path) && per * r > MAX_COUNTS {
            s.error(
                path,
                format!(
                    "{path} {} x the range {} {unit} = {} counts, more than the 32-bit RDT record holds ({})",
                    num(per),
                    num(r),
                    num(per * r),
                    num(MAX_COUNTS)
                ),
                format!(
                    "at most {} counts per {unit} for this range (the Net F/T's XML page gives cfgcpf / cfgcpt)",
                    num((MAX_COUNTS / r).floor())
                ),
            );
        }
    }
}

/// `host:port` with a non-empty host and a port 1..=65535.
fn is_host_port(a: &str) -> bool {
    a.rsplit_once(':')
        .is_some_and(|(h, port)| !h.is_empty() && port.parse::<u16>().is_ok_and(|p| p > 0))
}

/// Each network address is host:port.
pub(crate) fn network_addresses(s: &mut Sink, addresses: &[(&str, &str)]) {
    for (p, a) in addresses {
        if !is_host_port(a) {
            s.error(
                p,
                format!("`{a}` is not a host:port address"),
                "write e.g. \"192.168.0.10:49938\"",
            );
        }
    }
}

/// URL schemes OpenCV's `VideoCapture` opens as network streams (FFmpeg backend).
pub const CAMERA_URL_SCHEMES: [&str; 4] = ["rtsp", "rtsps", "http", "https"];
/// Scheme of the simulated cell's camera stream (`hw::camera::SimCameraFeed`).
pub const SIM_CAMERA_SCHEME: &str = "softcut-sim";
/// Longest camera source text (a path or a URL).
pub const MAX_CAMERA_SOURCE_CHARS: usize = 4096;

/// What is wrong with a camera source text, and what is allowed instead.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SourceProblem {
    pub message: String,
    pub help: String,
}

impl std::fmt::Display for SourceProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} ({})", self.message, self.help)
    }
}

impl std::error::Error for SourceProblem {}

/// What a camera source may be, for messages.
pub const CAMERA_SOURCE_ALLOWED: &str = "a device index (0), a video file relative to this file \
     (cut.avi, frames/frame_%04d.png), rtsp:// rtsps:// http:// https:// URLs, or \
     softcut-sim://HOST:PORT";

/// The camera source a text names (a calibration's `source`, a connection file's or a command
/// line's camera): digits only are a device index within the camera table's `source` row of
/// `plan::bounds`, `softcut-sim://HOST:PORT` the simulated cell's stream, an `rtsp://`,
/// `rtsps://`, `http://` or `https://` URL a stream, anything else a video file or image
/// sequence, a relative path joined to `base` (the folder of the file that names it).
pub fn parse_camera_source(
    text: &str,
    base: &std::path::Path,
) -> Result<model::CameraSource, SourceProblem> {
    use model::CameraSource;
    let problem = |message: String, help: &str| SourceProblem {
        message,
        help: help.to_string(),
    };
    let allowed = CAMERA_SOURCE_ALLOWED;
    if text.trim().is_empty() {
        return Err(problem("the camera source is empty".into(), allowed));
    }
    if text.chars().count() > MAX_CAMERA_SOURCE_CHARS {
        return Err(problem(
            format!("the camera source is longer than {MAX_CAMERA_SOURCE_CHARS} characters"),
            allowed,
        ));
    }
    if text.chars().any(char::is_control) {
        return Err(problem(
            "the camera source contains a control character".into(),
            allowed,
        ));
    }
    let digits = text.trim();
    if digits.chars().all(|c| c.is_ascii_digit()) {
        let bound = super::bounds::table()
            .iter()
            .find(|b| b.kind == super::SchemaKind::Camera && b.path == "source");
        let (lo, hi) = bound.map_or((0.0, 99.0), |b| (b.min, b.max));
        return match digits.parse::<u32>() {
            Ok(i) if (lo..=hi).contains(&f64::from(i)) => Ok(CameraSource::Device(i)),
            _ => Err(problem(
                format!(
                    "device index {digits} is outside {} to {}",
                    num(lo),
                    num(hi)
                ),
                "a device index: /dev/video0 to /dev/video99",
            )),
        };
    }
    if let Some((scheme, rest)) = text.split_once("://") {
        let scheme = scheme.to_ascii_lowercase();
        if scheme == SIM_CAMERA_SCHEME {
            if !is_host_port(rest) {
                return Err(problem(
                    format!("`{rest}` after {SIM_CAMERA_SCHEME}:// is not a host:port address"),
                    "write e.g. \"softcut-sim://127.0.0.1:49950\"",
                ));
            }
            return Ok(CameraSource::SimCell(rest.to_string()));
        }
        if CAMERA_URL_SCHEMES.contains(&scheme.as_str()) {
            if rest.is_empty() || rest.starts_with('/') {
                return Err(problem(format!("`{text}` names no host"), allowed));
            }
            return Ok(CameraSource::Url(text.to_string()));
        }
        return Err(problem(
            format!("`{scheme}://` is not a camera source softcut opens"),
            allowed,
        ));
    }
    let rel = std::path::Path::new(text);
    Ok(CameraSource::File(if rel.is_relative() {
        base.join(rel)
    } else {
        rel.to_path_buf()
    }))
}

/// The camera's `source` is a device index (bounded by `plan::bounds`), or a text
/// [`parse_camera_source`] reads (relative to the calibration file's folder); a quoted number
/// is refused (a device index is written without quotes). A file that does not exist (yet) is
/// a warning: only `softcut run` opens it. On an error the default source is returned (the sink
/// has the error, so the model is not used).
///
/// `P` is the field's path: `source` in the camera calibration, `camera` in a cell-connection
/// file (whose relative paths are then relative to that file).
/// `path` with each `dir/..` pair removed, without touching the file system: the same file
/// named the same way whichever plan's folder it was reached from (`tasks/../calibrations/x` is
/// `calibrations/x`).
fn lexically_normal(path: &std::path::Path) -> std::path::PathBuf {
    use std::path::Component;
    let mut out = std::path::PathBuf::new();
    for c in path.components() {
        match c {
            Component::ParentDir
                if matches!(out.components().next_back(), Some(Component::Normal(_))) =>
            {
                out.pop();
            }
            Component::CurDir => {}
            other => out.push(other),
        }
    }
    out
}

pub(crate) fn camera_source(s: &mut Sink, P: &str, raw: &CameraSourceFile) -> model::CameraSource {
    use model::CameraSource;
    let text = match raw {
        CameraSourceFile::Device(i) => {
            return CameraSource::Device(u32::try_from(*i).unwrap_or(0));
        }
        CameraSourceFile::Text(t) => t.as_str(),
    };
    let quoted_number = !text.trim().is_empty() && text.trim().chars().all(|c| c.is_ascii_digit());
    if quoted_number {
        s.error(
            P,
            format!("`{text}` is a quoted number: a file of that name is not meant"),
            format!(
                "write a device index without quotes: source: {}",
                text.trim()
            ),
        );
        return CameraSource::default();
    }
    let base = s.file.parent().map(|p| p.to_path_buf()).unwrap_or_default();
    let path = match parse_camera_source(text, &base) {
        Ok(CameraSource::File(path)) => path,
        Ok(other) => return other,
        Err(p) => {
            s.error(P, p.message, p.help);
            return CameraSource::default();
        }
    };
    // An image sequence (`frame_%04d.png`) is a pattern: its folder must exist.
    let sequence = path
        .file_name()
        .is_some_and(|n| n.to_string_lossy().contains('%'));
    let probe = if sequence {
        path.parent().map(|p| p.to_path_buf()).unwrap_or_default()
    } else {
        path.clone()
    };
    let exists = if probe.as_os_str().is_empty() {
        true
    } else {
        probe.exists()
    };
    if !exists {
        s.warning(
            P,
            format!(
                "{} {} does not exist: `softcut run` cannot open it",
                if sequence {
                    "the image sequence's folder"
                } else {
                    "video file"
                },
                lexically_normal(&probe).display()
            ),
            "paths are relative to the camera calibration file",
        );
    }
    CameraSource::File(path)
}

#[cfg(test)]
mod tests {
    use super::*;
    use model::CameraSource;
    use std::path::{Path, PathBuf};

    #[test]
    fn paths_are_named_without_dir_dot_dot_pairs() {
        for (raw, want) in [
            ("/p/tasks/../calibrations/1 mm", "/p/calibrations/1 mm"),
            ("/p/./a/b/../../c", "/p/c"),
            ("../x", "../x"),
            ("a/../../x", "../x"),
        ] {
            assert_eq!(
                lexically_normal(Path::new(raw)),
                PathBuf::from(want),
                "{raw}"
            );
        }
    }

    #[test]
    fn a_camera_source_text_names_one_source_or_says_what_is_wrong() {
        let base = Path::new("/cell/calibrations");
        let ok = |t: &str| parse_camera_source(t, base).unwrap_or_else(|e| panic!("{t}: {e}"));
        assert_eq!(ok("0"), CameraSource::Device(0));
        assert_eq!(ok(" 99 "), CameraSource::Device(99));
        assert_eq!(
            ok("softcut-sim://127.0.0.1:49950"),
            CameraSource::SimCell("127.0.0.1:49950".into())
        );
        assert_eq!(
            ok("RTSP://10.0.0.5/1"),
            CameraSource::Url("RTSP://10.0.0.5/1".into())
        );
        assert_eq!(
            ok("clips/cut.avi"),
            CameraSource::File(PathBuf::from("/cell/calibrations/clips/cut.avi"))
        );
        assert_eq!(
            ok("/data/frame_%04d.png"),
            CameraSource::File(PathBuf::from("/data/frame_%04d.png"))
        );
        let bad = |t: &str| parse_camera_source(t, base).expect_err(t).message;
        assert!(bad("100").contains("device index 100 is outside 0 to 99"));
        assert!(bad("99999999999").contains("outside 0 to 99"));
        assert!(bad("  ").contains("empty"));
        assert!(bad("softcut-sim://localhost").contains("not a host:port"));
        assert!(bad("softcut-sim://h:0").contains("not a host:port"));
        assert!(bad("http:///x").contains("names no host"));
        assert!(bad("ftp://cam/1").contains("`ftp://` is not a camera source"));
        assert!(bad("a\u{7}.avi").contains("control character"));
        assert!(bad(&"a".repeat(MAX_CAMERA_SOURCE_CHARS + 1)).contains("longer than 4096"));
    }
}
