//! Force controller (paper Section IV-B-2, eq. 16).
//!
//! The raw sensor wrench (sensor frame S: the environment on the tool, plus the tool's weight,
//! plus the bias) is debiased, the tool's weight at the measured orientation is removed, the rest
//! is moved to the tool frame T by the wrench adjoint of X_TS = X_FT^-1 X_FS and low-pass
//! filtered, and the resistive force f_x in T drives the slicing velocity
//! zdot_T = min(0, k_z (f_x + band)) (eq. 16 read as a rate, see ../shared/paper/README.md, with
//! the noise band of [`noise_band_n`]). The bias is the calibration's until the tare taken above
//! the block before the first cut ([`ForceController::tare_step`]) replaces it.
#![allow(non_snake_case)]

use nalgebra::{Isometry3, UnitQuaternion, Vector3, Vector6};

use crate::cell::WrenchSample;
use crate::plan::model::{ForceControlSpec, ForceSensorCalibration};
use crate::tool_weight::{tool_weight_S, Tare, ToolMass};

/// Wrench transform: the wrench `w_S` (force, moment about S's origin, in S) expressed in T and
/// taken about T's origin, given X_TS: f_T = R_TS f_S, m_T = R_TS m_S + p_TS x f_T.
pub fn wrench_in_frame(X_TS: &Isometry3<f64>, w_S: &Vector6<f64>) -> Vector6<f64> {
    let f_S = Vector3::new(w_S[0], w_S[1], w_S[2]);
    let m_S = Vector3::new(w_S[3], w_S[4], w_S[5]);
    let f_T = X_TS.rotation * f_S;
    let m_T = X_TS.rotation * m_S + X_TS.translation.vector.cross(&f_T);
    Vector6::new(f_T.x, f_T.y, f_T.z, m_T.x, m_T.y, m_T.z)
}

/// First-order low-pass filter y' = (x - y) / tau with tau = 1 / (2 pi f_c), discretised exactly
/// for a zero-order-hold input: y_k = y_{k-1} + (1 - exp(-dt / tau)) (x_k - y_{k-1}).
#[derive(Debug, Clone)]
pub struct LowPass6 {
    tau: f64,
    state: Option<(f64, Vector6<f64>)>,
}

impl LowPass6 {
    /// Cutoff `cutoff_hz` > 0 (a non-positive or non-finite cutoff disables the filter).
    pub fn new(cutoff_hz: f64) -> Self {
        let tau = if cutoff_hz.is_finite() && cutoff_hz > 0.0 {
            1.0 / (2.0 * std::f64::consts::PI * cutoff_hz)
        } else {
            0.0
        };
        Self { tau, state: None }
    }

    /// Feed a sample taken at `t_s`. A sample not newer than the last one is ignored (the same
    /// sensor sample seen on several ticks). Non-finite samples are rejected (returns None and
    /// keeps the state).
    pub fn update(&mut self, t_s: f64, x: &Vector6<f64>) -> Option<Vector6<f64>> {
        if !t_s.is_finite() || x.iter().any(|v| !v.is_finite()) {
            return None;
        }
        let y = match self.state {
            None => *x,
            Some((t_prev, y_prev)) => {
                if t_s <= t_prev {
                    return Some(y_prev);
                }
                if self.tau <= 0.0 {
                    *x
                } else {
                    let alpha = 1.0 - (-(t_s - t_prev) / self.tau).exp();
                    y_prev + (x - y_prev) * alpha
                }
            }
        };
        self.state = Some((t_s, y));
        Some(y)
    }

    /// Last output and its time.
    pub fn value(&self) -> Option<(f64, Vector6<f64>)> {
        self.state
    }

    /// A filter with the same cutoff and no state.
    pub fn new_like(other: &LowPass6) -> Self {
        Self {
            tau: other.tau,
            state: None,
        }
    }
}

/// Eq. 16 as a rate: zdot_T = min(0, k_z f_x), clamped to at most `max_speed` in magnitude.
/// Positive values (noise) are rejected: they would push the blade deeper. NaN gives 0.
pub fn slicing_velocity(k_z: f64, f_x: f64, max_speed: f64) -> f64 {
    let z = (k_z * f_x).min(0.0);
    if z.is_nan() {
        return 0.0;
    }
    z.max(-max_speed.abs())
}

