//! Where the real block is: placement error and the lateral deformation caused by the pull.
//!
//! # Model
//! The material frame M (the real block, undeformed shape) sits in the world at
//! `X_WM = X_WO_plan * X_place * Trans(0, d, 0)`:
//! - `X_place` is the declared placement error: a yaw about the block's vertical centre line
//!   (x = size.x/2, y = size.y/2) followed by the offset (dx, dy) in O.
//! - d is the lateral shift of the cut line (and of the marker dots with it) along y of the block,
//!   `pull_deformation_m * (|f_p applied| / |f_p nominal|) * (1 - separated_fraction^2)`, reached
//!   through a first-order lag (`SimOptions::deformation_lag_s`). The whole block is shifted
//!   rigidly (the cut made so far moves with it), which is what the vision controller must track;
//!   as the separation nears its end the pull acts on the offcut and d returns to zero.
//!
//! Only vision can see either: the plan, the controller's X_WO and the kinematics do not know them.
#![allow(non_snake_case)]

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

use super::material::PlannedCurve;
use super::{invalid, SimError};
use crate::plan::model::Plan;

/// Largest number of marker dots generated (guards against a tiny spacing).
pub const MAX_DOTS: usize = 100_000;

/// The placement and the pull deformation of the real block.
#[derive(Debug, Clone)]
pub struct Deformation {
    X_WO: Isometry3<f64>,
    X_OP: Isometry3<f64>,
    pull_deformation: f64,
    lag_s: f64,
    shift: f64,
    dots_M: Vec<Point3<f64>>,
}

