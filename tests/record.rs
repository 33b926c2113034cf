//! Recording and report, end to end on real files: a synthetic run is written through the
//! Recorder and read back with the mcap crate's readers; Foxglove messages are validated against
//! the official JSON Schemas in shared/foxglove-schemas (independent of the embedded copies).
#![allow(non_snake_case)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde_json::{json, Value};
use softcut::control::{ControlTerms, QpTerms, VisionTerms};
use softcut::plan::model::CameraCalibration;
use softcut::record::fox::{self, LogLevel};
use softcut::record::{Attachment, Record, RecordMeta, Recorder, Topic};

const PASSAGES: u64 = 3;
const TICKS: u64 = 40;
const CURVE_POINTS: usize = 57;
const PLAN_YAML: &[u8] = b"name: test-plan\npassages: 3\n";
const CAL_YAML: &[u8] = b"fx: 800\nfy: 800\n";

fn shared_schema_dir() -> PathBuf {
    // The worktree sits in /work/wt/<name>; shared/ is /work/shared. CI has shared/ beside the clone.
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    for c in [
        manifest.join("../../shared/foxglove-schemas"),
        manifest.join("../shared/foxglove-schemas"),
        manifest.join("src/record/schemas"),
    ] {
        if c.join("FrameTransforms.json").exists() {
            return c;
        }
    }
    manifest.join("src/record/schemas")
}

/// The official schema file for a Foxglove schema name, e.g. foxglove.Log -> Log.json.
fn official_schema(schema_name: &str) -> Value {
    let file = schema_name.trim_start_matches("foxglove.");
    let text = std::fs::read_to_string(shared_schema_dir().join(format!("{file}.json")))
        .unwrap_or_else(|e| panic!("official schema {file}: {e}"));
    serde_json::from_str(&text).expect("official schema is JSON")
}

fn validator(topic: Topic) -> jsonschema::Validator {
    let schema = if topic.is_foxglove() {
        official_schema(topic.schema_name())
    } else {
        serde_json::from_str(topic.schema_json()).expect("softcut schema is JSON")
    };
    jsonschema::validator_for(&schema).expect("schema compiles")
}

fn assert_valid(topic: Topic, v: &Value) {
    let val = validator(topic);
    let errors: Vec<String> = val.iter_errors(v).map(|e| e.to_string()).collect();
    assert!(
        errors.is_empty(),
        "{} message invalid against {}: {errors:?}\n{v}",
        topic.name(),
        topic.schema_name()
    );
}

fn calibration() -> CameraCalibration {
    CameraCalibration {
        width: 640,
        height: 480,
        fx: 800.0,
        fy: 810.0,
        cx: 320.5,
        cy: 240.5,
        distortion: [0.1, -0.05, 0.001, 0.002, 0.0],
        X_FC: Isometry3::identity(),
    }
}

/// The recordings' wall-clock start: 2026-12-17T10:00:00Z and 250 ms, in ns.
const EPOCH: u64 = 1_797_501_600_250_000_000;

fn meta() -> RecordMeta {
    RecordMeta {
        softcut_version: "0.1.0".into(),
        plan_file: "plans/test.yaml".into(),
        plan_sha256: "ab".repeat(32),
        seed: Some(42),
        command_line: vec!["softcut".into(), "dry-run".into(), "plans/test.yaml".into()],
        start_unix_ns: EPOCH,
    }
}

fn attachments() -> Vec<Attachment> {
    vec![
        Attachment {
            name: "plans/test.yaml".into(),
            media_type: "application/yaml".into(),
            data: PLAN_YAML.to_vec(),
        },
        Attachment {
            name: "calibrations/camera.yaml".into(),
            media_type: "application/yaml".into(),
            data: CAL_YAML.to_vec(),
        },
    ]
}

/// Synthetic resistance (N, > 0; the terms record f_x = -resistance): passage 1 holds the run's
/// peak (the initial cut is passages 0 and 1).
fn force(passage: u64, i: u64) -> f64 {
    let peak = [3.0, 6.0, 2.0][passage as usize % 3];
    peak * (i as f64 / TICKS as f64)
}

fn curve_points() -> Vec<[f64; 3]> {
    (0..CURVE_POINTS)
        .map(|k| {
            let x = 0.02 + 0.2 * k as f64 / (CURVE_POINTS - 1) as f64;
            [x, 0.05 + 0.1 * x * x, 0.04]
        })
        .collect()
}

/// The tick's sample of passage `p`, tick `i`: t, s, p_OT.
fn sample(p: u64, i: u64) -> (f64, f64, [f64; 3]) {
    let t = (p * TICKS + i) as f64 * 0.01;
    let s = 0.2 * i as f64 / TICKS as f64;
    let x = 0.02 + s;
    (
        t,
        s,
        [
            x,
            0.05 + 0.1 * x * x,
            0.04 - 0.002 * p as f64 - 0.0001 * i as f64,
        ],
    )
}

