//! The cut's opening at the marker dots, as the vision controller estimates it.
//!
//! The pull opens the cut (the "cutting valley" of Section IV) and each side moves away from it
//! by half the opening, so the dots, which lie beside the cut line (Section V: "shifted from
//! these dots by a small distance"), move with their side and no longer say where the line is
//! by their offset alone. The controller keeps a model of the deformable object (what Section VI
//! names as future work): the opening [`crate::cut_opening::opening_m`] with the plan's
//! stiffness, height and pull, at the depth its own passages reached. So it takes, at each dot,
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
    pub fn record_edge(&mut self, s_tip: f64, depth: f64, s_top: f64) {
        self.record(s_tip, depth);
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

    /// How far the dot at arc length `s` has moved with its side, along the curve's left normal
    /// (m): the side's sign times half the opening at the depth reached there, under the pull
    /// of [`Self::pull_n`].
    pub fn dot_shift(&self, s: f64, pulling: bool) -> f64 {
        let pull = self.pull_n(pulling);
        self.side
            * 0.5
            * crate::cut_opening::opening_m(pull, self.stiffness, self.h, self.depth_at(s))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_dots_shift_is_half_the_opening_at_the_depth_reached_on_their_side() {
        let mut plan = crate::testing::sim_plan();
        // The paper's block and pull: 8 N on 20 kPa over 100 mm, dots on +y.
        plan.object.material.stiffness_n_per_m2 = 20_000.0;
        plan.pull.wrench_O = nalgebra::Vector6::new(0.0, 8.0, 0.0, 0.0, 0.0, 0.0);
        plan.object.markers.offset_m = 0.015;
        let e = OpeningEstimate::new(&plan, 0.2);
        assert_eq!(e.depth.len(), 200);
        let mut e2 = e.clone();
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
        e3.record(0.1003, 0.025);
        assert!((e3.dot_shift(0.1003, true) + 1.0e-3).abs() < 1e-15);
        // A curve longer than the bins allow at 1 mm gets wider bins, never more of them.
        let long = OpeningEstimate::new(&plan, 1.0e3);
        assert_eq!(long.depth.len(), MAX_DEPTH_BINS);
        assert_eq!(OpeningEstimate::new(&plan, f64::NAN).depth.len(), 1);
    }
}
