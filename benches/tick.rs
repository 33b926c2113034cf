//! The whole cutter tick (paper Fig. 3) in closed loop along the example plan, on the perfect
//! plant of `softcut::cli::bench::ClosedLoop` (the loop `softcut bench` times).
//! Targets on the 2-core reference machine: median <= 5 us, p99 <= 50 us (`softcut bench`
//! reports the percentiles); FK + Jacobian <= 1 us (benches/kinematics.rs).
//!
//! - `cutter_tick`: `CutterController::tick` (force filter, FK + Jacobian of eq. 1, passage
//!   machine, Fig. 3's law, QP, supervisor); only the tick call is timed.
//! - `cutter_tick_fk_jacobian_qp`: exactly FK + Jacobian (J_O of eq. 1) + `VelocityQp::solve`
//!   on the problems of the same loop, replayed in order (both the fast path and Clarabel).
#![allow(non_snake_case)]

use std::hint::black_box;
use std::path::Path;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion};
use softcut::cli::bench::ClosedLoop;
use softcut::kinematics::jacobian_in;
use softcut::qp::QpInput;

/// Ticks recorded for the FK + Jacobian + QP replay (20 s of the plan at 1 kHz).
const REPLAY_TICKS: usize = 20_000;

fn bench_tick(c: &mut Criterion) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tasks/foam-block.yaml");
    let plan = match softcut::plan::load(&path) {
        Ok(p) => p,
        Err(d) => {
            eprintln!("tick bench: cannot load {}: {d:?}", path.display());
            return;
        }
    };
    let mut cl = match ClosedLoop::new(&plan) {
        Ok(cl) => cl,
        Err(e) => {
            eprintln!("tick bench: {e}");
            return;
        }
    };

    c.bench_function("cutter_tick", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            for _ in 0..iters {
                total += black_box(cl.step()).elapsed;
            }
            total
        })
    });

    // The QP problems of the loop, recorded once, then FK + Jacobian + QP on each in order.
    let mut rec = match ClosedLoop::new(&plan) {
        Ok(cl) => cl,
        Err(e) => {
            eprintln!("tick bench: {e}");
            return;
        }
    };
    let problems: Vec<QpInput> = (0..REPLAY_TICKS)
        .filter_map(|_| rec.step().qp_input)
        .collect();
    let Ok(mut qp) = rec.velocity_qp() else {
        eprintln!("tick bench: QP setup failed");
        return;
    };
    let chain = rec.chain().clone();
    let R_OW = rec.X_OW().rotation;
    let active = problems
        .iter()
        .filter(|p| qp.solve(p).is_ok_and(|s| s.iterations > 0))
        .count();
    eprintln!(
        "cutter_tick_fk_jacobian_qp: {} problems, {active} through Clarabel",
        problems.len()
    );
    if problems.is_empty() {
        return;
    }
    let mut i = 0usize;
    c.bench_function("cutter_tick_fk_jacobian_qp", |b| {
        b.iter(|| {
            let p = problems.get(i % problems.len())?;
            i = i.wrapping_add(1);
            let (X_WT, J_W) = chain.fk_jacobian(black_box(&p.q));
            let input = QpInput {
                J: jacobian_in(&R_OW, &J_W),
                V_star: p.V_star,
                weights: p.weights,
                q: p.q,
                qdot_prev: p.qdot_prev,
                q_preferred: p.q_preferred,
                dt: p.dt,
            };
            Some((X_WT, qp.solve(black_box(&input))))
        })
    });
}

criterion_group!(benches, bench_tick);
criterion_main!(benches);