/// Writes a synthetic run and returns the number of messages sent per topic.
fn write_run(rec: &Recorder) -> BTreeMap<&'static str, u64> {
    let mut sent: BTreeMap<&'static str, u64> = BTreeMap::new();
    let mut send = |topic: Topic, t_s: f64, payload: Value| {
        *sent.entry(topic.name()).or_insert(0) += 1;
        rec.send(Record {
            topic,
            t_s,
            payload,
        });
    };
    let pts = curve_points();
    send(Topic::PlanCurve, 0.0, fox::curve(&pts, 0.2029));
    send(
        Topic::CameraCalibration,
        0.0,
        fox::camera_calibration(0.0, "camera", &calibration()),
    );
    let names = ["a1", "a2", "a3", "a4", "a5", "a6", "a7"];
    for p in 0..PASSAGES {
        let (t0, _, _) = sample(p, 0);
        send(
            Topic::Events,
            t0,
            fox::log(t0, LogLevel::Info, "passage", &format!("passage {p} start")),
        );
        let mut path = Vec::new();
        for i in 0..TICKS {
            let (t, s, p_OT) = sample(p, i);
            path.push(p_OT);
            let X_OT = Isometry3::from_parts(
                Translation3::new(p_OT[0], p_OT[1], p_OT[2]),
                UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
            );
            send(
                Topic::Tf,
                t,
                fox::frame_transforms(
                    t,
                    &[
                        ("world", "object", &Isometry3::translation(0.5, 0.0, 0.1)),
                        ("object", "cutter_tool", &X_OT),
                    ],
                ),
            );
            send(Topic::ToolPose, t, fox::pose_in_frame(t, "object", &X_OT));
            send(
                Topic::ToolPoseDesired,
                t,
                fox::pose_in_frame(t, "object", &X_OT),
            );
            let q = [0.1 * i as f64; 7];
            send(
                Topic::CutterJoints,
                t,
                fox::joint_state(t, &names, &q, &[0.01; 7], &[0.01; 7]),
            );
            send(
                Topic::PullerJoints,
                t,
                fox::joint_state(t, &names, &q, &[0.0; 7], &[0.0; 7]),
            );
            let f = force(p, i);
            send(
                Topic::CutterWrench,
                t,
                fox::wrench(t, "cutter_tool", &[-f, 0.1, 0.2], &[0.0, 0.01, 0.0]),
            );
            send(
                Topic::ControlTerms,
                t,
                // The controller's own record type, so that the layout's plots are checked
                // against the field names the recording really has.
                serde_json::to_value(ControlTerms {
                    t_s: t,
                    passage: p as usize,
                    phase: "cut".into(),
                    s_m: s,
                    p_OT,
                    resistive_force_n: -f,
                    zdot_slice_m_s: -0.001,
                    lift_m: -0.0005,
                    vision: VisionTerms {
                        valid: true,
                        cut_points_O: vec![
                            [p_OT[0], p_OT[1], 0.04],
                            [p_OT[0] + 0.01, p_OT[1], 0.04],
                        ],
                        dp_y_m: 0.0001,
                        dR_rotvec: [0.0, 0.0, 0.001],
                        ..VisionTerms::default()
                    },
                    V_star_O: [0.01, 0.0, -0.001, 0.0, 0.0, 0.0],
                    qp: QpTerms {
                        status: "solved".into(),
                        active: vec![None, None, Some("velocity".into()), None, None, None, None],
                        manipulability: 0.05,
                        ..QpTerms::default()
                    },
                    ..ControlTerms::default()
                })
                .expect("terms"),
            );
            if i % 10 == 0 {
                send(
                    Topic::CameraImage,
                    t,
                    fox::compressed_image(t, "camera", "png", &[137, 80, 78, 71, 13, 10, 26, 10]),
                );
                send(
                    Topic::CameraAnnotations,
                    t,
                    fox::image_points_and_line(
                        t,
                        &[[100.0, 200.0], [150.0, 210.0], [200.0, 220.0]],
                        Some(([100.0, 200.0], [200.0, 220.0])),
                    ),
                );
            }
        }
        send(
            Topic::Scene,
            sample(p, TICKS - 1).0,
            fox::scene_lines(
                sample(p, TICKS - 1).0,
                "object",
                &[
                    ("planned", &pts, [0.0, 0.0, 0.0, 1.0], 0.001),
                    ("tool_path", &path, [0.0, 0.4, 1.0, 1.0], 0.001),
                ],
            ),
        );
        rec.flush_chunk();
    }
    sent
}

fn run_summary() -> Value {
    json!({"separated": true, "passages": 3, "peak_resistive_force_n": 6.0,
           "plan": {"file": "plans/test.yaml", "sha256": "ab".repeat(32)},
           "per_passage": [{"index": 0, "peak_force_n": 3.0, "end": "completed"},
                           {"index": 1, "peak_force_n": 6.0, "end": "completed"},
                           {"index": 2, "peak_force_n": 2.0, "end": "separated"}]})
}

/// Messages per topic, read with MessageStream (lenient about the end for truncated files).
fn read_counts(bytes: &[u8]) -> (BTreeMap<String, u64>, Vec<mcap::Message<'static>>, bool) {
    let mut counts = BTreeMap::new();
    let mut msgs = Vec::new();
    let mut errored = false;
    let stream =
        mcap::MessageStream::new_with_options(bytes, mcap::read::Options::IgnoreEndMagic.into())
            .expect("stream");
    for m in stream {
        match m {
            Ok(m) => {
                *counts.entry(m.channel.topic.clone()).or_insert(0) += 1;
                msgs.push(m);
            }
            Err(_) => {
                errored = true;
                break;
            }
        }
    }
    (counts, msgs, errored)
}

#[test]
fn embedded_schemas_are_the_official_ones() {
    for topic in Topic::ALL.into_iter().filter(|t| t.is_foxglove()) {
        let embedded: Value = serde_json::from_str(topic.schema_json()).expect("json");
        assert_eq!(
            embedded,
            official_schema(topic.schema_name()),
            "{}",
            topic.name()
        );
        assert_eq!(embedded["title"], topic.schema_name());
    }
    for topic in Topic::ALL {
        let s: Value = serde_json::from_str(topic.schema_json()).expect("json");
        assert_eq!(s["title"], topic.schema_name(), "title = schema name");
    }
}

