//! Model mismatch: the cell the dry run simulates is not the cell its calibration files describe.
//!
//! A real cell differs from its calibration by the calibration's own errors. [`draw`] takes the
//! plan's calibrations (what the controller believes) and, from the run's seed, draws a perturbed
//! copy within stated [`Tolerances`]: the [`World`] the simulated cell and the camera renderer are
//! built from. The controller keeps the calibration files; nothing drawn here reaches it, so the
//! vision, force and kinematic paths of the dry run meet the errors a real cell has.
//!
//! What is drawn (independently, each from its own uniform law; the default tolerances in
//! brackets):
//! - the camera's hand-eye pose X_FC (eq. 17's camera pose): a translation of a random direction
//!   and a length in [1 mm, 2 mm], and a rotation about a random axis by up to 0.5 deg, both in C;
//! - the intrinsics fx, fy, cx, cy (eq. 17's A = K^-1): each scaled by 1 + e, |e| <= 1 %;
//! - the cutter's joint zero offsets (eq. 1's MDH theta offsets): each within +-0.05 deg;
//! - the blade's mounting X_FT: a translation within +-0.3 mm and a rotation within +-0.2 deg
//!   about each axis of T (the issue gives no figure: a touched-off razor blade, a choice);
//! - the force sensor's bias: an offset from the calibrated bias (+-0.1 N per force axis,
//!   +-5 mN m per torque axis) and a linear drift from the run's start (+-0.005 N/min,
//!   +-0.25 mN m/min), both in S;
//! - the camera's latency: the image is exposed up to 10 ms before the time it is stamped with
//!   (rounded to whole control periods);
//! - the tool's weight below the sensor: its mass scaled by 1 + e, |e| <= 5 % (a tool weighed on
//!   a kitchen scale, cable and clamp guessed), and its centre of mass in S within +-2 mm per
//!   axis. The controller removes the calibrated weight and tares at a known pose, so what is
//!   left is the weight error's change with the tool's orientation.
//!
//! - the material's stiffness (the plan's `material.stiffness`, which sets how far the pull opens
//!   the cut): scaled by 1 + e, |e| <= 10 % (a foam's stiffness as its data sheet states it).
//!
//! Each of the last two was drawn after the others when it was added, so that adding it left
//! every earlier quantity of a seed as it was.
//!
//! Not drawn: the puller's joints (the simulated puller is a Cartesian impedance at the real
//! block's grasp, see [`super::arm`], so its joint offsets would change nothing), the lens
//! distortion and the force sensor's frame X_FS.
//!
//! The RNG is a ChaCha8 seeded by the run's seed on a stream of its own, so the mismatch does not
//! change the sensor's noise or the renderer's texture of the same seed.
#![allow(non_snake_case)]

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3, Vector6};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::Serialize;

use super::{invalid, non_negative, SimError};
use crate::plan::model::{Calibration, Plan};

/// The ChaCha stream of the mismatch draw ("mismatch" in ASCII).
const STREAM: u64 = 0x6d69_736d_6174_6368;

/// Bounds of the drawn errors (SI). Every field has a documented default (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct Tolerances {
    /// Least and largest length of the hand-eye translation error (m). Default [1 mm, 2 mm].
    pub hand_eye_translation_m: (f64, f64),
    /// Largest angle of the hand-eye rotation error (rad). Default 0.5 deg.
    pub hand_eye_rotation_rad: f64,
    /// Largest relative error of fx, fy, cx, cy. Default 0.01.
    pub intrinsics_rel: f64,
    /// Largest zero offset of each cutter joint (rad). Default 0.05 deg.
    pub joint_zero_offset_rad: f64,
    /// Largest blade mounting translation error per axis of T (m). Default 0.3 mm.
    pub blade_translation_m: f64,
    /// Largest blade mounting rotation error about each axis of T (rad). Default 0.2 deg.
    pub blade_rotation_rad: f64,
    /// Largest bias offset per force axis (N). Default 0.1 N.
    pub bias_force_n: f64,
    /// Largest bias offset per torque axis (N m). Default 5 mN m.
    pub bias_torque_nm: f64,
    /// Largest bias drift per force axis (N/s). Default 0.005 N/min.
    pub drift_force_n_per_s: f64,
    /// Largest bias drift per torque axis (N m/s). Default 0.25 mN m/min.
    pub drift_torque_nm_per_s: f64,
    /// Largest camera latency (s). Default 10 ms.
    pub camera_latency_s: f64,
    /// Largest relative error of the tool's mass. Default 0.05.
    pub tool_mass_rel: f64,
    /// Largest error of the tool's centre of mass per axis of S (m). Default 2 mm.
    pub tool_com_m: f64,
    /// Largest relative error of the material's stiffness. Default 0.10.
    pub material_stiffness_rel: f64,
}