/// How many standard deviations of the filtered noise the resistive force must exceed before it
/// slices ([`noise_band_n`]). Eq. 16's `min` rejects the positive half of the noise; the negative
/// half would still lift the blade on every passage (a rectified-noise drift of k_z sigma_f /
/// sqrt(2 pi), about 0.4 mm per 20 s passage on the paper's plan), so that no final-depth passage
/// could ever run out lifted by less than [`super::passage::FINAL_DEPTH_TOL_M`]. At 3 sigma the
/// drift is E[min(0, x + 3 sigma)] = -(phi(3) - 3 Q(3)) sigma = -3.8e-4 sigma: 2 um on a passage.
pub const NOISE_BAND_SIGMAS: f64 = 3.0;

/// Standard deviation (N) of white sensor noise of `noise_n` (N per sample) after the first-order
/// filter [`LowPass6`] of cutoff `cutoff_hz` that sees a new sample every `sample_period_s`: the
/// filter is y_k = (1 - alpha) y_{k-1} + alpha x_k, whose stationary variance is
/// sigma^2 alpha / (2 - alpha), alpha = 1 - exp(-T / tau), tau = 1 / (2 pi f_c).
pub fn filtered_noise_sd(noise_n: f64, sample_period_s: f64, cutoff_hz: f64) -> f64 {
    let alpha = if cutoff_hz.is_finite() && cutoff_hz > 0.0 && sample_period_s > 0.0 {
        let tau = 1.0 / (2.0 * std::f64::consts::PI * cutoff_hz);
        1.0 - (-sample_period_s / tau).exp()
    } else {
        1.0
    };
    noise_n.abs() * (alpha / (2.0 - alpha)).sqrt()
}

/// The noise band (N) that eq. 16's resistive force must exceed before it slices:
/// [`NOISE_BAND_SIGMAS`] times the standard deviation of what the filtered f_x shows at rest, the
/// filtered noise ([`filtered_noise_sd`]) and the error of a tare over `tare_samples` samples
/// (sigma / sqrt(N)), which are independent. Derived from the calibrated noise alone.
pub fn noise_band_n(
    noise_n: f64,
    sample_period_s: f64,
    cutoff_hz: f64,
    tare_samples: usize,
) -> f64 {
    let filtered = filtered_noise_sd(noise_n, sample_period_s, cutoff_hz);
    let tare = noise_n.abs() / (tare_samples.max(1) as f64).sqrt();
    NOISE_BAND_SIGMAS * (filtered * filtered + tare * tare).sqrt()
}

/// The tool's mass and centre of mass in S, from the sensor's calibration.
pub fn tool_mass(sensor: &ForceSensorCalibration) -> ToolMass {
    ToolMass {
        mass_kg: sensor.tool_mass_kg,
        c_S: sensor.tool_com_S,
    }
}

/// Time the tool is left to settle above the block before the tare's window opens (s).
pub const TARE_SETTLE_S: f64 = 0.2;
/// Length of the tare's averaging window (s): at the sensor's rate, N = rate x window samples.
pub const TARE_WINDOW_S: f64 = 0.5;
/// A tare that has not gathered its samples this long after it began is a fault (s).
pub const TARE_TIMEOUT_S: f64 = TARE_SETTLE_S + 4.0 * TARE_WINDOW_S;
/// Largest difference, per force axis, between the tare and the calibration's bias (N). A Net
/// F/T's drift over a shift is a fraction of a newton, and a tool a few tens of grams heavier than
/// calibrated shows as a few tenths; beyond 1 N the calibration does not describe this cell (a
/// wrong tool mass, a loose mounting, another sensor, a blade touching something).
pub const TARE_FORCE_TOL_N: f64 = 1.0;
/// The same per torque axis (N m): 1 N at a 0.1 m lever.
pub const TARE_TORQUE_TOL_NM: f64 = 0.1;

/// Samples of the tare's window at the sensor's rate and the control period.
pub fn tare_samples(sensor: &ForceSensorCalibration, control_period_s: f64) -> usize {
    let period = sample_period(sensor, control_period_s);
    ((TARE_WINDOW_S / period).round() as usize).max(1)
}