#[test]
fn full_run_reads_back_with_every_channel_schema_count_attachment_and_metadata() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("run.mcap");
    let rec = Recorder::create(&path, meta(), attachments(), 100_000).expect("create");
    let sent = write_run(&rec);
    let stats = rec.finish(&run_summary()).expect("finish");
    let total_sent: u64 = sent.values().sum();
    assert_eq!(stats.dropped, 0);
    assert_eq!(
        stats.messages,
        total_sent + 1,
        "+1: the /softcut/drops message"
    );
    let bytes = std::fs::read(&path).expect("read");
    assert_eq!(stats.bytes, bytes.len() as u64);

    // Summary section: every channel with its exact schema name and encodings.
    let summary = mcap::Summary::read(&bytes)
        .expect("summary")
        .expect("present");
    assert_eq!(summary.channels.len(), Topic::ALL.len());
    let stats_rec = summary.stats.as_ref().expect("statistics");
    for topic in Topic::ALL {
        let (id, ch) = summary
            .channels
            .iter()
            .find(|(_, c)| c.topic == topic.name())
            .unwrap_or_else(|| panic!("channel {}", topic.name()));
        let schema = ch.schema.as_ref().expect("schema");
        assert_eq!(schema.name, topic.schema_name());
        assert_eq!(schema.encoding, "jsonschema");
        assert_eq!(ch.message_encoding, "json");
        let expected =
            sent.get(topic.name()).copied().unwrap_or(0) + u64::from(topic == Topic::Drops);
        assert_eq!(
            stats_rec
                .channel_message_counts
                .get(id)
                .copied()
                .unwrap_or(0),
            expected,
            "{}",
            topic.name()
        );
    }
    // Hand count for one topic: 3 passages x 40 ticks.
    assert_eq!(sent["/control/terms"], 120);
    assert_eq!(sent["/camera/image"], 12);

    // Attachments byte for byte.
    let names: Vec<&str> = summary
        .attachment_indexes
        .iter()
        .map(|a| a.name.as_str())
        .collect();
    assert_eq!(names, ["plans/test.yaml", "calibrations/camera.yaml"]);
    let a0 = mcap::read::attachment(&bytes, &summary.attachment_indexes[0]).expect("attachment");
    assert_eq!(a0.data.as_ref(), PLAN_YAML);
    assert_eq!(a0.media_type, "application/yaml");

    // Metadata: provenance, summary, drops.
    let mut md = BTreeMap::new();
    for idx in &summary.metadata_indexes {
        let m = mcap::read::metadata(&bytes, idx).expect("metadata");
        md.insert(m.name.clone(), m.metadata);
    }
    let run = &md["softcut.run"];
    assert_eq!(run["plan_sha256"], "ab".repeat(32));
    assert_eq!(run["seed"], "42");
    assert_eq!(run["softcut_version"], "0.1.0");
    assert_eq!(run["start_unix_ns"], EPOCH.to_string());
    assert_eq!(run["start_time"], "2026-12-17T10:00:00Z");
    let cl: Vec<String> = serde_json::from_str(&run["command_line"]).expect("json");
    assert_eq!(cl, ["softcut", "dry-run", "plans/test.yaml"]);
    let s: Value = serde_json::from_str(&md["softcut.summary"]["json"]).expect("json");
    assert_eq!(s, run_summary());
    assert_eq!(md["softcut.summary"]["separated"], "true");
    assert_eq!(md["softcut.drops"]["total"], "0");

    // Every message: counts per topic, schema validity, log_time = publish_time = the start
    // plus t_s, in ns.
    let (counts, msgs, errored) = read_counts(&bytes);
    assert!(!errored);
    for topic in Topic::ALL {
        let expected =
            sent.get(topic.name()).copied().unwrap_or(0) + u64::from(topic == Topic::Drops);
        assert_eq!(counts.get(topic.name()).copied().unwrap_or(0), expected);
    }
    let validators: BTreeMap<&str, jsonschema::Validator> = Topic::ALL
        .into_iter()
        .map(|t| (t.name(), validator(t)))
        .collect();
    for m in &msgs {
        let v: Value = serde_json::from_slice(&m.data).expect("json message");
        let val = &validators[m.channel.topic.as_str()];
        let errs: Vec<String> = val.iter_errors(&v).map(|e| e.to_string()).collect();
        assert!(errs.is_empty(), "{}: {errs:?}", m.channel.topic);
        assert_eq!(m.log_time, m.publish_time);
        if m.channel.topic == "/control/terms" {
            let t_s = v["t_s"].as_f64().expect("t_s");
            assert_eq!(m.log_time, EPOCH + (t_s * 1e9).round() as u64);
        }
        if let Some(ts) = v.get("timestamp") {
            let ns = ts["sec"].as_u64().expect("sec") * 1_000_000_000
                + ts["nsec"].as_u64().expect("nsec");
            assert_eq!(ns, m.log_time, "{}", m.channel.topic);
        }
    }
    let drops: Vec<&mcap::Message> = msgs
        .iter()
        .filter(|m| m.channel.topic == "/softcut/drops")
        .collect();
    let d: Value = serde_json::from_slice(&drops[0].data).expect("json");
    assert_eq!(d["total"], 0);
}