impl Default for Tolerances {
    fn default() -> Self {
        Self {
            hand_eye_translation_m: (1.0e-3, 2.0e-3),
            hand_eye_rotation_rad: 0.5_f64.to_radians(),
            intrinsics_rel: 0.01,
            joint_zero_offset_rad: 0.05_f64.to_radians(),
            blade_translation_m: 0.3e-3,
            blade_rotation_rad: 0.2_f64.to_radians(),
            bias_force_n: 0.1,
            bias_torque_nm: 0.005,
            drift_force_n_per_s: 0.005 / 60.0,
            drift_torque_nm_per_s: 0.25e-3 / 60.0,
            camera_latency_s: 0.010,
            tool_mass_rel: 0.05,
            tool_com_m: 2.0e-3,
            material_stiffness_rel: 0.10,
        }
    }
}

/// The value of one drawn quantity.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub enum MismatchValue {
    Scalar(f64),
    Vector(Vec<f64>),
}

/// One drawn quantity, as summary.json reports it (`model_mismatch`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MismatchEntry {
    /// What differs, e.g. `camera.hand_eye.translation_C`.
    pub quantity: &'static str,
    /// The real cell minus its calibration, in `unit` (a vector in the frame its name ends with).
    pub value: MismatchValue,
    pub unit: &'static str,
    /// The bound it was drawn within, in `unit` (per component, or of the length for the
    /// hand-eye translation and rotation).
    pub tolerance: f64,
}

/// The cell as it really is: what the simulated cell and the camera renderer are built from.
#[derive(Debug, Clone)]
pub struct World {
    /// The calibrations of the real cell (the plan's, perturbed).
    pub calibration: Calibration,
    /// Drift of the force sensor's bias from the run's start, in S (N/s and N m/s).
    pub bias_drift_S_per_s: Vector6<f64>,
    /// How long before its time stamp each image is exposed (s, whole control periods).
    pub camera_latency_s: f64,
    /// The real material's stiffness over the plan's (1 for the ideal cell).
    pub material_stiffness_factor: f64,
    /// What was drawn (empty for the ideal cell).
    pub drawn: Vec<MismatchEntry>,
}

impl World {
    /// The cell a run simulates: drawn from `seed` within the default [`Tolerances`], or the
    /// ideal cell when `mismatch` is off (`--no-mismatch`).
    pub fn of_run(plan: &Plan, mismatch: bool, seed: u64) -> Result<World, SimError> {
        if mismatch {
            draw(plan, &Tolerances::default(), seed)
        } else {
            Ok(World::ideal(plan))
        }
    }

    /// The ideal cell: exactly its calibration (`--no-mismatch`).
    pub fn ideal(plan: &Plan) -> World {
        World {
            calibration: plan.calibration.clone(),
            bias_drift_S_per_s: Vector6::zeros(),
            camera_latency_s: 0.0,
            material_stiffness_factor: 1.0,
            drawn: Vec::new(),
        }
    }
}

fn uniform(rng: &mut ChaCha8Rng, bound: f64) -> f64 {
    if bound > 0.0 {
        rng.random_range(-bound..=bound)
    } else {
        0.0
    }
}