impl Deformation {
    /// Builds the placement from `material.placement_error` and the dots from `object.markers`
    /// along the planned curve (top surface z = h, lateral offset along the left normal).
    pub fn new(plan: &Plan, curve: &PlannedCurve, lag_s: f64) -> Result<Self, SimError> {
        let m = &plan.object.material;
        let pe = &m.placement_error;
        if ![pe.dx_m, pe.dy_m, pe.yaw_rad, m.pull_deformation_m]
            .iter()
            .all(|v| v.is_finite())
        {
            return Err(invalid("material.placement_error", "must be finite"));
        }
        if !(lag_s.is_finite() && lag_s >= 0.0) {
            return Err(invalid("deformation_lag_s", "must be finite and >= 0"));
        }
        let size = plan.object.size;
        let c = Vector3::new(0.5 * size.x, 0.5 * size.y, 0.0);
        let X_OP = Isometry3::from_parts(
            Translation3::new(pe.dx_m, pe.dy_m, 0.0),
            UnitQuaternion::identity(),
        ) * Isometry3::from_parts(Translation3::from(c), UnitQuaternion::identity())
            * Isometry3::from_parts(
                Translation3::identity(),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), pe.yaw_rad),
            )
            * Isometry3::from_parts(Translation3::from(-c), UnitQuaternion::identity());
        let mk = &plan.object.markers;
        if !(mk.spacing_m.is_finite() && mk.spacing_m > 0.0 && mk.offset_m.is_finite()) {
            return Err(invalid(
                "object.markers",
                "spacing must be > 0 and offset finite",
            ));
        }
        let n = (curve.length() / mk.spacing_m).floor();
        if !n.is_finite() || n >= MAX_DOTS as f64 {
            return Err(invalid("object.markers.spacing_m", "too many dots"));
        }
        let dots_M = (0..=(n as usize))
            .map(|k| {
                let s = k as f64 * mk.spacing_m;
                let x = curve.x_at(s);
                let p = nalgebra::Vector2::new(x, curve.y(x)) + mk.offset_m * curve.left_normal(x);
                Point3::new(p.x, p.y, size.z)
            })
            .collect();
        Ok(Self {
            X_WO: plan.object.X_WO,
            X_OP,
            pull_deformation: m.pull_deformation_m,
            lag_s,
            shift: 0.0,
            dots_M,
        })
    }

    /// The lateral shift the pull drives towards: pull_deformation (|f_p|/|f_p,nom|)(1 - phi^2),
    /// phi the separated fraction.
    pub fn target_shift(&self, pull_ratio: f64, separated_fraction: f64) -> f64 {
        let r = if pull_ratio.is_finite() {
            pull_ratio.clamp(0.0, 3.0)
        } else {
            0.0
        };
        let phi = if separated_fraction.is_finite() {
            separated_fraction.clamp(0.0, 1.0)
        } else {
            0.0
        };
        self.pull_deformation * r * (1.0 - phi * phi)
    }

    /// Advances the shift by dt towards its target through the first-order lag.
    pub fn update(&mut self, pull_ratio: f64, separated_fraction: f64, dt: f64) {
        let target = self.target_shift(pull_ratio, separated_fraction);
        let a = if self.lag_s > 0.0 && dt.is_finite() && dt >= 0.0 {
            1.0 - (-dt / self.lag_s).exp()
        } else {
            1.0
        };
        self.shift += a * (target - self.shift);
    }

    /// Current lateral shift d (m).
    pub fn shift(&self) -> f64 {
        self.shift
    }

    /// Pose of the placed but undeformed block in W (for the puller's grasp).
    pub fn X_WP(&self) -> Isometry3<f64> {
        self.X_WO * self.X_OP
    }

    /// Pose of the real material frame M in W.
    pub fn X_WM(&self) -> Isometry3<f64> {
        self.X_WP()
            * Isometry3::from_parts(
                Translation3::new(0.0, self.shift, 0.0),
                UnitQuaternion::identity(),
            )
    }

    /// Marker dot centres in M.
    pub fn dots_M(&self) -> &[Point3<f64>] {
        &self.dots_M
    }

    /// Marker dot centres in W, where the camera sees them.
    pub fn dots_W(&self) -> Vec<Point3<f64>> {
        self.dots_in(&self.X_WM())
    }

    /// Marker dot centres in W for the material frame at `X_WM` (a past pose of it).
    pub fn dots_in(&self, X_WM: &Isometry3<f64>) -> Vec<Point3<f64>> {
        self.dots_M.iter().map(|p| X_WM * p).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dots_follow_placement_and_pull_and_return_at_separation() {
        let mut plan = crate::sim::tests::test_plan();
        plan.object.material.placement_error = crate::plan::model::PlacementError {
            dx_m: 0.002,
            dy_m: -0.003,
            yaw_rad: 0.02,
        };
        plan.object.material.pull_deformation_m = 0.004;
        let curve = PlannedCurve::new(&plan.curve).unwrap();
        let mut d = Deformation::new(&plan, &curve, 0.0).unwrap();
        let size = plan.object.size;
        let X_WO = plan.object.X_WO;
        // Hand computation of the placed dot k = 3 (curve y = 0.1, offset along +y).
        let mk = &plan.object.markers;
        let (px, py) = (3.0 * mk.spacing_m, 0.1 + mk.offset_m);
        let (cx, cy) = (size.x / 2.0, size.y / 2.0);
        let (c, s) = (0.02f64.cos(), 0.02f64.sin());
        let expect_O = |shift: f64| {
            let (x, y) = (px, py + shift);
            Point3::new(
                cx + c * (x - cx) - s * (y - cy) + 0.002,
                cy + s * (x - cx) + c * (y - cy) - 0.003,
                size.z,
            )
        };
        let dots = d.dots_W();
        assert!((dots[3] - X_WO * expect_O(0.0)).norm() < 1e-12);
        // Full pull at no separation: shift 4 mm; at 50 % separated: 4 (1 - 0.25) = 3 mm.
        d.update(1.0, 0.0, 1e-3);
        assert!((d.shift() - 0.004).abs() < 1e-15);
        assert!((d.dots_W()[3] - X_WO * expect_O(0.004)).norm() < 1e-12);
        d.update(1.0, 0.5, 1e-3);
        assert!((d.shift() - 0.003).abs() < 1e-15);
        d.update(1.0, 1.0, 1e-3);
        assert!(d.shift().abs() < 1e-15);
        // The lag: one time constant reaches 1 - 1/e of the step.
        let mut d2 = Deformation::new(&plan, &curve, 0.2).unwrap();
        for _ in 0..200 {
            d2.update(1.0, 0.0, 1e-3);
        }
        assert!((d2.shift() - 0.004 * (1.0 - (-1.0f64).exp())).abs() < 1e-9);
    }
}