#[test]
fn builders_match_hand_computed_values_and_official_schemas() {
    // 90 deg about z: quaternion (0, 0, sin 45, cos 45).
    let X = Isometry3::from_parts(
        Translation3::new(1.0, 2.0, 3.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2),
    );
    let tf = fox::frame_transforms(1.5, &[("world", "object", &X)]);
    assert_valid(Topic::Tf, &tf);
    let t = &tf["transforms"][0];
    assert_eq!(t["timestamp"], json!({"sec": 1, "nsec": 500_000_000}));
    assert_eq!(t["parent_frame_id"], "world");
    assert_eq!(t["child_frame_id"], "object");
    assert_eq!(t["translation"], json!({"x": 1.0, "y": 2.0, "z": 3.0}));
    let h = std::f64::consts::FRAC_1_SQRT_2;
    for (k, want) in [("x", 0.0), ("y", 0.0), ("z", h), ("w", h)] {
        let got = t["rotation"][k].as_f64().expect("number");
        assert!((got - want).abs() < 1e-12, "{k}: {got} vs {want}");
    }
    let p = fox::pose_in_frame(0.25, "object", &X);
    assert_valid(Topic::ToolPose, &p);
    assert_eq!(p["pose"]["position"], json!({"x": 1.0, "y": 2.0, "z": 3.0}));

    let log = fox::log(2.0, LogLevel::Warning, "supervisor", "force limit");
    assert_valid(Topic::Events, &log);
    assert_eq!(log["level"], 3);

    let pts = [[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.2, 0.01, 0.0]];
    let scene = fox::scene_lines(
        0.0,
        "object",
        &[("planned", &pts, [1.0, 0.0, 0.0, 1.0], 0.002)],
    );
    assert_valid(Topic::Scene, &scene);
    assert_eq!(
        scene["entities"][0]["lines"][0]["points"][2],
        json!({"x": 0.2, "y": 0.01, "z": 0.0})
    );

    let img = fox::compressed_image(0.0, "camera", "png", b"abc");
    assert_valid(Topic::CameraImage, &img);
    assert_eq!(img["data"], "YWJj", "base64 of abc");

    let ann = fox::image_points_and_line(0.0, &[[1.0, 2.0]], Some(([0.0, 0.0], [10.0, 5.0])));
    assert_valid(Topic::CameraAnnotations, &ann);
    assert_eq!(ann["points"][0]["type"], 1, "POINTS");
    assert_eq!(ann["points"][1]["type"], 3, "LINE_STRIP");
    let ann0 = fox::image_points_and_line(0.0, &[], None);
    assert_valid(Topic::CameraAnnotations, &ann0);
    assert_eq!(ann0["points"].as_array().map(|a| a.len()), Some(1));

    let cal = fox::camera_calibration(0.0, "camera", &calibration());
    assert_valid(Topic::CameraCalibration, &cal);
    assert_eq!(
        cal["K"],
        json!([800.0, 0.0, 320.5, 0.0, 810.0, 240.5, 0.0, 0.0, 1.0])
    );
    assert_eq!(cal["P"].as_array().map(|a| a.len()), Some(12));

    let j = fox::joint_state(0.0, &["a1"], &[0.5], &[0.1], &[0.2]);
    assert_valid(Topic::CutterJoints, &j);
    let w = fox::wrench(0.0, "cutter_tool", &[-1.0, 0.0, 0.0], &[0.0; 3]);
    assert_valid(Topic::CutterWrench, &w);
    // A wrench with a missing component is rejected by softcut's schema.
    let mut bad = w.clone();
    bad["force"] = json!([1.0, 2.0]);
    assert!(!validator(Topic::CutterWrench).is_valid(&bad));
}

#[test]
fn full_queue_drops_are_counted_per_topic_and_recorded() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("run.mcap");
    let rec = Recorder::create(&path, meta(), vec![], 1).expect("create");
    // Build first so that sending is a tight loop the writer cannot keep up with.
    let big: Vec<f64> = (0..400).map(|k| k as f64 * 0.001).collect();
    let msgs: Vec<Record> = (0..20_000)
        .map(|k| Record {
            topic: if k % 2 == 0 {
                Topic::ControlTerms
            } else {
                Topic::CutterWrench
            },
            t_s: k as f64 * 1e-3,
            payload: json!({"t_s": k as f64 * 1e-3, "passage": 0, "data": big}),
        })
        .collect();
    for m in msgs {
        rec.send(m);
    }
    rec.send(Record {
        topic: Topic::Events,
        t_s: f64::NAN,
        payload: json!({}),
    });
    let d_terms = rec.dropped_on(Topic::ControlTerms);
    let d_wrench = rec.dropped_on(Topic::CutterWrench);
    assert!(d_terms + d_wrench > 0, "a 1-slot queue must overflow");
    assert_eq!(rec.dropped(), d_terms + d_wrench + 1, "+1 invalid time");
    let stats = rec.finish(&json!({})).expect("finish");
    assert_eq!(stats.dropped, d_terms + d_wrench + 1);
    // Written + dropped = sent, for each topic.
    let bytes = std::fs::read(&path).expect("read");
    let (counts, msgs, _) = read_counts(&bytes);
    assert_eq!(counts["/control/terms"] + d_terms, 10_000);
    assert_eq!(counts["/cutter/wrench"] + d_wrench, 10_000);
    assert_eq!(counts.get("/events"), None);
    assert_eq!(stats.messages, 20_000 - d_terms - d_wrench + 1);
    let drop_msg = msgs
        .iter()
        .find(|m| m.channel.topic == "/softcut/drops")
        .expect("drops message");
    let v: Value = serde_json::from_slice(&drop_msg.data).expect("json");
    assert_eq!(v["total"], stats.dropped);
    assert_eq!(v["by_topic"]["/control/terms"], d_terms);
    assert_eq!(v["by_topic"]["/cutter/wrench"], d_wrench);
    assert_eq!(v["invalid_time"], 1);
}

#[test]
fn recorder_dropped_without_finish_still_finishes_the_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("run.mcap");
    let sent = {
        let rec = Recorder::create(&path, meta(), attachments(), 100_000).expect("create");
        write_run(&rec)
        // rec dropped here, as on an early return or an unwinding panic.
    };
    let bytes = std::fs::read(&path).expect("read");
    let summary = mcap::Summary::read(&bytes)
        .expect("summary")
        .expect("finished");
    assert_eq!(summary.attachment_indexes.len(), 2);
    let names: Vec<&str> = summary
        .metadata_indexes
        .iter()
        .map(|m| m.name.as_str())
        .collect();
    assert!(names.contains(&"softcut.run") && names.contains(&"softcut.drops"));
    assert!(!names.contains(&"softcut.summary"), "no summary was given");
    let (counts, _, errored) = read_counts(&bytes);
    assert!(!errored);
    for (topic, n) in &sent {
        assert_eq!(counts[*topic], *n, "{topic}");
    }
}

