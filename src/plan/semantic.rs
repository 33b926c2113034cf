//! Semantic checks (ranges, geometry, consistency) and the conversion of the file types to the SI
//! model. Every check names the field path; positions come from the located tree.
#![allow(non_snake_case)]

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3, Vector6};

use super::model::*;
use super::raw::{self, CoefficientOrder, InterpolationKind};
use super::{read_file, Diagnostic, FileError, SchemaKind, Severity, Sink};

/// Plausible-range limits used by the semantic checks (SI).
pub mod bounds {
    /// Largest cutting angle theta accepted (rad): 60 deg.
    pub const MAX_CUTTING_ANGLE: f64 = std::f64::consts::PI / 3.0;
    /// Largest pulling force magnitude (N).
    pub const MAX_PULL_FORCE: f64 = 30.0;
    /// Largest pulling torque magnitude (N m).
    pub const MAX_PULL_TORQUE: f64 = 5.0;
    /// Largest force limit (N).
    pub const MAX_FORCE_LIMIT: f64 = 150.0;
    /// Largest feed (m/s).
    pub const MAX_FEED: f64 = 0.1;
    /// Largest block dimension (m).
    pub const MAX_BLOCK: f64 = 1.0;
    /// Largest k_z ((m/s)/N).
    pub const MAX_KZ: f64 = 0.1;
    /// Largest curve degree.
    pub const MAX_DEGREE: usize = 7;
}

/// Outcome of loading one plan: the model when valid, and every diagnostic (warnings included).
pub(crate) struct Outcome {
    pub plan: Option<Plan>,
    pub diagnostics: Vec<Diagnostic>,
    pub unreadable: bool,
}

fn iso(p: &raw::Pose) -> Isometry3<f64> {
    let [x, y, z] = p.translation;
    let [r, pi, ya] = p.rpy;
    Isometry3::from_parts(
        Translation3::new(x.0, y.0, z.0),
        UnitQuaternion::from_euler_angles(r.0, pi.0, ya.0),
    )
}

fn v3<T: Copy>(a: &[T; 3], f: impl Fn(T) -> f64) -> Vector3<f64> {
    Vector3::new(f(a[0]), f(a[1]), f(a[2]))
}

/// Evaluate y(x) = sum c_k x^k (ascending coefficients), Horner.
fn poly(c: &[f64], x: f64) -> f64 {
    c.iter().rev().fold(0.0, |acc, &a| acc * x + a)
}

/// Check `lo < v <= hi` style ranges with a located error.
fn range(s: &mut Sink, path: &str, v: f64, lo: f64, lo_incl: bool, hi: f64, what: &str) {
    let below = if lo_incl { v < lo } else { v <= lo };
    if !v.is_finite() || below || v > hi {
        let l = if lo_incl { "[" } else { "(" };
        s.error(
            path,
            format!("{what} {v} is outside the plausible range {l}{lo}, {hi}]"),
            format!("use a value in {l}{lo}, {hi}] (SI units)"),
        );
    }
}

fn positive(s: &mut Sink, path: &str, v: f64, hi: f64) {
    range(s, path, v, 0.0, false, hi, "value")
}

pub(crate) fn load_plan(path: &Path) -> Outcome {
    let (file, tree) = match read_file::<raw::PlanFile>(path, SchemaKind::Plan) {
        Ok(v) => v,
        Err(FileError::Unreadable(d)) => {
            return Outcome {
                plan: None,
                diagnostics: vec![d],
                unreadable: true,
            }
        }
        Err(FileError::Invalid(mut ds)) => {
            let more = salvage(path, &ds);
            ds.extend(more);
            return Outcome {
                plan: None,
                diagnostics: ds,
                unreadable: false,
            };
        }
    };
    let mut s = Sink {
        file: path.to_path_buf(),
        tree: Some(&tree),
        out: Vec::new(),
    };
    let name = path
        .file_stem()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_else(|| "plan".into());
    let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
    let plan = check_plan(&mut s, &file, name, &base, &[]);
    let has_errors = s.out.iter().any(|d| d.severity == Severity::Error);
    Outcome {
        plan: if has_errors { None } else { plan },
        diagnostics: s.out,
        unreadable: false,
    }
}

/// Top-level sections of a plan file.
const SECTIONS: [&str; 11] = [
    "version",
    "object",
    "curve",
    "passages",
    "cutting_angle",
    "force",
    "vision",
    "tracking",
    "pull",
    "limits",
    "calibration",
];

