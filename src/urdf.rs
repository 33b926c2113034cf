//! The cell as a URDF, generated from the calibration's MDH tables (paper Section II), so that
//! Foxglove's 3D panel draws both arms on the link frames a recording publishes on `/tf`.
//!
//! The tree is the one `/tf` carries: `world` -> `{arm}_base` (the cell layout's `X_WB`) ->
//! `{arm}_link0` (`X_B0`) -> `{arm}_link1` ... `{arm}_link7` (one revolute joint each) ->
//! `{arm}_flange` (`X_NF`), with the cutter's blade point, its camera and the puller's hooks as
//! fixed children of their flange. Joint j's origin is the constant part of its MDH transform,
//! `RotX(alpha) TransX(d) RotZ(theta_offset) TransZ(r)`, and it turns about its z axis: RotZ(q)
//! commutes with TransZ(r), so `T_{j-1,j}(q) = origin * RotZ(q)` as URDF composes a joint.
//! Links are drawn as cylinders between consecutive joint origins (where they are apart) and a
//! sphere at each joint; no meshes, masses or inertias (nothing simulates from this file).
#![allow(non_snake_case)]

use std::fmt::Write as _;

use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::plan::model::{Calibration, MdhJoint, RobotModel};
use crate::record::frames;

/// KUKA's joint names, the suffix of the URDF's joints (`cutter_a1`).
pub const JOINT_NAMES: [&str; 7] = ["a1", "a2", "a3", "a4", "a5", "a6", "a7"];

/// Radius of the drawn links (m), about the LWR 4's.
const LINK_RADIUS_M: f64 = 0.06;

/// The constant part of joint j's MDH transform: `RotX(alpha) TransX(d) RotZ(theta_offset)
/// TransZ(r)`.
pub fn joint_origin(j: &MdhJoint) -> Isometry3<f64> {
    let rx = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), j.alpha);
    let rz = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), j.theta_offset);
    Isometry3::from_parts(Translation3::identity(), rx)
        * Isometry3::from_parts(Translation3::new(j.d, 0.0, 0.0), rz)
        * Isometry3::translation(0.0, 0.0, j.r)
}

/// `<origin xyz=".." rpy=".."/>` of a pose (URDF's fixed-axis roll, pitch, yaw: R = Rz Ry Rx).
fn origin(X: &Isometry3<f64>) -> String {
    let p = X.translation.vector;
    let (r, pi, y) = X.rotation.euler_angles();
    // `+ 0.0` prints -0 as 0.
    let [x, yy, z, r, pi, y] = [p.x, p.y, p.z, r, pi, y].map(|v| v + 0.0);
    format!("<origin xyz=\"{x} {yy} {z}\" rpy=\"{r} {pi} {y}\"/>")
}

/// A visual: a sphere at the link's origin and a cylinder from it to `to` (in the link's frame)
/// when the two are more than a millimetre apart.
fn link(out: &mut String, name: &str, to: Option<Vector3<f64>>, rgba: &str) {
    let _ = writeln!(out, "  <link name=\"{name}\">");
    let _ = writeln!(
        out,
        "    <visual><geometry><sphere radius=\"{}\"/></geometry><material name=\"{name}_m\"><color rgba=\"{rgba}\"/></material></visual>",
        LINK_RADIUS_M
    );
    if let Some(to) = to.filter(|v| v.norm() > 1e-3) {
        // URDF's cylinder lies along its z axis, centred on its origin.
        let R = Rotation3::rotation_between(&Vector3::z(), &to).unwrap_or_else(|| {
            Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
        });
        let X = Isometry3::from_parts(
            Translation3::from(to / 2.0),
            UnitQuaternion::from_rotation_matrix(&R),
        );
        let _ = writeln!(
            out,
            "    <visual>{}<geometry><cylinder radius=\"{}\" length=\"{}\"/></geometry><material name=\"{name}_m\"><color rgba=\"{rgba}\"/></material></visual>",
            origin(&X),
            LINK_RADIUS_M,
            to.norm()
        );
    }
    let _ = writeln!(out, "  </link>");
}

/// A small marker link (a box of `size` m) for a tool point or a camera.
fn marker(out: &mut String, name: &str, size: f64, rgba: &str) {
    let _ = writeln!(
        out,
        "  <link name=\"{name}\"><visual><geometry><box size=\"{size} {size} {size}\"/></geometry><material name=\"{name}_m\"><color rgba=\"{rgba}\"/></material></visual></link>"
    );
}

fn fixed(out: &mut String, parent: &str, child: &str, X: &Isometry3<f64>) {
    let _ = writeln!(
        out,
        "  <joint name=\"{child}_fixed\" type=\"fixed\"><parent link=\"{parent}\"/><child link=\"{child}\"/>{}</joint>",
        origin(X)
    );
}