/// A unit vector of uniformly distributed direction.
fn direction(rng: &mut ChaCha8Rng) -> Vector3<f64> {
    loop {
        let v = Vector3::new(
            rng.sample::<f64, _>(StandardNormal),
            rng.sample::<f64, _>(StandardNormal),
            rng.sample::<f64, _>(StandardNormal),
        );
        let n = v.norm();
        if n > 1e-6 {
            return v / n;
        }
    }
}

fn checked(t: &Tolerances) -> Result<(), SimError> {
    let (lo, hi) = t.hand_eye_translation_m;
    non_negative("mismatch.hand_eye_translation_m", lo)?;
    non_negative("mismatch.hand_eye_translation_m", hi)?;
    if lo > hi {
        return Err(invalid(
            "mismatch.hand_eye_translation_m",
            format!("least {lo} m above largest {hi} m"),
        ));
    }
    for (field, v) in [
        ("mismatch.hand_eye_rotation_rad", t.hand_eye_rotation_rad),
        ("mismatch.intrinsics_rel", t.intrinsics_rel),
        ("mismatch.joint_zero_offset_rad", t.joint_zero_offset_rad),
        ("mismatch.blade_translation_m", t.blade_translation_m),
        ("mismatch.blade_rotation_rad", t.blade_rotation_rad),
        ("mismatch.bias_force_n", t.bias_force_n),
        ("mismatch.bias_torque_nm", t.bias_torque_nm),
        ("mismatch.drift_force_n_per_s", t.drift_force_n_per_s),
        ("mismatch.drift_torque_nm_per_s", t.drift_torque_nm_per_s),
        ("mismatch.camera_latency_s", t.camera_latency_s),
        ("mismatch.tool_mass_rel", t.tool_mass_rel),
        ("mismatch.tool_com_m", t.tool_com_m),
        ("mismatch.material_stiffness_rel", t.material_stiffness_rel),
    ] {
        non_negative(field, v)?;
    }
    if t.tool_mass_rel >= 1.0 {
        return Err(invalid(
            "mismatch.tool_mass_rel",
            "must be below 1 (a mass cannot be negative)",
        ));
    }
    if t.material_stiffness_rel >= 1.0 {
        return Err(invalid(
            "mismatch.material_stiffness_rel",
            "must be below 1 (a stiffness cannot be negative)",
        ));
    }
    if t.intrinsics_rel >= 0.5 {
        return Err(invalid(
            "mismatch.intrinsics_rel",
            "must be below 0.5 (a focal length cannot change sign)",
        ));
    }
    Ok(())
}

fn vec_in(v: &[f64], scale: f64) -> MismatchValue {
    MismatchValue::Vector(v.iter().map(|x| x * scale).collect())
}