#[test]
fn truncated_file_yields_every_flushed_chunk_and_reports() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("run.mcap");
    let rec = Recorder::create(&path, meta(), attachments(), 100_000).expect("create");
    write_run(&rec);
    rec.finish(&run_summary()).expect("finish");
    let bytes = std::fs::read(&path).expect("read");
    let summary = mcap::Summary::read(&bytes)
        .expect("summary")
        .expect("finished");
    let mut chunks = summary.chunk_indexes.clone();
    chunks.sort_by_key(|c| c.chunk_start_offset);
    // One chunk of channels, then one per passage (flush_chunk), then one for the drops message.
    assert_eq!(chunks.len(), PASSAGES as usize + 2);
    // Cut in the middle of the third chunk (passage 1): chunks 0 and 1 (channels, passage 0) are whole.
    let cut_chunk = &chunks[2];
    let cut_at = (cut_chunk.chunk_start_offset + cut_chunk.chunk_length / 2) as usize;
    let mut expected = 0usize;
    for c in &chunks[..2] {
        expected += summary.stream_chunk(&bytes, c).expect("chunk").count();
    }
    // Passage 0 holds: 1 event + 40 ticks x 7 + 4 images + 4 annotations + 1 scene, plus the curve
    // and the calibration sent before it.
    assert_eq!(expected, 2 + 1 + 40 * 7 + 4 + 4 + 1);
    let truncated = dir.path().join("cut.mcap");
    std::fs::write(&truncated, &bytes[..cut_at]).expect("write");
    let tbytes = std::fs::read(&truncated).expect("read");
    assert!(matches!(mcap::Summary::read(&tbytes), Err(_) | Ok(None)));
    let (counts, msgs, errored) = read_counts(&tbytes);
    assert!(
        errored,
        "the partial chunk is an error after the complete ones"
    );
    assert_eq!(msgs.len(), expected);
    assert_eq!(counts["/control/terms"], TICKS);

    // The report reads what there is and says so.
    let out = dir.path().join("report");
    let files = softcut::report::write(&truncated, &out).expect("report");
    let html = std::fs::read_to_string(&files.index).expect("index");
    assert!(html.contains("cut short"));
    let run = softcut::report::read_run(&truncated).expect("read_run");
    assert!(run.truncated);
    assert_eq!(run.terms.len(), TICKS as usize);
    assert_eq!(run.passages(), vec![0]);
    assert_eq!(run.metadata["softcut.run"]["seed"], "42");
}

/// Parses `points="x,y x,y ..."`.
fn poly_points(node: &roxmltree::Node) -> Vec<[f64; 2]> {
    node.attribute("points")
        .unwrap_or("")
        .split_whitespace()
        .map(|pair| {
            let mut it = pair.split(',').map(|v| v.parse::<f64>().expect("number"));
            [it.next().expect("x"), it.next().expect("y")]
        })
        .collect()
}

fn polylines<'a>(doc: &'a roxmltree::Document, series: &str) -> Vec<roxmltree::Node<'a, 'a>> {
    doc.descendants()
        .filter(|n| n.has_tag_name("polyline") && n.attribute("data-series") == Some(series))
        .collect()
}

/// The pixel coordinates are one affine map of the data for each axis (data -> pixel).
fn assert_affine(data: &[[f64; 2]], px: &[[f64; 2]]) {
    assert_eq!(data.len(), px.len());
    let (a, b) = (data[0], data[data.len() - 1]);
    let (pa, pb) = (px[0], px[px.len() - 1]);
    for (d, p) in data.iter().zip(px) {
        for ax in 0..2 {
            if (b[ax] - a[ax]).abs() > 1e-12 {
                let want = pa[ax] + (d[ax] - a[ax]) / (b[ax] - a[ax]) * (pb[ax] - pa[ax]);
                assert!(
                    (p[ax] - want).abs() < 0.02,
                    "axis {ax}: {} vs {want}",
                    p[ax]
                );
            }
        }
    }
}

