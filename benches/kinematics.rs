//! FK + geometric Jacobian of the LWR 4+ (eq. 1). Target: <= 1 us per call in release.
#![allow(non_snake_case)]

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::{Isometry3, SVector, Translation3, UnitQuaternion};
use softcut::kinematics::Chain;

fn bench_fk(c: &mut Criterion) {
    let X_FT = Isometry3::from_parts(
        Translation3::new(0.0, 0.02, 0.12),
        UnitQuaternion::from_euler_angles(0.0, 0.3, 0.0),
    );
    let Ok(chain) = Chain::<7>::new(&softcut::testing::lwr4("lwr4"), Isometry3::identity(), X_FT)
    else {
        return;
    };
    let q = SVector::<f64, 7>::from_column_slice(&[0.1, 0.6, -0.2, -1.3, 0.3, 0.9, 0.2]);
    c.bench_function("fk", |b| b.iter(|| chain.fk(black_box(&q))));
    c.bench_function("fk_jacobian", |b| {
        b.iter(|| chain.fk_jacobian(black_box(&q)))
    });
}

criterion_group!(benches, bench_fk);
criterion_main!(benches);