/// Draws the real cell of `plan` from `seed` within `tol` (see the module docs for the laws).
pub fn draw(plan: &Plan, tol: &Tolerances, seed: u64) -> Result<World, SimError> {
    checked(tol)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(STREAM);
    let mut cal = plan.calibration.clone();
    let mut drawn = Vec::new();
    let deg = 180.0 / std::f64::consts::PI;

    // Hand-eye X_FC, eq. 17's camera pose: X_FC_real = X_FC_cal * (p_err, R_err) in C.
    let (lo, hi) = tol.hand_eye_translation_m;
    let length = if hi > lo {
        rng.random_range(lo..=hi)
    } else {
        lo
    };
    let p_err_C = direction(&mut rng) * length;
    let angle = uniform(&mut rng, tol.hand_eye_rotation_rad).abs();
    let r_err_C = direction(&mut rng) * angle;
    cal.camera.X_FC *= Isometry3::from_parts(
        Translation3::from(p_err_C),
        UnitQuaternion::from_scaled_axis(r_err_C),
    );
    drawn.push(MismatchEntry {
        quantity: "camera.hand_eye.translation_C",
        value: vec_in(p_err_C.as_slice(), 1e3),
        unit: "mm",
        tolerance: hi * 1e3,
    });
    drawn.push(MismatchEntry {
        quantity: "camera.hand_eye.rotation_vector_C",
        value: vec_in(r_err_C.as_slice(), deg),
        unit: "deg",
        tolerance: tol.hand_eye_rotation_rad * deg,
    });

    // Intrinsics, eq. 17's A = K^-1.
    let e: Vec<f64> = (0..4)
        .map(|_| uniform(&mut rng, tol.intrinsics_rel))
        .collect();
    cal.camera.fx *= 1.0 + e[0];
    cal.camera.fy *= 1.0 + e[1];
    cal.camera.cx *= 1.0 + e[2];
    cal.camera.cy *= 1.0 + e[3];
    drawn.push(MismatchEntry {
        quantity: "camera.intrinsics.fx_fy_cx_cy",
        value: vec_in(&e, 100.0),
        unit: "%",
        tolerance: tol.intrinsics_rel * 100.0,
    });

    // Joint zero offsets of the cutter, eq. 1: theta_j = q_j + theta_offset_j (+ the offset).
    let offsets: Vec<f64> = cal
        .cutter
        .joints
        .iter_mut()
        .map(|j| {
            let d = uniform(&mut rng, tol.joint_zero_offset_rad);
            j.theta_offset += d;
            d
        })
        .collect();
    drawn.push(MismatchEntry {
        quantity: "cutter.joint_zero_offsets",
        value: vec_in(&offsets, deg),
        unit: "deg",
        tolerance: tol.joint_zero_offset_rad * deg,
    });

    // The blade's mounting X_FT: X_FT_real = X_FT_cal * (p, R) in T.
    let p_T = Vector3::from_fn(|_, _| uniform(&mut rng, tol.blade_translation_m));
    let r_T = Vector3::from_fn(|_, _| uniform(&mut rng, tol.blade_rotation_rad));
    cal.cell.X_FT_cutter *= Isometry3::from_parts(
        Translation3::from(p_T),
        UnitQuaternion::from_scaled_axis(r_T),
    );
    drawn.push(MismatchEntry {
        quantity: "cutter.blade_mounting.translation_T",
        value: vec_in(p_T.as_slice(), 1e3),
        unit: "mm",
        tolerance: tol.blade_translation_m * 1e3,
    });
    drawn.push(MismatchEntry {
        quantity: "cutter.blade_mounting.rotation_vector_T",
        value: vec_in(r_T.as_slice(), deg),
        unit: "deg",
        tolerance: tol.blade_rotation_rad * deg,
    });

    // The force sensor's bias: offset at the start, then a linear drift, both in S.
    let mut offset = Vector6::zeros();
    let mut drift = Vector6::zeros();
    for i in 0..6 {
        let (b, r) = if i < 3 {
            (tol.bias_force_n, tol.drift_force_n_per_s)
        } else {
            (tol.bias_torque_nm, tol.drift_torque_nm_per_s)
        };
        offset[i] = uniform(&mut rng, b);
        drift[i] = uniform(&mut rng, r);
    }
    cal.force_sensor.bias += offset;
    drawn.push(MismatchEntry {
        quantity: "force_sensor.bias_offset.force_S",
        value: vec_in(&offset.as_slice()[..3], 1.0),
        unit: "N",
        tolerance: tol.bias_force_n,
    });
    drawn.push(MismatchEntry {
        quantity: "force_sensor.bias_offset.torque_S",
        value: vec_in(&offset.as_slice()[3..], 1.0),
        unit: "N m",
        tolerance: tol.bias_torque_nm,
    });
    drawn.push(MismatchEntry {
        quantity: "force_sensor.bias_drift.force_S",
        value: vec_in(&drift.as_slice()[..3], 60.0),
        unit: "N/min",
        tolerance: tol.drift_force_n_per_s * 60.0,
    });
    drawn.push(MismatchEntry {
        quantity: "force_sensor.bias_drift.torque_S",
        value: vec_in(&drift.as_slice()[3..], 60.0),
        unit: "N m/min",
        tolerance: tol.drift_torque_nm_per_s * 60.0,
    });

    // Camera latency, in whole control periods (what the cell can simulate).
    let dt = cal.cell.control_period_s;
    let raw = uniform(&mut rng, tol.camera_latency_s).abs();
    let latency = if dt.is_finite() && dt > 0.0 {
        (raw / dt).round() * dt
    } else {
        0.0
    };
    drawn.push(MismatchEntry {
        quantity: "camera.latency",
        value: MismatchValue::Scalar(latency * 1e3),
        unit: "ms",
        tolerance: tol.camera_latency_s * 1e3,
    });

    // The tool's weight: mass and centre of mass (see the module docs).
    let mass_e = uniform(&mut rng, tol.tool_mass_rel);
    let com = Vector3::from_fn(|_, _| uniform(&mut rng, tol.tool_com_m));
    cal.force_sensor.tool_mass_kg *= 1.0 + mass_e;
    cal.force_sensor.tool_com_S += com;
    drawn.push(MismatchEntry {
        quantity: "force_sensor.tool_mass",
        value: MismatchValue::Scalar(mass_e * 100.0),
        unit: "%",
        tolerance: tol.tool_mass_rel * 100.0,
    });
    drawn.push(MismatchEntry {
        quantity: "force_sensor.tool_com_S",
        value: vec_in(com.as_slice(), 1e3),
        unit: "mm",
        tolerance: tol.tool_com_m * 1e3,
    });

    // The material's stiffness (drawn last, see the module docs).
    let stiffness_e = uniform(&mut rng, tol.material_stiffness_rel);
    drawn.push(MismatchEntry {
        quantity: "material.stiffness",
        value: MismatchValue::Scalar(stiffness_e * 100.0),
        unit: "%",
        tolerance: tol.material_stiffness_rel * 100.0,
    });

    Ok(World {
        calibration: cal,
        bias_drift_S_per_s: drift,
        camera_latency_s: latency,
        material_stiffness_factor: 1.0 + stiffness_e,
        drawn,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::Chain;
    use crate::plan::model::DOF;
    use crate::sim::tests::test_plan;

    fn values(e: &MismatchEntry) -> Vec<f64> {
        match &e.value {
            MismatchValue::Scalar(v) => vec![*v],
            MismatchValue::Vector(v) => v.clone(),
        }
    }

    fn entry<'a>(w: &'a World, q: &str) -> &'a MismatchEntry {
        w.drawn
            .iter()
            .find(|e| e.quantity == q)
            .unwrap_or_else(|| panic!("no entry {q}"))
    }

    #[test]
    #[allow(clippy::needless_range_loop)]
    fn every_draw_lies_within_its_tolerance_and_the_calibration_moves_by_what_is_reported() {
        let mut plan = test_plan();
        // The committed force-sensor calibration's tool (the test plan's weighs nothing).
        plan.calibration.force_sensor.tool_mass_kg = 0.3;
        let tol = Tolerances::default();
        let cal = &plan.calibration;
        for seed in 0..200 {
            let w = draw(&plan, &tol, seed).unwrap();
            for e in &w.drawn {
                let v = values(e);
                let worst = match e.quantity {
                    "camera.hand_eye.translation_C" | "camera.hand_eye.rotation_vector_C" => {
                        v.iter().map(|x| x * x).sum::<f64>().sqrt()
                    }
                    _ => v.iter().fold(0.0_f64, |m, x| m.max(x.abs())),
                };
                assert!(worst <= e.tolerance * (1.0 + 1e-12), "{seed}: {e:?}");
            }
            // Hand-eye: the reported error is X_FC_cal^-1 X_FC_real, in mm and deg.
            let d = cal.camera.X_FC.inverse() * w.calibration.camera.X_FC;
            let t = values(entry(&w, "camera.hand_eye.translation_C"));
            let len = d.translation.vector.norm();
            assert!((1e-3 - 1e-12..=2e-3 + 1e-12).contains(&len), "length {len}");
            for i in 0..3 {
                assert!((d.translation.vector[i] * 1e3 - t[i]).abs() < 1e-9);
            }
            let r = values(entry(&w, "camera.hand_eye.rotation_vector_C"));
            let rv = d.rotation.scaled_axis();
            for i in 0..3 {
                assert!((rv[i].to_degrees() - r[i]).abs() < 1e-9);
            }
            // Intrinsics.
            let e = values(entry(&w, "camera.intrinsics.fx_fy_cx_cy"));
            assert!((w.calibration.camera.fx / cal.camera.fx - 1.0 - e[0] / 100.0).abs() < 1e-12);
            assert!((w.calibration.camera.cy / cal.camera.cy - 1.0 - e[3] / 100.0).abs() < 1e-12);
            // Joint offsets.
            let o = values(entry(&w, "cutter.joint_zero_offsets"));
            for (j, (real, nominal)) in w
                .calibration
                .cutter
                .joints
                .iter()
                .zip(&cal.cutter.joints)
                .enumerate()
            {
                assert!(
                    ((real.theta_offset - nominal.theta_offset).to_degrees() - o[j]).abs() < 1e-9
                );
            }
            // Bias offset.
            let b = values(entry(&w, "force_sensor.bias_offset.force_S"));
            for i in 0..3 {
                let got = w.calibration.force_sensor.bias[i] - cal.force_sensor.bias[i];
                assert!((got - b[i]).abs() < 1e-12);
            }
            // The tool's weight.
            let e = match &entry(&w, "force_sensor.tool_mass").value {
                MismatchValue::Scalar(v) => *v,
                other => panic!("{other:?}"),
            };
            let m0 = cal.force_sensor.tool_mass_kg;
            assert!(m0 > 0.0, "the test plan's tool weighs something");
            let m = w.calibration.force_sensor.tool_mass_kg / m0;
            assert!((m - 1.0 - e / 100.0).abs() < 1e-12 && e.abs() <= 5.0);
            let c = values(entry(&w, "force_sensor.tool_com_S"));
            for i in 0..3 {
                let got = w.calibration.force_sensor.tool_com_S[i] - cal.force_sensor.tool_com_S[i];
                assert!((got * 1e3 - c[i]).abs() < 1e-9 && c[i].abs() <= 2.0);
            }
            // The material's stiffness, as the factor the simulated material is built with.
            let MismatchValue::Scalar(k) = entry(&w, "material.stiffness").value else {
                panic!("the stiffness is a scalar");
            };
            assert!(
                (w.material_stiffness_factor - 1.0 - k / 100.0).abs() < 1e-12 && k.abs() <= 10.0
            );
            // Latency in whole control periods.
            let periods = w.camera_latency_s / cal.cell.control_period_s;
            assert!((periods - periods.round()).abs() < 1e-9);
            // What the simulator is not told stays as calibrated.
            assert_eq!(w.calibration.camera.distortion, cal.camera.distortion);
            assert_eq!(
                format!("{:?}", w.calibration.puller),
                format!("{:?}", cal.puller)
            );
            assert_eq!(w.calibration.force_sensor.X_FS, cal.force_sensor.X_FS);
        }
    }

    #[test]
    fn the_draws_spread_over_their_ranges_and_the_seed_repeats_them() {
        let plan = test_plan();
        let tol = Tolerances::default();
        let a = format!("{:?}", draw(&plan, &tol, 7).unwrap());
        assert_eq!(a, format!("{:?}", draw(&plan, &tol, 7).unwrap()));
        assert_ne!(a, format!("{:?}", draw(&plan, &tol, 8).unwrap()));
        // Over 2000 seeds a uniform law on [-b, b] has mean ~0 (s.e. b/sqrt(3 n) = 0.013 b) and
        // reaches beyond 0.9 b; the hand-eye length is uniform on [1, 2] mm (mean 1.5 mm).
        let n = 2000;
        let mut j0 = Vec::with_capacity(n);
        let mut len = Vec::with_capacity(n);
        for seed in 0..n as u64 {
            let w = draw(&plan, &tol, seed).unwrap();
            j0.push(values(entry(&w, "cutter.joint_zero_offsets"))[0] / 0.05);
            let t = values(entry(&w, "camera.hand_eye.translation_C"));
            len.push((t[0] * t[0] + t[1] * t[1] + t[2] * t[2]).sqrt());
        }
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        assert!(mean(&j0).abs() < 0.05, "{}", mean(&j0));
        assert!(j0.iter().any(|v| *v > 0.9) && j0.iter().any(|v| *v < -0.9));
        assert!((mean(&len) - 1.5).abs() < 0.03, "{}", mean(&len));
    }

    #[test]
    fn a_joint_zero_offset_moves_the_real_tool_by_the_offset_times_its_lever() {
        // Independent truth: an offset d on joint 1 rotates everything beyond it about the joint-1
        // axis (z of the base, MDH alpha_1 = 0), so the tool moves by d x (its distance from the
        // axis) to first order.
        let mut plan = test_plan();
        plan.calibration.cutter.joints[0].theta_offset = 0.0;
        let tol = Tolerances {
            joint_zero_offset_rad: 0.05_f64.to_radians(),
            ..Tolerances::default()
        };
        let w = draw(&plan, &tol, 3).unwrap();
        let d = w.calibration.cutter.joints[0].theta_offset;
        assert!(d != 0.0);
        let mut only_j1 = plan.calibration.cutter.clone();
        only_j1.joints[0].theta_offset = d;
        let cell = &plan.calibration.cell;
        let nominal =
            Chain::<DOF>::new(&plan.calibration.cutter, cell.X_WB_cutter, cell.X_FT_cutter)
                .unwrap();
        let real = Chain::<DOF>::new(&only_j1, cell.X_WB_cutter, cell.X_FT_cutter).unwrap();
        let q = crate::cell::Joints::from_column_slice(&[0.2, 0.6, 0.0, -1.4, 0.0, 0.9, 0.0]);
        let p0 = nominal.fk(&q).translation.vector;
        let p1 = real.fk(&q).translation.vector;
        let radius = (p0.x * p0.x + p0.y * p0.y).sqrt();
        assert!(((p1 - p0).norm() - d.abs() * radius).abs() < 1e-3 * d.abs() * radius);
        assert!((p1.z - p0.z).abs() < 1e-12);
    }

    #[test]
    fn the_ideal_world_is_the_calibration_and_bad_tolerances_are_refused() {
        let plan = test_plan();
        let w = World::ideal(&plan);
        let same = |a: &Calibration, b: &Calibration| format!("{a:?}") == format!("{b:?}");
        assert!(same(&w.calibration, &plan.calibration));
        assert!(w.drawn.is_empty());
        assert_eq!(w.camera_latency_s, 0.0);
        let zero = Tolerances {
            hand_eye_translation_m: (0.0, 0.0),
            hand_eye_rotation_rad: 0.0,
            intrinsics_rel: 0.0,
            joint_zero_offset_rad: 0.0,
            blade_translation_m: 0.0,
            blade_rotation_rad: 0.0,
            bias_force_n: 0.0,
            bias_torque_nm: 0.0,
            drift_force_n_per_s: 0.0,
            drift_torque_nm_per_s: 0.0,
            camera_latency_s: 0.0,
            tool_mass_rel: 0.0,
            tool_com_m: 0.0,
            material_stiffness_rel: 0.0,
        };
        let z = draw(&plan, &zero, 5).unwrap();
        assert!(same(&z.calibration, &plan.calibration));
        assert_eq!(z.material_stiffness_factor, 1.0);
        assert_eq!(w.material_stiffness_factor, 1.0);
        for bad in [
            Tolerances {
                hand_eye_translation_m: (3e-3, 1e-3),
                ..Tolerances::default()
            },
            Tolerances {
                intrinsics_rel: f64::NAN,
                ..Tolerances::default()
            },
            Tolerances {
                camera_latency_s: -1.0,
                ..Tolerances::default()
            },
            Tolerances {
                intrinsics_rel: 0.7,
                ..Tolerances::default()
            },
            Tolerances {
                tool_mass_rel: 1.0,
                ..Tolerances::default()
            },
            Tolerances {
                material_stiffness_rel: 1.0,
                ..Tolerances::default()
            },
        ] {
            assert!(matches!(
                draw(&plan, &bad, 1),
                Err(SimError::Invalid { .. })
            ));
        }
    }
}