/// After structural errors, still run the semantic checks of the sections that are structurally
/// sound, so one run reports every problem: failed sections are stood in for by the paper's plan
/// (compiled in), checks that involve a stand-in are skipped, and no diagnostic about a stand-in
/// is kept.
fn salvage(path: &Path, structural: &[Diagnostic]) -> Vec<Diagnostic> {
    let mut failed: Vec<&str> = Vec::new();
    for d in structural {
        let head = d.path.split(['.', '[']).next().unwrap_or("");
        match SECTIONS.iter().find(|s| **s == head) {
            Some(sec) => failed.push(sec),
            None if head.is_empty() => return Vec::new(),
            None => {}
        }
    }
    let Ok(bytes) = super::read_bounded(path) else {
        return Vec::new();
    };
    let Ok(tree) = super::yaml::parse(&bytes) else {
        return Vec::new();
    };
    let Ok(stand_in_tree) = super::yaml::parse(include_bytes!("../../tasks/foam-block.yaml"))
    else {
        return Vec::new();
    };
    let file_json = super::check::to_json(&tree);
    let stand_in = super::check::to_json(&stand_in_tree);
    let mut merged = serde_json::Map::new();
    for sec in SECTIONS {
        let from = if failed.contains(&sec) {
            &stand_in
        } else {
            &file_json
        };
        if let Some(v) = from.get(sec) {
            merged.insert(sec.to_string(), v.clone());
        }
    }
    let Ok(file) = serde_json::from_value::<raw::PlanFile>(serde_json::Value::Object(merged))
    else {
        return Vec::new();
    };
    let mut s = Sink {
        file: path.to_path_buf(),
        tree: Some(&tree),
        out: Vec::new(),
    };
    let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
    let _ = check_plan(&mut s, &file, String::new(), &base, &failed);
    s.out
        .into_iter()
        .filter(|d| {
            let head = d.path.split(['.', '[']).next().unwrap_or("");
            d.file != path || !failed.contains(&head)
        })
        .collect()
}