/// One arm: base, links 0..N, flange (the tool links are the caller's).
fn arm(out: &mut String, name: &str, robot: &RobotModel, X_WB: &Isometry3<f64>, rgba: &str) {
    let base = format!("{name}_base");
    let n = robot.joints.len();
    link(out, &base, Some(robot.X_B0.translation.vector), rgba);
    fixed(out, frames::WORLD, &base, X_WB);
    fixed(out, &base, &frames::link(name, 0), &robot.X_B0);
    for j in 0..=n {
        // The next origin in this link's frame does not depend on the next joint's angle.
        let next = match robot.joints.get(j) {
            Some(mdh) => joint_origin(mdh).translation.vector,
            None => robot.X_NF.translation.vector,
        };
        link(out, &frames::link(name, j), Some(next), rgba);
    }
    for (j, mdh) in robot.joints.iter().enumerate() {
        let limit = |v: &[f64]| v.get(j).copied().unwrap_or(0.0);
        let _ = writeln!(
            out,
            "  <joint name=\"{name}_{}\" type=\"revolute\"><parent link=\"{}\"/><child link=\"{}\"/>{}<axis xyz=\"0 0 1\"/><limit lower=\"{}\" upper=\"{}\" velocity=\"{}\" effort=\"0\"/></joint>",
            JOINT_NAMES.get(j).copied().unwrap_or("a"),
            frames::link(name, j),
            frames::link(name, j + 1),
            origin(&joint_origin(mdh)),
            limit(&robot.q_min),
            limit(&robot.q_max),
            limit(&robot.qd_max),
        );
    }
    let flange = frames::flange(name);
    marker(out, &flange, 0.02, rgba);
    fixed(out, &frames::link(name, n), &flange, &robot.X_NF);
}

/// Name of the URDF link at the cutter's blade point T (the recording's `cutter_tool` frame is
/// published from the world; this link sits at the same place, drawn from the flange).
pub const CUTTER_BLADE: &str = "cutter_blade_point";
/// Name of the URDF link at the cutter's camera C.
pub const CUTTER_CAMERA: &str = "cutter_camera_body";
/// Name of the URDF link at the puller's hooks G.
pub const PULLER_HOOKS: &str = "puller_hooks";

