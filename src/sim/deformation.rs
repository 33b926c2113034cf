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
//! - The block is not rigid where it is cut: the pull opens the cut (the "cutting valley" of
//!   Section IV) by delta = [`crate::cut_opening::opening_m`] on the top face
//!   ([`super::material::Material::top_opening`]: growing with the cut's depth there and with the
//!   distance behind the top row's front), and each side of the cut moves away from it by half of
//!   that, along the curve's normal (the opening is symmetric about the cut: its faces part
//!   alike). So the side the puller holds moves by d + delta/2, the other by d - delta/2, the
//!   displacement grows towards the open part of the cut, and a dot beside the cut moves with
//!   its side, not with the line: `dots_M` is updated by [`Deformation::open`] before each
//!   camera frame.
//!
//! Only vision can see either: the plan, the controller's X_WO and the kinematics do not know them.
#![allow(non_snake_case)]

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

use super::material::{Material, PlannedCurve};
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
    /// The dots where they were placed (undeformed), their arc length along the curve (m) and
    /// the curve's left normal there, the side of the cut they lie on (+1 along the left normal,
    /// -1 against it, 0 on the line).
    dots_rest_M: Vec<Point3<f64>>,
    dots_s: Vec<f64>,
    dots_n: Vec<Vector3<f64>>,
    side: f64,
    /// The dots as the cut's opening has moved them (see [`Deformation::open`]).
    dots_M: Vec<Point3<f64>>,
    /// The most any dot has been moved by the opening (m).
    opening_max: f64,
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
        let n_dots = n as usize + 1;
        let (mut dots_M, mut dots_s, mut dots_n) = (
            Vec::with_capacity(n_dots),
            Vec::with_capacity(n_dots),
            Vec::with_capacity(n_dots),
        );
        for k in 0..n_dots {
            let s = k as f64 * mk.spacing_m;
            let x = curve.x_at(s);
            let normal = curve.left_normal(x);
            let p = nalgebra::Vector2::new(x, curve.y(x)) + mk.offset_m * normal;
            dots_M.push(Point3::new(p.x, p.y, size.z));
            dots_s.push(s);
            dots_n.push(Vector3::new(normal.x, normal.y, 0.0));
        }
        let side = if mk.offset_m > 0.0 {
            1.0
        } else if mk.offset_m < 0.0 {
            -1.0
        } else {
            0.0
        };
        Ok(Self {
            X_WO: plan.object.X_WO,
            X_OP,
            pull_deformation: m.pull_deformation_m,
            lag_s,
            shift: 0.0,
            dots_rest_M: dots_M.clone(),
            dots_s,
            dots_n,
            side,
            dots_M,
            opening_max: 0.0,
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

    /// Moves each dot with its side of the cut: away from the cut along the curve's normal by
    /// half the opening `material` has on its top face at the dot's arc length under the pull
    /// `pull_n` (N).
    pub fn open(&mut self, material: &Material, pull_n: f64) {
        for (((p, rest), s), n) in self
            .dots_M
            .iter_mut()
            .zip(&self.dots_rest_M)
            .zip(&self.dots_s)
            .zip(&self.dots_n)
        {
            let delta = material.top_opening(*s, pull_n);
            let moved = self.side * 0.5 * delta;
            *p = rest + n * moved;
            self.opening_max = self.opening_max.max(moved.abs());
        }
    }

    /// The most any dot has been moved by the cut's opening so far (m).
    pub fn opening_max(&self) -> f64 {
        self.opening_max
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

    #[test]
    fn the_dots_move_with_their_side_by_half_the_opening_the_cut_reached() {
        use crate::sim::material::tests::{drive, test_material};
        let mut plan = crate::sim::tests::test_plan();
        let curve = PlannedCurve::new(&plan.curve).unwrap();
        let mut m = test_material(&plan);
        // The test block: 100 mm high, k = 30 kPa; 12 N open the cut by delta_inf = 4 mm far
        // from uncut material. The curve is the line y = 0.1 along +x (s = x), so its left
        // normal is +y; the dots lie 10 mm on that side, every 10 mm from s = 0 (the last at
        // 190 mm: the curve's length by quadrature is a hair under 200 mm).
        let (pull, h, k) = (12.0, 0.1, plan.object.material.stiffness_n_per_m2);
        assert!((crate::cut_opening::opening_far_m(pull, k, h) - 0.004).abs() < 1e-15);
        // At 10 mm/s along the curve, the edge vertical.
        let cut = |m: &mut Material, depth: f64, x0: f64, x1: f64| {
            drive(m, 0.1, depth, x0, x1, 0.01, 0.0, pull);
        };
        // One passage 10 mm deep, in through the near face (x = 0) to x = 125 mm.
        cut(&mut m, 0.010, -0.01, 0.125);
        let front = *m.fronts().last().unwrap();
        assert!(front > 0.12 && front < 0.14, "top front {front}");
        assert!((m.depth_at(0.05) - 0.010).abs() < 1e-12);
        assert_eq!(m.depth_at(front + 0.005), 0.0);
        let mut d = Deformation::new(&plan, &curve, 0.0).unwrap();
        d.open(&m, pull);
        let rest = Deformation::new(&plan, &curve, 0.0).unwrap();
        let moved = |d: &Deformation, k: usize| d.dots_M()[k] - rest.dots_M()[k];
        // Behind the front by more than the depth: open by 4 mm sqrt(10/100), each side half.
        let half_deep = 0.5 * 0.004 * (0.010f64 / h).sqrt();
        for k in 0..=10 {
            let u = moved(&d, k);
            assert!(
                (u.y - half_deep).abs() < 1e-15 && u.x == 0.0 && u.z == 0.0,
                "dot {k}: {u}"
            );
        }
        // Within the depth of the front: the crack tip's profile, sqrt of the distance to it.
        let r = front - 0.12;
        assert!(r > 0.0 && r < 0.010);
        assert!((moved(&d, 12).y - 0.5 * 0.004 * (r / h).sqrt()).abs() < 1e-15);
        // Ahead of the front, and without a pull: where they were placed.
        assert_eq!(moved(&d, 14).norm(), 0.0);
        let mut closed = Deformation::new(&plan, &curve, 0.0).unwrap();
        closed.open(&m, 0.0);
        assert!((0..closed.dots_M().len()).all(|k| moved(&closed, k).norm() == 0.0));
        // On to the far face, and a second passage 40 mm deep over the first half: there the
        // opening is that of 40 mm, and past it that of 10 mm up to the far face (a front at the
        // face has no uncut material ahead to close the cut).
        cut(&mut m, 0.010, 0.125, 0.23);
        cut(&mut m, 0.040, -0.01, 0.09);
        d.open(&m, pull);
        assert!((moved(&d, 3).y - 0.5 * 0.004 * (0.040f64 / h).sqrt()).abs() < 1e-15);
        assert!((d.opening_max() - 0.5 * 0.004 * (0.040f64 / h).sqrt()).abs() < 1e-15);
        assert_eq!(d.dots_M().len(), 20);
        assert!((moved(&d, 19).y - half_deep).abs() < 1e-15);
        // The dots on the other side move the other way.
        plan.object.markers.offset_m = -0.01;
        let mut other = Deformation::new(&plan, &curve, 0.0).unwrap();
        other.open(&m, pull);
        assert!((other.dots_M()[3].y - (0.1 - 0.01) + 0.5 * 0.004 * 0.4f64.sqrt()).abs() < 1e-15);
    }
}