fn check_plan(
    s: &mut Sink,
    f: &raw::PlanFile,
    name: String,
    base: &Path,
    failed: &[&str],
) -> Option<Plan> {
    let ok = |sec: &str| !failed.contains(&sec);
    let obj_ok = ok("object");
    // ---- object
    let size = v3(&f.object.size, |l| l.0);
    for (i, v) in size.iter().enumerate() {
        range(
            s,
            &format!("object.size[{i}]"),
            *v,
            0.0,
            false,
            bounds::MAX_BLOCK,
            "block dimension",
        );
    }
    let (length, width, height) = (size.x, size.y, size.z);
    let m = &f.object.markers;
    positive(s, "object.markers.spacing", m.spacing.0, 0.1);
    positive(s, "object.markers.diameter", m.diameter.0, 0.02);
    if m.offset.0.abs() <= m.diameter.0 {
        s.error(
            "object.markers.offset",
            format!(
                "marker offset {} m puts the dots on the cut line",
                m.offset.0
            ),
            "the dots sit beside the cut line: |offset| must exceed the dot diameter",
        );
    }
    let mat = &f.object.material;
    positive(s, "object.material.toughness", mat.toughness.0, 1e5);
    positive(s, "object.material.stiffness", mat.stiffness.0, 1e9);
    range(
        s,
        "object.material.friction_shear",
        mat.friction_shear.0,
        0.0,
        true,
        1e6,
        "shear stress",
    );
    range(
        s,
        "object.material.contact_length",
        mat.contact_length.0,
        0.0,
        true,
        0.1,
        "contact length",
    );
    range(
        s,
        "object.material.pull_contact_reduction",
        mat.pull_contact_reduction,
        0.0,
        true,
        5.0,
        "contact reduction",
    );
    positive(
        s,
        "object.material.deformation_tolerance",
        mat.deformation_tolerance.0,
        0.1,
    );
    range(
        s,
        "object.material.pull_deformation",
        mat.pull_deformation.0,
        0.0,
        true,
        0.05,
        "deformation",
    );
    let pe = &mat.placement_error;
    range(
        s,
        "object.material.placement_error.dx",
        pe.dx.0,
        -0.05,
        true,
        0.05,
        "placement error",
    );
    range(
        s,
        "object.material.placement_error.dy",
        pe.dy.0,
        -0.05,
        true,
        0.05,
        "placement error",
    );
    range(
        s,
        "object.material.placement_error.yaw",
        pe.yaw.0,
        -0.2,
        true,
        0.2,
        "placement yaw",
    );
    for (i, r) in mat.regions.iter().enumerate() {
        let p = format!("object.material.regions[{i}]");
        if r.from.0 >= r.to.0 {
            s.error(
                &format!("{p}.to"),
                "region ends before it starts",
                "`to` must be greater than `from`",
            );
        }
        if r.from.0 < 0.0 || r.to.0 > length {
            s.error(
                &p,
                "region lies outside the block",
                format!("keep from/to within 0..{length} m (block length)"),
            );
        }
        positive(s, &format!("{p}.toughness"), r.toughness.0, 1e5);
    }

    // ---- curve (eqs. 9-10)
    let c = &f.curve;
    let mut coefficients = c.coefficients.clone();
    if c.order == CoefficientOrder::Descending {
        coefficients.reverse();
    }
    if coefficients.is_empty() || coefficients.len() > bounds::MAX_DEGREE + 1 {
        s.error(
            "curve.coefficients",
            format!(
                "{} coefficients: the degree must be 0 to {}",
                coefficients.len(),
                bounds::MAX_DEGREE
            ),
            "give between 1 and 8 coefficients",
        );
    }
    if let Some(i) = c.coefficients.iter().position(|a| !a.is_finite()) {
        s.error(
            &format!("curve.coefficients[{i}]"),
            "coefficient is not finite",
            "use finite numbers",
        );
    }
    let (b, a) = (c.start.0, c.end.0);
    if b >= a {
        s.error(
            "curve.end",
            format!("end a = {a} m is not after start b = {b} m"),
            "the cut runs from b to a with b < a",
        );
    }
    if b < 0.0 {
        s.error(
            "curve.start",
            format!("start b = {b} m is before the block (x < 0)"),
            "0 <= b < a <= block length",
        );
    }
    if obj_ok && a > length {
        s.error(
            "curve.end",
            format!("end a = {a} m is beyond the block length {length} m"),
            "0 <= b < a <= block length",
        );
    }
    if obj_ok
        && b < a
        && coefficients.len() <= bounds::MAX_DEGREE + 1
        && coefficients.iter().all(|x| x.is_finite())
    {
        let n = 400;
        let mut marker_warned = false;
        for k in 0..=n {
            let x = b + (a - b) * k as f64 / n as f64;
            let y = poly(&coefficients, x);
            if !(0.0..=width).contains(&y) {
                s.error(
                    "curve.coefficients",
                    format!("the curve leaves the block's top face at x = {x:.4} m (y = {y:.4} m, face spans 0..{width} m)"),
                    format!("check the coefficients and their order ({:?}); y must stay within 0..{width} m between b and a", c.order).to_lowercase(),
                );
                break;
            }
            let ym = y + m.offset.0;
            if !marker_warned && !(0.0..=width).contains(&ym) {
                marker_warned = true;
                s.warning(
                    "object.markers.offset",
                    format!("the marker row leaves the top face at x = {x:.4} m"),
                    "move the dots to the other side of the curve or closer to it",
                );
            }
        }
    }

    // ---- passages
    let pa = &f.passages;
    range(
        s,
        "passages.feed",
        pa.feed.0,
        0.0,
        false,
        bounds::MAX_FEED,
        "feed",
    );
    let interpolation = match pa.interpolation.kind {
        InterpolationKind::ConstantFeed => {
            let ramp = pa.interpolation.ramp.map(|r| r.0).unwrap_or(0.0);
            range(
                s,
                "passages.interpolation.ramp",
                ramp,
                0.0,
                true,
                5.0,
                "ramp",
            );
            Interpolation::ConstantFeed { ramp_s: ramp }
        }
        InterpolationKind::Quintic => {
            if pa.interpolation.ramp.is_some() {
                s.warning(
                    "passages.interpolation.ramp",
                    "`ramp` is ignored by the quintic interpolation",
                    "remove it or use kind: constant_feed",
                );
            }
            Interpolation::Quintic
        }
    };
    if pa.depths.is_empty() {
        s.error(
            "passages.depths",
            "the depth schedule is empty",
            "list the depth of each passage, e.g. [\"5 mm\", \"10 mm\"]",
        );
    }
    let mut prev = 0.0;
    for (i, d) in pa.depths.iter().enumerate() {
        let p = format!("passages.depths[{i}]");
        if d.0 <= 0.0 || (obj_ok && d.0 > height) {
            s.error(
                &p,
                format!(
                    "depth {} m is outside the block height (0, {height}] m",
                    d.0
                ),
                "depths are metres below the top surface, up to the block height",
            );
        } else if d.0 < prev {
            s.error(
                &p,
                format!(
                    "depth {} m is shallower than the previous passage's {prev} m",
                    d.0
                ),
                "the depth schedule must be non-decreasing",
            );
        }
        prev = prev.max(d.0);
    }
    if pa.max_passages == 0 || pa.max_passages > 1000 {
        s.error(
            "passages.max_passages",
            format!("max_passages {} is outside 1..1000", pa.max_passages),
            "the paper's experiment used about 20 passages",
        );
    } else if (pa.max_passages as usize) < pa.depths.len() {
        s.warning(
            "passages.max_passages",
            format!(
                "only {} of the {} scheduled depths can be used",
                pa.max_passages,
                pa.depths.len()
            ),
            "raise max_passages or shorten the schedule",
        );
    }
    positive(s, "passages.approach_height", pa.approach_height.0, 0.3);
    positive(s, "passages.travel_speed", pa.travel_speed.0, 0.25);

    // ---- angle, controllers
    let theta = f.cutting_angle.0;
    if !(0.0..=bounds::MAX_CUTTING_ANGLE).contains(&theta) {
        s.error(
            "cutting_angle",
            format!(
                "cutting angle {:.2} deg is outside 0..60 deg",
                theta.to_degrees()
            ),
            "theta is a rotation about y_T of 0 to 60 deg (the paper gives no value; tasks/foam-block.yaml uses 5 deg)",
        );
    }
    let fo = &f.force;
    range(s, "force.k_z", fo.k_z.0, 0.0, false, bounds::MAX_KZ, "k_z");
    range(
        s,
        "force.filter_cutoff",
        fo.filter_cutoff.0,
        0.0,
        false,
        500.0,
        "cutoff",
    );
    positive(s, "force.max_slice_speed", fo.max_slice_speed.0, 0.1);
    let vi = &f.vision;
    positive(s, "vision.k_p", vi.k_p.0, 50.0);
    positive(s, "vision.k_r", vi.k_r.0, 50.0);
    if vi.lookahead.is_empty() {
        s.error(
            "vision.lookahead",
            "no look-ahead points",
            "give the distances ahead of the blade, e.g. [\"10 mm\", \"20 mm\", \"30 mm\"]",
        );
    }
    for (i, l) in vi.lookahead.iter().enumerate() {
        positive(s, &format!("vision.lookahead[{i}]"), l.0, 0.2);
    }
    if vi.min_points < 3 {
        s.error(
            "vision.min_points",
            format!("min_points {} is below 3", vi.min_points),
            "the line fit of eq. 18 needs at least 3 points",
        );
    }
    range(
        s,
        "vision.camera_rate",
        vi.camera_rate.0,
        0.0,
        false,
        1000.0,
        "camera rate",
    );
    positive(s, "vision.max_age", vi.max_age.0, 2.0);
    if vi.camera_rate.0 > 0.0 && vi.max_age.0 < 1.0 / vi.camera_rate.0 {
        s.error(
            "vision.max_age",
            format!(
                "max_age {} s is shorter than one camera frame ({:.4} s)",
                vi.max_age.0,
                1.0 / vi.camera_rate.0
            ),
            "allow at least one frame period",
        );
    }
    positive(s, "tracking.k_position", f.tracking.k_position.0, 100.0);
    positive(
        s,
        "tracking.k_orientation",
        f.tracking.k_orientation.0,
        100.0,
    );

    // ---- pull (eqs. 7-8)
    let pu = &f.pull;
    let force = v3(&pu.force, |x| x.0);
    let torque = v3(&pu.torque, |x| x.0);
    if force.norm() > bounds::MAX_PULL_FORCE {
        s.error(
            "pull.force",
            format!(
                "pull magnitude {:.2} N exceeds {} N",
                force.norm(),
                bounds::MAX_PULL_FORCE
            ),
            "the paper pulls with a few newtons",
        );
    } else if ok("limits") && force.norm() > f.limits.max_force.0 {
        s.error(
            "pull.force",
            format!(
                "pull magnitude {:.2} N exceeds limits.max_force {} N",
                force.norm(),
                f.limits.max_force.0
            ),
            "lower the pull or raise limits.max_force",
        );
    }
    if torque.norm() > bounds::MAX_PULL_TORQUE {
        s.error(
            "pull.torque",
            format!(
                "pull torque {:.2} N m exceeds {} N m",
                torque.norm(),
                bounds::MAX_PULL_TORQUE
            ),
            "usually zero",
        );
    }
    for i in 0..3 {
        positive(
            s,
            &format!("pull.stiffness.linear[{i}]"),
            pu.stiffness.linear[i].0,
            1e5,
        );
        positive(
            s,
            &format!("pull.stiffness.angular[{i}]"),
            pu.stiffness.angular[i].0,
            1e3,
        );
    }
    range(
        s,
        "pull.damping_ratio",
        pu.damping_ratio,
        0.0,
        false,
        2.0,
        "damping ratio",
    );
    let g = v3(&pu.grasp.translation, |x| x.0);
    let tol = 0.02;
    if obj_ok
        && (g.x < -tol
            || g.x > length + tol
            || g.y < -tol
            || g.y > width + tol
            || g.z < -tol
            || g.z > height + tol)
    {
        s.error(
            "pull.grasp.translation",
            format!(
                "grasp point ({:.3}, {:.3}, {:.3}) m is not on the block",
                g.x, g.y, g.z
            ),
            "the hooks grasp the block: keep the point within its size (object frame)",
        );
    }

    // ---- limits
    let li = &f.limits;
    range(
        s,
        "limits.max_force",
        li.max_force.0,
        0.0,
        false,
        bounds::MAX_FORCE_LIMIT,
        "force limit",
    );
    range(
        s,
        "limits.joint_margin",
        li.joint_margin.0,
        0.0,
        true,
        0.5,
        "joint margin",
    );
    range(
        s,
        "limits.velocity_scale",
        li.velocity_scale,
        0.0,
        false,
        1.0,
        "velocity scale",
    );
    positive(s, "limits.max_sensor_age", li.max_sensor_age.0, 0.1);
    let wmin = v3(&li.workspace.min, |x| x.0);
    let wmax = v3(&li.workspace.max, |x| x.0);
    for i in 0..3 {
        if wmin[i] >= wmax[i] {
            s.error(
                &format!("limits.workspace.max[{i}]"),
                "workspace max is not above min on this axis",
                "max must exceed min on every axis",
            );
        }
    }
    let deepest = pa.depths.iter().map(|d| d.0).fold(0.0, f64::max);
    if b < a && obj_ok && ok("curve") && ok("passages") {
        // The deepest passage runs out past the curve's end along its tangent (the tilted edge
        // must leave the cut surface): trajectory::run_out.
        let slope: f64 = coefficients
            .iter()
            .enumerate()
            .skip(1)
            .map(|(k, c)| k as f64 * c * a.powi(k as i32 - 1))
            .sum();
        let run_out = crate::trajectory::run_out(deepest, theta);
        let n = (1.0 + slope * slope).sqrt();
        let end = Vector3::new(a, poly(&coefficients, a), height - deepest);
        let corners = [
            Vector3::new(b, poly(&coefficients, b), height + pa.approach_height.0),
            end,
            end + Vector3::new(1.0 / n, slope / n, 0.0) * run_out,
        ];
        if corners
            .iter()
            .any(|p| (0..3).any(|i| !(p[i] >= wmin[i] && p[i] <= wmax[i])))
        {
            s.error("limits.workspace", "the cut (from the approach height down to the deepest passage, and its run-out past the curve's end) leaves the workspace box", "widen the box or move the curve");
        }
    }

    // ---- calibrations
    if !ok("calibration") {
        return None;
    }
    let cal = &f.calibration;
    let cell = load_cal(s, base, "calibration.cell", &cal.cell, check_cell);
    let cutter = load_cal(s, base, "calibration.cutter", &cal.cutter, check_robot);
    let puller = load_cal(s, base, "calibration.puller", &cal.puller, check_robot);
    let camera = load_cal(s, base, "calibration.camera", &cal.camera, check_camera);
    let force_sensor = load_cal(
        s,
        base,
        "calibration.force_sensor",
        &cal.force_sensor,
        check_force_sensor,
    );

    let mut calibration_files: Vec<PathBuf> = Vec::new();
    for rel in [
        &cal.cell,
        &cal.cutter,
        &cal.puller,
        &cal.camera,
        &cal.force_sensor,
    ] {
        let p = base.join(rel);
        if !calibration_files.contains(&p) {
            calibration_files.push(p);
        }
    }

    Some(Plan {
        name,
        calibration_files,
        object: ObjectSpec {
            size,
            X_WO: iso(&f.object.pose),
            markers: MarkerSpec {
                offset_m: m.offset.0,
                spacing_m: m.spacing.0,
                diameter_m: m.diameter.0,
            },
            material: MaterialSpec {
                toughness_n_per_m: mat.toughness.0,
                regions: mat
                    .regions
                    .iter()
                    .map(|r| ToughnessRegion {
                        x_from_m: r.from.0,
                        x_to_m: r.to.0,
                        toughness_n_per_m: r.toughness.0,
                    })
                    .collect(),
                stiffness_n_per_m2: mat.stiffness.0,
                friction_shear_pa: mat.friction_shear.0,
                contact_length_m: mat.contact_length.0,
                pull_contact_reduction: mat.pull_contact_reduction,
                deformation_tolerance_m: mat.deformation_tolerance.0,
                pull_deformation_m: mat.pull_deformation.0,
                placement_error: PlacementError {
                    dx_m: pe.dx.0,
                    dy_m: pe.dy.0,
                    yaw_rad: pe.yaw.0,
                },
            },
        },
        curve: CurveSpec {
            coefficients,
            x_start_m: b,
            x_end_m: a,
        },
        passages: PassageSpec {
            feed_m_s: pa.feed.0,
            interpolation,
            depths_m: pa.depths.iter().map(|d| d.0).collect(),
            max_passages: pa.max_passages as usize,
            approach_height_m: pa.approach_height.0,
            travel_speed_m_s: pa.travel_speed.0,
        },
        cutting_angle_rad: theta,
        force: ForceControlSpec {
            k_z: fo.k_z.0,
            filter_cutoff_hz: fo.filter_cutoff.0,
            max_slice_speed_m_s: fo.max_slice_speed.0,
        },
        vision: VisionControlSpec {
            k_p: vi.k_p.0,
            k_r: vi.k_r.0,
            lookahead_m: vi.lookahead.iter().map(|l| l.0).collect(),
            min_points: vi.min_points as usize,
            camera_rate_hz: vi.camera_rate.0,
            max_age_s: vi.max_age.0,
        },
        tracking: TrackingSpec {
            k_position: f.tracking.k_position.0,
            k_orientation: f.tracking.k_orientation.0,
        },
        pull: PullSpec {
            wrench_O: Vector6::new(force.x, force.y, force.z, torque.x, torque.y, torque.z),
            stiffness: Vector6::new(
                pu.stiffness.linear[0].0,
                pu.stiffness.linear[1].0,
                pu.stiffness.linear[2].0,
                pu.stiffness.angular[0].0,
                pu.stiffness.angular[1].0,
                pu.stiffness.angular[2].0,
            ),
            damping_ratio: pu.damping_ratio,
            X_OG: iso(&pu.grasp),
        },
        limits: LimitsSpec {
            max_force_n: li.max_force.0,
            joint_margin_rad: li.joint_margin.0,
            velocity_scale: li.velocity_scale,
            workspace_min_O: wmin,
            workspace_max_O: wmax,
            max_sensor_age_s: li.max_sensor_age.0,
        },
        calibration: Calibration {
            cell: cell?,
            cutter: cutter?,
            puller: puller?,
            camera: camera?,
            force_sensor: force_sensor?,
        },
    })
}