#[test]
fn report_figures_are_svg_with_the_runs_series() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("run.mcap");
    let rec = Recorder::create(&path, meta(), attachments(), 100_000).expect("create");
    write_run(&rec);
    rec.finish(&run_summary()).expect("finish");
    let out = dir.path().join("report");
    let files = softcut::report::write(&path, &out).expect("report");
    for f in [&files.fig5, &files.fig6, &files.fig7] {
        assert!(f.exists());
    }

    let fig5 = std::fs::read_to_string(&files.fig5).expect("fig5");
    let doc = roxmltree::Document::parse(&fig5).expect("fig5 is XML");
    assert!(doc
        .root_element()
        .has_tag_name(("http://www.w3.org/2000/svg", "svg")));
    let planned = polylines(&doc, "planned curve");
    assert_eq!(planned.len(), 1);
    let px = poly_points(&planned[0]);
    assert_eq!(px.len(), CURVE_POINTS);
    let data: Vec<[f64; 2]> = curve_points()
        .iter()
        .map(|p| [p[0] * 1e3, p[1] * 1e3])
        .collect();
    assert_affine(&data, &px);
    // Pixel y grows downwards: the curve y rises with x, so its pixel y falls.
    assert!(px[CURVE_POINTS - 1][1] < px[0][1]);
    for p in 0..PASSAGES {
        let path = polylines(&doc, &format!("tool path, passage {p}"));
        assert_eq!(path.len(), 1);
        assert_eq!(poly_points(&path[0]).len(), TICKS as usize);
    }
    // Vision: two distinct points per tick.
    let vision = polylines(&doc, "vision-extracted curve");
    assert_eq!(
        poly_points(&vision[0]).len(),
        2 * (PASSAGES * TICKS) as usize
    );
    let texts: Vec<String> = doc
        .descendants()
        .filter(|n| n.has_tag_name("text"))
        .filter_map(|n| n.text().map(str::to_string))
        .collect();
    assert!(texts.iter().any(|t| t == "x in object frame O (mm)"));
    assert!(texts.iter().any(|t| t == "y in object frame O (mm)"));
    assert!(texts.iter().any(|t| t == "planned curve"), "legend entry");
    // The passages are named by a colour bar, not by a legend entry each; each path's colour is
    // its place on the sequential scale (first passage t = 0, last t = 1).
    assert!(
        !texts.iter().any(|t| t.starts_with("tool path, passage ")),
        "{texts:?}"
    );
    assert!(
        texts.iter().any(|t| t == "tool path, passage"),
        "colour bar label"
    );
    assert!(
        texts.iter().any(|t| t == &(PASSAGES - 1).to_string()),
        "colour bar end"
    );
    for p in 0..PASSAGES {
        let path = polylines(&doc, &format!("tool path, passage {p}"));
        let want = softcut::report::svg::sequential(p as f64 / (PASSAGES - 1) as f64);
        assert_eq!(
            path[0].attribute("stroke"),
            Some(want.as_str()),
            "passage {p}"
        );
    }

    // Fig. 6: passages 0 and 1 (peak force in passage 1); Fig. 7: passage 2.
    let fig6 = std::fs::read_to_string(&files.fig6).expect("fig6");
    let doc6 = roxmltree::Document::parse(&fig6).expect("fig6 is XML");
    let fig7 = std::fs::read_to_string(&files.fig7).expect("fig7");
    let doc7 = roxmltree::Document::parse(&fig7).expect("fig7 is XML");
    for p in 0..PASSAGES {
        let name = format!("passage {p}");
        let (in6, in7) = (polylines(&doc6, &name), polylines(&doc7, &name));
        if p <= 1 {
            assert_eq!((in6.len(), in7.len()), (2, 0), "{name}: force and z panels");
        } else {
            assert_eq!((in6.len(), in7.len()), (0, 2), "{name}");
        }
        let (force_poly, z_poly) = if p <= 1 {
            (&in6[0], &in6[1])
        } else {
            (&in7[0], &in7[1])
        };
        let fdata: Vec<[f64; 2]> = (0..TICKS)
            .map(|i| [sample(p, i).1 * 1e3, -force(p, i)])
            .collect();
        assert_affine(&fdata, &poly_points(force_poly));
        let zdata: Vec<[f64; 2]> = (0..TICKS)
            .map(|i| [sample(p, i).1 * 1e3, sample(p, i).2[2] * 1e3])
            .collect();
        assert_affine(&zdata, &poly_points(z_poly));
    }
    let texts6: Vec<&str> = doc6
        .descendants()
        .filter(|n| n.has_tag_name("text"))
        .filter_map(|n| n.text())
        .collect();
    // The force axis says its sign: the data are f_x as recorded (negative: resisting).
    assert!(texts6.contains(&softcut::report::FORCE_LABEL));
    assert!(softcut::report::FORCE_LABEL.contains("negative"));
    assert!(texts6.contains(&"tool z in object frame O (mm)"));
    assert!(texts6.contains(&"progress s along the curve (mm)"));

    let html = std::fs::read_to_string(&files.index).expect("index");
    for needle in [
        "fig5-xy.svg",
        "fig6-initial.svg",
        "fig7-propagation.svg",
        "peak_resistive_force_n",
        // Rounded, with the unit its key's suffix names.
        "<td>6.00 N</td>",
        "<td class=\"num\">6.00 N</td>",
        "Separated in 3 passage(s).",
        "Initial cut (Fig. 6): passages 0, 1; propagation (Fig. 7): passages 2.",
        "plans/test.yaml (application/yaml, 28 bytes)",
        "separated",
        &"ab".repeat(32),
    ] {
        assert!(html.contains(needle), "index.html lacks {needle}");
    }
    assert!(!html.contains("cut short"));
    // The verdict first, then the figures, then the tables.
    let at = |n: &str| html.find(n).unwrap_or_else(|| panic!("{n} missing"));
    assert!(at("Separated in 3") < at("fig5-xy.svg"));
    assert!(at("fig7-propagation.svg") < at("<h2>Summary"));
}

#[test]
fn report_errors_name_the_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let missing = dir.path().join("nope.mcap");
    let e = softcut::report::write(&missing, dir.path()).expect_err("missing");
    assert!(e.to_string().contains("nope.mcap"));
    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"not an mcap file at all").expect("write");
    let e = softcut::report::write(&junk, dir.path()).expect_err("junk");
    assert!(e.to_string().contains("junk.mcap") && e.to_string().contains("not an MCAP"));
    // A recording with no curve and no terms has nothing to draw.
    let empty = dir.path().join("empty.mcap");
    Recorder::create(&empty, meta(), vec![], 8)
        .expect("create")
        .finish(&json!({}))
        .expect("finish");
    let e = softcut::report::write(&empty, &dir.path().join("r")).expect_err("empty");
    assert!(e.to_string().contains("empty.mcap") && e.to_string().contains("nothing to report"));
    assert!(matches!(
        Recorder::create(&dir.path().join("x.mcap"), meta(), vec![], 0),
        Err(softcut::record::RecordError::Capacity(0))
    ));
}

