//! Cost of recording on the control loop's side: building a message and `Recorder::send`
//! (a `try_send` on the bounded queue), with the writer thread draining to a real file.
#![allow(non_snake_case)]

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde_json::json;
use softcut::record::{fox, Record, RecordMeta, Recorder, Topic};

fn bench(c: &mut Criterion) {
    let X = Isometry3::from_parts(
        Translation3::new(0.1, 0.05, 0.04),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 3.0),
    );
    c.bench_function("fox::frame_transforms 3 frames", |b| {
        b.iter(|| {
            black_box(fox::frame_transforms(
                black_box(1.0),
                &[
                    ("world", "object", &X),
                    ("object", "cutter_tool", &X),
                    ("cutter_tool", "camera", &X),
                ],
            ))
        })
    });
    let dir = tempfile::tempdir().expect("tempdir");
    let rec = Recorder::create(
        &dir.path().join("bench.mcap"),
        RecordMeta::default(),
        vec![],
        4096,
    )
    .expect("create");
    let mut t = 0.0;
    c.bench_function("build ControlTerms + Recorder::send", |b| {
        b.iter(|| {
            t += 1e-3;
            rec.send(Record {
                topic: Topic::ControlTerms,
                t_s: t,
                payload: json!({"t_s": t, "passage": 0, "s_m": t * 0.01, "p_OT": [0.1, 0.05, 0.04],
                                "resistive_force_n": 2.0, "V_star": [0.01, 0.0, 0.0, 0.0, 0.0, 0.0]}),
            })
        })
    });
    let _ = rec.finish(&json!({}));
}

criterion_group!(benches, bench);
criterion_main!(benches);