trait CalFile: serde::de::DeserializeOwned {
    const KIND: SchemaKind;
}
impl CalFile for raw::CellFile {
    const KIND: SchemaKind = SchemaKind::Cell;
}
impl CalFile for raw::RobotFile {
    const KIND: SchemaKind = SchemaKind::Robot;
}
impl CalFile for raw::CameraFile {
    const KIND: SchemaKind = SchemaKind::Camera;
}
impl CalFile for raw::ForceSensorFile {
    const KIND: SchemaKind = SchemaKind::ForceSensor;
}

/// Load a referenced calibration file; its own problems are reported in that file, a missing
/// file at the plan's reference.
fn load_cal<R: CalFile, M>(
    s: &mut Sink,
    base: &Path,
    field: &str,
    rel: &str,
    check: fn(&mut Sink, &R) -> M,
) -> Option<M> {
    let path: PathBuf = base.join(rel);
    match read_file::<R>(&path, R::KIND) {
        Ok((raw, tree)) => {
            let mut cs = Sink {
                file: path.clone(),
                tree: Some(&tree),
                out: Vec::new(),
            };
            let model = check(&mut cs, &raw);
            let bad = cs.out.iter().any(|d| d.severity == Severity::Error);
            s.out.extend(cs.out);
            if bad {
                s.error(
                    field,
                    format!("calibration file `{rel}` is invalid"),
                    "see its diagnostics",
                );
                None
            } else {
                Some(model)
            }
        }
        Err(FileError::Unreadable(d)) => {
            s.error(
                field,
                format!(
                    "cannot read calibration file `{}`: {}",
                    path.display(),
                    d.message.trim_start_matches("cannot read file: ")
                ),
                "paths are relative to the plan file, e.g. ../calibrations/camera.yaml",
            );
            None
        }
        Err(FileError::Invalid(ds)) => {
            s.out.extend(ds);
            s.error(
                field,
                format!("calibration file `{rel}` is invalid"),
                "see its diagnostics",
            );
            None
        }
    }
}