#[test]
fn foxglove_layout_names_only_recorded_topics_and_frames() {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("foxglove/softcut-layout.json"),
    )
    .expect("layout");
    let layout: Value = serde_json::from_str(&text).expect("layout is JSON");
    let cfg = &layout["configById"];
    let mut topics: Vec<String> = Vec::new();
    let mut plot_paths: Vec<String> = Vec::new();
    let mut frames_named: Vec<String> = Vec::new();
    for (id, panel) in cfg.as_object().expect("configById") {
        if let Some(t) = panel["topics"].as_object() {
            topics.extend(t.keys().cloned());
        }
        if let Some(t) = panel["transforms"].as_object() {
            frames_named.extend(
                t.keys()
                    .filter_map(|k| k.strip_prefix("frame:").map(str::to_string)),
            );
        }
        if let Some(f) = panel["followTf"].as_str() {
            frames_named.push(f.to_string());
        }
        let im = &panel["imageMode"];
        for k in ["imageTopic", "calibrationTopic"] {
            if let Some(t) = im[k].as_str() {
                topics.push(t.to_string());
            }
        }
        if let Some(a) = im["annotations"].as_object() {
            topics.extend(a.keys().cloned());
        }
        if let Some(t) = panel["topicToRender"].as_str() {
            topics.push(t.to_string());
        }
        if let Some(paths) = panel["paths"].as_array() {
            assert!(id.starts_with("Plot!"));
            plot_paths.extend(
                paths
                    .iter()
                    .filter_map(|p| p["value"].as_str().map(str::to_string)),
            );
        }
    }
    assert!(
        topics.len() >= 7 && plot_paths.len() == 6,
        "{topics:?} {plot_paths:?}"
    );
    // The plots README promises: the resistive force, the tool z and the slicing speed.
    for p in [
        "/control/terms.resistive_force_n",
        "/control/terms.p_OT[2]",
        "/control/terms.zdot_slice_m_s",
    ] {
        assert!(plot_paths.iter().any(|x| x == p), "{p} in {plot_paths:?}");
    }
    for t in &topics {
        assert!(
            Topic::from_name(t).is_some(),
            "layout names unknown topic {t}"
        );
    }
    for f in &frames_named {
        assert!(
            softcut::record::frames::ALL.contains(&f.as_str()),
            "unknown frame {f}"
        );
    }
    // Every plotted field resolves to a number in a message of the synthetic run.
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("run.mcap");
    let rec = Recorder::create(&path, meta(), vec![], 100_000).expect("create");
    write_run(&rec);
    rec.finish(&json!({})).expect("finish");
    let bytes = std::fs::read(&path).expect("read");
    let (_, msgs, _) = read_counts(&bytes);
    for p in &plot_paths {
        let (topic, field) = p.split_at(p.find('.').expect("topic.field"));
        let msg = msgs
            .iter()
            .find(|m| m.channel.topic == topic)
            .expect("topic recorded");
        let mut v: Value = serde_json::from_slice(&msg.data).expect("json");
        for part in field.trim_start_matches('.').split('.') {
            let (name, index) = match part.split_once('[') {
                Some((n, i)) => (
                    n,
                    Some(i.trim_end_matches(']').parse::<usize>().expect("index")),
                ),
                None => (part, None),
            };
            v = v[name].clone();
            if let Some(i) = index {
                v = v[i].clone();
            }
        }
        assert!(v.is_number(), "{p} is not a number in the recording");
    }
}

#[test]
fn reading_any_prefix_or_corruption_of_a_recording_never_panics() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("run.mcap");
    let rec = Recorder::create(&path, meta(), attachments(), 100_000).expect("create");
    write_run(&rec);
    rec.finish(&run_summary()).expect("finish");
    let bytes = std::fs::read(&path).expect("read");
    let cut = dir.path().join("cut.mcap");
    let mut last_terms = 0;
    for len in (0..bytes.len()).step_by(211) {
        std::fs::write(&cut, &bytes[..len]).expect("write");
        match softcut::report::read_run(&cut) {
            Ok(run) => {
                // Only a prefix that lacks no more than (part of) the closing magic bytes holds
                // every record, the footer included: it reads as whole.
                let whole = len + mcap::MAGIC.len() > bytes.len();
                assert_eq!(
                    run.truncated,
                    !whole,
                    "a prefix of {len} of {} bytes",
                    bytes.len()
                );
                // Longer prefixes never yield fewer samples.
                assert!(run.terms.len() >= last_terms);
                last_terms = run.terms.len();
            }
            Err(e) => assert!(e.to_string().contains("cut.mcap")),
        }
    }
    // The longest prefixes lack only the summary section: every passage's chunk is whole.
    assert_eq!(last_terms, (PASSAGES * TICKS) as usize);
    // Flipped bytes anywhere: an error or a partial read, never a panic.
    for (k, pos) in (8..bytes.len()).step_by(977).enumerate() {
        let mut bad = bytes.clone();
        bad[pos] ^= 0x5a ^ (k as u8);
        std::fs::write(&cut, &bad).expect("write");
        let _ = softcut::report::read_run(&cut);
    }
}

#[test]
fn a_chunk_left_open_is_closed_after_the_flush_interval() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("run.mcap");
    let rec = Recorder::create(&path, meta(), vec![], 16).expect("create");
    rec.send(Record {
        topic: Topic::Events,
        t_s: 0.5,
        payload: fox::log(0.5, LogLevel::Info, "passage", "start"),
    });
    // No flush_chunk: while the recorder is still open, the message is on disk once the interval
    // has passed (as if the process died now).
    std::thread::sleep(softcut::record::FLUSH_INTERVAL + std::time::Duration::from_millis(1500));
    let bytes = std::fs::read(&path).expect("read");
    let (counts, msgs, _) = read_counts(&bytes);
    assert_eq!(counts.get("/events"), Some(&1));
    assert_eq!(msgs[0].log_time, EPOCH + 500_000_000);
    drop(rec);
}

// ---- Through the binary, as users run it -------------------------------------------------------

fn softcut_bin() -> &'static str {
    env!("CARGO_BIN_EXE_softcut")
}

