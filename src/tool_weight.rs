//! The tool's weight on the force sensor, and the tare that removes the sensor's bias: physics
//! the force path of eq. (16) needs (it must see the environment's wrench only), shared by the
//! controller (`control::force`, `control::supervisor`), the simulated sensor (`sim::sensor`) and
//! the Net F/T client (`hw::netft`, which re-exports it). Nothing here is an estimate: the
//! controller feeds it the calibrated mass, the simulator the true one.
#![allow(non_snake_case)]

use nalgebra::{UnitQuaternion, Vector3, Vector6};

/// Standard gravity (m/s^2), W's z axis up.
pub const STANDARD_GRAVITY: f64 = 9.80665;

/// The tool below the sensor: its mass and centre of mass in S.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ToolMass {
    pub mass_kg: f64,
    /// Centre of mass in the sensor frame S (m).
    pub c_S: Vector3<f64>,
}

/// The wrench the tool's weight exerts on the sensor, in S about S's origin, with S oriented by
/// R_WS in W (z up, gravity (0, 0, -g)): f_S = m R_WS^T g_W, m_S = c_S x f_S.
///
/// The sensor reads environment + weight + bias, so the environment's wrench on the tool is
/// `wrench_S - bias - tool_weight_S(tool, R_WS)` ([`environment_wrench_S`]).
pub fn tool_weight_S(tool: &ToolMass, R_WS: &UnitQuaternion<f64>) -> Vector6<f64> {
    let g_W = Vector3::new(0.0, 0.0, -STANDARD_GRAVITY);
    let f_S = R_WS.inverse() * (g_W * tool.mass_kg);
    let m_S = tool.c_S.cross(&f_S);
    Vector6::new(f_S.x, f_S.y, f_S.z, m_S.x, m_S.y, m_S.z)
}

/// wrench_S - bias_S - the tool's weight at R_WS: the environment's wrench on the tool, in S.
pub fn environment_wrench_S(
    wrench_S: &Vector6<f64>,
    bias_S: &Vector6<f64>,
    tool: &ToolMass,
    R_WS: &UnitQuaternion<f64>,
) -> Vector6<f64> {
    wrench_S - bias_S - tool_weight_S(tool, R_WS)
}

/// Tare: the average of N records taken at rest at a known pose.
#[derive(Debug, Clone, PartialEq)]
pub struct Tare {
    n: usize,
    count: usize,
    sum: Vector6<f64>,
}

impl Tare {
    /// Averages `n` samples (at least 1).
    pub fn new(n: usize) -> Self {
        Self {
            n: n.max(1),
            count: 0,
            sum: Vector6::zeros(),
        }
    }

    /// Adds a sample (non-finite ones are ignored); true once `n` were added.
    pub fn push(&mut self, wrench_S: &Vector6<f64>) -> bool {
        if self.count < self.n && wrench_S.iter().all(|v| v.is_finite()) {
            self.sum += wrench_S;
            self.count += 1;
        }
        self.is_done()
    }

    pub fn is_done(&self) -> bool {
        self.count >= self.n
    }

    pub fn count(&self) -> usize {
        self.count
    }

    /// The mean, once done.
    pub fn mean(&self) -> Option<Vector6<f64>> {
        self.is_done().then(|| self.sum / self.count as f64)
    }

    /// The bias, once done: the mean minus the tool's weight at the tare pose R_WS0 (when the
    /// tool is given), so that `environment_wrench_S(w, bias, tool, R_WS)` is zero at rest at
    /// any pose. Without a tool, the mean (the weight then stays in the bias, valid only at
    /// R_WS0).
    pub fn bias(&self, tool: Option<(&ToolMass, &UnitQuaternion<f64>)>) -> Option<Vector6<f64>> {
        let mean = self.mean()?;
        Some(match tool {
            Some((t, R_WS0)) => mean - tool_weight_S(t, R_WS0),
            None => mean,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, PI};

    const M: f64 = 0.5;
    const MG: f64 = 0.5 * 9.80665; // 4.903325 N

    fn tool() -> ToolMass {
        ToolMass {
            mass_kg: M,
            c_S: Vector3::new(0.01, 0.0, 0.05),
        }
    }

    #[test]
    fn tool_weight_by_hand_at_several_orientations() {
        let axis = |a: Vector3<f64>, ang: f64| UnitQuaternion::from_scaled_axis(a * ang);
        let cases = [
            // S aligned with W: f = (0, 0, -mg); m = c x f = (0, 0.01 mg, 0).
            (
                UnitQuaternion::identity(),
                [0.0, 0.0, -MG, 0.0, 0.01 * MG, 0.0],
            ),
            // Upside down (pi about x): f = (0, 0, mg); m = (0, -0.01 mg, 0).
            (axis(Vector3::x(), PI), [0.0, 0.0, MG, 0.0, -0.01 * MG, 0.0]),
            // +90 deg about y: x_S points down, z_S along x_W: f = (mg, 0, 0); m = (0, 0.05 mg, 0).
            (
                axis(Vector3::y(), FRAC_PI_2),
                [MG, 0.0, 0.0, 0.0, 0.05 * MG, 0.0],
            ),
            // +90 deg about x: y_S points up: f = (0, -mg, 0); m = (0.05 mg, 0, -0.01 mg).
            (
                axis(Vector3::x(), FRAC_PI_2),
                [0.0, -MG, 0.0, 0.05 * MG, 0.0, -0.01 * MG],
            ),
            // About the vertical: as aligned.
            (
                axis(Vector3::z(), 1.1),
                [0.0, 0.0, -MG, 0.0, 0.01 * MG, 0.0],
            ),
        ];
        for (k, (R_WS, want)) in cases.iter().enumerate() {
            let w = tool_weight_S(&tool(), R_WS);
            assert!(
                (w - Vector6::from_row_slice(want)).norm() < 1e-12,
                "case {k}: {w}"
            );
            // The force always has magnitude mg.
            assert!((w.fixed_rows::<3>(0).norm() - MG).abs() < 1e-12);
        }
    }

    #[test]
    fn tare_then_environment_wrench_at_another_pose() {
        let bias_true = Vector6::new(0.3, -0.2, 1.1, 0.01, -0.02, 0.005);
        let R0 = UnitQuaternion::identity();
        let mut tare = Tare::new(100);
        for k in 0..100 {
            let noise = if k % 2 == 0 { 0.01 } else { -0.01 };
            let raw = tool_weight_S(&tool(), &R0) + bias_true + Vector6::repeat(noise);
            let done = tare.push(&raw);
            assert_eq!(done, k == 99);
        }
        // Past N, samples are ignored (the bias below would show it).
        assert!(tare.push(&Vector6::repeat(100.0)));
        assert_eq!(tare.count(), 100);
        let bias = tare.bias(Some((&tool(), &R0))).unwrap();
        assert!((bias - bias_true).norm() < 1e-12);
        // Without the tool the bias keeps the weight at R0.
        let b0 = tare.bias(None).unwrap();
        assert!((b0 - bias_true - tool_weight_S(&tool(), &R0)).norm() < 1e-12);
        let R = UnitQuaternion::from_euler_angles(0.4, 1.2, -0.3);
        let env = Vector6::new(-2.0, 0.5, 3.0, 0.1, 0.0, -0.05);
        let raw = env + tool_weight_S(&tool(), &R) + bias_true;
        assert!((environment_wrench_S(&raw, &bias, &tool(), &R) - env).norm() < 1e-12);
        assert_eq!(Tare::new(0).count(), 0);
        assert!(Tare::new(3).mean().is_none());
    }
}
