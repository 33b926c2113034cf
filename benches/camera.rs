//! The real cell's camera feeds (`hw::camera`): what the control loop pays to take an
//! observation (`ready`, the slot's try_lock), and the simulated cell's lock-step frame: send a
//! 640x480 frame over loopback TCP, the client detects its dots, stores them, acks
//! (`SimCameraServer::send` + `wait_ack`), as `sim-cell --pacing lock-step` does per frame.
#![allow(non_snake_case)]

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::{Isometry3, Point3, Vector3};
use softcut::hw::camera::{SimCameraFeed, SimCameraServer};
use softcut::runner::camera::VisionFeed;
use softcut::sim::camera::{Renderer, TopSurface};
use softcut::vision::{diameter_range_px, DotDetector};

fn bench(c: &mut Criterion) {
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let Ok(plan) = softcut::plan::load(&root.join("tasks/foam-block.yaml")) else {
        return;
    };
    let cam = plan.calibration.camera;
    let detector = || {
        diameter_range_px(&cam, 0.004, (0.05, 1.0))
            .ok()
            .and_then(|r| DotDetector::new(&cam, r).ok())
    };
    let top = TopSurface {
        X_WO: Isometry3::identity(),
        size: Vector3::new(0.2, 0.2, 0.1),
    };
    let dots: Vec<Point3<f64>> = (0..17)
        .map(|i| Point3::new(0.02 + 0.01 * i as f64, 0.1, 0.1))
        .collect();
    let X_WC = Isometry3::new(
        Vector3::new(0.09, 0.102, 0.3),
        Vector3::new(std::f64::consts::PI, 0.0, 0.0),
    );
    let (Ok(mut ren), Some(det)) = (Renderer::new(&cam, 5), detector()) else {
        return;
    };
    let Ok(img) = ren.render(&X_WC, &top, &dots, 0.004) else {
        return;
    };
    let Ok(mut server) = SimCameraServer::bind("127.0.0.1:0") else {
        return;
    };
    let Ok(addr) = server.local_addr() else {
        return;
    };
    let Ok(mut feed) = SimCameraFeed::connect(
        &addr.to_string(),
        det,
        (cam.width, cam.height),
        Duration::from_secs(10),
    ) else {
        return;
    };
    let t0 = Instant::now();
    while !server.accept().unwrap_or(false) {
        if t0.elapsed() > Duration::from_secs(10) {
            return;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let mut t = 0.0;
    c.bench_function("sim_camera_lock_step_frame_640x480", |b| {
        b.iter(|| {
            t += 1.0 / 30.0;
            let seq = server.send(t, &img).ok().flatten().unwrap_or(0);
            let acked = server
                .wait_ack(seq, Duration::from_secs(5))
                .unwrap_or(false);
            black_box((acked, feed.ready(t)))
        })
    });
    c.bench_function("feed_ready_empty", |b| {
        b.iter(|| black_box(feed.ready(black_box(t))))
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(50).measurement_time(Duration::from_secs(4));
    targets = bench
}
criterion_main!(benches);
