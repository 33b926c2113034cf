//! Semantic checks and the conversion of the file types to the SI model: the physical bound of
//! every value (`plan::bounds`, one table), then the cross-field rules (`plan::rules`, one named
//! function each), every diagnostic located by field path in the file's tree.
#![allow(non_snake_case)]

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3, Vector6};

use super::model::*;
use super::raw::{self, CoefficientOrder, InterpolationKind};
use super::{
    bounds, parse_file, read_guarded, rules, sha256_hex, Diagnostic, Parsed, SchemaKind, Severity,
    Sink, SourceFile,
};

/// Outcome of loading one file: the plan when valid, every diagnostic (warnings included), and
/// the files read (each once).
pub(crate) struct Outcome {
    pub plan: Option<Plan>,
    pub diagnostics: Vec<Diagnostic>,
    pub unreadable: bool,
    pub files: Vec<SourceFile>,
}

impl Outcome {
    fn failed(diagnostics: Vec<Diagnostic>, unreadable: bool, files: Vec<SourceFile>) -> Self {
        Outcome {
            plan: None,
            diagnostics,
            unreadable,
            files,
        }
    }
}

/// The files of one load, each read once ([`read_guarded`]) however often it is referenced.
#[derive(Default)]
struct Reader {
    files: Vec<SourceFile>,
    refused: Vec<(PathBuf, String)>,
}

impl Reader {
    fn read(&mut self, path: &Path) -> Result<&[u8], String> {
        if let Some((_, e)) = self.refused.iter().find(|(p, _)| p == path) {
            return Err(e.clone());
        }
        if let Some(i) = self.files.iter().position(|f| f.path == path) {
            return Ok(&self.files[i].bytes);
        }
        match read_guarded(path) {
            Ok(bytes) => {
                self.files.push(SourceFile {
                    path: path.to_path_buf(),
                    sha256: sha256_hex(&bytes),
                    bytes,
                });
                Ok(self.files.last().map(|f| f.bytes.as_slice()).unwrap_or(&[]))
            }
            Err(e) => {
                self.refused.push((path.to_path_buf(), e.clone()));
                Err(e)
            }
        }
    }
}

