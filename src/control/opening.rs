//! The cut's opening at the marker dots, as the vision controller estimates it.
//!
//! The pull opens the cut (the "cutting valley" of Section IV) and each side moves away from it
//! by half the opening, so the dots, which lie beside the cut line (Section V: "shifted from
//! these dots by a small distance"), move with their side and no longer say where the line is
//! by their offset alone. The controller keeps a model of the deformable object (what Section VI
//! names as future work): the opening [`crate::cut_opening::opening_m`] with the plan's
//! stiffness, height and pull, at the distance from the dot to the nearest uncut material its
//! own passages left: the depth they reached there, or the distance behind the farthest point
//! the edge reached on the top face, whichever is less (the law's r). So it takes, at each dot,
//! half the opening its model predicts off the reconstructed dot before it fits the line
//! (`control::vision`, step 4).
//!
//! The depth is what the kinematics say the blade's edge reached at each arc length of the
//! planned curve (bins of [`DEPTH_BIN_M`]). The pull is the puller's measured wrench on its hooks
//! (the KRC's estimate), its part along f_p, low-passed over [`PULL_FILTER_S`]: an impedance
//! controller pulls by f_p plus its stiffness times the grasp's error, so a block placed off the
//! plan is pulled by more or less than f_p. Without that measurement the planned |f_p| stands in.
//! Nothing here is measured in the material: the real cut's depth and the material's real
//! stiffness are the cell's, and differ.

use crate::plan::model::Plan;

/// Arc-length bins of the depth record (m), unless the curve is so long that
/// [`MAX_DEPTH_BINS`] bins must be wider.
pub const DEPTH_BIN_M: f64 = 1.0e-3;
/// Most bins of the depth record (bounds its memory: 800 kB).
pub const MAX_DEPTH_BINS: usize = 100_000;
/// Most bins one position of the edge records (bounds a tick's work).
pub const MAX_EDGE_STEPS: usize = 256;
/// Time constant of the low-pass on the measured pull (s).
pub const PULL_FILTER_S: f64 = 0.5;

/// The depth the passages reached along the curve and the opening model of the plan's material.
#[derive(Debug, Clone)]
pub struct OpeningEstimate {
    stiffness: f64,
    h: f64,
    pull_n: f64,
    /// Unit vector of f_p in O (zero without a pull).
    pull_dir_O: nalgebra::Vector3<f64>,
    /// The measured pull along f_p, low-passed (N), once a measurement came.
    pull_measured: Option<f64>,
    /// The dots' side of the cut: +1 along the curve's left normal, -1 against it, 0 on it.
    side: f64,
    length: f64,
    bin: f64,
    /// The deepest the tip reached in each bin, below the top face (m).
    depth: Vec<f64>,
    /// The farthest arc length the edge reached on the top face (m; -inf before it entered):
    /// the top row's crack front as the controller knows it.
    front: f64,
}

impl OpeningEstimate {
    /// For `plan`'s material, block and pull, along a curve of arc length `length` (m).
    pub fn new(plan: &Plan, length: f64) -> Self {
        let length = if length.is_finite() && length > 0.0 {
            length
        } else {
            0.0
        };
        let bin = DEPTH_BIN_M.max(length / MAX_DEPTH_BINS as f64);
        let n = ((length / bin).ceil() as usize).clamp(1, MAX_DEPTH_BINS);
        let f = plan.pull.wrench_O.fixed_rows::<3>(0).into_owned();
        let pull_n = f.norm();
        let pull_dir_O = if pull_n.is_finite() && pull_n > 0.0 {
            f / pull_n
        } else {
            nalgebra::Vector3::zeros()
        };
        let offset = plan.object.markers.offset_m;
        Self {
            stiffness: plan.object.material.stiffness_n_per_m2,
            h: plan.object.size.z,
            pull_n,
            pull_dir_O,
            pull_measured: None,
            side: if offset > 0.0 {
                1.0
            } else if offset < 0.0 {
                -1.0
            } else {
                0.0
            },
            length,
            bin,
            depth: vec![0.0; n],
            front: f64::NEG_INFINITY,
        }
    }

