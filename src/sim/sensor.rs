//! The simulated force/torque sensor on the cutter.
//!
//! # Model
//! The contact wrench at T in T (the wrench the environment exerts on the tool) is re-expressed at
//! the sensor origin in S (`X_TS = X_FT^-1 X_FS`): f_S = R_ST f_T, m_S = R_ST (m_T - p_TS x f_T).
//! The tool's weight is added: gravity (0, 0, -g) in W on the calibrated tool mass at its centre
//! of mass, rotated into S at the sensor's orientation R_WS = R_WT R_TS, with its moment about S's
//! origin (`tool_weight::tool_weight_S`). The calibration bias (in S) is added, then independent
//! Gaussian noise of `noise_n` (N) on the
//! forces and `noise_n * torque_noise_lever_m` (N m) on the torques, from a ChaCha8 RNG seeded by
//! the run's seed. The sensor samples at `rate_hz` and holds its last sample in between.
#![allow(non_snake_case)]

use nalgebra::{Isometry3, UnitQuaternion, Vector3, Vector6};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use super::{invalid, non_negative, positive, SimError};
use crate::cell::WrenchSample;
use crate::plan::model::ForceSensorCalibration;
use crate::tool_weight::{tool_weight_S, ToolMass};

/// The force sensor.
#[derive(Debug, Clone)]
pub struct ForceSensor {
    X_TS: Isometry3<f64>,
    bias: Vector6<f64>,
    tool: ToolMass,
    noise_force: f64,
    noise_torque: f64,
    period_s: f64,
    next_sample_t: f64,
    latest: Option<WrenchSample>,
    rng: ChaCha8Rng,
}

impl ForceSensor {
    /// Builds the sensor from its calibration and the tool calibration X_FT.
    pub fn new(
        cal: &ForceSensorCalibration,
        X_FT: &Isometry3<f64>,
        seed: u64,
        torque_noise_lever_m: f64,
    ) -> Result<Self, SimError> {
        let rate = positive("force_sensor.rate_hz", cal.rate_hz)?;
        let noise = non_negative("force_sensor.noise_n", cal.noise_n)?;
        let lever = non_negative("torque_noise_lever_m", torque_noise_lever_m)?;
        if !cal.bias.iter().all(|v| v.is_finite()) {
            return Err(invalid("force_sensor.bias", "must be finite"));
        }
        let mass = non_negative("force_sensor.tool_mass_kg", cal.tool_mass_kg)?;
        if !cal.tool_com_S.iter().all(|v| v.is_finite()) {
            return Err(invalid("force_sensor.tool_com_S", "must be finite"));
        }
        Ok(Self {
            X_TS: X_FT.inverse() * cal.X_FS,
            bias: cal.bias,
            tool: ToolMass {
                mass_kg: mass,
                c_S: cal.tool_com_S,
            },
            noise_force: noise,
            noise_torque: noise * lever,
            period_s: 1.0 / rate,
            next_sample_t: 0.0,
            latest: None,
            rng: ChaCha8Rng::seed_from_u64(seed),
        })
    }

    /// The noiseless, unbiased wrench in S of a wrench at T in T.
    pub fn wrench_T_to_S(&self, wrench_T: &Vector6<f64>) -> Vector6<f64> {
        let f_T = Vector3::new(wrench_T[0], wrench_T[1], wrench_T[2]);
        let m_T = Vector3::new(wrench_T[3], wrench_T[4], wrench_T[5]);
        let p_TS = self.X_TS.translation.vector;
        let R_ST = self.X_TS.rotation.inverse();
        let f_S = R_ST * f_T;
        let m_S = R_ST * (m_T - p_TS.cross(&f_T));
        Vector6::new(f_S.x, f_S.y, f_S.z, m_S.x, m_S.y, m_S.z)
    }

    /// The tool's weight on the sensor with the tool at orientation R_WT in W, in S about S.
    pub fn weight_S(&self, R_WT: &UnitQuaternion<f64>) -> Vector6<f64> {
        tool_weight_S(&self.tool, &(R_WT * self.X_TS.rotation))
    }

    /// Offers the current true contact wrench at cell time t, with the tool at orientation R_WT
    /// in W; takes a sample when one is due: contact + weight + bias + noise. Returns the latest
    /// sample (held between samples).
    pub fn tick(
        &mut self,
        t_s: f64,
        wrench_T: &Vector6<f64>,
        R_WT: &UnitQuaternion<f64>,
    ) -> Option<WrenchSample> {
        if t_s + 1e-12 >= self.next_sample_t {
            let clean = if wrench_T.iter().all(|v| v.is_finite()) {
                self.wrench_T_to_S(wrench_T)
            } else {
                Vector6::zeros()
            };
            let weight = self.weight_S(R_WT);
            let weight = if weight.iter().all(|v| v.is_finite()) {
                weight
            } else {
                Vector6::zeros()
            };
            let mut w = clean + weight + self.bias;
            for (i, v) in w.iter_mut().enumerate() {
                let sigma = if i < 3 {
                    self.noise_force
                } else {
                    self.noise_torque
                };
                let n: f64 = self.rng.sample(StandardNormal);
                *v += sigma * n;
            }
            self.latest = Some(WrenchSample { t_s, wrench_S: w });
            // Next sample on the sensor's own clock grid, never in the past.
            while self.next_sample_t <= t_s + 1e-12 {
                self.next_sample_t += self.period_s;
            }
        }
        self.latest
    }