/// The whole cell as one URDF robot rooted at `world`.
pub fn cell_urdf(cal: &Calibration) -> String {
    let mut out = String::new();
    out.push_str("<?xml version=\"1.0\"?>\n");
    out.push_str(
        "<!-- Generated by softcut from the calibration's MDH tables (softcut urdf PLAN). -->\n",
    );
    out.push_str("<robot name=\"softcut_cell\">\n");
    let _ = writeln!(out, "  <link name=\"{}\"/>", frames::WORLD);
    arm(
        &mut out,
        frames::CUTTER,
        &cal.cutter,
        &cal.cell.X_WB_cutter,
        "0.95 0.55 0.1 1",
    );
    arm(
        &mut out,
        frames::PULLER,
        &cal.puller,
        &cal.cell.X_WB_puller,
        "0.2 0.5 0.9 1",
    );
    let cutter_flange = frames::flange(frames::CUTTER);
    marker(&mut out, CUTTER_BLADE, 0.01, "0.8 0.1 0.1 1");
    fixed(
        &mut out,
        &cutter_flange,
        CUTTER_BLADE,
        &cal.cell.X_FT_cutter,
    );
    marker(&mut out, CUTTER_CAMERA, 0.03, "0.1 0.1 0.1 1");
    fixed(&mut out, &cutter_flange, CUTTER_CAMERA, &cal.camera.X_FC);
    marker(&mut out, PULLER_HOOKS, 0.015, "0.1 0.6 0.2 1");
    fixed(
        &mut out,
        &frames::flange(frames::PULLER),
        PULLER_HOOKS,
        &cal.cell.X_FG_puller,
    );
    out.push_str("</robot>\n");
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::Chain;
    use nalgebra::{Matrix3, Matrix4, SVector};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn committed_calibration() -> Calibration {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tasks/foam-block.yaml");
        crate::plan::load(&path)
            .expect("the committed plan")
            .calibration
    }

    fn attr(n: &roxmltree::Node, tag: &str, a: &str) -> Vec<f64> {
        n.children()
            .find(|c| c.has_tag_name(tag))
            .and_then(|c| c.attribute(a))
            .unwrap_or("")
            .split_whitespace()
            .map(|v| v.parse().expect("a number"))
            .collect()
    }

    /// URDF's `<origin>` as a 4x4 matrix, written out from its definition (fixed axes x, y, z:
    /// R = Rz(yaw) Ry(pitch) Rx(roll)), independent of nalgebra's Euler angles.
    fn origin_matrix(joint: &roxmltree::Node) -> Matrix4<f64> {
        let xyz = attr(joint, "origin", "xyz");
        let rpy = attr(joint, "origin", "rpy");
        let (sr, cr) = rpy[0].sin_cos();
        let (sp, cp) = rpy[1].sin_cos();
        let (sy, cy) = rpy[2].sin_cos();
        let rx = Matrix3::new(1.0, 0.0, 0.0, 0.0, cr, -sr, 0.0, sr, cr);
        let ry = Matrix3::new(cp, 0.0, sp, 0.0, 1.0, 0.0, -sp, 0.0, cp);
        let rz = Matrix3::new(cy, -sy, 0.0, sy, cy, 0.0, 0.0, 0.0, 1.0);
        let mut T = Matrix4::identity();
        T.fixed_view_mut::<3, 3>(0, 0).copy_from(&(rz * ry * rx));
        T.fixed_view_mut::<3, 1>(0, 3)
            .copy_from(&Vector3::new(xyz[0], xyz[1], xyz[2]));
        T
    }

    /// `world` to `link` through the URDF's joints, each revolute one at its q.
    fn pose_of(doc: &roxmltree::Document, link: &str, q: &[f64]) -> Matrix4<f64> {
        let mut T = Matrix4::identity();
        let mut child = link.to_string();
        while child != frames::WORLD {
            let joint = doc
                .descendants()
                .find(|n| {
                    n.has_tag_name("joint")
                        && n.children()
                            .any(|c| c.has_tag_name("child") && c.attribute("link") == Some(&child))
                })
                .unwrap_or_else(|| panic!("no joint to {child}"));
            let mut J = origin_matrix(&joint);
            if joint.attribute("type") == Some("revolute") {
                assert_eq!(attr(&joint, "axis", "xyz"), [0.0, 0.0, 1.0]);
                let name = joint.attribute("name").unwrap_or_default();
                let k: usize = name[name.len() - 1..].parse().expect("a1..a7");
                let (s, c) = q[k - 1].sin_cos();
                let mut Rz = Matrix4::identity();
                Rz[(0, 0)] = c;
                Rz[(0, 1)] = -s;
                Rz[(1, 0)] = s;
                Rz[(1, 1)] = c;
                J *= Rz;
            }
            T = J * T;
            child = joint
                .children()
                .find(|c| c.has_tag_name("parent"))
                .and_then(|c| c.attribute("link"))
                .expect("parent")
                .to_string();
        }
        T
    }

    #[test]
    fn the_urdf_places_every_link_where_the_chain_does() {
        let mut cal = committed_calibration();
        // Non-zero d and offsets (the LWR's are 0), so every MDH term is exercised.
        for (k, j) in cal.cutter.joints.iter_mut().enumerate() {
            j.d = 0.01 * (k as f64) - 0.03;
            j.theta_offset = 0.2 * (k as f64) - 0.5;
        }
        let text = cell_urdf(&cal);
        let doc = roxmltree::Document::parse(&text).expect("well-formed XML");
        let cutter = Chain::cutter(&cal).unwrap();
        let puller = Chain::puller(&cal).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..20 {
            let q = SVector::<f64, 7>::from_fn(|_, _| rng.random_range(-2.0..2.0));
            let qs = q.as_slice();
            let (X_WT, X_WF) = cutter.tool_and_flange(&q);
            let flange = pose_of(&doc, &frames::flange(frames::CUTTER), qs);
            assert!((flange - X_WF.to_homogeneous()).norm() < 1e-9);
            let blade = pose_of(&doc, CUTTER_BLADE, qs);
            assert!((blade - X_WT.to_homogeneous()).norm() < 1e-9);
            let camera = pose_of(&doc, CUTTER_CAMERA, qs);
            assert!((camera - (X_WF * cal.camera.X_FC).to_homogeneous()).norm() < 1e-9);
            let hooks = pose_of(&doc, PULLER_HOOKS, qs);
            assert!((hooks - puller.fk(&q).to_homogeneous()).norm() < 1e-9);
            // Each link frame is the chain's product up to it (what /tf publishes).
            let each = cutter.joint_transforms(&q);
            let mut X = cal.cell.X_WB_cutter * cal.cutter.X_B0;
            for (j, T_j) in each.iter().enumerate() {
                X *= T_j;
                let link = pose_of(&doc, &frames::link(frames::CUTTER, j + 1), qs);
                assert!((link - X.to_homogeneous()).norm() < 1e-9, "link {}", j + 1);
            }
        }
        // Limits are the robot file's.
        let a4 = doc
            .descendants()
            .find(|n| n.attribute("name") == Some("puller_a4"))
            .expect("puller_a4");
        let limit = a4.children().find(|c| c.has_tag_name("limit")).unwrap();
        let get = |a: &str| limit.attribute(a).unwrap().parse::<f64>().unwrap();
        assert_eq!(get("lower"), cal.puller.q_min[3]);
        assert_eq!(get("upper"), cal.puller.q_max[3]);
        assert_eq!(get("velocity"), cal.puller.qd_max[3]);
        // One robot, every link once, every joint's links defined.
        let links: Vec<&str> = doc
            .descendants()
            .filter(|n| {
                n.has_tag_name("link") && n.parent().is_some_and(|p| p.has_tag_name("robot"))
            })
            .filter_map(|n| n.attribute("name"))
            .collect();
        let mut unique = links.clone();
        unique.sort_unstable();
        unique.dedup();
        assert_eq!(unique.len(), links.len());
        // world, 2 x (base, 8 links, flange), blade, camera, hooks
        assert_eq!(links.len(), 1 + 2 * 10 + 3);
    }
}