fn check_cell(s: &mut Sink, c: &raw::CellFile) -> CellCalibration {
    positive(s, "control_period", c.control_period.0, 0.05);
    range(s, "joint_lag", c.joint_lag.0, 0.0, true, 1.0, "joint lag");
    for (p, a) in [
        ("network.cutter_fri", &c.network.cutter_fri),
        ("network.puller_fri", &c.network.puller_fri),
        ("network.netft", &c.network.netft),
    ] {
        let ok = a
            .rsplit_once(':')
            .is_some_and(|(h, port)| !h.is_empty() && port.parse::<u16>().is_ok_and(|p| p > 0));
        if !ok {
            s.error(
                p,
                format!("`{a}` is not a host:port address"),
                "write e.g. \"192.168.0.10:49938\"",
            );
        }
    }
    CellCalibration {
        X_WB_cutter: iso(&c.cutter_base),
        X_WB_puller: iso(&c.puller_base),
        X_FT_cutter: iso(&c.cutter_tool),
        X_FG_puller: iso(&c.puller_tool),
        control_period_s: c.control_period.0,
        joint_lag_s: c.joint_lag.0,
        cutter_fri: c.network.cutter_fri.clone(),
        puller_fri: c.network.puller_fri.clone(),
        netft: c.network.netft.clone(),
    }
}