    /// The latest sample, if any.
    pub fn latest(&self) -> Option<WrenchSample> {
        self.latest
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn cal(noise: f64, rate: f64) -> ForceSensorCalibration {
        ForceSensorCalibration {
            X_FS: Isometry3::from_parts(
                Translation3::new(0.0, 0.0, 0.03),
                UnitQuaternion::from_euler_angles(0.0, 0.0, 0.5),
            ),
            counts_per_force: 1e6,
            counts_per_torque: 1e6,
            bias: Vector6::new(0.1, -0.2, 0.3, 0.01, 0.02, -0.03),
            noise_n: noise,
            rate_hz: rate,
            range_force_n: 65.0,
            range_torque_nm: 5.0,
            tool_mass_kg: 0.0,
            tool_com_S: Vector3::zeros(),
        }
    }

    #[test]
    fn wrench_transform_matches_point_force_moments() {
        let X_FT = Isometry3::from_parts(
            Translation3::new(0.01, -0.02, 0.15),
            UnitQuaternion::from_euler_angles(0.3, -0.2, 0.1),
        );
        let s = ForceSensor::new(&cal(0.0, 500.0), &X_FT, 1, 0.02).unwrap();
        // A point force f at a point P (expressed in F), independent truth in F then rotated.
        let f_F = Vector3::new(1.0, -2.0, 0.5);
        let P_F = Vector3::new(0.02, 0.01, 0.2);
        let X_FS = cal(0.0, 500.0).X_FS;
        let R_TF = X_FT.rotation.inverse();
        let f_T = R_TF * f_F;
        let m_T = R_TF * (P_F - X_FT.translation.vector).cross(&f_F);
        let w = s.wrench_T_to_S(&Vector6::new(f_T.x, f_T.y, f_T.z, m_T.x, m_T.y, m_T.z));
        let R_SF = X_FS.rotation.inverse();
        let f_S = R_SF * f_F;
        let m_S = R_SF * (P_F - X_FS.translation.vector).cross(&f_F);
        for i in 0..3 {
            assert!((w[i] - f_S[i]).abs() < 1e-12);
            assert!((w[i + 3] - m_S[i]).abs() < 1e-12);
        }
    }

    #[test]
    fn samples_at_its_rate_with_bias_and_seeded_noise() {
        let X_FT = Isometry3::identity();
        let c = cal(0.5, 250.0);
        let mut a = ForceSensor::new(&c, &X_FT, 7, 0.02).unwrap();
        let mut b = ForceSensor::new(&c, &X_FT, 7, 0.02).unwrap();
        let mut other = ForceSensor::new(&c, &X_FT, 8, 0.02).unwrap();
        let w = Vector6::zeros();
        let mut times = Vec::new();
        let mut fx = Vec::new();
        let R = UnitQuaternion::identity();
        for k in 0..40_000 {
            let t = k as f64 * 1e-3;
            let sa = a.tick(t, &w, &R).unwrap();
            let sb = b.tick(t, &w, &R).unwrap();
            let so = other.tick(t, &w, &R).unwrap();
            assert_eq!(sa, sb);
            if times.last() != Some(&sa.t_s) {
                times.push(sa.t_s);
                fx.push(sa.wrench_S[0]);
                if k > 0 {
                    assert_ne!(sa.wrench_S, so.wrench_S);
                }
            }
        }
        // 250 Hz at 1 kHz ticks: a new sample every 4 ms.
        assert_eq!(times.len(), 10_000);
        assert!((times[1] - times[0] - 0.004).abs() < 1e-9);
        let n = fx.len() as f64;
        let mean = fx.iter().sum::<f64>() / n;
        let sd = (fx.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
        // Bias 0.1 N, sigma 0.5 N: standard error of the mean 0.005 N.
        assert!((mean - 0.1).abs() < 0.025, "mean {mean}");
        assert!((sd - 0.5).abs() < 0.02, "sd {sd}");
    }

    /// The weight of a 0.3 kg tool, by hand: the blade pointing down (z_T down) and turned by
    /// RotY(theta) about y_T, either way, S rotated 0.5 rad about z_F. In T the weight is
    /// m g (-sin theta, 0, cos theta); the sensor shows it in S with its moment about S, and
    /// the contact and the bias on top.
    #[test]
    fn the_tool_weighs_on_the_sensor_at_its_orientation() {
        let g = crate::tool_weight::STANDARD_GRAVITY;
        let mut c = cal(0.0, 1000.0);
        c.tool_mass_kg = 0.3;
        c.tool_com_S = Vector3::new(0.0, 0.0, 0.08);
        let X_FT = Isometry3::translation(0.0, 0.0, 0.2);
        let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        for (k, theta) in [-0.26f64, 0.0, 0.087, 0.7].into_iter().enumerate() {
            let mut s = ForceSensor::new(&c, &X_FT, 1, 0.02).unwrap();
            let R_WT = down * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), theta);
            let contact_T = Vector6::new(-2.0, 0.1, 0.5, 0.0, 0.01, 0.0);
            let got = s.tick(k as f64, &contact_T, &R_WT).unwrap().wrench_S;
            // S in T: rotated 0.5 rad about z (X_FS), 0.17 m up z_T from T
            let R_TS = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.5);
            let f_T = Vector3::new(-0.3 * g * theta.sin(), 0.0, 0.3 * g * theta.cos());
            let f_S = R_TS.inverse() * f_T;
            // centre of mass 0.08 m along z_S from S
            let m_S = Vector3::new(0.0, 0.0, 0.08).cross(&f_S);
            let weight = Vector6::new(f_S.x, f_S.y, f_S.z, m_S.x, m_S.y, m_S.z);
            let want = s.wrench_T_to_S(&contact_T) + weight + c.bias;
            assert!(
                (got - want).norm() < 1e-12,
                "theta {theta}: {got} vs {want}"
            );
            assert!((s.weight_S(&R_WT) - weight).norm() < 1e-12);
        }
    }
}