    fn bin_of(&self, s: f64) -> Option<usize> {
        if !(s.is_finite() && (0.0..=self.length).contains(&s)) {
            return None;
        }
        Some(((s / self.bin) as usize).min(self.depth.len() - 1))
    }

    /// The blade's tip is at arc length `s`, `depth` below the top face (m): the cut there is at
    /// least that deep.
    pub fn record(&mut self, s: f64, depth: f64) {
        if let (Some(i), true) = (self.bin_of(s), depth.is_finite()) {
            self.depth[i] = self.depth[i].max(depth.min(self.h));
        }
    }

    /// The blade's edge runs from its tip at arc length `s_tip`, `depth` below the top face, up
    /// to the top face at `s_top` (m): the cut is at least as deep as the edge at every arc
    /// length between (linear along the straight edge).
    /// `s_top` is also the farthest the top row may be cut to.
    pub fn record_edge(&mut self, s_tip: f64, depth: f64, s_top: f64) {
        self.record(s_tip, depth);
        if depth > 0.0 && s_top.is_finite() {
            self.front = self.front.max(s_top);
        }
        let span = s_top - s_tip;
        if !(depth > 0.0 && span.is_finite() && span != 0.0) {
            return;
        }
        let steps = ((span.abs() / self.bin).ceil() as usize).min(MAX_EDGE_STEPS);
        for k in 1..steps {
            let u = k as f64 / steps as f64;
            self.record(s_tip + u * span, depth * (1.0 - u));
        }
    }

    /// The puller's arm applies the force `f_O` (N, in O) to the block, measured over the last
    /// `dt` (s): its part along f_p, low-passed, is the pull from now on.
    pub fn measure_pull(&mut self, f_O: &nalgebra::Vector3<f64>, dt: f64) {
        let along = f_O.dot(&self.pull_dir_O);
        if !(along.is_finite() && dt.is_finite() && dt >= 0.0) {
            return;
        }
        let along = along.max(0.0);
        let a = 1.0 - (-dt / PULL_FILTER_S).exp();
        self.pull_measured = Some(match self.pull_measured {
            Some(p) => p + a * (along - p),
            None => along,
        });
    }

    /// The pull the opening is estimated for (N): the measured one, else the planned |f_p| when
    /// `pulling`, else none.
    pub fn pull_n(&self, pulling: bool) -> f64 {
        match (self.pull_measured, pulling) {
            (Some(p), _) => p,
            (None, true) => self.pull_n,
            (None, false) => 0.0,
        }
    }

    /// The depth the passages reached at arc length `s` (m; 0 off the curve).
    pub fn depth_at(&self, s: f64) -> f64 {
        self.bin_of(s).map_or(0.0, |i| self.depth[i])
    }

    /// The distance from arc length `s` on the top face to the nearest uncut material (m): the
    /// depth reached there, or the distance behind the top row's front if less (none once the
    /// front reached the curve's end: the passages run out through the far face).
    pub fn uncut_distance(&self, s: f64) -> f64 {
        let behind = if self.front >= self.length {
            f64::INFINITY
        } else {
            self.front - s
        };
        self.depth_at(s).min(behind).max(0.0)
    }

