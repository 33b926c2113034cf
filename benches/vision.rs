//! Synthetic camera and dot detection on a 640x480 frame (eq. 17 step 1).
//! Targets (release, median): render <= 1 ms per frame (15,000 frames of a 500 s plan at 30 Hz
//! at >= 30x real time), detection <= 1 ms per frame.
#![allow(non_snake_case)]

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use softcut::plan::model::CameraCalibration;
use softcut::sim::camera::{Renderer, TopSurface};
use softcut::vision::{
    encode_png, undistort_points_cv, DetectionMethod, DetectorParams, DotDetector,
};

fn scene() -> (
    CameraCalibration,
    Isometry3<f64>,
    TopSurface,
    Vec<Point3<f64>>,
) {
    let cam = CameraCalibration {
        width: 640,
        height: 480,
        fx: 600.0,
        fy: 590.0,
        cx: 322.5,
        cy: 236.0,
        distortion: [-0.28, 0.09, 0.001, -0.0015, 0.0],
        X_FC: Isometry3::identity(),
    };
    let eye = Vector3::new(0.12, 0.02, 0.30);
    let z = (Vector3::new(0.27, 0.05, 0.05) - eye).normalize();
    let x = z.cross(&Vector3::z()).normalize();
    let y = z.cross(&x);
    let R = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    let X_WC = Isometry3::from_parts(
        Translation3::from(eye),
        UnitQuaternion::from_rotation_matrix(&R),
    );
    let top = TopSurface {
        X_WO: Isometry3::translation(0.1, -0.05, 0.0),
        size: Vector3::new(0.4, 0.2, 0.05),
    };
    let dots = (0..12)
        .map(|i| Point3::new(0.12 + 0.03 * i as f64, 0.05, 0.05))
        .collect();
    (cam, X_WC, top, dots)
}

fn bench(c: &mut Criterion) {
    let (cam, X_WC, top, dots) = scene();
    let Ok(mut ren) = Renderer::new(&cam, 1) else {
        return;
    };
    c.bench_function("render_640x480", |b| {
        b.iter(|| black_box(ren.render(&X_WC, &top, &dots, 0.006)))
    });
    let Ok(img) = ren.render(&X_WC, &top, &dots, 0.006) else {
        return;
    };
    for (name, method) in [
        ("detect_components_640x480", DetectionMethod::Components),
        ("detect_blob_640x480", DetectionMethod::Blob),
    ] {
        let params = DetectorParams {
            method,
            ..DetectorParams::default()
        };
        let Ok(mut det) = DotDetector::with_params(&cam, (4.0, 40.0), params) else {
            return;
        };
        c.bench_function(name, |b| b.iter(|| black_box(det.detect(black_box(&img)))));
    }
    let Ok(mut det) = DotDetector::new(&cam, (4.0, 40.0)) else {
        return;
    };
    c.bench_function("detect_and_undistort_cv_640x480", |b| {
        b.iter(|| {
            let pts = det.detect(black_box(&img)).unwrap_or_default();
            black_box(undistort_points_cv(&cam, &pts))
        })
    });
    c.bench_function("encode_png_640x480", |b| {
        b.iter(|| black_box(encode_png(&img)))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