/// The interval between the samples the controller sees: the sensor's period, or the control
/// period when the sensor is faster than the loop.
fn sample_period(sensor: &ForceSensorCalibration, control_period_s: f64) -> f64 {
    let own = if sensor.rate_hz.is_finite() && sensor.rate_hz > 0.0 {
        1.0 / sensor.rate_hz
    } else {
        control_period_s
    };
    own.max(control_period_s)
}

/// What the tare did this tick.
#[derive(Debug, Clone, PartialEq)]
pub enum TareStatus {
    /// Still settling or averaging.
    Pending,
    /// Done: the bias now in use (S, N and N m), and how far it is from the calibration's.
    Done {
        bias_S: Vector6<f64>,
        samples: usize,
    },
    /// The tare failed (too far from the calibration, or no samples): the calibration's bias
    /// stays in use.
    Fault(String),
}

#[derive(Debug, Clone)]
struct TareRun {
    t0: f64,
    mean: Tare,
    last_sample_t: Option<f64>,
}

/// The force controller: remove the bias and the tool's weight, transform to T, filter, slicing
/// velocity (eq. 16).
///
/// The sensor reads the environment's wrench on the tool plus the tool's weight plus its bias:
/// `w_S = w_env_S + G_S(R_WS) + b_S`, with `G_S` the weight of the calibrated mass at its centre
/// of mass (`tool_weight::tool_weight_S`) at the sensor's measured orientation R_WS = R_WT R_TS.
/// The force path removes both (`w_env_S = w_S - b_S - G_S(R_WS)`); `b_S` is the calibration's
/// bias until [`ForceController::tare_step`] replaces it with a tare taken at rest above the
/// block.
#[derive(Debug, Clone)]
pub struct ForceController {
    X_TS: Isometry3<f64>,
    bias_S: Vector6<f64>,
    bias_calibrated_S: Vector6<f64>,
    tool: ToolMass,
    filter: LowPass6,
    k_z: f64,
    max_speed: f64,
    noise_band: f64,
    tare_samples: usize,
    tare: Option<TareRun>,
}

impl ForceController {
    /// From the force-control spec, the sensor calibration (X_FS, bias, noise, rate, the tool's
    /// mass), the tool X_FT and the control period.
    pub fn new(
        spec: &ForceControlSpec,
        sensor: &ForceSensorCalibration,
        X_FT: &Isometry3<f64>,
        control_period_s: f64,
    ) -> Self {
        let tare_samples = tare_samples(sensor, control_period_s);
        Self {
            X_TS: X_FT.inverse() * sensor.X_FS,
            bias_S: sensor.bias,
            bias_calibrated_S: sensor.bias,
            tool: tool_mass(sensor),
            filter: LowPass6::new(spec.filter_cutoff_hz),
            k_z: spec.k_z,
            max_speed: spec.max_slice_speed_m_s,
            noise_band: noise_band_n(
                sensor.noise_n,
                sample_period(sensor, control_period_s),
                spec.filter_cutoff_hz,
                tare_samples,
            ),
            tare_samples,
            tare: None,
        }
    }

    /// The tool's weight as the sensor sees it with the tool at orientation R_WT: in S about S.
    pub fn tool_weight_S(&self, R_WT: &UnitQuaternion<f64>) -> Vector6<f64> {
        tool_weight_S(&self.tool, &(R_WT * self.X_TS.rotation))
    }

    /// The environment's wrench on the tool of a raw sensor sample taken with the tool at R_WT,
    /// in T about T (unfiltered): bias and weight removed, then moved to T.
    pub fn wrench_T(&self, wrench_S: &Vector6<f64>, R_WT: &UnitQuaternion<f64>) -> Vector6<f64> {
        let env_S = wrench_S - self.bias_S - self.tool_weight_S(R_WT);
        wrench_in_frame(&self.X_TS, &env_S)
    }

    /// Feed one raw sample taken with the tool at R_WT; returns the filtered wrench in T (None
    /// for a non-finite sample).
    pub fn update(
        &mut self,
        t_s: f64,
        wrench_S: &Vector6<f64>,
        R_WT: &UnitQuaternion<f64>,
    ) -> Option<Vector6<f64>> {
        let w = self.wrench_T(wrench_S, R_WT);
        self.filter.update(t_s, &w)
    }