fn check_robot(s: &mut Sink, r: &raw::RobotFile) -> RobotModel {
    if r.joints.len() != DOF {
        s.error(
            "joints",
            format!("{} joints, softcut drives {DOF}-joint arms", r.joints.len()),
            "give one MDH row per joint",
        );
    }
    let n = r.joints.len();
    let vecs: [(&str, Vec<f64>); 5] = [
        ("q_min", r.q_min.iter().map(|x| x.0).collect()),
        ("q_max", r.q_max.iter().map(|x| x.0).collect()),
        ("qd_max", r.qd_max.iter().map(|x| x.0).collect()),
        ("qdd_max", r.qdd_max.iter().map(|x| x.0).collect()),
        ("q_preferred", r.q_preferred.iter().map(|x| x.0).collect()),
    ];
    for (name, v) in &vecs {
        if v.len() != n {
            s.error(
                name,
                format!("{} values for {n} joints", v.len()),
                "give one value per joint",
            );
        }
    }
    let [(_, qmin), (_, qmax), (_, qd), (_, qdd), (_, qp)] = vecs;
    for i in 0..n.min(qmin.len()).min(qmax.len()) {
        if qmin[i] >= qmax[i] {
            s.error(
                &format!("q_max[{i}]"),
                "upper joint limit is not above the lower one",
                "q_min < q_max for every joint",
            );
        } else if let Some(&p) = qp.get(i) {
            if p < qmin[i] || p > qmax[i] {
                s.error(
                    &format!("q_preferred[{i}]"),
                    "preferred posture outside the joint limits",
                    "keep q_min <= q_preferred <= q_max",
                );
            }
        }
    }
    for (i, v) in qd.iter().enumerate() {
        positive(s, &format!("qd_max[{i}]"), *v, 20.0);
    }
    for (i, v) in qdd.iter().enumerate() {
        positive(s, &format!("qdd_max[{i}]"), *v, 500.0);
    }
    RobotModel {
        name: r.name.clone(),
        X_B0: iso(&r.base_offset),
        joints: r
            .joints
            .iter()
            .map(|j| MdhJoint {
                alpha: j.alpha.0,
                d: j.d.0,
                theta_offset: j.theta.map(|t| t.0).unwrap_or(0.0),
                r: j.r.0,
            })
            .collect(),
        X_NF: iso(&r.flange_offset),
        q_min: qmin,
        q_max: qmax,
        qd_max: qd,
        qdd_max: qdd,
        q_preferred: qp,
    }
}

