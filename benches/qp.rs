//! The per-tick QP: bounds inactive (fast path, Cholesky only) and active (Clarabel + polish).
#![allow(non_snake_case)]

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::{Isometry3, Vector6};
use softcut::cell::Joints;
use softcut::kinematics::Chain;
use softcut::qp::{JointLimits, QpInput, QpSettings, QpStatus, VelocityQp};

fn bench_qp(c: &mut Criterion) {
    let r = softcut::testing::lwr4("lwr4");
    let Ok(chain) = Chain::<7>::new(&r, Isometry3::identity(), Isometry3::identity()) else {
        return;
    };
    let limits = JointLimits {
        q_min: Joints::from_column_slice(&r.q_min),
        q_max: Joints::from_column_slice(&r.q_max),
        qd_max: Joints::from_column_slice(&r.qd_max),
        qdd_max: Joints::from_column_slice(&r.qdd_max),
        margin: 0.1,
        velocity_scale: 0.5,
    };
    let Ok(mut qp) = VelocityQp::new(limits, QpSettings::default()) else {
        return;
    };
    let q = Joints::from_column_slice(&[0.1, 0.6, -0.2, -1.3, 0.3, 0.9, 0.2]);
    let (_, J) = chain.fk_jacobian(&q);
    let inactive = QpInput {
        J,
        V_star: Vector6::new(0.01, -0.005, 0.002, 0.01, 0.0, -0.01),
        weights: Vector6::repeat(1.0),
        q,
        qdot_prev: Joints::zeros(),
        q_preferred: q,
        dt: 0.01,
    };
    let active = QpInput {
        V_star: Vector6::new(2.0, -1.0, 0.5, 0.0, 3.0, -1.0),
        qdot_prev: Joints::from_column_slice(&[0.3, -0.2, 0.1, 0.0, 0.2, -0.1, 0.4]),
        ..inactive.clone()
    };
    // Make sure each case exercises the path it names.
    if !matches!(
        qp.solve(&inactive).map(|s| s.status),
        Ok(QpStatus::Unconstrained)
    ) || !matches!(qp.solve(&active).map(|s| s.status), Ok(QpStatus::Solved))
    {
        eprintln!("qp bench: cases do not exercise the intended paths");
        return;
    }
    c.bench_function("qp_fast_path", |b| {
        b.iter(|| qp.solve(black_box(&inactive)))
    });
    c.bench_function("qp_clarabel", |b| b.iter(|| qp.solve(black_box(&active))));
}

criterion_group!(benches, bench_qp);
criterion_main!(benches);