/// Waits for `child`; the deadline only keeps a hang from stalling the suite (then the child is
/// killed and the test fails), nothing is asserted about time.
fn wait_or_kill(mut child: std::process::Child, what: &str) -> std::process::Output {
    let give_up = std::time::Instant::now() + std::time::Duration::from_secs(120);
    loop {
        if child.try_wait().expect("try_wait").is_some() {
            return child.wait_with_output().expect("output");
        }
        if std::time::Instant::now() >= give_up {
            let _ = child.kill();
            let _ = child.wait();
            panic!("{what}: softcut hung");
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
}

fn report_of(input: &Path, out: &Path) -> std::process::Output {
    let child = std::process::Command::new(softcut_bin())
        .arg("report")
        .arg(input)
        .arg("--out")
        .arg(out)
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawn softcut report");
    wait_or_kill(child, &input.display().to_string())
}

#[test]
fn report_refuses_devices_fifos_and_directories_naming_them() {
    let dir = tempfile::tempdir().expect("tempdir");
    let fifo = dir.path().join("run.mcap");
    let made = std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .expect("mkfifo");
    assert!(made.success());
    for (input, kind) in [
        (PathBuf::from("/dev/zero"), "a character device"),
        (fifo.clone(), "a FIFO"),
        (dir.path().to_path_buf(), "a directory"),
    ] {
        let o = report_of(&input, &dir.path().join("report"));
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{}: {err}", input.display());
        assert!(
            err.contains(&format!("{}: not a regular file ({kind})", input.display())),
            "{err}"
        );
    }
    assert!(!dir.path().join("report").exists(), "nothing was drawn");
}

/// `softcut dry-run` under a file size limit of 1 MiB (`ulimit -f 2048` in 512-byte blocks, the
/// POSIX unit dash uses), SIGXFSZ ignored so a write past it fails with EFBIG ("File too large"),
/// as a full disk fails with ENOSPC. The operator stop at 120 s of simulated time bounds the run
/// should the loop not stop on the failure.
fn size_limited_dry_run(out: &Path) -> std::process::Output {
    let plan = Path::new(env!("CARGO_MANIFEST_DIR")).join("tasks/foam-block.yaml");
    let child = std::process::Command::new("sh")
        .arg("-c")
        .arg(r#"trap '' XFSZ; ulimit -f 2048 || exit 99; exec "$0" dry-run "$1" --out "$2" --seed 1 --fault stop@120s"#)
        .arg(softcut_bin())
        .arg(plan)
        .arg(out)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawn sh");
    let o = wait_or_kill(child, "size-limited dry-run");
    assert_ne!(o.status.code(), Some(99), "ulimit -f refused");
    o
}

#[test]
fn a_recording_that_cannot_grow_names_run_mcap_exits_2_and_stays_readable() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("run");
    let o = size_limited_dry_run(&out);
    let err = String::from_utf8_lossy(&o.stderr);
    let mcap_path = out.join("run.mcap");
    assert_eq!(
        o.status.code(),
        Some(2),
        "a file that cannot be written: {err}"
    );
    assert!(
        err.contains(&format!(
            "{}: cannot write: File too large (os error 27)",
            mcap_path.display()
        )),
        "{err}"
    );
    // Nothing was written past the limit, and what was written reads back: the channels, the
    // plan and calibrations, and every chunk closed before the failure.
    let bytes = std::fs::read(&mcap_path).expect("run.mcap");
    assert!(bytes.len() <= 1 << 20, "{} bytes", bytes.len());
    let (counts, _, errored) = read_counts(&bytes);
    assert!(
        errored,
        "the recording ends inside the chunk it was writing"
    );
    assert!(
        counts.get("/control/terms").copied().unwrap_or(0) > 0,
        "{counts:?}"
    );
    assert_eq!(counts.get("/plan/curve"), Some(&1));
    let run = softcut::report::read_run(&mcap_path).expect("read_run");
    assert!(run.truncated);
    assert_eq!(run.metadata["softcut.run"]["seed"], "1");
    assert!(
        run.attachments
            .iter()
            .any(|(name, _, _)| name.ends_with("foam-block.yaml")),
        "the plan is attached: {:?}",
        run.attachments
    );
    let r = report_of(&mcap_path, &out.join("report"));
    assert_eq!(
        r.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&r.stderr)
    );
    let html = std::fs::read_to_string(out.join("report/index.html")).expect("index.html");
    assert!(html.contains("cut short"));
}

/// The loop stops at the recorder's first write error: summary.json is written with the failure
/// as stop reason and as `recording_error`, the run stopped by the failure (not by the operator
/// stop at 120 s), with the blade lifted out first.
#[test]
fn a_recording_that_cannot_grow_stops_the_run_and_summary_json_says_why() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("run");
    let o = size_limited_dry_run(&out);
    let err = String::from_utf8_lossy(&o.stderr);
    let mcap_path = out.join("run.mcap");
    let failure = format!(
        "{}: cannot write: File too large (os error 27)",
        mcap_path.display()
    );
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("the run was stopped") && err.contains(&failure),
        "{err}"
    );
    let text = std::fs::read_to_string(out.join("summary.json"))
        .unwrap_or_else(|e| panic!("summary.json must be written ({e}); stderr: {err}"));
    let summary: Value = serde_json::from_str(&text).expect("summary.json is JSON");
    assert_eq!(summary["recording_error"], failure.as_str());
    let reason = summary["stop_reason"].as_str().expect("stopped");
    assert!(reason.contains(&failure), "{reason}");
    assert!(
        !reason.contains("operator stop"),
        "stopped by the failure: {reason}"
    );
    assert_eq!(summary["separated"], false);
    assert!(summary["sim_time_s"].as_f64().is_some_and(|t| t < 120.0));
    assert_eq!(summary["end"], "withdrawn", "{summary}");
    assert_eq!(summary["blade_in_material_at_end"], false, "{summary}");
}

#[test]
fn report_numbers_are_rounded_with_the_unit_their_key_names() {
    use softcut::report::readable;
    let r = |k: &str, v: Value| readable(k, &v).unwrap_or_default();
    assert_eq!(r("reached_s_m", json!(0.081_123_456_789)), "81.12 mm");
    assert_eq!(r("depth_m", json!(0.1)), "100.00 mm");
    assert_eq!(r("cut_deviation_rms_mm", json!(0.321_987)), "0.32 mm");
    assert_eq!(r("peak_force_n", json!(6.234_567_8)), "6.23 N");
    assert_eq!(r("sim_time_s", json!(879.126)), "879.13 s");
    assert_eq!(r("realtime_factor", json!(38.123_456)), "38.1");
    assert_eq!(r("realtime_factor", json!(0.012_345)), "0.0123");
    assert_eq!(r("passages", json!(29)), "29");
    assert_eq!(r("separated", json!(true)), "true");
    assert_eq!(r("stop_reason", json!(null)), "-");
}