fn unreadable(path: &Path, message: String) -> Diagnostic {
    Diagnostic {
        severity: Severity::Error,
        file: path.to_path_buf(),
        line: 1,
        column: 1,
        path: String::new(),
        message,
        help: None,
    }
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

/// Validate one file given on the command line: a plan, or a calibration recognised by its
/// modeline. Read once.
pub(crate) fn validate_path(path: &Path) -> Outcome {
    limited(validate_path_unlimited(path))
}

/// An outcome with at most [`super::MAX_DIAGNOSTICS_PER_FILE`] diagnostics a file.
fn limited(mut o: Outcome) -> Outcome {
    o.diagnostics = super::limit_per_file(std::mem::take(&mut o.diagnostics));
    o
}

fn validate_path_unlimited(path: &Path) -> Outcome {
    let mut reader = Reader::default();
    let kind = match reader.read(path) {
        Ok(bytes) => super::kind_of_bytes(bytes),
        Err(e) => return Outcome::failed(vec![unreadable(path, e)], true, Vec::new()),
    };
    match kind {
        SchemaKind::Plan => load_plan_with(path, None, reader),
        SchemaKind::Robot => validate_cal(path, &mut reader, check_robot),
        SchemaKind::Cell => validate_cal(path, &mut reader, check_cell),
        SchemaKind::Camera => validate_cal(path, &mut reader, check_camera),
        SchemaKind::ForceSensor => validate_cal(path, &mut reader, check_force_sensor),
        SchemaKind::Connection => validate_cal(path, &mut reader, super::connection::check),
    }
}

pub(crate) fn load_plan(path: &Path) -> Outcome {
    limited(load_plan_with(path, None, Reader::default()))
}

/// [`load_plan`] with the plan's calibration references resolved from `base` instead of the
/// plan's directory (a plan copied out of its repository, e.g. by `git difftool`).
pub(crate) fn load_plan_from(path: &Path, base: &Path) -> Outcome {
    limited(load_plan_with(path, Some(base), Reader::default()))
}

/// [`load_plan_from`] of a plan whose text is given (a candidate of `softcut tune`, written by
/// rewriting scalars of the plan at `path`): diagnostics name `path`; its calibration files are
/// read from disk, relative to `base`.
pub(crate) fn load_plan_text(path: &Path, bytes: Vec<u8>, base: &Path) -> Outcome {
    let mut reader = Reader::default();
    reader.files.push(SourceFile {
        path: path.to_path_buf(),
        sha256: sha256_hex(&bytes),
        bytes,
    });
    limited(load_plan_with(path, Some(base), reader))
}

fn load_plan_with(path: &Path, base_override: Option<&Path>, mut reader: Reader) -> Outcome {
    let bytes = match reader.read(path) {
        Ok(b) => b.to_vec(),
        Err(e) => return Outcome::failed(vec![unreadable(path, e)], true, reader.files),
    };
    let (file, tree) = match parse_file::<raw::PlanFile>(path, &bytes, SchemaKind::Plan) {
        Parsed::Ok(file, tree) => (file, tree),
        Parsed::Structural(mut ds, tree) => {
            let more = salvage(path, &tree, &ds, &mut reader);
            ds.extend(more);
            return Outcome::failed(ds, false, reader.files);
        }
        Parsed::Fatal(ds) => return Outcome::failed(ds, false, reader.files),
    };
    let mut s = Sink::new(path, Some(&tree));
    let name = path
        .file_stem()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_else(|| "plan".into());
    let base = match base_override {
        Some(b) => b.to_path_buf(),
        None => path.parent().map(Path::to_path_buf).unwrap_or_default(),
    };
    let plan = check_plan(&mut s, &file, name, &base, &[], &mut reader);
    let has_errors = s.has_errors();
    Outcome {
        plan: if has_errors { None } else { plan },
        diagnostics: s.finish(),
        unreadable: false,
        files: reader.files,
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
fn salvage(
    path: &Path,
    tree: &super::yaml::Node,
    structural: &[Diagnostic],
    reader: &mut Reader,
) -> Vec<Diagnostic> {
    let mut failed: Vec<&str> = Vec::new();
    for d in structural {
        let head = d.path.split(['.', '[']).next().unwrap_or("");
        match SECTIONS.iter().find(|s| **s == head) {
            Some(sec) => failed.push(sec),
            None if head.is_empty() => return Vec::new(),
            None => {}
        }
    }
    let Ok(stand_in_tree) = super::yaml::parse(include_bytes!("../../tasks/foam-block.yaml"))
    else {
        return Vec::new();
    };
    let file_json = super::check::to_json(tree);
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
    let mut s = Sink::new(path, Some(tree));
    let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
    let _ = check_plan(&mut s, &file, String::new(), &base, &failed, reader);
    s.finish()
        .into_iter()
        .filter(|d| {
            let head = d.path.split(['.', '[']).next().unwrap_or("");
            d.file != path || !failed.contains(&head)
        })
        .collect()
}

fn curve_spec(c: &raw::CurveFile) -> CurveSpec {
    let mut coefficients = c.coefficients.clone();
    if c.order == CoefficientOrder::Descending {
        coefficients.reverse();
    }
    CurveSpec {
        coefficients,
        x_start_m: c.start.0,
        x_end_m: c.end.0,
    }
}

fn passage_spec(pa: &raw::PassagesFile) -> PassageSpec {
    PassageSpec {
        feed_m_s: pa.feed.0,
        interpolation: match pa.interpolation.kind {
            InterpolationKind::ConstantFeed => Interpolation::ConstantFeed {
                ramp_s: pa.interpolation.ramp.map(|r| r.0).unwrap_or(0.0),
            },
            InterpolationKind::Quintic => Interpolation::Quintic,
        },
        depths_m: pa.depths.iter().map(|d| d.0).collect(),
        max_passages: pa.max_passages as usize,
        approach_height_m: pa.approach_height.0,
        travel_speed_m_s: pa.travel_speed.0,
    }
}

/// The bounds of every value, the cross-field rules, then the typed plan (with its
/// calibrations, and the rules across files). `failed` lists the sections stood in for after
/// structural errors: rules that involve one are skipped.
fn check_plan(
    s: &mut Sink,
    f: &raw::PlanFile,
    name: String,
    base: &Path,
    failed: &[&str],
    reader: &mut Reader,
) -> Option<Plan> {
    let ok = |secs: &[&str]| secs.iter().all(|sec| !failed.contains(sec));
    bounds::check(s, SchemaKind::Plan);

    let size = v3(&f.object.size, |l| l.0);
    let m = &f.object.markers;
    let mat = &f.object.material;
    let pe = &mat.placement_error;
    let curve = curve_spec(&f.curve);
    let passages = passage_spec(&f.passages);
    let theta = f.cutting_angle.0;
    let fo = &f.force;
    let vi = &f.vision;
    let pu = &f.pull;
    let force = v3(&pu.force, |x| x.0);
    let torque = v3(&pu.torque, |x| x.0);
    let li = &f.limits;
    let wmin = v3(&li.workspace.min, |x| x.0);
    let wmax = v3(&li.workspace.max, |x| x.0);

    // ---- object
    rules::markers_beside_the_curve(s, m.offset.0, m.diameter.0);
    let regions: Vec<(f64, f64)> = mat.regions.iter().map(|r| (r.from.0, r.to.0)).collect();
    rules::regions_on_the_block(s, &regions, size.x, ok(&["object"]));
    // ---- curve (eqs. 9-10)
    let order = format!("{:?}", f.curve.order).to_lowercase();
    let curve_ok = rules::curve_degree(s, &curve)
        && rules::curve_extremities(s, &curve, size.x, ok(&["object"]));
    if curve_ok {
        if ok(&["object"]) {
            rules::curve_on_the_top_face(s, &curve, &order, size.y, m.offset.0);
        }
        rules::curve_long_enough(s, &curve);
    }
    // ---- passages
    rules::depth_schedule(s, &passages.depths_m);
    rules::max_passages_cover_the_schedule(s, &passages);
    if curve_ok && ok(&["curve", "passages", "cutting_angle"]) && !s.has_error_under("passages") {
        rules::run_duration_capped(s, &curve, &passages, theta);
    }
    // ---- controllers
    rules::lookahead_listed(s, vi.lookahead.len());
    rules::vision_age_covers_a_frame(s, vi.camera_rate.0, vi.max_age.0);
    // ---- pull (eqs. 7-8)
    let max_force = ok(&["limits"]).then_some(li.max_force.0);
    rules::pull_within_limits(s, &force, &torque, max_force);
    if ok(&["object"]) {
        rules::grasp_on_the_block(s, &v3(&pu.grasp.translation, |x| x.0), &size);
    }
    // ---- limits
    let box_ok = rules::workspace_box_ordered(s, &wmin, &wmax);
    if box_ok && curve_ok && ok(&["object", "curve", "passages"]) {
        rules::workspace_holds_the_cut(s, &curve, &passages, size.z, theta, &wmin, &wmax);
    }
    if curve_ok && ok(&["object", "curve", "passages", "cutting_angle"]) {
        passages_reach_the_faces(s, &curve, &passages, &size, theta);
        edge_stays_near_the_curve(s, &curve, &passages, theta);
    }

    // ---- calibrations
    if !ok(&["calibration"]) {
        return None;
    }
    let cal = &f.calibration;
    let cell = load_cal(s, reader, base, "calibration.cell", &cal.cell, check_cell);
    let cutter = load_cal(
        s,
        reader,
        base,
        "calibration.cutter",
        &cal.cutter,
        check_robot,
    );
    let puller = load_cal(
        s,
        reader,
        base,
        "calibration.puller",
        &cal.puller,
        check_robot,
    );
    let camera = load_cal(
        s,
        reader,
        base,
        "calibration.camera",
        &cal.camera,
        check_camera,
    );
    let force_sensor = load_cal(
        s,
        reader,
        base,
        "calibration.force_sensor",
        &cal.force_sensor,
        check_force_sensor,
    );

    // ---- rules across the plan and its calibrations
    if let Some(cell) = &cell {
        let slot = cell.support_slot_depth_m;
        if ok(&["limits"]) && !s.has_error_under("limits.workspace.min[2]") {
            rules::workspace_above_the_support(s, wmin.z, slot);
        }
        if ok(&["object", "passages"]) && !s.has_error_under("object.size") {
            rules::tips_above_the_support(s, &passages.depths_m, size.z, slot);
        }
    }
    if let (Some(cell), Some((cam, _)), true) = (&cell, &camera, ok(&["object"])) {
        let X_TC = cell.X_FT_cutter.inverse() * cam.X_FC;
        rules::markers_on_the_cameras_side(s, m.offset.0, X_TC.translation.y);
    }
    if let (Some((_, range)), true) = (&force_sensor, ok(&["limits"])) {
        if !s.has_error_under("limits.max_force") {
            rules::max_force_within_sensor_range(s, li.max_force.0, range.0);
        }
    }

    if mat.pull_contact_reduction.is_some() {
        s.warning(
            "object.material.pull_contact_reduction",
            "pull_contact_reduction is no longer used and is ignored: the face friction inside \
             the cut now follows from the opening that the pull and the material's stiffness \
             give, against the blade's thickness",
            "remove the line; set object.material.blade_thickness (default 0.5 mm) if the blade \
             is not 0.5 mm thick",
        );
    }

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
                blade_thickness_m: mat
                    .blade_thickness
                    .map_or(super::model::DEFAULT_BLADE_THICKNESS_M, |t| t.0),
                deformation_tolerance_m: mat.deformation_tolerance.0,
                pull_deformation_m: mat.pull_deformation.0,
                pull_reference_n: mat.pull_reference.map(|f| f.0),
                placement_error: PlacementError {
                    dx_m: pe.dx.0,
                    dy_m: pe.dy.0,
                    yaw_rad: pe.yaw.0,
                },
            },
        },
        curve,
        passages,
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
        calibration: {
            let (camera, camera_capture) = camera?;
            Calibration {
                cell: cell?,
                cutter: cutter?,
                puller: puller?,
                camera,
                camera_capture,
                force_sensor: force_sensor?.0,
            }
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
impl CalFile for super::connection::ConnectionFile {
    const KIND: SchemaKind = SchemaKind::Connection;
}
impl CalFile for raw::ForceSensorFile {
    const KIND: SchemaKind = SchemaKind::ForceSensor;
}

/// Read and check one calibration file: its own problems in its own sink, the model when it
/// has none.
fn checked_cal<R: CalFile, M>(
    path: &Path,
    bytes: &[u8],
    check: fn(&mut Sink, &R) -> M,
) -> (Option<M>, Vec<Diagnostic>) {
    match parse_file::<R>(path, bytes, R::KIND) {
        Parsed::Ok(raw, tree) => {
            let mut cs = Sink::new(path, Some(&tree));
            bounds::check(&mut cs, R::KIND);
            let model = check(&mut cs, &raw);
            let bad = cs.has_errors();
            (if bad { None } else { Some(model) }, cs.finish())
        }
        Parsed::Structural(ds, _) | Parsed::Fatal(ds) => (None, ds),
    }
}

/// Load a referenced calibration file; its own problems are reported in that file, a missing
/// file at the plan's reference.
fn load_cal<R: CalFile, M>(
    s: &mut Sink,
    reader: &mut Reader,
    base: &Path,
    field: &str,
    rel: &str,
    check: fn(&mut Sink, &R) -> M,
) -> Option<M> {
    let path: PathBuf = base.join(rel);
    let bytes = match reader.read(&path) {
        Ok(b) => b.to_vec(),
        Err(e) => {
            s.error(
                field,
                format!(
                    "cannot read calibration file {}",
                    e.trim_start_matches("cannot read ")
                ),
                "paths are relative to the plan file, e.g. ../calibrations/camera.yaml",
            );
            return None;
        }
    };
    let (model, ds) = checked_cal(&path, &bytes, check);
    // A file referenced twice (cutter and puller) reports its problems once.
    for d in ds {
        if !s.out.contains(&d) {
            s.out.push(d);
        }
    }
    if model.is_none() {
        s.error(
            field,
            format!("calibration file `{rel}` is invalid"),
            "see its diagnostics",
        );
    }
    model
}

fn check_cell(s: &mut Sink, c: &raw::CellFile) -> CellCalibration {
    rules::network_addresses(
        s,
        &[
            ("network.cutter_fri", &c.network.cutter_fri),
            ("network.puller_fri", &c.network.puller_fri),
            ("network.netft", &c.network.netft),
        ],
    );
    CellCalibration {
        X_WB_cutter: iso(&c.cutter_base),
        X_WB_puller: iso(&c.puller_base),
        X_FT_cutter: iso(&c.cutter_tool),
        X_FG_puller: iso(&c.puller_tool),
        control_period_s: c.control_period.0,
        joint_lag_s: c.joint_lag.0,
        support_slot_depth_m: c.support.slot_depth.0,
        cutter_fri: c.network.cutter_fri.clone(),
        puller_fri: c.network.puller_fri.clone(),
        netft: c.network.netft.clone(),
    }
}

fn check_robot(s: &mut Sink, r: &raw::RobotFile) -> RobotModel {
    let angles = |v: &[raw::Angle]| v.iter().map(|x| x.0).collect::<Vec<f64>>();
    let qmin = angles(&r.q_min);
    let qmax = angles(&r.q_max);
    let qp = angles(&r.q_preferred);
    let qd: Vec<f64> = r.qd_max.iter().map(|x| x.0).collect();
    let qdd: Vec<f64> = r.qdd_max.iter().map(|x| x.0).collect();
    rules::joints_listed(
        s,
        r.joints.len(),
        &[
            ("q_min", qmin.len()),
            ("q_max", qmax.len()),
            ("qd_max", qd.len()),
            ("qdd_max", qdd.len()),
            ("q_preferred", qp.len()),
        ],
    );
    rules::joint_limits_ordered(s, &qmin, &qmax, &qp);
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

/// The camera's intrinsics and hand-eye pose, and how the real run captures its frames.
fn check_camera(s: &mut Sink, c: &raw::CameraFile) -> (CameraCalibration, CameraCapture) {
    let (w, h) = (c.image.width, c.image.height);
    let k = &c.intrinsics;
    rules::principal_point_in_the_image(s, k.cx, k.cy, w, h);
    let capture = CameraCapture {
        source: rules::camera_source(s, "source", &c.source),
        latency_s: c.latency.0,
    };
    let calibration = CameraCalibration {
        width: w,
        height: h,
        fx: k.fx,
        fy: k.fy,
        cx: k.cx,
        cy: k.cy,
        distortion: c.distortion,
        X_FC: iso(&c.hand_eye),
    };
    (calibration, capture)
}

/// The force sensor's model and its range (force N, torque N m), which the plan's force limit
/// must stay within.
fn check_force_sensor(
    s: &mut Sink,
    f: &raw::ForceSensorFile,
) -> (ForceSensorCalibration, (f64, f64)) {
    let b = &f.bias;
    let range = (f.range.force.0, f.range.torque.0);
    let force = [b.force[0].0, b.force[1].0, b.force[2].0];
    let torque = [b.torque[0].0, b.torque[1].0, b.torque[2].0];
    if !s.has_error_under("range") {
        rules::bias_within_range(s, &force, &torque, range);
        rules::counts_cover_the_range(s, f.counts_per_force, f.counts_per_torque, range);
        if !s.has_error_under("tool_mass_kg") && !s.has_error_under("tool_com_m") {
            rules::tool_weight_within_range(s, f.tool_mass_kg, &f.tool_com_m, range);
        }
    }
    let model = ForceSensorCalibration {
        X_FS: iso(&f.mounting),
        counts_per_force: f.counts_per_force,
        counts_per_torque: f.counts_per_torque,
        bias: Vector6::new(
            force[0], force[1], force[2], torque[0], torque[1], torque[2],
        ),
        noise_n: f.noise.0,
        rate_hz: f.rate.0,
        range_force_n: range.0,
        range_torque_nm: range.1,
        tool_mass_kg: f.tool_mass_kg,
        tool_com_S: Vector3::from(f.tool_com_m),
    };
    (model, range)
}

/// Validate a calibration file on its own (`softcut validate calibrations/camera.yaml`).
fn validate_cal<R: CalFile, M>(
    path: &Path,
    reader: &mut Reader,
    check: fn(&mut Sink, &R) -> M,
) -> Outcome {
    let bytes = match reader.read(path) {
        Ok(b) => b.to_vec(),
        Err(e) => {
            return Outcome::failed(
                vec![unreadable(path, e)],
                true,
                std::mem::take(&mut reader.files),
            )
        }
    };
    let (_, diagnostics) = checked_cal(path, &bytes, check);
    Outcome::failed(diagnostics, false, std::mem::take(&mut reader.files))
}

/// Read and check a cell-connection file: the model (paths resolved against the file) and the
/// file as read, or every diagnostic.
pub(crate) fn load_connection(
    path: &Path,
) -> Result<(super::connection::Connection, SourceFile), Vec<Diagnostic>> {
    let mut reader = Reader::default();
    let bytes = match reader.read(path) {
        Ok(b) => b.to_vec(),
        Err(e) => return Err(vec![unreadable(path, e)]),
    };
    let (model, diagnostics) = checked_cal(path, &bytes, super::connection::check);
    match (model, reader.files.pop()) {
        (Some(m), Some(file)) => Ok((super::connection::resolved(m, path), file)),
        _ => Err(diagnostics),
    }
}

/// Thickest wall (m) left between the blade and a face that still counts as none (rounding).
pub(crate) const FACE_WALL_TOLERANCE_M: f64 = 1e-4;

/// Deviation from the curve the tilted straight edge may be predicted to have before validate
/// warns (m): the paper's accuracy (Section V, 0.5 mm RMS), which the geometry alone should not
/// use up.
pub(crate) const PREDICTED_DEVIATION_WARN_M: f64 = 0.5e-3;

/// Warns when the deepest passage's straight edge, tilted by the cutting angle, is predicted to
/// stray from the curve by more than [`PREDICTED_DEVIATION_WARN_M`] while its tip follows it
/// (`trajectory::edge_lead_deviation`: curvature times half the square of depth tan(theta)).
fn edge_stays_near_the_curve(s: &mut Sink, curve: &CurveSpec, passages: &PassageSpec, theta: f64) {
    use crate::trajectory::{edge_lead_deviation, Curve};
    let Ok(c) = Curve::new(curve) else {
        return;
    };
    let deepest = passages.depths_m.iter().copied().fold(0.0, f64::max);
    let (d, x) = edge_lead_deviation(&c, deepest, theta);
    if d > PREDICTED_DEVIATION_WARN_M {
        s.warning(
            "cutting_angle",
            format!(
                "the straight edge, tilted {:.1} deg, reaches {:.1} mm along the tangent ahead of \
                 its tip at the deepest passage's {:.0} mm: where the curve bends most (x = {:.1} \
                 mm) the cut surface is predicted {:.2} mm off the curve, more than {:.1} mm",
                theta.to_degrees(),
                deepest * theta.abs().tan() * 1e3,
                deepest * 1e3,
                x * 1e3,
                d * 1e3,
                PREDICTED_DEVIATION_WARN_M * 1e3
            ),
            "a smaller cutting angle, a flatter curve or shallower passages keep the edge on the \
             curve (`softcut plan` shows each passage's predicted deviation)"
                .to_string(),
        );
    }
}

/// The material runs from face to face, and the passages start at the curve's start b and run
/// out past its end a along the end tangent (`trajectory::run_out`); they are not extended to the
/// faces. Warns when the deepest passage's edge, descending at b or at the end of its run-out,
/// leaves a wall of material between itself and a face: the cut surface then never reaches that
/// face and the block cannot separate by cutting. The wall at height z is how far the extended
/// end tangent still runs inside the block beyond the edge point at z (along the tangent).
fn passages_reach_the_faces(
    s: &mut Sink,
    curve: &CurveSpec,
    passages: &PassageSpec,
    size: &Vector3<f64>,
    theta: f64,
) {
    use crate::trajectory::{cut_frame, run_in, run_out, Curve};
    let Ok(c) = Curve::new(curve) else {
        return;
    };
    let deepest = passages.depths_m.iter().copied().fold(0.0, f64::max);
    let h = size.z;
    if !(deepest > 0.0 && deepest <= h && theta.is_finite()) {
        return;
    }
    let p_z = h - deepest;
    let (b, a) = (c.x_start(), c.x_end());
    let ends = [
        (
            cut_frame(&c, -run_in(deepest, theta), p_z, theta).0,
            b,
            -1.0,
            "curve.start",
            "near",
            "b = 0",
        ),
        (
            cut_frame(&c, c.length() + run_out(deepest, theta), p_z, theta).0,
            a,
            1.0,
            "curve.end",
            "far",
            "a = the block length",
        ),
    ];
    for (X, x, sign, path, which, reach) in ends {
        let p = Vector3::new(x, c.y(x), 0.0);
        let t = c.tangent(x) * sign;
        let inside = (0.0..=size.x).contains(&p.x) && (0.0..=size.y).contains(&p.y);
        // How far the outward end tangent runs inside the footprint from p.
        let exit = |v: f64, d: f64, hi: f64| {
            if d > 1e-12 {
                (hi - v) / d
            } else if d < -1e-12 {
                -v / d
            } else {
                f64::INFINITY
            }
        };
        let to_face = exit(p.x, t.x, size.x).min(exit(p.y, t.y, size.y));
        if !(inside && to_face.is_finite()) {
            continue;
        }
        let e = -(X.rotation * Vector3::z());
        let tip = X.translation.vector;
        if e.z <= 1e-9 {
            continue;
        }
        let mut wall: f64 = 0.0;
        for k in 0..=100 {
            let z = h * k as f64 / 100.0;
            let u = (z - tip.z) / e.z;
            if u < 0.0 {
                continue;
            }
            let q = tip + e * u;
            let along = (q - p).x * t.x + (q - p).y * t.y;
            wall = wall.max(to_face - along);
        }
        if wall > FACE_WALL_TOLERANCE_M {
            s.warning(
                path,
                format!(
                    "the block cannot separate: the deepest passage's edge stays up to {:.1} mm \
                     from the {which} face (along the curve's end tangent), and the passages are \
                     not extended to the faces: that wall of material is never cut",
                    wall * 1e3
                ),
                format!(
                    "let the curve reach the {which} face ({reach}), so that the edge leaves \
                     the block through it"
                ),
            );
        }
    }
}