    /// How far the dot at arc length `s` has moved with its side, along the curve's left normal
    /// (m): the side's sign times half the opening at [`Self::uncut_distance`], under the pull
    /// of [`Self::pull_n`].
    pub fn dot_shift(&self, s: f64, pulling: bool) -> f64 {
        let pull = self.pull_n(pulling);
        let r = self.uncut_distance(s);
        self.side * 0.5 * crate::cut_opening::opening_m(pull, self.stiffness, self.h, r)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::material::Material;

    #[test]
    fn the_dots_shift_is_half_the_opening_at_the_depth_reached_on_their_side() {
        let mut plan = crate::testing::sim_plan();
        // The paper's block and pull: 8 N on 20 kPa over 100 mm, dots on +y.
        plan.object.material.stiffness_n_per_m2 = 20_000.0;
        plan.pull.wrench_O = nalgebra::Vector6::new(0.0, 8.0, 0.0, 0.0, 0.0, 0.0);
        plan.object.markers.offset_m = 0.015;
        let e = OpeningEstimate::new(&plan, 0.2);
        assert_eq!(e.depth.len(), 200);
        // Before the edge entered: nothing is open.
        assert_eq!(e.uncut_distance(0.1), 0.0);
        // Behind the top row's front by less than the depth, the front bounds the distance to
        // uncut material: a shallow edge reached the top face at 108 mm, the cut is 30 mm deep at
        // 105.5 mm, so r = 2.5 mm there.
        let mut f = e.clone();
        f.record_edge(0.050, 0.001, 0.108);
        f.record(0.1055, 0.030);
        assert!((f.uncut_distance(0.1055) - 0.0025).abs() < 1e-15);
        assert!((f.dot_shift(0.1055, true) - 0.5 * 0.004 * 0.025f64.sqrt()).abs() < 1e-15);
        // Once the edge ran out through the curve's end, only the depth bounds it.
        f.record_edge(0.190, 0.001, 0.2);
        assert!((f.uncut_distance(0.1055) - 0.030).abs() < 1e-15);
        let mut e2 = e.clone();
        e2.record_edge(0.2, 1e-6, 0.2);
        // The curve runs along +x, so +y is its left normal. A cut 25 mm deep opens sqrt(1/4) of
        // 8 / (2e4 0.1) = 4 mm, and the dots move by half of that.
        e2.record(0.1003, 0.025);
        e2.record(0.1004, 0.010);
        assert_eq!(e2.depth_at(0.1005), 0.025);
        assert_eq!(e2.depth_at(0.0995), 0.0);
        assert!((e2.dot_shift(0.1001, true) - 1.0e-3).abs() < 1e-15);
        assert_eq!(e2.dot_shift(0.1001, false), 0.0);
        assert_eq!(e2.dot_shift(0.05, true), 0.0);
        // Deeper than the block, off the curve, or nonsense: bounded and ignored.
        e2.record(0.1501, 1.0);
        assert!((e2.dot_shift(0.1501, true) - 2.0e-3).abs() < 1e-15);
        for s in [-0.001, 0.2001, f64::NAN, f64::INFINITY] {
            e2.record(s, 0.05);
            assert_eq!(e2.depth_at(s), 0.0);
        }
        // (Not clamped into the first or the last bin either.)
        assert_eq!(e2.depth_at(0.0), 0.0);
        assert_eq!(e2.depth_at(0.1995), 1e-6);
        e2.record(0.01, f64::NAN);
        assert_eq!(e2.depth_at(0.01), 0.0);
        // The tilted edge: from its tip 40 mm deep at s = 60 mm up to the top face at 70 mm, the
        // cut is as deep as the edge above each bin.
        e2.record_edge(0.0605, 0.040, 0.0705);
        assert_eq!(e2.depth_at(0.0605), 0.040);
        assert!((e2.depth_at(0.0655) - 0.020).abs() < 1e-12);
        assert!((e2.depth_at(0.0695) - 0.004).abs() < 1e-12);
        assert_eq!(e2.depth_at(0.0715), 0.0);
        // The measured pull replaces the planned one: 6 N (the part along f_p of a force with
        // a lateral 3 N) opens sqrt(1/4) of 3 mm; then the low-pass follows a step to 10 N by
        // 1 - 1/e in one time constant.
        let mut m = e2.clone();
        m.measure_pull(&nalgebra::Vector3::new(3.0, 6.0, 0.0), 1e-3);
        assert_eq!(m.pull_n(false), 6.0);
        assert!((m.dot_shift(0.1001, false) - 0.75e-3).abs() < 1e-15);
        let steps = (PULL_FILTER_S / 1e-3).round() as usize;
        for _ in 0..steps {
            m.measure_pull(&nalgebra::Vector3::new(0.0, 10.0, 0.0), 1e-3);
        }
        let want = 10.0 - 4.0 * (-1.0f64).exp();
        assert!((m.pull_n(true) - want).abs() < 1e-9, "{}", m.pull_n(true));
        m.measure_pull(&nalgebra::Vector3::new(f64::NAN, 0.0, 0.0), 1e-3);
        m.measure_pull(&nalgebra::Vector3::new(0.0, -5.0, 0.0), 0.0);
        assert!((m.pull_n(true) - want).abs() < 1e-9);
        // Dots on the other side move the other way.
        plan.object.markers.offset_m = -0.015;
        let mut e3 = OpeningEstimate::new(&plan, 0.2);
        e3.record_edge(0.2, 1e-6, 0.2);
        e3.record(0.1003, 0.025);
        assert!((e3.dot_shift(0.1003, true) + 1.0e-3).abs() < 1e-15);
        // A curve longer than the bins allow at 1 mm gets wider bins, never more of them.
        let long = OpeningEstimate::new(&plan, 1.0e3);
        assert_eq!(long.depth.len(), MAX_DEPTH_BINS);
        assert_eq!(OpeningEstimate::new(&plan, f64::NAN).depth.len(), 1);
    }

    /// The controller's estimate against the simulated material, cut by the same blade: the
    /// depth from the edge's kinematics against the rows the material cut through, the top
    /// front from the edge against the material's top row. A first passage 10 mm deep stops
    /// short at 125 mm, a second one 40 mm deep runs out through the far face.
    #[test]
    fn the_estimate_moves_each_dot_as_the_simulated_material_does() {
        use crate::sim::deformation::Deformation;
        use crate::sim::material::tests::{drive, test_material};
        use crate::sim::material::PlannedCurve;
        let plan = crate::sim::tests::test_plan();
        let pull = 12.0;
        let curve = PlannedCurve::new(&plan.curve).unwrap();
        let mut m = test_material(&plan);
        let mut e = OpeningEstimate::new(&plan, curve.length());
        // The pull as measured, along f_p.
        let f = plan.pull.wrench_O.fixed_rows::<3>(0).into_owned();
        e.measure_pull(&(f * (pull / f.norm())), 1e-3);
        let cut = |m: &mut Material, e: &mut OpeningEstimate, depth: f64, x0: f64, x1: f64| {
            // At 10 mm/s along the straight curve y = 0.1 from x = 0 (s = x), the edge vertical.
            for (x, _) in drive(m, 0.1, depth, x0, x1, 0.01, 0.0, pull) {
                let s = x.clamp(0.0, curve.length());
                e.record_edge(s, depth, s);
            }
        };
        let rest = Deformation::new(&plan, &curve, 0.0).unwrap();
        let compare = |m: &Material, e: &OpeningEstimate, tol: f64| {
            let mut d = Deformation::new(&plan, &curve, 0.0).unwrap();
            d.open(m, pull);
            let mut worst: f64 = 0.0;
            for (k, (p, r)) in d.dots_M().iter().zip(rest.dots_M()).enumerate() {
                let s = k as f64 * plan.object.markers.spacing_m;
                let diff = (p.y - r.y) - e.dot_shift(s, true);
                assert!(diff.abs() <= tol, "dot {k} at {s} m: {diff} m");
                worst = worst.max(diff.abs());
            }
            worst
        };
        cut(&mut m, &mut e, 0.010, -0.01, 0.125);
        // Up to 10 mm behind the front, the material's front trails the edge by half a cell
        // (0.5 mm against 4.5 mm at the dot 120 mm): 0.5 (4 mm) (sqrt(0.05) - sqrt(0.045)) =
        // 23 um. Farther behind it, the depths agree to the row.
        let worst = compare(&m, &e, 0.025e-3);
        assert!(worst > 0.01e-3, "the front term shows: {worst}");
        cut(&mut m, &mut e, 0.040, -0.01, 0.23);
        compare(&m, &e, 1e-12);
    }
}