fn check_camera(s: &mut Sink, c: &raw::CameraFile) -> CameraCalibration {
    let (w, h) = (c.image.width, c.image.height);
    if w == 0 || w > 10_000 {
        s.error(
            "image.width",
            format!("image width {w} px is implausible"),
            "1..10000 px",
        );
    }
    if h == 0 || h > 10_000 {
        s.error(
            "image.height",
            format!("image height {h} px is implausible"),
            "1..10000 px",
        );
    }
    let k = &c.intrinsics;
    positive(s, "intrinsics.fx", k.fx, 1e5);
    positive(s, "intrinsics.fy", k.fy, 1e5);
    range(
        s,
        "intrinsics.cx",
        k.cx,
        0.0,
        true,
        f64::from(w),
        "principal point x",
    );
    range(
        s,
        "intrinsics.cy",
        k.cy,
        0.0,
        true,
        f64::from(h),
        "principal point y",
    );
    for (i, d) in c.distortion.iter().enumerate() {
        range(
            s,
            &format!("distortion[{i}]"),
            *d,
            -10.0,
            true,
            10.0,
            "distortion coefficient",
        );
    }
    CameraCalibration {
        width: w,
        height: h,
        fx: k.fx,
        fy: k.fy,
        cx: k.cx,
        cy: k.cy,
        distortion: c.distortion,
        X_FC: iso(&c.hand_eye),
    }
}