    /// Latest filtered wrench in T with its sample time.
    pub fn filtered(&self) -> Option<(f64, Vector6<f64>)> {
        self.filter.value()
    }

    /// The bias in use (S): the calibration's, or the tare's once taken.
    pub fn bias_S(&self) -> &Vector6<f64> {
        &self.bias_S
    }

    /// The noise band of eq. 16 (N, [`noise_band_n`]).
    pub fn noise_band_n(&self) -> f64 {
        self.noise_band
    }

    /// Eq. 16 on the filtered resistive force f_x beyond the noise band:
    /// zdot_T = min(0, k_z (f_x + band)) (0 without any sample). Continuous in f_x; only a
    /// resistance the noise cannot explain slices.
    pub fn slicing_velocity(&self) -> f64 {
        match self.filter.value() {
            Some((_, w)) => slicing_velocity(self.k_z, w[0] + self.noise_band, self.max_speed),
            None => 0.0,
        }
    }

    /// Open a tare at `t0_s`: the tool is at rest above the block and touches nothing. Samples
    /// are averaged from `t0_s` + [`TARE_SETTLE_S`] on, over [`TARE_WINDOW_S`].
    pub fn begin_tare(&mut self, t0_s: f64) {
        self.tare = Some(TareRun {
            t0: t0_s,
            mean: Tare::new(self.tare_samples),
            last_sample_t: None,
        });
    }

    /// A tare is open.
    pub fn taring(&self) -> bool {
        self.tare.is_some()
    }

