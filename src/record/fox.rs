//! Builders of the recorded messages: pure functions returning JSON valid against the official
//! Foxglove JSON Schemas (and softcut's own schemas for joints, wrench and the planned curve).
//!
//! Times are `{sec, nsec}` since the run's start; a time that is not finite or negative is written
//! as 0 (the [`super::Recorder`] drops such messages and counts them). Non-finite numbers in the
//! data are written as JSON `null` by serde_json, so they stay visible instead of posing as values.
#![allow(non_snake_case)]

use base64::Engine as _;
use nalgebra::Isometry3;
use serde_json::{json, Value};

use crate::plan::model::CameraCalibration;

/// Foxglove log levels (foxglove.LogLevel).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogLevel {
    Debug = 1,
    Info = 2,
    Warning = 3,
    Error = 4,
    Fatal = 5,
}

/// A JSON object of `fields`, each value moved in: `json!` serializes a `Value` given to it
/// again, a deep copy of what may be a whole list of transforms or a path of points.
fn object<const N: usize>(fields: [(&str, Value); N]) -> Value {
    Value::Object(fields.into_iter().map(|(k, v)| (k.to_owned(), v)).collect())
}

/// `{sec, nsec}` of `t_s` seconds since the run's start.
pub fn time(t_s: f64) -> Value {
    let ns = super::t_ns(t_s).unwrap_or(0);
    json!({ "sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000 })
}

fn vec3(v: &[f64; 3]) -> Value {
    json!({ "x": v[0], "y": v[1], "z": v[2] })
}

fn pose(X: &Isometry3<f64>) -> Value {
    let p = X.translation.vector;
    let q = X.rotation.quaternion();
    json!({
        "position": { "x": p.x, "y": p.y, "z": p.z },
        "orientation": { "x": q.i, "y": q.j, "z": q.k, "w": q.w },
    })
}

fn color(rgba: [f64; 4]) -> Value {
    json!({ "r": rgba[0], "g": rgba[1], "b": rgba[2], "a": rgba[3] })
}

/// foxglove.FrameTransforms: one transform per `(parent, child, X_parent_child)`.
pub fn frame_transforms(t_s: f64, transforms: &[(&str, &str, &Isometry3<f64>)]) -> Value {
    let ts = time(t_s);
    let list: Vec<Value> = transforms
        .iter()
        .map(|(parent, child, X)| {
            let p = X.translation.vector;
            let q = X.rotation.quaternion();
            json!({
                "timestamp": ts,
                "parent_frame_id": parent,
                "child_frame_id": child,
                "translation": { "x": p.x, "y": p.y, "z": p.z },
                "rotation": { "x": q.i, "y": q.j, "z": q.k, "w": q.w },
            })
        })
        .collect();
    object([("transforms", Value::Array(list))])
}

/// foxglove.PoseInFrame: pose `X_frame_T` of the tool in `frame`.
pub fn pose_in_frame(t_s: f64, frame: &str, X: &Isometry3<f64>) -> Value {
    object([
        ("timestamp", time(t_s)),
        ("frame_id", Value::from(frame)),
        ("pose", pose(X)),
    ])
}

/// foxglove.Log (passage events, supervisor reasons).
pub fn log(t_s: f64, level: LogLevel, name: &str, message: &str) -> Value {
    json!({
        "timestamp": time(t_s),
        "level": level as u8,
        "message": message,
        "name": name,
        "file": "",
        "line": 0,
    })
}

/// One line strip of [`scene_lines`]: `(entity id, points in frame (m), rgba in [0, 1], thickness (m))`.
pub type SceneLine<'a> = (&'a str, &'a [[f64; 3]], [f64; 4], f64);

/// foxglove.SceneUpdate with one entity per line strip (tool paths, planned and vision curves).
/// Entities replace the earlier ones with the same id (lifetime 0 = forever).
pub fn scene_lines(t_s: f64, frame: &str, lines: &[SceneLine<'_>]) -> Value {
    let ts = time(t_s);
    let identity = pose(&Isometry3::identity());
    let entities: Vec<Value> = lines
        .iter()
        .map(|(id, points, rgba, thickness)| {
            let mut line = json!({
                "type": 0,
                "pose": identity,
                "thickness": thickness,
                "scale_invariant": false,
                "color": color(*rgba),
                "colors": [],
                "indices": [],
            });
            line["points"] = Value::Array(points.iter().map(vec3).collect());
            let mut entity = json!({
                "timestamp": ts,
                "frame_id": frame,
                "id": id,
                "lifetime": { "sec": 0, "nsec": 0 },
                "frame_locked": true,
                "metadata": [],
                "arrows": [], "cubes": [], "spheres": [], "cylinders": [],
                "triangles": [], "texts": [], "models": [],
            });
            entity["lines"] = Value::Array(vec![line]);
            entity
        })
        .collect();
    object([
        ("deletions", Value::Array(Vec::new())),
        ("entities", Value::Array(entities)),
    ])
}

/// foxglove.CompressedImage: `format` e.g. "png" or "jpeg"; the bytes are base64 in JSON.
pub fn compressed_image(t_s: f64, frame: &str, format: &str, bytes: &[u8]) -> Value {
    object([
        ("timestamp", time(t_s)),
        ("frame_id", Value::from(frame)),
        (
            "data",
            Value::String(base64::engine::general_purpose::STANDARD.encode(bytes)),
        ),
        ("format", Value::from(format)),
    ])
}

/// foxglove.ImageAnnotations: the detected dots (pixels) as points and the fitted line, given by
/// two pixel points, as a line strip (eq. 17, step 1 of the vision pipeline).
pub fn image_points_and_line(
    t_s: f64,
    points_px: &[[f64; 2]],
    line: Option<([f64; 2], [f64; 2])>,
) -> Value {
    let ts = time(t_s);
    let green = color([0.1, 0.9, 0.2, 1.0]);
    let red = color([1.0, 0.2, 0.1, 1.0]);
    let none = color([0.0, 0.0, 0.0, 0.0]);
    let mut dots = json!({
        "timestamp": ts,
        "type": 1,
        "outline_color": green,
        "outline_colors": [],
        "fill_color": green,
        "thickness": 6.0,
    });
    dots["points"] = Value::Array(
        points_px
            .iter()
            .map(|p| json!({"x": p[0], "y": p[1]}))
            .collect(),
    );
    let mut annotations = vec![dots];
    if let Some((a, b)) = line {
        annotations.push(json!({
            "timestamp": ts,
            "type": 3,
            "points": [{"x": a[0], "y": a[1]}, {"x": b[0], "y": b[1]}],
            "outline_color": red,
            "outline_colors": [],
            "fill_color": none,
            "thickness": 2.0,
        }));
    }
    object([
        ("circles", Value::Array(Vec::new())),
        ("points", Value::Array(annotations)),
        ("texts", Value::Array(Vec::new())),
    ])
}

/// foxglove.CameraCalibration of the pinhole model with OpenCV's plumb-bob distortion (k1, k2, p1,
/// p2, k3); R = identity, P = [K | 0] (monocular camera).
pub fn camera_calibration(t_s: f64, frame: &str, cal: &CameraCalibration) -> Value {
    json!({
        "timestamp": time(t_s),
        "frame_id": frame,
        "width": cal.width,
        "height": cal.height,
        "distortion_model": "plumb_bob",
        "D": cal.distortion.to_vec(),
        "K": [cal.fx, 0.0, cal.cx, 0.0, cal.fy, cal.cy, 0.0, 0.0, 1.0],
        "R": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        "P": [cal.fx, 0.0, cal.cx, 0.0, 0.0, cal.fy, cal.cy, 0.0, 0.0, 0.0, 1.0, 0.0],
    })
}

/// softcut.JointState: joint names, positions (rad), velocities (rad/s), commands (rad/s).
pub fn joint_state(
    t_s: f64,
    names: &[&str],
    position: &[f64],
    velocity: &[f64],
    command: &[f64],
) -> Value {
    json!({
        "timestamp": time(t_s),
        "name": names,
        "position": position,
        "velocity": velocity,
        "command": command,
    })
}

/// softcut.Wrench: force (N) and torque (N m) the environment exerts on the tool, in `frame`.
pub fn wrench(t_s: f64, frame: &str, force: &[f64; 3], torque: &[f64; 3]) -> Value {
    json!({ "timestamp": time(t_s), "frame": frame, "force": force, "torque": torque })
}

/// softcut.Curve: the planned curve C sampled in O (m) and its arc length (m), eqs. 9-10.
pub fn curve(points_O: &[[f64; 3]], length_m: f64) -> Value {
    json!({ "points_O": points_O, "length_m": length_m })
}