fn check_force_sensor(s: &mut Sink, f: &raw::ForceSensorFile) -> ForceSensorCalibration {
    positive(s, "counts_per_force", f.counts_per_force, 1e9);
    positive(s, "counts_per_torque", f.counts_per_torque, 1e9);
    range(s, "noise", f.noise.0, 0.0, true, 10.0, "noise");
    range(s, "rate", f.rate.0, 0.0, false, 10_000.0, "rate");
    let b = &f.bias;
    ForceSensorCalibration {
        X_FS: iso(&f.mounting),
        counts_per_force: f.counts_per_force,
        counts_per_torque: f.counts_per_torque,
        bias: Vector6::new(
            b.force[0].0,
            b.force[1].0,
            b.force[2].0,
            b.torque[0].0,
            b.torque[1].0,
            b.torque[2].0,
        ),
        noise_n: f.noise.0,
        rate_hz: f.rate.0,
    }
}

fn validate_cal<R: CalFile, M>(path: &Path, check: fn(&mut Sink, &R) -> M) -> Outcome {
    match read_file::<R>(path, R::KIND) {
        Ok((raw, tree)) => {
            let mut cs = Sink {
                file: path.to_path_buf(),
                tree: Some(&tree),
                out: Vec::new(),
            };
            let _ = check(&mut cs, &raw);
            Outcome {
                plan: None,
                diagnostics: cs.out,
                unreadable: false,
            }
        }
        Err(FileError::Unreadable(d)) => Outcome {
            plan: None,
            diagnostics: vec![d],
            unreadable: true,
        },
        Err(FileError::Invalid(ds)) => Outcome {
            plan: None,
            diagnostics: ds,
            unreadable: false,
        },
    }
}

/// Validate a calibration file on its own (`softcut validate calibrations/camera.yaml`).
pub(crate) fn validate_calibration(path: &Path, kind: SchemaKind) -> Outcome {
    match kind {
        SchemaKind::Robot => validate_cal(path, check_robot),
        SchemaKind::Cell => validate_cal(path, check_cell),
        SchemaKind::Camera => validate_cal(path, check_camera),
        SchemaKind::ForceSensor => validate_cal(path, check_force_sensor),
        SchemaKind::Plan => load_plan(path),
    }
}