    /// Feed the tare at tick time `t_s` with the latest sample (a sample seen before counts
    /// once) taken with the tool at R_WT: each sample's weight at its orientation is removed, so
    /// the mean is the bias. When the window is full the bias is checked against the
    /// calibration's ([`TARE_FORCE_TOL_N`], [`TARE_TORQUE_TOL_NM`]): within, it replaces it (and
    /// the filter restarts from the next sample); beyond, or with too few samples by
    /// [`TARE_TIMEOUT_S`], the tare is a fault and the calibration's bias stays.
    pub fn tare_step(
        &mut self,
        t_s: f64,
        sample: Option<&WrenchSample>,
        R_WT: &UnitQuaternion<f64>,
    ) -> TareStatus {
        let weight = self.tool_weight_S(R_WT);
        let Some(run) = self.tare.as_mut() else {
            return TareStatus::Pending;
        };
        if let Some(w) = sample {
            let new = run.last_sample_t.is_none_or(|t| w.t_s > t);
            if new && w.t_s >= run.t0 + TARE_SETTLE_S && w.t_s.is_finite() {
                run.last_sample_t = Some(w.t_s);
                run.mean.push(&(w.wrench_S - weight));
            }
        }
        let status = match run.mean.mean() {
            Some(bias) => {
                let d = bias - self.bias_calibrated_S;
                let far = (0..6).find(|&i| {
                    let tol = if i < 3 {
                        TARE_FORCE_TOL_N
                    } else {
                        TARE_TORQUE_TOL_NM
                    };
                    d[i].is_nan() || d[i].abs() > tol
                });
                match far {
                    None => TareStatus::Done {
                        bias_S: bias,
                        samples: run.mean.count(),
                    },
                    Some(i) => TareStatus::Fault(format!(
                        "tare {} = {:.3} {unit} is {:.3} {unit} from the calibrated bias {:.3} {unit} (at most {} {unit}): the force-sensor calibration does not describe the tool",
                        ["fx", "fy", "fz", "tx", "ty", "tz"][i],
                        bias[i],
                        d[i],
                        self.bias_calibrated_S[i],
                        if i < 3 { TARE_FORCE_TOL_N } else { TARE_TORQUE_TOL_NM },
                        unit = if i < 3 { "N" } else { "N m" },
                    )),
                }
            }
            None if t_s - run.t0 > TARE_TIMEOUT_S => TareStatus::Fault(format!(
                "tare gathered {} of {} samples in {:.1} s",
                run.mean.count(),
                self.tare_samples,
                t_s - run.t0
            )),
            None => TareStatus::Pending,
        };
        if status != TareStatus::Pending {
            self.tare = None;
        }
        if let TareStatus::Done { bias_S, .. } = &status {
            self.bias_S = *bias_S;
            self.filter = LowPass6::new_like(&self.filter);
        }
        status
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn eq16_rejects_positive_and_clamps() {
        assert_eq!(slicing_velocity(0.002, 3.0, 0.05), 0.0);
        assert!((slicing_velocity(0.002, -5.0, 0.05) - (-0.01)).abs() < 1e-15);
        assert!((slicing_velocity(0.002, -100.0, 0.05) - (-0.05)).abs() < 1e-15);
        assert_eq!(slicing_velocity(0.002, f64::NAN, 0.05), 0.0);
    }

    #[test]
    fn wrench_transform_matches_hand_computation() {
        // S rotated 90 deg about z relative to T and offset by (0, 0, 0.1) in T.
        let X_TS = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 0.1),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2),
        );
        // force along x_S = y_T, 2 N; no moment at S.
        let w = wrench_in_frame(&X_TS, &Vector6::new(2.0, 0.0, 0.0, 0.0, 0.0, 0.0));
        // f_T = (0, 2, 0); m_T = p x f = (0,0,0.1) x (0,2,0) = (-0.2, 0, 0)
        let truth = Vector6::new(0.0, 2.0, 0.0, -0.2, 0.0, 0.0);
        assert!((w - truth).norm() < 1e-14);
        // Invariance: the power of the wrench on a rigid twist is frame independent.
        let v_T = Vector3::new(0.3, -0.1, 0.7);
        let w_T = Vector3::new(0.2, 0.5, -0.4);
        let wS = Vector6::new(1.0, -2.0, 0.5, 0.1, 0.3, -0.2);
        let wT = wrench_in_frame(&X_TS, &wS);
        // twist of the same body at S, in S
        let R_ST = X_TS.rotation.inverse();
        let w_S = R_ST * w_T;
        let v_S = R_ST * (v_T + w_T.cross(&X_TS.translation.vector));
        let pT = wT.fixed_rows::<3>(0).dot(&v_T) + wT.fixed_rows::<3>(3).dot(&w_T);
        let pS = wS.fixed_rows::<3>(0).dot(&v_S) + wS.fixed_rows::<3>(3).dot(&w_S);
        assert!((pT - pS).abs() < 1e-14);
    }

    #[test]
    fn low_pass_step_response_is_the_exponential() {
        let fc = 5.0;
        let tau = 1.0 / (2.0 * std::f64::consts::PI * fc);
        let mut f = LowPass6::new(fc);
        f.update(0.0, &Vector6::zeros());
        let x = Vector6::repeat(1.0);
        let mut y = Vector6::zeros();
        for k in 1..=100 {
            let t = k as f64 * 1e-3;
            y = f.update(t, &x).expect("finite");
            assert!((y[0] - (1.0 - (-t / tau).exp())).abs() < 1e-12);
        }
        // repeated sample: unchanged
        assert_eq!(f.update(0.1, &Vector6::repeat(9.0)), Some(y));
        assert_eq!(f.update(0.2, &Vector6::repeat(f64::NAN)), None);
    }

    fn sensor(mass: f64, noise: f64) -> ForceSensorCalibration {
        ForceSensorCalibration {
            X_FS: Isometry3::translation(0.0, 0.0, 0.05),
            counts_per_force: 1e6,
            counts_per_torque: 1e6,
            bias: Vector6::new(0.5, 0.0, 1.0, 0.0, 0.0, 0.0),
            noise_n: noise,
            rate_hz: 1000.0,
            range_force_n: 65.0,
            range_torque_nm: 5.0,
            tool_mass_kg: mass,
            tool_com_S: Vector3::new(0.0, 0.0, 0.08),
        }
    }

    fn spec(cutoff: f64) -> ForceControlSpec {
        ForceControlSpec {
            k_z: 0.001,
            filter_cutoff_hz: cutoff,
            max_slice_speed_m_s: 0.02,
        }
    }

    #[test]
    fn controller_debiases_and_slices() {
        let X_FT = Isometry3::translation(0.0, 0.0, 0.15);
        let mut c = ForceController::new(&spec(1e9), &sensor(0.0, 0.0), &X_FT, 1e-3);
        let R = UnitQuaternion::identity();
        c.update(0.0, &Vector6::new(-7.5, 0.0, 1.0, 0.0, 0.0, 0.0), &R);
        let (_, w) = c.filtered().expect("sample");
        // f = (-8, 0, 0) in T (same orientation); S is 0.1 m above T along -z_T: p_TS = (0,0,-0.1)
        // m = p x f = (0, 0.8, 0)
        assert!((w - Vector6::new(-8.0, 0.0, 0.0, 0.0, 0.8, 0.0)).norm() < 1e-12);
        // no noise: no band, eq. 16 as printed
        assert_eq!(c.noise_band_n(), 0.0);
        assert!((c.slicing_velocity() - (-0.008)).abs() < 1e-15);
    }

    /// The cutting frame of eqs. 11-15 at heading psi and cutting angle theta
    /// (`trajectory::cutting_tilt`, z_T down, x_T = cos(theta) s + sin(theta) a with a = down):
    /// the tool's weight in T is m g (sin theta, 0, cos theta), and its moment about T is
    /// c_T x f_T with the centre of mass 0.08 m down z_S from S (0.05 m in F), T at 0.15 m in F:
    /// c_T = (0, 0, -0.02).
    #[test]
    fn tool_weight_in_the_cutting_frame_matches_the_closed_form() {
        let m = 0.3;
        let g = crate::tool_weight::STANDARD_GRAVITY;
        let X_FT = Isometry3::translation(0.0, 0.0, 0.15);
        let c = ForceController::new(&spec(1e9), &sensor(m, 0.0), &X_FT, 1e-3);
        let X_TS = X_FT.inverse() * sensor(m, 0.0).X_FS;
        for psi in [0.0, 0.7, -2.0] {
            for theta in [-0.35, -0.087, 0.0, 0.087, 0.26, 1.2] {
                // [s n a] with a = (0, 0, -1), n = a x s, then the cutting angle
                let R_WU = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), psi)
                    * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
                let R_WT = R_WU
                    * UnitQuaternion::from_rotation_matrix(&crate::trajectory::cutting_tilt(theta));
                let G_T = wrench_in_frame(&X_TS, &c.tool_weight_S(&R_WT));
                let (st, ct) = theta.sin_cos();
                let f = Vector3::new(m * g * st, 0.0, m * g * ct);
                // c_T = (0, 0, -0.02): c x f = (0.02 f_y, -0.02 f_x, 0) with f_y = 0
                let want = Vector6::new(f.x, f.y, f.z, 0.0, -0.02 * f.x, 0.0);
                assert!(
                    (G_T - want).norm() < 1e-12,
                    "psi {psi} theta {theta}: {G_T} vs {want}"
                );
                // a reading of weight and bias alone is no contact at all
                let raw = c.tool_weight_S(&R_WT) + sensor(m, 0.0).bias;
                assert!(c.wrench_T(&raw, &R_WT).norm() < 1e-12);
            }
        }
    }

    /// The filter's noise variance sigma^2 alpha / (2 - alpha), against 200 000 filtered samples
    /// of seeded Gaussian noise.
    #[test]
    fn filtered_noise_matches_the_ar1_variance() {
        use rand::{Rng, SeedableRng};
        let (sigma, period, fc) = (0.05, 1e-3, 10.0);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut f = LowPass6::new(fc);
        let mut sum2 = 0.0;
        let n = 200_000;
        for k in 0..(n + 1000) {
            let x: f64 = rng.sample::<f64, _>(rand_distr::StandardNormal) * sigma;
            let y = f
                .update(k as f64 * period, &Vector6::repeat(x))
                .expect("finite");
            if k >= 1000 {
                sum2 += y[0] * y[0];
            }
        }
        let sd = (sum2 / n as f64).sqrt();
        let want = filtered_noise_sd(sigma, period, fc);
        // alpha = 1 - exp(-2 pi 10 / 1000) = 0.0609: sd = 0.05 sqrt(0.0609 / 1.939) = 0.00886 N
        assert!((want - 0.00886).abs() < 1e-5, "{want}");
        assert!((sd - want).abs() < 0.03 * want, "sd {sd} vs {want}");
        // without a filter the noise passes whole
        assert_eq!(filtered_noise_sd(sigma, period, 0.0), sigma);
        // band: 3 sqrt(sd^2 + sigma^2 / N)
        let band = noise_band_n(sigma, period, fc, 500);
        assert!((band - 3.0 * (want * want + sigma * sigma / 500.0).sqrt()).abs() < 1e-15);
    }

    /// The tare averages the reading less the weight at each sample's orientation, from the end
    /// of the settling time on: the bias to within its noise; contact then reads zero at another
    /// orientation. A sample seen twice counts once.
    #[test]
    fn tare_finds_the_bias_while_the_tool_turns_and_faults_far_from_the_calibration() {
        use rand::{Rng, SeedableRng};
        let (m, sigma) = (0.3, 0.05);
        let X_FT = Isometry3::translation(0.0, 0.0, 0.15);
        let cal = sensor(m, sigma);
        let true_bias = cal.bias + Vector6::new(0.2, -0.3, 0.1, 0.01, -0.02, 0.0);
        let mut c = ForceController::new(&spec(10.0), &cal, &X_FT, 1e-3);
        let n = tare_samples(&cal, 1e-3);
        assert_eq!(n, 500);
        let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let t0 = 1.0;
        c.begin_tare(t0);
        let mut done = None;
        for k in 0..3000 {
            let t = t0 + k as f64 * 5e-4; // ticks at 2 kHz: every sample is seen twice
            let t_sample = (t * 1e3).floor() * 1e-3;
            let R_WT = down * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.1 * t);
            let mut raw = c.tool_weight_S(&R_WT) + true_bias;
            let mut noise = rand_chacha::ChaCha8Rng::seed_from_u64((t_sample * 1e3) as u64);
            for v in raw.iter_mut() {
                *v += sigma * noise.sample::<f64, _>(rand_distr::StandardNormal);
            }
            let w = WrenchSample {
                t_s: t_sample,
                wrench_S: raw,
            };
            match c.tare_step(t, Some(&w), &R_WT) {
                TareStatus::Pending => {}
                other => {
                    done = Some((t, other));
                    break;
                }
            }
        }
        let (t_done, status) = done.expect("the tare ends");
        let TareStatus::Done { bias_S, samples } = status else {
            panic!("{status:?}");
        };
        assert_eq!(samples, 500);
        // settle 0.2 s, then 500 samples at 1 kHz
        assert!(
            (t_done - t0 - (TARE_SETTLE_S + 0.499)).abs() < 1.1e-3,
            "{t_done}"
        );
        let se = sigma / (500f64).sqrt();
        for i in 0..6 {
            assert!(
                (bias_S[i] - true_bias[i]).abs() < 4.0 * se,
                "axis {i}: {bias_S}"
            );
        }
        assert_eq!(c.bias_S(), &bias_S);
        assert!(!c.taring());
        // elsewhere, weight and true bias alone read as (almost) no contact
        let R = down * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -0.3);
        let raw = c.tool_weight_S(&R) + true_bias;
        assert!(c.wrench_T(&raw, &R).fixed_rows::<3>(0).norm() < 8.0 * se);

        // a sensor 1.5 N off its calibration: a fault, the calibration's bias kept
        let mut c = ForceController::new(&spec(10.0), &cal, &X_FT, 1e-3);
        c.begin_tare(0.0);
        let off = cal.bias + Vector6::new(0.0, 0.0, 1.5, 0.0, 0.0, 0.0);
        let mut fault = None;
        for k in 0..2000 {
            let t = k as f64 * 1e-3;
            let w = WrenchSample {
                t_s: t,
                wrench_S: c.tool_weight_S(&down) + off,
            };
            if let TareStatus::Fault(why) = c.tare_step(t, Some(&w), &down) {
                fault = Some(why);
                break;
            }
        }
        let why = fault.expect("fault");
        assert!(why.contains("fz") && why.contains("1.500"), "{why}");
        assert_eq!(c.bias_S(), &cal.bias);
        // no samples at all: a fault after the timeout
        let mut c = ForceController::new(&spec(10.0), &cal, &X_FT, 1e-3);
        c.begin_tare(0.0);
        assert_eq!(
            c.tare_step(TARE_TIMEOUT_S, None, &down),
            TareStatus::Pending
        );
        assert!(matches!(
            c.tare_step(TARE_TIMEOUT_S + 1e-3, None, &down),
            TareStatus::Fault(_)
        ));
    }
}
