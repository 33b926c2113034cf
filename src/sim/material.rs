//! The cutting material: crack fronts on the cut surface, press/slice rupture, face friction.
//!
//! # Model (all in the material frame M, the real undeformed object; SI units)
//! - The cut is parametrised along the PLANNED curve C (eqs. 9-10) in M, extended from the curve's
//!   ends along its end tangents to the block's faces (the material exists from face to face): arc
//!   length s in [s_lo, s_hi], s_lo = -(distance from the start b back to the face along the start
//!   tangent) <= 0, s_hi = D + (distance from the end a on to the face) >= D (no extension at an end
//!   that lies outside the block). It is discretised in s (cells of `ds`, used for toughness and
//!   deviation bookkeeping) and height z in [0, h] (rows of `dz`).
//! - The crack is where the blade really went. Each row j (centre z_j) holds the cut surfaces the
//!   edge made in it (at most [`MAX_CRACKS_PER_ROW`]), each cut from a start to a crack front
//!   s_front and recording, at every cell centre its front passed, the edge's lateral offset
//!   there. The edge runs in an existing surface where it lies within half that cut's width of
//!   it: the opening delta(r) the pull leaves there (below), and at least the blade's thickness t
//!   (the bevel of an edge nearer than t/2 opens into the cut), with r the distance behind that
//!   surface's front or above the rows below that no surface crosses there. Farther beside every
//!   surface it meets uncut material: a new surface begins, a branch off the surface it ran in
//!   (a sharp front at once), a cut from the near face s_lo, or a plunge from the top. A
//!   surface plunged from the top continues the one whose front reaches its start (but for the
//!   self-tearing ligament). A row's cut is the surface, with its chain of parents, that covers
//!   the most of the row: its front and its root's start are the row's front and start below,
//!   and the area any other surface cut is `side_cut_area` (summary.json's `side_cut_area_mm2`).
//! - The blade is a straight edge from the tip T along -z_T of length `blade_length`. Each row it
//!   crosses inside the block footprint (plus [`FOOTPRINT_MARGIN_M`]) gives an edge point q_j,
//!   projected onto C: s_edge(z_j) and the lateral offset n(z_j) along the left normal (-y', 1)/N.
//! - Engaged rows (s_edge > s_front of the surface the edge runs in, front < s_hi) carry the
//!   indentation delta = min(s_edge, s_hi) - s_front and the elastic (Mahvash-Hayward 2001)
//!   force k delta dz; w = sum of dz over engaged rows.
//! - Rupture (paper eqs. 3-5, Atkins 2004): a row ruptures when its contact force per unit length
//!   k_row delta reaches R/(1+xi^2), with xi = |v_z|/v_x of the blade relative to M in T while
//!   v_x > 0 (xi = 0 otherwise, capped at [`XI_MAX`]). A row never cut yet (front at 0) meets the
//!   blade with the block's free face: crack initiation, loaded with the soft stiffness k (the
//!   material's `stiffness`) over an indentation of up to R/k, after which the front jumps to the
//!   edge and the force drops (Mahvash & Hayward 2001). A row that has been cut at all ends in a
//!   sharp crack front, which runs with the edge: only a process zone ahead of it is loaded, with
//!   the stiffness [`PROPAGATION_STIFFNESS_FACTOR`] k, and the front keeps R/(factor k (1+xi^2))
//!   behind the edge, so that steady cutting gives F_x = R w/(1+xi^2) and F_z = xi F_x (the
//!   frictionless closed form) whether the blade arrives at a front in this passage or a later
//!   one. When the edge reaches the far face (s_edge >= s_hi) a rupture tears the remaining
//!   ligament: the row's front goes to s_hi.
//! - Separation (one rule for the tear and the test): the block is separated when every row above
//!   the self-tearing ligament (a property of the simulated foam, `SimOptions`) is cut through to
//!   the far face; the rows below it then tear by themselves (their fronts go to s_hi), so a block
//!   counted as separated has no uncut area left. The uncut area is the sum over the rows of
//!   (s_hi - front) dz.
//! - Toughness R(s) is `material.toughness_n_per_m` except in `material.regions` (x in O mapped to
//!   s through the planned curve; later regions override earlier ones); a row uses R at its front.
//! - Friction (eq. 6): 2 tau_f A_c opposing the blade's motion in its plane (x_T, z_T), with A_c
//!   the area of each blade face that the cut's faces press on. Each face reaches L (the
//!   material's `contact_length`) back from the edge. Without a pull the faces close on the blade
//!   everywhere (A_c = L w_c, w_c the edge length touching material: eq. 6 as the paper writes
//!   it). The pull opens the cut behind the crack front (the "valley" of Section IV) with the
//!   crack-tip profile delta(r) = delta_inf sqrt(min(r, h) / h), r the distance from the nearest
//!   uncut material (behind the front in the row, or down to the uncut rows below the edge),
//!   delta_inf = F_pull / (k h) the opening that the pull F_pull (the puller's force along f_p)
//!   gives against the stiffness k over the block's height h. Where the opening is less than
//!   the blade's thickness t the faces still press on the blade, in proportion to the overlap:
//!   the contact weight is max(0, 1 - delta/t), integrated over the face in closed form
//!   ([`face_contact`]). So the friction's fall with the pull emerges from t, k and h; no
//!   parameter states it. Below [`V_FRICTION`] the friction is scaled down linearly
//!   (regularised Coulomb).
//! - Global deformation (eq. 2's U, Reyssat 2012): pressing deforms the whole block when the line
//!   load on the engaged edge exceeds what its bulk holds. The measure is the indentation that
//!   load would cause at the soft stiffness, delta_g = F_press / (k max(w, min_engaged)), with
//!   `min_engaged` (`SimOptions::deformation_min_engaged_m`, 10 mm) so that a thin ligament (the
//!   last rows as the blade slices out) only deforms locally. Steady pressing without slicing
//!   gives delta_g = R/k; slicing lowers it by 1/(1+xi^2). An event is counted once per contact
//!   episode, the first time delta_g exceeds `material.deformation_tolerance_m`; the episode ends
//!   when the edge leaves uncut material (w = 0).
//! - Cut deviation: the lateral offsets recorded along each row's cut (the surface that goes
//!   farthest, and its parents below its start: once separated, the surface that separated the
//!   block); RMS and max over those cells. The cells cut beside it do not count.
//! - Contact wrench on the tool in T: f_x = -F_press + friction_x, f_z = -sign(v_z) xi F_press +
//!   friction_z, m_y = moment of the row forces about T (rows at distance u along -z_T).
#![allow(non_snake_case)]

use nalgebra::{Isometry3, Vector2, Vector3, Vector6};

use super::{invalid, non_negative, positive, SimError};
use crate::plan::model::{CurveSpec, Plan};

/// Largest press/slice ratio used (beyond it the closed form is flat anyway).
pub const XI_MAX: f64 = 20.0;
/// Feed speed below which the blade is considered not advancing (xi = 0) (m/s).
pub const V_FEED_MIN: f64 = 1.0e-5;
/// Relative speed at which face friction reaches its Coulomb value (m/s).
pub const V_FRICTION: f64 = 1.0e-3;
/// Contact stiffness ahead of a sharp crack front, relative to the blunt loading stiffness k of a
/// free face: once a row's crack exists it runs with the edge, and only a process zone of
/// R / (factor k) ahead of the edge is loaded.
pub const PROPAGATION_STIFFNESS_FACTOR: f64 = 20.0;
/// How far outside the block's footprint an edge point still counts (so that an edge leaving
/// through an end face tears the last ligament) (m).
pub const FOOTPRINT_MARGIN_M: f64 = 2.0e-3;
/// The edge is projected onto the curve at every this many crossed rows (and the last one) and
/// interpolated linearly between: its footprint is a straight line, so the error is of the order
/// of the curve's curvature times an eighth of the square of the footprint's run over these rows
/// (8 dz tan theta: under 12 um at 20 deg on the paper's cubic, curvature up to 11 1/m, 1 um at
/// 5 deg; against 0.5 mm cells; `edge_nodes_match_the_exact_projection`).
pub const EDGE_NODE_ROWS: usize = 8;
/// Largest grid the simulator accepts (cells), so that no plan can exhaust memory: each row keeps
/// up to [`MAX_CRACKS_PER_ROW`] surfaces of one `f32` per cell they pass (128 MB at most).
pub const MAX_GRID_CELLS: usize = 8_000_000;
/// Most cut surfaces a row keeps: beyond them an edge beside every surface of the row is taken to
/// run in the nearest one at its s, else to cut on from the front nearest behind it (a bound on
/// memory, not a law of the material).
pub const MAX_CRACKS_PER_ROW: usize = 4;

const TABLE_SEGMENTS: usize = 1024;

/// The planned polynomial curve y(x) in M, with its arc length (eq. 10) tabulated for inversion.
#[derive(Debug, Clone)]
pub struct PlannedCurve {
    coefficients: Vec<f64>,
    x_start: f64,
    x_end: f64,
    table_s: Vec<f64>,
    length: f64,
}

impl PlannedCurve {
    /// Builds the curve of eq. 9 and tabulates its arc length (eq. 10) by Simpson's rule.
    pub fn new(spec: &CurveSpec) -> Result<Self, SimError> {
        if spec.coefficients.is_empty() || spec.coefficients.iter().any(|c| !c.is_finite()) {
            return Err(invalid(
                "curve.coefficients",
                "need at least one finite coefficient",
            ));
        }
        let (b, a) = (spec.x_start_m, spec.x_end_m);
        if !(b.is_finite() && a.is_finite() && a > b) {
            return Err(invalid(
                "curve.x_start_m/x_end_m",
                format!("need finite x_start < x_end, got {b} and {a}"),
            ));
        }
        let mut c = Self {
            coefficients: spec.coefficients.clone(),
            x_start: b,
            x_end: a,
            table_s: Vec::with_capacity(TABLE_SEGMENTS + 1),
            length: 0.0,
        };
        let h = (a - b) / TABLE_SEGMENTS as f64;
        let mut s = 0.0;
        c.table_s.push(0.0);
        for i in 0..TABLE_SEGMENTS {
            let x0 = b + h * i as f64;
            s += c.simpson(x0, x0 + h);
            c.table_s.push(s);
        }
        if !(s.is_finite() && s > 0.0) {
            return Err(invalid("curve", "arc length is not finite"));
        }
        c.length = s;
        Ok(c)
    }

    /// y(x), eq. 9.
    pub fn y(&self, x: f64) -> f64 {
        self.coefficients
            .iter()
            .rev()
            .fold(0.0, |acc, c| acc * x + c)
    }

    /// dy/dx.
    pub fn dy(&self, x: f64) -> f64 {
        self.coefficients
            .iter()
            .enumerate()
            .skip(1)
            .rev()
            .fold(0.0, |acc, (k, c)| acc * x + k as f64 * c)
    }

    /// d^2y/dx^2.
    pub fn d2y(&self, x: f64) -> f64 {
        self.coefficients
            .iter()
            .enumerate()
            .skip(2)
            .rev()
            .fold(0.0, |acc, (k, c)| acc * x + (k * (k - 1)) as f64 * c)
    }

    /// y, dy/dx and d^2y/dx^2 in one Horner pass.
    fn y_dy_d2y(&self, x: f64) -> (f64, f64, f64) {
        let (mut y, mut d, mut d2) = (0.0, 0.0, 0.0);
        for c in self.coefficients.iter().rev() {
            d2 = d2 * x + 2.0 * d;
            d = d * x + y;
            y = y * x + c;
        }
        (y, d, d2)
    }

    fn speed(&self, x: f64) -> f64 {
        let d = self.dy(x);
        (1.0 + d * d).sqrt()
    }

    fn simpson(&self, x0: f64, x1: f64) -> f64 {
        (x1 - x0) / 6.0 * (self.speed(x0) + 4.0 * self.speed(0.5 * (x0 + x1)) + self.speed(x1))
    }

    /// Length D of the curve between its extremities (eq. 10).
    pub fn length(&self) -> f64 {
        self.length
    }

    /// Start extremity b (x in M).
    pub fn x_start(&self) -> f64 {
        self.x_start
    }

    /// Arc length from the start to x (eq. 10); linear extrapolation along the end tangents
    /// outside [b, a].
    pub fn arc_length(&self, x: f64) -> f64 {
        if !x.is_finite() {
            return f64::NAN;
        }
        if x <= self.x_start {
            return (x - self.x_start) * self.speed(self.x_start);
        }
        if x >= self.x_end {
            return self.length + (x - self.x_end) * self.speed(self.x_end);
        }
        let h = (self.x_end - self.x_start) / TABLE_SEGMENTS as f64;
        let i = (((x - self.x_start) / h) as usize).min(TABLE_SEGMENTS - 1);
        let x0 = self.x_start + h * i as f64;
        self.table_s.get(i).copied().unwrap_or(0.0) + self.simpson(x0, x)
    }

    /// The x whose arc length is s (inverse of eq. 10), by Newton steps from the table.
    pub fn x_at(&self, s: f64) -> f64 {
        if !s.is_finite() {
            return f64::NAN;
        }
        if s <= 0.0 {
            return self.x_start + s / self.speed(self.x_start);
        }
        if s >= self.length {
            return self.x_end + (s - self.length) / self.speed(self.x_end);
        }
        let i = self.table_s.partition_point(|&t| t <= s).saturating_sub(1);
        let h = (self.x_end - self.x_start) / TABLE_SEGMENTS as f64;
        let mut x = self.x_start + h * i as f64;
        for _ in 0..8 {
            let dx = (self.arc_length(x) - s) / self.speed(x);
            x -= dx;
            if dx.abs() < 1e-13 {
                break;
            }
        }
        x
    }

    /// Point (x, y(x)) of the curve at arc length s.
    pub fn point_at(&self, s: f64) -> Vector2<f64> {
        let x = self.x_at(s);
        Vector2::new(x, self.y(x))
    }

    /// Left unit normal (-y', 1)/N at x (the marker side convention of `MarkerSpec`).
    pub fn left_normal(&self, x: f64) -> Vector2<f64> {
        let d = self.dy(x);
        Vector2::new(-d, 1.0) / (1.0 + d * d).sqrt()
    }

    /// Unit tangent (1, y')/N at x, pointing towards increasing s.
    pub fn tangent(&self, x: f64) -> Vector2<f64> {
        let d = self.dy(x);
        Vector2::new(1.0, d) / (1.0 + d * d).sqrt()
    }

    /// How far the end tangents run inside the footprint `[0, size_x] x [0, size_y]` before they
    /// leave it through a face: (back from the start b, on from the end a) (m); 0 for an end
    /// outside the footprint.
    pub fn extensions_to_faces(&self, size_x: f64, size_y: f64) -> (f64, f64) {
        let exit = |p: Vector2<f64>, d: Vector2<f64>| -> f64 {
            let inside = p.x >= 0.0 && p.x <= size_x && p.y >= 0.0 && p.y <= size_y;
            if !inside {
                return 0.0;
            }
            let along = |p: f64, d: f64, hi: f64| {
                if d > 1e-12 {
                    (hi - p) / d
                } else if d < -1e-12 {
                    -p / d
                } else {
                    f64::INFINITY
                }
            };
            let t = along(p.x, d.x, size_x).min(along(p.y, d.y, size_y));
            if t.is_finite() {
                t.max(0.0)
            } else {
                0.0
            }
        };
        let p0 = Vector2::new(self.x_start, self.y(self.x_start));
        let p1 = Vector2::new(self.x_end, self.y(self.x_end));
        (
            exit(p0, -self.tangent(self.x_start)),
            exit(p1, self.tangent(self.x_end)),
        )
    }

    /// Closest point of the curve, extended along its end tangents, to q (Newton on the
    /// distance from `x_guess`; beyond an end, the projection on that end's tangent line):
    /// returns (x, s, lateral offset of q along the left normal).
    pub fn project(&self, q: &Vector2<f64>, x_guess: f64) -> (f64, f64, f64) {
        let mut x = if x_guess.is_finite() { x_guess } else { q.x };
        for _ in 0..12 {
            let (y, d, d2) = self.y_dy_d2y(x);
            let g = (x - q.x) + (y - q.y) * d;
            let gp = 1.0 + d * d + (y - q.y) * d2;
            let step = if gp > 1e-9 { g / gp } else { g / (1.0 + d * d) };
            x -= step;
            // Newton converges quadratically: after a step of 1 nm the error is of the order of
            // the curvature times 1e-18 m.
            if step.abs() < 1e-9 {
                break;
            }
        }
        for (x_end, s_end, beyond) in [
            (self.x_start, 0.0, x < self.x_start),
            (self.x_end, self.length, x > self.x_end),
        ] {
            if beyond {
                let p = Vector2::new(x_end, self.y(x_end));
                let t = self.tangent(x_end);
                let along = (q - p).dot(&t);
                let lateral = (q - p).dot(&self.left_normal(x_end));
                return (p.x + along * t.x, s_end + along, lateral);
            }
        }
        let c = Vector2::new(x, self.y(x));
        let lateral = (q - c).dot(&self.left_normal(x));
        (x, self.arc_length(x), lateral)
    }
}

/// The contact between the blade and the material at one tick (true values, no noise).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ContactState {
    /// Engaged edge length w in uncut material (m).
    pub w_m: f64,
    /// Edge length touching material (engaged or inside the cut), the w of eq. 6 (m).
    pub contact_m: f64,
    /// Largest indentation over the engaged rows (m).
    pub delta_max_m: f64,
    /// Global indentation measure delta_g compared with the deformation tolerance (m).
    pub delta_global_m: f64,
    /// Press/slice ratio xi used (eq. 5).
    pub xi: f64,
    /// Elastic/fracture resistance along -x_T (N).
    pub f_press_n: f64,
    /// Slice resistance magnitude along z_T (N).
    pub f_slice_n: f64,
    /// Magnitude of the face friction (N), eq. 6.
    pub f_friction_n: f64,
    /// Wrench exerted by the material on the tool, at T, in T (f_x, f_y, f_z, m_x, m_y, m_z).
    pub wrench_T: Vector6<f64>,
}

/// Material constants the contact model uses (from `MaterialSpec`).
#[derive(Debug, Clone, PartialEq)]
pub struct MaterialParams {
    /// k: pre-rupture stiffness per engaged length (N/m^2).
    pub stiffness: f64,
    /// tau_f (Pa), eq. 6.
    pub friction_shear: f64,
    /// L of eq. 6 (m).
    pub contact_length: f64,
    /// Blade thickness t behind the edge (m).
    pub blade_thickness: f64,
    /// Indentation beyond which the block deforms globally (m).
    pub deformation_tolerance: f64,
    /// Blade edge length (m).
    pub blade_length: f64,
    /// Least engaged length the global indentation is averaged over (m).
    pub min_engaged: f64,
}

/// Length of a blade face (of `length`, from the edge back) that the cut's faces press on, each
/// point weighted by max(0, 1 - a sqrt(r)), the blade thickness's overlap with the opening
/// delta(r) = t a sqrt(min(r, h)) (see the module docs): r = min(r_behind + sigma, r_below) at
/// sigma back from the edge, r_behind the edge's distance behind the row's front (infinite in a
/// row cut through), r_below its height above the uncut material below (infinite: none), h the
/// block's height. The closed form of the integral uses G(r) = integral from 0 to r of the
/// weight = r - 2/3 a r^(3/2) up to min(h, 1/a^2) (at 1/a^2 the opening reaches t), then
/// constant (opened) or growing at the weight at h (the opening stays below t).
pub fn face_contact(r_behind: f64, r_below: f64, length: f64, a: f64, h: f64) -> f64 {
    if length.is_nan() || length <= 0.0 {
        return 0.0;
    }
    if a.is_nan() || a <= 0.0 {
        return length;
    }
    if a.is_infinite() {
        // No stiffness to speak of: the cut opens beyond the blade at once.
        return 0.0;
    }
    let r_open = 1.0 / (a * a);
    let knee = r_open.min(h.max(0.0));
    // Beyond the knee: open (0), or the opening delta_inf < t everywhere past h.
    let far = if r_open <= h {
        0.0
    } else {
        (1.0 - a * knee.sqrt()).max(0.0)
    };
    let weight = |r: f64| {
        if r >= knee {
            far
        } else {
            (1.0 - a * r.max(0.0).sqrt()).max(0.0)
        }
    };
    let g = |r: f64| {
        let rc = r.clamp(0.0, knee);
        let beyond = if far > 0.0 {
            (r - knee).max(0.0) * far
        } else {
            0.0
        };
        rc - 2.0 / 3.0 * a * rc * rc.sqrt() + beyond
    };
    let r0 = r_behind.max(0.0);
    let r1 = r0 + length;
    let below = r_below.max(0.0);
    if !r0.is_finite() {
        length * weight(below)
    } else if below >= r1 {
        g(r1) - g(r0)
    } else if below <= r0 {
        length * weight(below)
    } else {
        g(below) - g(r0) + (r1 - below) * weight(below)
    }
}

/// (s, lateral) of row `j`'s edge point from the projection nodes (`(row, s, lateral)` every
/// [`EDGE_NODE_ROWS`] rows from `j_lo`, and the last crossed row): exact at a node, linear
/// between two. NaN when a node is missing.
fn edge_on_curve(nodes: &[(usize, f64, f64)], j_lo: usize, j: usize) -> (f64, f64) {
    let k = j.saturating_sub(j_lo) / EDGE_NODE_ROWS;
    let (Some(a), b) = (nodes.get(k), nodes.get(k + 1)) else {
        return (f64::NAN, f64::NAN);
    };
    match b {
        _ if a.0 == j => (a.1, a.2),
        Some(b) if b.0 > a.0 && j <= b.0 => {
            let t = (j - a.0) as f64 / (b.0 - a.0) as f64;
            (a.1 + t * (b.1 - a.1), a.2 + t * (b.2 - a.2))
        }
        _ => (f64::NAN, f64::NAN),
    }
}

/// One cut surface in a row of the grid: the path one run of the blade's edge cut through it.
#[derive(Debug, Clone)]
struct Crack {
    /// The surface is cut from `start` to `front` (s, m).
    start: f64,
    front: f64,
    /// The cell of `lateral[0]`.
    first_cell: usize,
    /// The cut's lateral offset from the planned curve at each cell centre it has passed, from
    /// `first_cell` on (m; NaN at a cell it did not pass).
    lateral: Vec<f32>,
    /// Where the edge cut it last (lateral offset, m): the offset of the cells not passed yet.
    last_lateral: f64,
    /// The surface it branched from (its start lies on that one's cut), if any.
    parent: Option<usize>,
}

impl Crack {
    fn new(s: f64, lateral: f64, parent: Option<usize>, cell: usize) -> Self {
        Self {
            start: s,
            front: s,
            first_cell: cell,
            lateral: Vec::new(),
            last_lateral: lateral,
            parent,
        }
    }

    /// The lateral offset of the cut at cell `i` (m).
    fn lateral_at(&self, i: usize) -> f64 {
        i.checked_sub(self.first_cell)
            .and_then(|k| self.lateral.get(k))
            .map(|v| f64::from(*v))
            .filter(|v| v.is_finite())
            .unwrap_or(self.last_lateral)
    }

    /// Records the cut at the cells `c0..c1` with the lateral offset `lateral`.
    fn record(&mut self, c0: usize, c1: usize, lateral: f64) {
        self.last_lateral = lateral;
        if c1 <= c0 {
            return;
        }
        if self.lateral.is_empty() {
            self.first_cell = c0;
        } else if c0 < self.first_cell {
            let add = self.first_cell - c0;
            self.lateral
                .splice(0..0, std::iter::repeat_n(f32::NAN, add));
            self.first_cell = c0;
        }
        let (k0, k1) = (c0 - self.first_cell, c1 - self.first_cell);
        if self.lateral.len() < k1 {
            self.lateral.resize(k1, f32::NAN);
        }
        for v in &mut self.lateral[k0..k1] {
            *v = lateral as f32;
        }
    }
}

/// The root of `k` (the surface at the end of its chain of parents, which branched from none),
/// and the earliest start along that chain (a branch's wall slit back may reach below its
/// root's start) (s, m).
fn root_of(cracks: &[Crack], mut k: usize) -> (usize, f64) {
    let mut start = cracks.get(k).map_or(f64::INFINITY, |c| c.start);
    for _ in 0..cracks.len() {
        match cracks.get(k).and_then(|c| c.parent) {
            Some(p) => {
                k = p;
                start = start.min(cracks.get(p).map_or(f64::INFINITY, |c| c.start));
            }
            None => break,
        }
    }
    (k, start)
}

/// A row's cut as far as it goes: the surface (with its chain of parents back to its root) that
/// covers the most of the row from its chain's earliest start to its front, earliest made on a
/// tie. `(surface, that start)`; None in a row not cut.
fn row_surface(cracks: &[Crack]) -> Option<(usize, f64)> {
    let mut best: Option<(usize, f64, f64)> = None;
    for (k, c) in cracks.iter().enumerate() {
        let (_, start) = root_of(cracks, k);
        let covered = c.front - start;
        if best.is_none_or(|(_, _, b)| covered > b) {
            best = Some((k, start, covered));
        }
    }
    best.map(|(k, start, _)| (k, start))
}

/// (sum of squares, count, max) of the lateral offsets of the cells along the surface `k` and
/// its chain of parents: each surface counts from its start on, its parent below that. Computed
/// in full where the chain changes; as a row's cut goes on, `step` adds its new cells.
fn surface_deviation(
    cracks: &[Crack],
    k: usize,
    s_lo: f64,
    ds: f64,
    n: usize,
) -> (f64, usize, f64) {
    let (mut sum, mut count, mut max) = (0.0, 0usize, 0.0f64);
    let mut limit = usize::MAX;
    let mut next = Some(k);
    for _ in 0..cracks.len() {
        let Some(c) = next.and_then(|k| cracks.get(k)) else {
            break;
        };
        for (i, v) in (c.first_cell..).zip(&c.lateral) {
            if i >= limit {
                break;
            }
            if v.is_finite() {
                let v = f64::from(*v);
                sum += v * v;
                count += 1;
                max = max.max(v.abs());
            }
        }
        limit = limit.min(centres_below(c.start, s_lo, ds, n));
        next = c.parent;
    }
    (sum, count, max)
}

/// How many of the `n` cell centres (of cells of `ds` from `s_lo`) lie at or below s: the index
/// of the first cell whose centre lies beyond s (a front at s has passed the cells below it).
fn centres_below(s: f64, s_lo: f64, ds: f64, n: usize) -> usize {
    let c = ((s - s_lo) / ds + 0.5).floor();
    if c.is_finite() && c > 0.0 {
        (c as usize).min(n)
    } else {
        0
    }
}

/// The arc-length cell (of `n` cells of `ds` from `s_lo`) holding s, clamped to the grid.
fn cell_of(s: f64, s_lo: f64, ds: f64, n: usize) -> usize {
    let i = (s - s_lo) / ds;
    if i.is_finite() && i > 0.0 {
        (i as usize).min(n.saturating_sub(1))
    } else {
        0
    }
}

/// The cut surface and the contact law.
#[derive(Debug, Clone)]
pub struct Material {
    curve: PlannedCurve,
    params: MaterialParams,
    size: Vector3<f64>,
    ds: f64,
    dz: f64,
    /// The cut surface runs from the near face s_lo (<= 0) to the far face s_hi (>= D) (m).
    s_lo: f64,
    s_hi: f64,
    /// Rows whose centre lies below this height tear by themselves once the rows above are cut
    /// through (m): a property of the simulated foam.
    self_tearing_ligament: f64,
    /// The cut surfaces of each height row.
    cracks: Vec<Vec<Crack>>,
    /// The surface of its row the edge ran in at the previous tick (None: it did not cross the
    /// row).
    riding: Vec<Option<usize>>,
    /// Each row's cut as far as it goes (see [`row_surface`]): its front (s, m)...
    front: Vec<f64>,
    /// ... and where it begins (s, m): s_lo when the row was cut from the near face, else where
    /// the blade plunged into it from the top (the wall before it is uncut).
    start: Vec<f64>,
    /// Which of its row's surfaces that cut ends in.
    surface: Vec<Option<usize>>,
    /// (sum of squares, count, max) of the lateral offsets along each row's cut (m).
    row_dev: Vec<(f64, usize, f64)>,
    /// Once separated, every row is through (the ligament below tore).
    torn: bool,
    /// Where the edge crossed each row at the previous tick (s, m; NaN where it did not cross
    /// the row within the footprint): an edge that enters a row from the top, not through the
    /// near face, plunges into it.
    last_edge: Vec<f64>,
    /// x of each row's projection onto the curve at the previous tick (NaN: none), the warm
    /// start of this tick's (the edge moves microns per tick).
    last_x: Vec<f64>,
    /// This tick's projection nodes of the edge, (row, s, lateral) (scratch, kept to reuse its
    /// allocation).
    nodes: Vec<(usize, f64, f64)>,
    /// Toughness per arc-length cell (N/m).
    toughness: Vec<f64>,
    deforming: bool,
    deformation_events: usize,
    peak_resistive: f64,
    peak_friction: f64,
    friction_sum: f64,
    friction_ticks: usize,
    contact: ContactState,
}

impl Material {
    /// Builds the cut surface for the plan's object, curve and material block, from face to
    /// face; `self_tearing_ligament`: the height of the bottom ligament that tears by itself.
    pub fn new(
        plan: &Plan,
        blade_length: f64,
        min_engaged: f64,
        ds: f64,
        dz: f64,
        self_tearing_ligament: f64,
    ) -> Result<Self, SimError> {
        let m = &plan.object.material;
        let params = MaterialParams {
            stiffness: positive("material.stiffness_n_per_m2", m.stiffness_n_per_m2)?,
            friction_shear: non_negative("material.friction_shear_pa", m.friction_shear_pa)?,
            contact_length: non_negative("material.contact_length_m", m.contact_length_m)?,
            blade_thickness: positive("material.blade_thickness_m", m.blade_thickness_m)?,
            deformation_tolerance: positive(
                "material.deformation_tolerance_m",
                m.deformation_tolerance_m,
            )?,
            blade_length: positive("blade_length_m", blade_length)?,
            min_engaged: positive("deformation_min_engaged_m", min_engaged)?,
        };
        let size = plan.object.size;
        for (i, v) in size.iter().enumerate() {
            positive(
                ["object.size.x", "object.size.y", "object.size.z"][i % 3],
                *v,
            )?;
        }
        let ds = positive("grid_ds_m", ds)?;
        let dz = positive("grid_dz_m", dz)?;
        let self_tearing_ligament = non_negative("self_tearing_ligament_m", self_tearing_ligament)?;
        let curve = PlannedCurve::new(&plan.curve)?;
        let (ext_lo, ext_hi) = curve.extensions_to_faces(size.x, size.y);
        let (s_lo, s_hi) = (-ext_lo, curve.length() + ext_hi);
        let n_rows_f = (size.z / dz).ceil();
        let n_cells_f = ((s_hi - s_lo) / ds).ceil();
        let cells = n_rows_f * n_cells_f;
        if !cells.is_finite() || cells > MAX_GRID_CELLS as f64 {
            return Err(invalid(
                "grid",
                format!("{n_rows_f} rows x {n_cells_f} cells exceeds {MAX_GRID_CELLS}"),
            ));
        }
        let (n_rows, n_cells) = (n_rows_f.max(1.0) as usize, n_cells_f.max(1.0) as usize);
        // A row is cut where the edge crosses its centre (j + 1/2) dz, inside the block (below
        // h). A height within half a row above a whole number of rows (100.3 mm in 1 mm rows)
        // would put the top row's centre above the block, where no edge ever cuts it, and the
        // block could never separate: the rows then share the height evenly instead (a whole
        // number of rows keeps its grid exactly).
        let dz = if (n_rows as f64 - 0.5) * dz >= size.z {
            size.z / n_rows as f64
        } else {
            dz
        };
        let r0 = positive("material.toughness_n_per_m", m.toughness_n_per_m)?;
        for r in &m.regions {
            positive("material.regions.toughness_n_per_m", r.toughness_n_per_m)?;
            if !(r.x_from_m.is_finite() && r.x_to_m.is_finite()) {
                return Err(invalid("material.regions", "bounds must be finite"));
            }
        }
        let toughness = (0..n_cells)
            .map(|i| {
                let x = curve.x_at(s_lo + (i as f64 + 0.5) * ds);
                m.regions
                    .iter()
                    .rev()
                    .find(|r| x >= r.x_from_m.min(r.x_to_m) && x < r.x_from_m.max(r.x_to_m))
                    .map_or(r0, |r| r.toughness_n_per_m)
            })
            .collect();
        Ok(Self {
            curve,
            params,
            size,
            ds,
            dz,
            s_lo,
            s_hi,
            self_tearing_ligament,
            cracks: vec![Vec::new(); n_rows],
            riding: vec![None; n_rows],
            front: vec![s_lo; n_rows],
            start: vec![s_lo; n_rows],
            surface: vec![None; n_rows],
            row_dev: vec![(0.0, 0, 0.0); n_rows],
            torn: false,
            last_edge: vec![f64::NAN; n_rows],
            last_x: vec![f64::NAN; n_rows],
            nodes: Vec::with_capacity(n_rows / EDGE_NODE_ROWS + 2),
            toughness,
            deforming: false,
            deformation_events: 0,
            peak_resistive: 0.0,
            peak_friction: 0.0,
            friction_sum: 0.0,
            friction_ticks: 0,
            contact: ContactState::default(),
        })
    }

    /// The planned curve in M.
    pub fn curve(&self) -> &PlannedCurve {
        &self.curve
    }

    /// Toughness at arc length s (N/m).
    pub fn toughness_at(&self, s: f64) -> f64 {
        self.toughness
            .get(cell_of(s, self.s_lo, self.ds, self.toughness.len()))
            .copied()
            .unwrap_or(0.0)
    }

    /// The cut surface's extent in s, from the near face to the far face (m).
    pub fn extent(&self) -> (f64, f64) {
        (self.s_lo, self.s_hi)
    }

    /// Crack fronts per row (row j centred at (j + 0.5) dz).
    pub fn fronts(&self) -> &[f64] {
        &self.front
    }

    /// The material's stiffness k (N/m^2): the world's, which may differ from the plan's.
    pub fn stiffness(&self) -> f64 {
        self.params.stiffness
    }

    /// Height row size (m).
    pub fn dz(&self) -> f64 {
        self.dz
    }

    /// Advances the contact by one tick.
    ///
    /// `X_MT`: tool pose in M after the tick; `v_T`: linear velocity of T relative to M, in T;
    /// `pull_n`: the puller's force along the plan's f_p (N, >= 0). Implements the rupture criterion of
    /// eqs. 3-5 with xi from eq. 5 and the friction of eq. 6 (see the module docs).
    pub fn step(&mut self, X_MT: &Isometry3<f64>, v_T: &Vector3<f64>, pull_n: f64) -> ContactState {
        let p = self.params.clone();
        let xi = if v_T.x > V_FEED_MIN && v_T.z.is_finite() {
            (v_T.z.abs() / v_T.x).min(XI_MAX)
        } else {
            0.0
        };
        let slice_factor = 1.0 / (1.0 + xi * xi);
        let R_MT = X_MT.rotation.to_rotation_matrix();
        let e_M: Vector3<f64> = -R_MT.matrix().column(2).into_owned();
        let tip = X_MT.translation.vector;
        let (s_lo, s_hi) = (self.s_lo, self.s_hi);
        let h = self.size.z;
        let mut w = 0.0;
        let mut contact = 0.0;
        let mut face = 0.0;
        let mut delta_max: f64 = 0.0;
        let mut f_press = 0.0;
        let mut m_y = 0.0;
        let finite_pose = tip.iter().all(|v| v.is_finite()) && e_M.iter().all(|v| v.is_finite());
        let crosses = finite_pose && e_M.z > 1e-6;
        let lig = self.self_tearing_ligament;
        // The opening's profile: delta(r) / t = a sqrt(r) (r < h), a = delta_inf / (t sqrt(h)).
        let a = crate::cut_opening::opening_far_m(pull_n, p.stiffness, h)
            / (p.blade_thickness * h.sqrt());
        // The rows the edge crosses, and its projection onto the curve at every
        // EDGE_NODE_ROWS-th of them and the last (interpolated between).
        let edge_u = |j: usize| {
            let z = (j as f64 + 0.5) * self.dz;
            let u = if crosses { (z - tip.z) / e_M.z } else { -1.0 };
            (z < h && u >= 0.0 && u <= p.blade_length).then_some(u)
        };
        let crossed_rows = (0..self.front.len()).filter(|&j| edge_u(j).is_some());
        let (j_lo, j_hi) = crossed_rows.fold((usize::MAX, 0), |(lo, hi), j| (lo.min(j), hi.max(j)));
        self.nodes.clear();
        if j_lo <= j_hi {
            let mut x_prev = f64::NAN;
            let mut j = j_lo;
            loop {
                if let Some(u) = edge_u(j) {
                    let q = tip + e_M * u;
                    let warm = self.last_x.get(j).copied().filter(|x| x.is_finite());
                    let (xp, s, lateral) = self
                        .curve
                        .project(&Vector2::new(q.x, q.y), warm.unwrap_or(x_prev));
                    x_prev = xp;
                    if let Some(slot) = self.last_x.get_mut(j) {
                        *slot = xp;
                    }
                    self.nodes.push((j, s, lateral));
                }
                if j >= j_hi {
                    break;
                }
                j = (j + EDGE_NODE_ROWS).min(j_hi);
            }
        }
        // Where the edge, continued below the tip, meets the rows under it: the highest row
        // below the edge uncut there bounds the opening from below.
        let s_tip = self.nodes.first().map_or(f64::NAN, |n| n.1);
        // Where the rows below are read: at the tip, or half a cell inside the face a tip beyond
        // it has passed (NaN stays NaN: no row reads as uncut).
        let s_ref = if s_tip.is_nan() {
            s_tip
        } else if s_tip >= s_hi {
            (s_hi - 0.5 * self.ds).max(s_lo)
        } else {
            s_tip.max(s_lo)
        };
        let mut z_uncut = f64::NEG_INFINITY;
        // The edge runs in an existing cut where it lies within half that cut's width of it: the
        // opening delta(r) the pull leaves there, and at least the blade's thickness t (the
        // bevel of an edge nearer than t/2 opens into the cut). Farther beside it, it cuts
        // uncut material. r: the distance behind the surface's front, or above the rows below
        // that no surface crosses there (`z_floor`, where the cuts end below).
        let capture = |c: &Crack, s: f64, r_below: f64| {
            let behind = if c.front < s_hi {
                c.front - s
            } else {
                f64::INFINITY
            };
            let r = behind.min(r_below).clamp(0.0, h);
            0.5 * p.blade_thickness * (a * r.sqrt()).max(1.0)
        };
        let lateral_ref = self.nodes.first().map_or(f64::NAN, |n| n.2);
        let n_cells = self.toughness.len();
        let i_ref = cell_of(s_ref, s_lo, self.ds, n_cells);
        let torn = self.torn;
        let mut z_floor = f64::NEG_INFINITY;
        for j in 0..self.front.len() {
            let previous = std::mem::replace(&mut self.last_edge[j], f64::NAN);
            let was_riding = self.riding[j].take();
            let z = (j as f64 + 0.5) * self.dz;
            let u = if crosses { (z - tip.z) / e_M.z } else { -1.0 };
            if u < 0.0 && z < h && a > 0.0 && !torn && s_ref.is_finite() {
                // Cut where one of the row's surfaces runs under the tip (within the capture of
                // its lateral offset); uncut ahead of every front and in the walls before the
                // starts. A tip beyond a face of the block (in the run-in or the run-out) has no
                // material under it: the rows are read half a cell inside the face instead,
                // under the part of the edge that is in the block.
                let spans = |c: &&Crack| c.start <= s_ref && s_ref < c.front;
                let cut = self.cracks[j].iter().filter(spans).any(|c| {
                    (c.lateral_at(i_ref) - lateral_ref).abs() <= capture(c, s_ref, z - z_floor)
                });
                if !cut {
                    z_uncut = z;
                }
                if !self.cracks[j].iter().any(|c| spans(&c)) {
                    z_floor = z;
                }
            }
            if !(z < h && u >= 0.0 && u <= p.blade_length) {
                continue;
            }
            let q = tip + e_M * u;
            let g = FOOTPRINT_MARGIN_M;
            if q.x < -g || q.x > self.size.x + g || q.y < -g || q.y > self.size.y + g {
                continue;
            }
            let (s_edge, lateral) = edge_on_curve(&self.nodes, j_lo, j);
            if !s_edge.is_finite() {
                continue;
            }
            self.last_edge[j] = s_edge;
            if s_edge <= s_lo {
                continue;
            }
            if torn {
                contact += self.dz;
                face += face_contact(f64::INFINITY, z - z_uncut, p.contact_length, a, h) * self.dz;
                continue;
            }
            let cracks = &mut self.cracks[j];
            if !cracks.iter().any(|c| c.start <= s_edge && s_edge < c.front) {
                z_floor = z;
            }
            let i_edge = cell_of(s_edge, s_lo, self.ds, n_cells);
            let beside = |c: &Crack| (c.lateral_at(i_edge) - lateral).abs();
            let r_below = z - z_floor;
            let within = |c: &Crack| {
                c.start <= s_edge && s_edge <= c.front && beside(c) <= capture(c, s_edge, r_below)
            };
            let nearest = |cracks: &[Crack], only_within: bool| {
                cracks
                    .iter()
                    .enumerate()
                    .filter(|(_, c)| !only_within || within(c))
                    .min_by(|(_, x), (_, y)| beside(x).total_cmp(&beside(y)))
                    .map(|(k, _)| k)
            };
            let was = was_riding.filter(|&k| k < cracks.len());
            let inside = match was {
                Some(k) if within(&cracks[k]) => Some(k),
                _ => nearest(cracks, true),
            };
            let mut new_chain = false;
            let k = if let Some(k) = inside {
                // The edge enters an existing cut. A surface plunged from the top whose start
                // the edge's own front has reached (but for a ligament that tears by itself, or
                // the process zone the edge loads ahead of a sharp front, and the edge's advance
                // in this tick) now continues that one.
                if let Some(w) = was.filter(|&w| w != k) {
                    let i = cell_of(cracks[k].start, s_lo, self.ds, n_cells);
                    let zone = self.toughness.get(i).copied().unwrap_or(0.0)
                        / (PROPAGATION_STIFFNESS_FACTOR * p.stiffness)
                        + (s_edge - previous).max(0.0);
                    let joins = cracks[k].parent.is_none()
                        && cracks[k].start > s_lo
                        && cracks[w].front >= cracks[k].start - lig.max(zone)
                        && root_of(cracks, w).0 != k;
                    if joins {
                        cracks[k].parent = Some(w);
                        new_chain = true;
                    }
                }
                k
            } else if let Some(w) =
                was.filter(|&w| s_edge > cracks[w].front || s_edge < cracks[w].start)
            {
                // Ahead of the front of the surface it runs in, or back in the wall before its
                // start: that surface follows the edge.
                w
            } else if cracks.len() >= MAX_CRACKS_PER_ROW {
                // No room for another surface: the nearest one at the edge's s, else the one
                // whose front lies nearest behind the edge (it cuts on from there), else the one
                // that starts first (the edge slits its wall).
                let spans = |c: &Crack| c.start <= s_edge && s_edge <= c.front;
                let at_s = cracks
                    .iter()
                    .enumerate()
                    .filter(|(_, c)| spans(c))
                    .min_by(|(_, x), (_, y)| beside(x).total_cmp(&beside(y)));
                let behind = cracks
                    .iter()
                    .enumerate()
                    .filter(|(_, c)| c.front < s_edge)
                    .max_by(|(_, x), (_, y)| x.front.total_cmp(&y.front));
                let first = cracks
                    .iter()
                    .enumerate()
                    .min_by(|(_, x), (_, y)| x.start.total_cmp(&y.start));
                at_s.or(behind).or(first).map_or(0, |(k, _)| k)
            } else {
                // A new surface: a branch off the cut the edge ran in (it left that cut
                // sideways), a cut from the near face, or a plunge from the top into the row.
                let (s0, parent) = match was {
                    Some(w) => (s_edge.min(s_hi), Some(w)),
                    None if previous.is_finite() || s_edge - s_lo <= self.ds => (s_lo, None),
                    None => (s_edge.min(s_hi), None),
                };
                let crack = Crack::new(s0, lateral, parent, cell_of(s0, s_lo, self.ds, n_cells));
                new_chain = true;
                // A surface begun but never cut (no cell, no branch off it) makes room for it.
                let empty = (0..cracks.len()).find(|&k| {
                    cracks[k].front <= cracks[k].start
                        && cracks[k].lateral.is_empty()
                        && Some(k) != parent
                        && !cracks.iter().any(|c| c.parent == Some(k))
                });
                match empty {
                    Some(k) => {
                        cracks[k] = crack;
                        k
                    }
                    None => {
                        cracks.push(crack);
                        cracks.len() - 1
                    }
                }
            };
            self.riding[j] = Some(k);
            let c = &mut cracks[k];
            let mut slit = false;
            let mut front_cells = 0;
            if s_edge < c.start {
                // The edge inside the wall before the surface's start: it slits the wall there.
                let c1 = centres_below(c.start, s_lo, self.ds, n_cells);
                let c0 = centres_below(s_edge, s_lo, self.ds, n_cells);
                c.record(c0, c1, lateral);
                c.start = s_edge;
                slit = true;
            }
            if c.start > s_lo && c.start - s_lo <= lig {
                // A wall thinner than the self-tearing ligament tears by itself.
                c.start = s_lo;
                new_chain = true;
            }
            if c.front < s_hi && s_edge > c.front {
                let edge = s_edge.min(s_hi);
                let mut delta = edge - c.front;
                let i = cell_of(c.front, s_lo, self.ds, n_cells);
                let threshold = self.toughness.get(i).copied().unwrap_or(0.0) * slice_factor;
                // A surface that has been cut at all ends in a sharp crack front; a row never
                // cut meets the blade with the block's free face (initiation, blunt loading).
                let sharp = c.front > s_lo;
                let k_row = if sharp {
                    p.stiffness * PROPAGATION_STIFFNESS_FACTOR
                } else {
                    p.stiffness
                };
                if k_row * delta >= threshold {
                    // At the far face (edge at or beyond s_hi) the ligament left ahead of the
                    // edge has nothing behind it and tears through.
                    let new_front = if sharp && s_edge < s_hi {
                        (edge - threshold / k_row).max(c.front)
                    } else {
                        edge
                    };
                    // The cut at every cell centre the front passes lies where the edge is.
                    let c0 = centres_below(c.front, s_lo, self.ds, n_cells);
                    let c1 = centres_below(new_front, s_lo, self.ds, n_cells);
                    c.record(c0, c1, lateral);
                    front_cells = c1.saturating_sub(c0);
                    c.front = new_front;
                    delta = edge - new_front;
                }
                let f_row = k_row * delta * self.dz;
                f_press += f_row;
                m_y += u * f_row; // r = -u z_T, f = -f_row x_T: m = r x f = u f_row y_T
                w += self.dz;
                contact += self.dz;
                delta_max = delta_max.max(delta);
                // The face ahead of the front presses in full; behind it the cut opens.
                let L = p.contact_length;
                let ahead = delta.clamp(0.0, L);
                face += (ahead + face_contact(0.0, z - z_uncut, L - ahead, a, h)) * self.dz;
                z_uncut = z;
            } else if s_edge <= c.front && s_edge <= s_hi {
                contact += self.dz;
                let behind = if c.front < s_hi {
                    c.front - s_edge
                } else {
                    f64::INFINITY
                };
                face += face_contact(behind, z - z_uncut, p.contact_length, a, h) * self.dz;
            }
            if s_hi - c.front <= lig {
                // So does a ligament at the far face.
                c.front = s_hi;
            }
            // The row's cut as far as it goes, and the deviation along it when it changed.
            if let Some((best, start)) = row_surface(cracks) {
                let changed_best = self.surface[j] != Some(best) || self.start[j] != start;
                self.surface[j] = Some(best);
                self.front[j] = cracks[best].front;
                self.start[j] = start;
                if slit || new_chain || changed_best {
                    self.row_dev[j] = surface_deviation(cracks, best, s_lo, self.ds, n_cells);
                } else if front_cells > 0 && best == k {
                    // The row's cut went on by new cells: added to its deviation as they are.
                    let v = f64::from(lateral as f32);
                    let dev = &mut self.row_dev[j];
                    dev.0 += front_cells as f64 * v * v;
                    dev.1 += front_cells;
                    dev.2 = dev.2.max(v.abs());
                }
            }
        }
        let f_slice = xi * f_press;
        let f_fric_coulomb = 2.0 * p.friction_shear * face;
        let v_plane = Vector2::new(v_T.x, v_T.z);
        let speed = if v_plane.iter().all(|v| v.is_finite()) {
            v_plane.norm()
        } else {
            0.0
        };
        let (fric_x, fric_z, f_fric) = if speed > 0.0 {
            let mag = f_fric_coulomb * (speed / V_FRICTION).min(1.0);
            (-mag * v_plane.x / speed, -mag * v_plane.y / speed, mag)
        } else {
            (0.0, 0.0, 0.0)
        };
        let fz_slice = if v_T.z > 0.0 { -f_slice } else { f_slice };
        let wrench_T = Vector6::new(-f_press + fric_x, 0.0, fz_slice + fric_z, 0.0, m_y, 0.0);
        // The line load the edge puts on the block, as the indentation it would cause in the
        // bulk: F / (k max(w, min_engaged)).
        let delta_global = f_press / (p.stiffness * w.max(p.min_engaged));
        let state = ContactState {
            w_m: w,
            contact_m: contact,
            delta_max_m: delta_max,
            delta_global_m: delta_global,
            xi,
            f_press_n: f_press,
            f_slice_n: f_slice,
            f_friction_n: f_fric,
            wrench_T,
        };
        // Global deformation episodes (counted on the rising edge).
        if delta_global > p.deformation_tolerance && !self.deforming {
            self.deformation_events += 1;
            self.deforming = true;
        }
        if w <= 0.0 {
            self.deforming = false;
        }
        self.peak_resistive = self.peak_resistive.max(-wrench_T.x);
        self.peak_friction = self.peak_friction.max(f_fric);
        if contact > 0.0 && f_fric.is_finite() {
            self.friction_sum += f_fric;
            self.friction_ticks += 1;
        }
        self.contact = state;
        // Once every row above the self-tearing ligament is through, the ligament below tears.
        if !self.torn && self.separated() {
            self.torn = true;
            self.front.iter_mut().for_each(|f| *f = s_hi);
            self.start.iter_mut().for_each(|f| *f = s_lo);
        }
        state
    }

    /// Latest contact state.
    pub fn contact(&self) -> ContactState {
        self.contact
    }

    /// Global-deformation events so far.
    pub fn deformation_events(&self) -> usize {
        self.deformation_events
    }

    /// Largest resistive force -f_x seen (N).
    pub fn peak_resistive_force(&self) -> f64 {
        self.peak_resistive
    }

    /// Largest face friction seen (N).
    pub fn peak_friction_force(&self) -> f64 {
        self.peak_friction
    }

    /// Mean face friction over the ticks with the blade touching material (N).
    pub fn mean_friction_force(&self) -> f64 {
        if self.friction_ticks == 0 {
            0.0
        } else {
            self.friction_sum / self.friction_ticks as f64
        }
    }

    /// (RMS, max) lateral deviation from the planned curve of the cut that goes farthest in each
    /// row (the surface that separated the block, once it did), over its cells (m).
    pub fn deviation(&self) -> (f64, f64) {
        let (sum, count, max) = self
            .row_dev
            .iter()
            .fold((0.0, 0, 0.0f64), |(s, n, m), (rs, rn, rm)| {
                (s + rs, n + rn, m.max(*rm))
            });
        if count == 0 {
            (0.0, 0.0)
        } else {
            ((sum / count as f64).sqrt(), max)
        }
    }

    /// The rows that must be cut through for separation: those whose centre lies at or above the
    /// self-tearing ligament.
    fn required_rows(&self) -> impl Iterator<Item = (f64, f64)> + '_ {
        let (dz, lig) = (self.dz, self.self_tearing_ligament);
        self.start
            .iter()
            .zip(&self.front)
            .enumerate()
            .filter(move |(j, _)| (*j as f64 + 0.5) * dz >= lig)
            .map(|(_, (a, f))| (*a, *f))
    }

    /// Where each row's cut begins (s, m): the near face s_lo, or where the blade plunged in.
    pub fn starts(&self) -> &[f64] {
        &self.start
    }

    /// Deepest full-height front along the planned curve: the s up to which the crack fronts of
    /// every required row have run, within [0, D] (m) (an uncut wall behind a plunge does not
    /// hold it back: see [`Material::uncut_area`]).
    pub fn reached_s(&self) -> f64 {
        self.required_rows()
            .map(|(_, f)| f)
            .fold(f64::INFINITY, f64::min)
            .min(self.curve.length())
            .max(0.0)
    }

    /// Whether every row above the self-tearing ligament is cut through to the far face (the
    /// same rule tears the ligament below, see [`Material::step`]).
    pub fn separated(&self) -> bool {
        self.required_rows()
            .all(|(a, f)| a <= self.s_lo && f >= self.s_hi)
    }

    /// The area of the face-to-face cut surface not cut yet (m^2).
    pub fn uncut_area(&self) -> f64 {
        self.start
            .iter()
            .zip(&self.front)
            .map(|(a, f)| ((a - self.s_lo).max(0.0) + (self.s_hi - f).max(0.0)) * self.dz)
            .sum()
    }

    /// The area cut beside each row's farthest cut (m^2): where a passage ran beside the earlier
    /// cut and made a second surface, off the one that goes farthest (0 when every passage ran
    /// in the earlier cut).
    pub fn side_cut_area(&self) -> f64 {
        let cells: usize = self
            .cracks
            .iter()
            .zip(&self.row_dev)
            .map(|(cracks, dev)| {
                let all: usize = cracks
                    .iter()
                    .map(|c| c.lateral.iter().filter(|v| v.is_finite()).count())
                    .sum();
                all.saturating_sub(dev.1)
            })
            .sum();
        cells as f64 * self.ds * self.dz
    }

    /// How deep the cut runs at arc length `s` (m): from the top face down to the lowest of the
    /// rows cut there (by any of their surfaces) without an uncut row between (the whole height
    /// once separated).
    pub fn depth_at(&self, s: f64) -> f64 {
        if self.torn {
            return self.size.z;
        }
        // A row is cut at s where any of its surfaces spans s (as for the friction's rows below
        // the edge), a surface cut to the far face up to that face included.
        let s_hi = self.s_hi;
        let spans = |c: &Crack| c.start <= s && (s < c.front || (c.front >= s_hi && s <= s_hi));
        let through = self
            .cracks
            .iter()
            .rev()
            .take_while(|row| row.iter().any(spans))
            .count();
        let lowest = self.front.len() - through;
        if through == 0 {
            0.0
        } else {
            (self.size.z - lowest as f64 * self.dz).max(0.0)
        }
    }

    /// The cut's opening on the top face at arc length `s` under the pull `pull_n` (N), by
    /// [`crate::cut_opening::opening_m`] at the distance to the nearest uncut material: behind the
    /// top row's front (unless that front is at the far face), or down to the cut's depth there,
    /// whichever is less (m; 0 where the top row is not cut).
    pub fn top_opening(&self, s: f64, pull_n: f64) -> f64 {
        // A front at the far face has no uncut material ahead of it (as for the friction).
        let behind =
            self.front
                .last()
                .map_or(0.0, |&f| if f < self.s_hi { f - s } else { f64::INFINITY });
        let r = behind.min(self.depth_at(s));
        crate::cut_opening::opening_m(pull_n, self.params.stiffness, self.size.z, r)
    }

    /// Fraction of the cut surface already cut (0..1).
    pub fn separated_fraction(&self) -> f64 {
        let span = self.s_hi - self.s_lo;
        let n = self.front.len().max(1) as f64;
        self.start
            .iter()
            .zip(&self.front)
            .map(|(a, f)| (f - a).clamp(0.0, span))
            .sum::<f64>()
            / (span * n)
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    /// Pose of T in M for a blade on the straight curve y = y0 at arc length s, tip depth z_tip,
    /// frame of eqs. 11-15 at theta = 0: x_T = +x, z_T = -z, y_T = z_T x x_T = -y.
    pub(crate) fn blade_pose(x: f64, y: f64, z_tip: f64) -> Isometry3<f64> {
        let R = nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::new(
            1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0,
        ));
        Isometry3::from_parts(
            Translation3::new(x, y, z_tip),
            UnitQuaternion::from_rotation_matrix(&R),
        )
    }

    pub(crate) fn test_material(plan: &Plan) -> Material {
        match Material::new(plan, 0.12, 0.005, 0.5e-3, 1e-3, 1e-3) {
            Ok(m) => m,
            Err(e) => panic!("material: {e}"),
        }
    }

    /// Drives the blade along x at depth `depth` with feed v and slice speed vz (v_z in T), from
    /// x0 to x1, returns the contact states.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn drive(
        m: &mut Material,
        y: f64,
        depth: f64,
        x0: f64,
        x1: f64,
        v: f64,
        vz: f64,
        pull: f64,
    ) -> Vec<(f64, ContactState)> {
        let dt = 1e-3;
        let n = ((x1 - x0) / (v * dt)).round() as usize;
        let h = m.size.z;
        (0..=n)
            .map(|i| {
                let x = x0 + v * dt * i as f64;
                let c = m.step(
                    &blade_pose(x, y, h - depth),
                    &Vector3::new(v, 0.0, vz),
                    pull,
                );
                (x, c)
            })
            .collect()
    }

    #[test]
    fn one_horner_pass_gives_the_cubic_and_its_derivatives_in_closed_form() {
        // y = 0.096523 + 0.40077 x - 5.49 x^2 + 18.3 x^3 (the paper plan's curve).
        let c = PlannedCurve::new(&CurveSpec {
            coefficients: vec![0.096523, 0.40077, -5.49, 18.3],
            x_start_m: 0.0,
            x_end_m: 0.2,
        })
        .unwrap();
        for x in [0.0, 0.037, 0.1, 0.163, 0.2, -0.05, 0.31] {
            let (y, d, d2) = c.y_dy_d2y(x);
            let y_ = 0.096523 + 0.40077 * x - 5.49 * x * x + 18.3 * x * x * x;
            let d_ = 0.40077 - 2.0 * 5.49 * x + 3.0 * 18.3 * x * x;
            let d2_ = -2.0 * 5.49 + 6.0 * 18.3 * x;
            assert!((y - y_).abs() < 1e-15 && (d - d_).abs() < 1e-14 && (d2 - d2_).abs() < 1e-13);
        }
    }

    #[test]
    fn curve_arc_length_matches_closed_form_of_a_line_and_parabola() {
        let line = PlannedCurve::new(&CurveSpec {
            coefficients: vec![0.1, 0.5],
            x_start_m: 0.0,
            x_end_m: 0.2,
        })
        .unwrap();
        assert!((line.length() - 0.2 * 1.25f64.sqrt()).abs() < 1e-12);
        // Parabola y = x^2: s(x) = x/2 sqrt(1+4x^2) + asinh(2x)/4.
        let par = PlannedCurve::new(&CurveSpec {
            coefficients: vec![0.0, 0.0, 1.0],
            x_start_m: 0.0,
            x_end_m: 0.5,
        })
        .unwrap();
        let s = |x: f64| x / 2.0 * (1.0 + 4.0 * x * x).sqrt() + (2.0 * x).asinh() / 4.0;
        assert!((par.arc_length(0.3) - s(0.3)).abs() < 1e-10);
        assert!((par.x_at(s(0.37)) - 0.37).abs() < 1e-9);
        // Projection of a point 2 mm along the left normal at x = 0.25.
        let n = par.left_normal(0.25);
        let q = Vector2::new(0.25, 0.0625) + 0.002 * n;
        let (x, sp, lat) = par.project(&q, 0.2);
        assert!((x - 0.25).abs() < 1e-9 && (lat - 0.002).abs() < 1e-9);
        assert!((sp - s(0.25)).abs() < 1e-9);
    }

    #[test]
    fn steady_cutting_matches_press_slice_closed_form() {
        let plan = crate::sim::tests::test_plan();
        let R = plan.object.material.toughness_n_per_m;
        for xi in [0.0, 0.5, 1.0, 2.0] {
            let mut m = test_material(&plan);
            m.params.friction_shear = 0.0;
            let v = 0.01;
            let depth = 0.010;
            let states = drive(&mut m, 0.1, depth, -0.005, 0.08, v, -xi * v, 0.0);
            let (_, last) = states.last().unwrap();
            let expected = R * depth / (1.0 + xi * xi);
            assert!(
                (last.f_press_n - expected).abs() < 0.03 * expected,
                "xi {xi}: F = {} vs {expected}",
                last.f_press_n
            );
            assert!((last.wrench_T.x + expected).abs() < 0.03 * expected);
            // Energy balance (eq. 4): f_x dx + f_z dz = R w dx, f_z opposing the slice.
            assert!((last.wrench_T.z - xi * last.f_press_n).abs() < 1e-9);
            let work = last.f_press_n * v + last.wrench_T.z * (xi * v);
            assert!((work - R * last.w_m * v).abs() < 0.03 * R * last.w_m * v);
            assert!((last.xi - xi).abs() < 1e-12);
        }
    }

    #[test]
    fn pre_rupture_force_is_linear_in_indentation_then_drops() {
        let plan = crate::sim::tests::test_plan();
        let mut m = test_material(&plan);
        m.params.friction_shear = 0.0;
        let k = m.params.stiffness;
        let depth = 0.010;
        let states = drive(&mut m, 0.1, depth, 0.0, 0.03, 0.01, 0.0, 0.0);
        // Before the first drop F = k w delta with delta = x (front at s = 0).
        let mut dropped_at = None;
        for win in states.windows(2) {
            let ((_, a), (x, b)) = (win[0], win[1]);
            if b.f_press_n < a.f_press_n - 1e-9 {
                dropped_at = Some((x, a.f_press_n));
                break;
            }
            let rows = (depth / 1e-3).round();
            assert!((b.f_press_n - k * rows * 1e-3 * x).abs() < 1e-6 * (1.0 + b.f_press_n));
        }
        let (x_drop, f_peak) = dropped_at.expect("force never dropped");
        let R = plan.object.material.toughness_n_per_m;
        // Rupture at k delta = R: delta = R/k.
        assert!(
            (x_drop - R / k).abs() < 2e-5,
            "drop at {x_drop}, R/k = {}",
            R / k
        );
        assert!((f_peak - R * depth).abs() < 0.01 * R * depth);
    }

    /// The contact weight of the module docs, max(0, 1 - delta(r)/t) with delta(r) =
    /// delta_inf sqrt(min(r, h)/h), integrated over the face by the midpoint rule.
    fn face_by_quadrature(r_behind: f64, r_below: f64, length: f64, d_inf: f64, t: f64) -> f64 {
        let h = 0.1;
        let n = 200_000;
        let dsig = length / n as f64;
        (0..n)
            .map(|i| {
                let r = (r_behind + (i as f64 + 0.5) * dsig).min(r_below);
                let delta = d_inf * (r.min(h) / h).sqrt();
                (1.0 - delta / t).max(0.0) * dsig
            })
            .sum()
    }

    #[test]
    fn edge_nodes_match_the_exact_projection() {
        // The paper plan's cubic, a blade tilted 20 deg: every row's interpolated edge point
        // against its own exact projection.
        let mut plan = crate::sim::tests::test_plan();
        plan.curve = CurveSpec {
            coefficients: vec![0.096523, 0.40077, -5.49, 18.3],
            x_start_m: 0.0,
            x_end_m: 0.2,
        };
        let mut m = test_material(&plan);
        // Tip heights that put the crossed rows' last one on a node or between two, and a
        // blade that crosses five rows (one interval) or one (a single node).
        for (x, theta, z_tip) in [
            (0.03, 20f64, 0.004),
            (0.1, -20.0, 0.0125),
            (0.17, 5.0, 0.004),
            (0.05, 20.0, 0.0955),
            (0.12, 5.0, 0.0992),
        ] {
            let X_MT = blade_pose(x, m.curve.y(x) + 0.001, z_tip)
                * Isometry3::rotation(Vector3::y() * theta.to_radians());
            m.step(&X_MT, &Vector3::new(0.01, 0.0, 0.0), 0.0);
            let e_M: Vector3<f64> = -X_MT.rotation.to_rotation_matrix().matrix().column(2);
            // kappa (8 dz tan theta)^2 / 8 with kappa <= |y''| <= 11 1/m on [0, 0.2].
            let run = EDGE_NODE_ROWS as f64 * m.dz * theta.to_radians().tan();
            let bound = 11.0 * run * run / 8.0;
            let mut checked = 0;
            for j in 0..m.front.len() {
                let z = (j as f64 + 0.5) * m.dz;
                let u = (z - z_tip) / e_M.z;
                let q = X_MT.translation.vector + e_M * u;
                let g = FOOTPRINT_MARGIN_M;
                let inside = z < m.size.z
                    && (0.0..=0.12).contains(&u)
                    && (-g..=m.size.x + g).contains(&q.x)
                    && (-g..=m.size.y + g).contains(&q.y);
                let s = m.last_edge[j];
                assert_eq!(s.is_finite(), inside, "x {x} row {j}: {s}");
                if !inside {
                    continue;
                }
                let (_, s_exact, _) = m.curve.project(&Vector2::new(q.x, q.y), x);
                assert!(
                    (s - s_exact).abs() < bound,
                    "x {x} row {j}: {s} vs {s_exact}, bound {bound}"
                );
                checked += 1;
            }
            assert!(checked >= 1, "{checked} rows");
        }
    }

    #[test]
    fn the_face_contact_closed_form_matches_quadrature() {
        let (t, h): (f64, f64) = (0.5e-3, 0.1);
        for d_inf in [0.0, 2e-4, 1e-3, 4e-3, 5e-2] {
            let a = d_inf / (t * h.sqrt());
            for r_behind in [0.0, 0.002, 0.05, 0.095] {
                for r_below in [0.0, 5e-4, 0.003, 0.098, 0.2, f64::INFINITY] {
                    for length in [0.004, 0.010] {
                        let closed = face_contact(r_behind, r_below, length, a, h);
                        let quad = face_by_quadrature(r_behind, r_below, length, d_inf, t);
                        assert!(
                            (closed - quad).abs() < 1e-8,
                            "d_inf {d_inf} behind {r_behind} below {r_below} L {length}: \
                             {closed} vs {quad}"
                        );
                    }
                }
            }
        }
        // A row cut through with nothing uncut below: open at any pull, closed without one.
        assert_eq!(
            face_contact(f64::INFINITY, f64::INFINITY, 0.01, 30.0, h),
            0.0
        );
        assert_eq!(
            face_contact(f64::INFINITY, f64::INFINITY, 0.01, 0.0, h),
            0.01
        );
        // An opening below t everywhere leaves the weight at h (delta_inf = t / 2).
        let half = face_contact(f64::INFINITY, f64::INFINITY, 0.01, 0.5 / h.sqrt(), h);
        assert!((half - 0.005).abs() < 1e-15, "{half}");
    }

    /// (k, h, t, L, tau_f) of a plan's material and block: the constants of the contact law.
    fn contact_constants(plan: &Plan) -> (f64, f64, f64, f64, f64) {
        let mat = &plan.object.material;
        (
            mat.stiffness_n_per_m2,
            plan.object.size.z,
            mat.blade_thickness_m,
            mat.contact_length_m,
            mat.friction_shear_pa,
        )
    }

    #[test]
    fn friction_in_the_cut_follows_the_opening_the_pull_gives() {
        let plan = crate::sim::tests::test_plan();
        let (k, h, t, L, tau) = contact_constants(&plan);
        let run = |pull: f64| {
            let mut m = test_material(&plan);
            // First cut a 20 mm slot to x = 0.1 without pulling, then drive back through it.
            drive(&mut m, 0.1, 0.020, 0.0, 0.1, 0.01, 0.0, 0.0);
            let states = drive(&mut m, 0.1, 0.020, 0.0, 0.05, 0.01, 0.0, pull);
            states[states.len() / 2].1
        };
        let mut last = f64::INFINITY;
        for pull in [0.0, 1.0, 4.0, 8.0, 16.0, 64.0] {
            let c = run(pull);
            assert!(
                c.w_m == 0.0 && (c.contact_m - 0.020).abs() < 1.5e-3,
                "{c:?}"
            );
            // The tip at 80 mm: rows 80..99 in the cut, the uncut row 79 below them (centre
            // 79.5 mm), so row 79 + i is i mm above it; the front is 75 mm ahead, beyond L.
            let d_inf = pull / (k * h);
            let expected: f64 = (1..=20)
                .map(|i| {
                    let r = i as f64 * 1e-3;
                    2.0 * tau * L * (1.0 - d_inf * (r / h).sqrt() / t).max(0.0) * 1e-3
                })
                .sum();
            assert!(
                (c.f_friction_n - expected).abs() < 1e-9,
                "pull {pull} N: {} vs {expected}",
                c.f_friction_n
            );
            assert!(
                (c.wrench_T.x + c.f_friction_n).abs() < 1e-9,
                "in the cut only friction"
            );
            assert!(c.f_friction_n < last || c.f_friction_n == 0.0);
            last = c.f_friction_n;
            if pull == 0.0 {
                // Eq. 6 as the paper writes it: 2 L tau_f w.
                assert!((c.f_friction_n - 2.0 * L * tau * 0.020).abs() < 1e-9);
            }
        }
        assert_eq!(last, 0.0, "64 N opens the whole slot beyond the blade");
    }

    #[test]
    fn the_faces_at_the_front_stay_pressed_where_the_cut_is_barely_open() {
        let plan = crate::sim::tests::test_plan();
        let (k, h, t, L, tau) = contact_constants(&plan);
        for pull in [0.0, 4.0, 16.0, 64.0] {
            let mut m = test_material(&plan);
            // Cutting fresh material 20 mm deep: 20 engaged rows, each 1 mm above the uncut
            // row below it, with the same indentation ahead of its front.
            let states = drive(&mut m, 0.1, 0.020, 0.0, 0.1, 0.01, 0.0, pull);
            let (_, c) = states[states.len() / 2];
            assert!((c.w_m - 0.020).abs() < 1e-9, "{c:?}");
            let ahead = c.delta_max_m;
            assert!(ahead > 0.0 && ahead < 1e-3);
            let behind = face_by_quadrature(0.0, 1e-3, L - ahead, pull / (k * h), t);
            let expected = 2.0 * tau * 0.020 * (ahead + behind);
            assert!(
                (c.f_friction_n - expected).abs() < 1e-7 * (1.0 + expected),
                "pull {pull} N: {} vs {expected}",
                c.f_friction_n
            );
            // However hard the pull, the face ahead of the front rubs.
            assert!(c.f_friction_n >= 2.0 * tau * 0.020 * ahead - 1e-12);
        }
    }

    #[test]
    fn a_block_whose_height_is_not_a_whole_number_of_rows_separates() {
        for h in [0.1, 0.1003, 0.1007, 0.0995] {
            let mut plan = crate::sim::tests::test_plan();
            plan.object.size.z = h;
            let mut m = test_material(&plan);
            let rows = m.front.len();
            // Every row's centre lies inside the block, and the rows cover it.
            assert!(
                (rows as f64 - 0.5) * m.dz < h,
                "{h}: {rows} rows of {}",
                m.dz
            );
            assert!(
                rows as f64 * m.dz >= h - 1e-12,
                "{h}: {rows} rows of {}",
                m.dz
            );
            // One passage through the whole height from face to face separates it.
            drive(&mut m, 0.1, h, -0.01, 0.21, 0.01, 0.0, 0.0);
            assert!(m.separated(), "{h}: uncut {} m^2", m.uncut_area());
        }
        // A whole number of rows keeps the requested grid.
        let m = test_material(&crate::sim::tests::test_plan());
        assert_eq!(m.dz, 1e-3);
    }

    #[test]
    fn a_tip_outside_the_block_reads_the_rows_below_where_the_edge_is_in_it() {
        let plan = crate::sim::tests::test_plan();
        let (k, h, t, L, tau) = contact_constants(&plan);
        let pull = 2.0;
        let mut m = test_material(&plan);
        // A slot 20 mm deep from face to face (x = 0 to 0.2), cut without pulling.
        drive(&mut m, 0.1, 0.020, -0.01, 0.21, 0.01, 0.0, 0.0);
        assert!(
            m.front.iter().skip(80).all(|f| *f >= m.s_hi),
            "{:?}",
            &m.front[78..]
        );
        // The edge tilted 30 deg with its top leading, its tip 10 mm deep and 2.1 mm before the
        // near face: rows 94 to 99 are in the block, in the slot; rows 80 to 89 below the tip
        // are cut through, and row 79 (centre 79.5 mm) is the uncut material under them all.
        let phi = 30f64.to_radians();
        let (x_tip, z_tip) = (-0.0021, h - 0.010);
        let x_T = Vector3::new(phi.cos(), 0.0, -phi.sin());
        let y_T = Vector3::new(0.0, -1.0, 0.0);
        let z_T = Vector3::new(-phi.sin(), 0.0, -phi.cos());
        let R = nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&[
            x_T, y_T, z_T,
        ]));
        let X_MT = Isometry3::from_parts(
            Translation3::new(x_tip, 0.1, z_tip),
            UnitQuaternion::from_rotation_matrix(&R),
        );
        let c = m.step(&X_MT, &Vector3::new(0.01, 0.0, 0.0), pull);
        let d_inf = pull / (k * h);
        let rows: Vec<usize> = (90..100)
            .filter(|&j| x_tip + ((j as f64 + 0.5) * 1e-3 - z_tip) * phi.tan() > 0.0)
            .collect();
        assert_eq!(rows, vec![94, 95, 96, 97, 98, 99]);
        let expected: f64 = rows
            .iter()
            .map(|&j| {
                let r = (j - 79) as f64 * 1e-3;
                2.0 * tau * L * (1.0 - d_inf * (r / h).sqrt() / t).max(0.0) * 1e-3
            })
            .sum();
        // Read at the tip (before the face), the cut rows 80 to 89 counted as uncut and the
        // faces held 10 mm nearer: the reading this replaced.
        let at_the_tip: f64 = rows
            .iter()
            .map(|&j| {
                let r = (j - 89) as f64 * 1e-3;
                2.0 * tau * L * (1.0 - d_inf * (r / h).sqrt() / t).max(0.0) * 1e-3
            })
            .sum();
        assert!(
            expected > 0.0 && at_the_tip > 1.2 * expected,
            "{expected} {at_the_tip}"
        );
        assert!(
            (c.f_friction_n - expected).abs() < 1e-9,
            "{} vs {expected}",
            c.f_friction_n
        );
    }

    #[test]
    fn a_later_passage_finds_the_crack_front_sharp() {
        let plan = crate::sim::tests::test_plan();
        let mut m = test_material(&plan);
        m.params.friction_shear = 0.0;
        let (k, R) = (m.params.stiffness, plan.object.material.toughness_n_per_m);
        let depth = 0.010;
        // First passage: initiation through the free face at x = 0 needs the indentation R/k.
        let first = drive(&mut m, 0.1, depth, 0.0, 0.05, 0.01, 0.0, 0.0);
        let loaded = first
            .iter()
            .find(|(_, c)| c.f_press_n >= 0.99 * R * depth)
            .map(|(x, _)| *x)
            .expect("first rupture");
        assert!((loaded - R / k).abs() < 1e-3, "initiation at {loaded}");
        let front = m.fronts()[m.fronts().len() - 1];
        // Second passage through the cut: the full propagation force R w is back within the
        // process zone R/(20 k) of the old front, not after another R/k.
        let second = drive(&mut m, 0.1, depth, 0.0, 0.07, 0.01, 0.0, 0.0);
        let (x_full, _) = second
            .iter()
            .find(|(_, c)| c.f_press_n >= 0.99 * R * depth)
            .expect("propagation");
        let zone = R / (PROPAGATION_STIFFNESS_FACTOR * k);
        assert!(
            *x_full - front <= zone + 2e-5,
            "full force {} mm past the old front {}",
            (*x_full - front) * 1e3,
            front * 1e3
        );
        // Pressing without slicing loads the block with the line load R > k * tolerance in both
        // passages: one global-deformation episode each.
        assert_eq!(m.deformation_events(), 2);
    }

    #[test]
    fn deviation_is_zero_on_the_curve_and_the_offset_beside_it() {
        let plan = crate::sim::tests::test_plan();
        for offset in [0.0, 0.002, -0.002] {
            let mut m = test_material(&plan);
            // Curve y = 0.1: the blade at y = 0.1 + offset is `offset` along the left normal +y.
            drive(&mut m, 0.1 + offset, 0.015, 0.0, 0.15, 0.01, -0.005, 0.0);
            let (rms, max) = m.deviation();
            assert!((rms - offset.abs()).abs() < 1e-9, "rms {rms} for {offset}");
            assert!((max - offset.abs()).abs() < 1e-9);
            assert!(m.row_dev.iter().map(|r| r.1).sum::<usize>() > 0);
        }
    }

    /// How many rows of `dz` the edge engages in uncut material.
    fn engaged_rows(c: &ContactState, dz: f64) -> f64 {
        c.w_m / dz
    }

    #[test]
    fn a_passage_beside_the_earlier_cut_meets_uncut_material_and_cuts_a_second_surface() {
        let plan = crate::sim::tests::test_plan();
        let R = plan.object.material.toughness_n_per_m;
        let (depth, v) = (0.010, 0.01);
        let mut m = test_material(&plan);
        m.params.friction_shear = 0.0;
        let t = m.params.blade_thickness;
        // Passage 1 on the curve (y = 0.1), to x = 0.1.
        drive(&mut m, 0.1, depth, 0.0, 0.1, v, 0.0, 0.0);
        let front = m.fronts()[99];
        // Passage 2 within t/2 of the cut: the bevel opens into it, no uncut material is met.
        let inside = drive(&mut m, 0.1 + 0.4 * t, depth, 0.0, 0.09, v, 0.0, 0.0);
        let peak_inside = inside.iter().map(|(_, c)| c.f_press_n).fold(0.0, f64::max);
        assert!(peak_inside < 1e-9, "{peak_inside} N inside the cut");
        assert!(m.side_cut_area() < 1e-12);
        // Passage 3, 1 mm beside it: a new cut from the near face, at the full R w once
        // initiated (R/k = 10 mm in).
        let beside = drive(&mut m, 0.101, depth, 0.0, 0.09, v, 0.0, 0.0);
        for (x, c) in beside.iter().filter(|(x, _)| (0.03..0.085).contains(x)) {
            assert!(
                (c.f_press_n - R * depth).abs() < 0.02 * R * depth,
                "x {x}: {} N, R w = {} N",
                c.f_press_n,
                R * depth
            );
        }
        // The farthest cut is still passage 1's (deviation 0); passage 3's, over the 10 rows
        // from the face to its front, is cut beside it.
        let (rms, _) = m.deviation();
        assert!(rms < 1e-9, "{rms}");
        let own = m.cracks[99][1].front;
        let expected = 10.0 * m.dz * (own / m.ds + 0.5).floor() * m.ds;
        assert!(
            (m.side_cut_area() - expected).abs() < 1e-9,
            "{} vs {expected} m^2",
            m.side_cut_area()
        );
        assert!(own < front);
        // Passage 4 runs in passage 3's cut to the far face: that surface now goes farthest,
        // and the deviation is its 1 mm; passage 1's cut is the one beside it.
        drive(&mut m, 0.101, depth, 0.0, 0.205, v, 0.0, 0.0);
        let (rms, max) = m.deviation();
        assert!(
            (rms - 0.001).abs() < 1e-8 && (max - 0.001).abs() < 1e-8,
            "{rms} {max}"
        );
        let passed = (front / m.ds + 0.5).floor();
        assert!((m.side_cut_area() - 10.0 * m.dz * passed * m.ds).abs() < 1e-9);
        assert_row_deviation_is_the_chains(&m);
    }

    /// Each row's deviation as `step` keeps it, against the chain walked again in full.
    fn assert_row_deviation_is_the_chains(m: &Material) {
        for (j, cracks) in m.cracks.iter().enumerate() {
            let Some((best, _)) = row_surface(cracks) else {
                continue;
            };
            let full = surface_deviation(cracks, best, m.s_lo, m.ds, m.toughness.len());
            let kept = m.row_dev[j];
            assert_eq!(kept.1, full.1, "row {j}");
            assert!(
                (kept.0 - full.0).abs() <= 1e-12 * full.0.max(1e-18),
                "row {j}"
            );
            assert_eq!(kept.2, full.2, "row {j}");
        }
    }

    #[test]
    fn a_plunge_is_joined_by_the_cut_that_reaches_it_from_the_near_face() {
        let plan = crate::sim::tests::test_plan();
        // No self-tearing ligament: only the process zone ahead of the front joins the cuts.
        let mut m = match Material::new(&plan, 0.12, 0.005, 0.5e-3, 1e-3, 0.0) {
            Ok(m) => m,
            Err(e) => panic!("{e}"),
        };
        m.params.friction_shear = 0.0;
        let (depth, v, h): (f64, f64, f64) = (0.010, 0.01, m.size.z);
        // Down into the block from above at x = 0.05, then on through the far face.
        let steps = ((depth + 0.002) / (v * 1e-3)).round() as usize;
        for i in 0..=steps {
            let z_tip = h + 0.002 - v * 1e-3 * i as f64;
            m.step(
                &blade_pose(0.05, 0.1, z_tip),
                &Vector3::new(0.0, 0.0, v),
                0.0,
            );
        }
        drive(&mut m, 0.1, depth, 0.05, 0.205, v, 0.0, 0.0);
        let top = m.front.len() - 1;
        assert!((m.starts()[top] - 0.05).abs() < 1e-3, "{}", m.starts()[top]);
        assert!(m.uncut_area() > 0.0);
        // A passage from the near face reaches the plunge's start: the wall is cut, the row
        // runs face to face in one surface.
        drive(&mut m, 0.1, depth, 0.0, 0.205, v, 0.0, 0.0);
        let (s_lo, s_hi) = m.extent();
        for j in (m.front.len() - 10)..m.front.len() {
            assert_eq!(m.starts()[j], s_lo, "row {j}");
            assert_eq!(m.fronts()[j], s_hi, "row {j}");
        }
        assert!(m.side_cut_area() < 1e-12, "{}", m.side_cut_area());
        assert_row_deviation_is_the_chains(&m);
    }

    #[test]
    fn a_cut_left_sideways_branches_and_the_deviation_follows_the_branch() {
        let plan = crate::sim::tests::test_plan();
        let (depth, v) = (0.010, 0.01);
        let mut m = test_material(&plan);
        m.params.friction_shear = 0.0;
        let R = plan.object.material.toughness_n_per_m;
        drive(&mut m, 0.1, depth, 0.0, 0.1, v, 0.0, 0.0);
        // In the cut up to x = 0.05, then 1 mm to the side, on past the far face (x = 0.2).
        let along = drive(&mut m, 0.1, depth, 0.0, 0.05, v, 0.0, 0.0);
        assert!(along.iter().all(|(_, c)| c.f_press_n < 1e-9));
        let branch = drive(&mut m, 0.101, depth, 0.05, 0.205, v, 0.0, 0.0);
        // A branch off a cut is a sharp front: the full R w within the process zone.
        let zone = R / (PROPAGATION_STIFFNESS_FACTOR * m.params.stiffness);
        for (x, c) in branch
            .iter()
            .filter(|(x, _)| (0.05 + zone + 1e-4..0.19).contains(x))
        {
            assert!(
                (c.f_press_n - R * depth).abs() < 0.02 * R * depth,
                "x {x}: {}",
                c.f_press_n
            );
        }
        let row = &m.cracks[99];
        assert_eq!(row.len(), 2);
        assert_eq!(row[1].parent, Some(0));
        // The farthest cut: passage 1's cells below x = 0.05 (100 at 0 mm) and the branch's from
        // there to the far face (300 at 1 mm).
        let (rms, max) = m.deviation();
        assert!((rms - (0.75f64).sqrt() * 1e-3).abs() < 5e-6, "{rms}");
        assert!((max - 1e-3).abs() < 1e-8);
        let n_side = ((row[0].front / m.ds + 0.5).floor() - 100.0).max(0.0);
        assert!((m.side_cut_area() - 10.0 * m.dz * m.ds * n_side).abs() < 1e-12);
        assert_row_deviation_is_the_chains(&m);
    }

    #[test]
    fn the_pull_opens_the_cut_wide_enough_to_hold_a_blade_beside_it() {
        let plan = crate::sim::tests::test_plan();
        let (depth, v, offset) = (0.010, 0.01, 0.5e-3);
        // 12 N open the cut by delta_inf = F/(k h) = 4 mm far from uncut material; the cut's
        // bottom is the uncut row 89 (centre 89.5 mm), so a row r above it is open by
        // 4 mm sqrt(r/h): half of that reaches 0.5 mm from r = 6.25 mm, rows 96-99.
        let pull = 12.0;
        let steady = |pull: f64| {
            let mut m = test_material(&plan);
            m.params.friction_shear = 0.0;
            assert!((pull / (m.params.stiffness * m.size.z) - 0.004).abs() < 1e-12 || pull == 0.0);
            drive(&mut m, 0.1, depth, 0.0, 0.1, v, 0.0, pull);
            let second = drive(&mut m, 0.1 + offset, depth, 0.0, 0.08, v, 0.0, pull);
            let dz = m.dz;
            second
                .iter()
                .filter(|(x, _)| (0.03..0.075).contains(x))
                .map(|(_, c)| engaged_rows(c, dz))
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), w| {
                    (lo.min(w), hi.max(w))
                })
        };
        let (lo, hi) = steady(pull);
        assert!(
            (lo - 6.0).abs() < 1e-9 && (hi - 6.0).abs() < 1e-9,
            "{lo}..{hi} rows"
        );
        // Without the pull the cut stays closed: the blade meets uncut material over all 10.
        let (lo, hi) = steady(0.0);
        assert!(
            (lo - 10.0).abs() < 1e-9 && (hi - 10.0).abs() < 1e-9,
            "{lo}..{hi} rows"
        );
    }

    #[test]
    fn a_toughness_region_raises_the_force_there() {
        let mut plan = crate::sim::tests::test_plan();
        plan.object.material.regions = vec![crate::plan::model::ToughnessRegion {
            x_from_m: 0.05,
            x_to_m: 0.08,
            toughness_n_per_m: 600.0,
        }];
        let mut m = test_material(&plan);
        m.params.friction_shear = 0.0;
        let depth = 0.010;
        let states = drive(&mut m, 0.1, depth, 0.0, 0.15, 0.01, 0.0, 0.0);
        let f_at = |x: f64| {
            states
                .iter()
                .find(|(xx, _)| (*xx - x).abs() < 5e-6)
                .map(|(_, c)| c.f_press_n)
                .unwrap()
        };
        let R = plan.object.material.toughness_n_per_m;
        // k = 30 kN/m^2: once initiated at the face, the sharp front lags the edge by
        // R/(20 k) = 0.5 mm outside and 1 mm inside the region, so the front is inside
        // [0.05, 0.08) for edges in about [0.0505, 0.081).
        assert!((m.params.stiffness - 30_000.0).abs() < 1e-9);
        assert!((f_at(0.04) - R * depth).abs() < 0.02 * R * depth);
        assert!((f_at(0.065) - 600.0 * depth).abs() < 0.02 * 600.0 * depth);
        assert!((f_at(0.13) - R * depth).abs() < 0.02 * R * depth);
    }

    /// Closed loop of eq. 16 on the true force: zdot_T = min(0, k_z f_x), tip rising out of the
    /// material as it slices; returns the material after `ticks`.
    fn closed_loop(plan: &Plan, k_z: f64, ticks: usize) -> Material {
        let mut m = test_material(plan);
        let (v, dt, h) = (0.01, 1e-3, m.size.z);
        let (mut x, mut z_tip) = (0.0, h - 0.010);
        let mut f_x = 0.0;
        for _ in 0..ticks {
            let vz_T: f64 = (k_z * f_x).min(0.0);
            x += v * dt;
            z_tip -= vz_T * dt; // z_T = -z_M
            let c = m.step(&blade_pose(x, 0.1, z_tip), &Vector3::new(v, 0.0, vz_T), 0.0);
            f_x = c.wrench_T.x;
        }
        m
    }

    #[test]
    fn slicing_in_response_to_the_force_halves_the_peak_and_avoids_global_deformation() {
        let plan = crate::sim::tests::test_plan();
        let pressing = closed_loop(&plan, 0.0, 3000);
        let slicing = closed_loop(&plan, 0.02, 3000);
        let R = plan.object.material.toughness_n_per_m;
        // Pressing: the rupture needs F = R w (10 mm engaged) and the indentation R/k = 10 mm
        // exceeds the 6 mm tolerance.
        assert!(pressing.peak_resistive_force() >= R * 0.010);
        assert_eq!(pressing.deformation_events(), 1);
        assert_eq!(slicing.deformation_events(), 0);
        assert!(
            slicing.peak_resistive_force() <= 0.5 * pressing.peak_resistive_force(),
            "{} vs {}",
            slicing.peak_resistive_force(),
            pressing.peak_resistive_force()
        );
    }

    #[test]
    fn the_last_ligament_tears_when_the_edge_reaches_the_end_and_the_block_separates() {
        let plan = crate::sim::tests::test_plan();
        let mut m = test_material(&plan);
        let h = m.size.z;
        let D = m.curve().length();
        // Full-height blade (tip at the bottom), pressing along the whole curve, stopping at D.
        drive(&mut m, 0.1, h, 0.0, D - 0.001, 0.01, -0.01, 0.0);
        let d_c = plan.object.material.toughness_n_per_m
            / (2.0 * m.params.stiffness * PROPAGATION_STIFFNESS_FACTOR);
        assert!(!m.separated());
        assert!((m.reached_s() - (D - 0.001 - d_c)).abs() < 1e-4);
        drive(&mut m, 0.1, h, D - 0.001, D + 0.0005, 0.01, -0.01, 0.0);
        assert!(m.separated(), "reached {}", m.reached_s());
        assert!((m.separated_fraction() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn the_end_tangents_reach_the_faces_at_their_closed_form_distances() {
        // y = 0.105 + 0.25 (x - 0.02) on [0.02, 0.18] in a 0.2 x 0.2 footprint: both ends leave
        // through the x faces, 20 mm along x away, i.e. 0.02 sqrt(1 + 0.25^2) along the tangent.
        let c = PlannedCurve::new(&CurveSpec {
            coefficients: vec![0.1, 0.25],
            x_start_m: 0.02,
            x_end_m: 0.18,
        })
        .unwrap();
        let (lo, hi) = c.extensions_to_faces(0.2, 0.2);
        let want = 0.02 * (1.0f64 + 0.0625).sqrt();
        assert!(
            (lo - want).abs() < 1e-12 && (hi - want).abs() < 1e-12,
            "{lo} {hi}"
        );
        // Beyond the start, a point projects on the start tangent: s < 0, the offset along n.
        let n = c.left_normal(0.02);
        let t = c.tangent(0.02);
        let q = Vector2::new(0.02, 0.105) - 0.01 * t + 0.003 * n;
        let (_, s, lateral) = c.project(&q, 0.02);
        assert!(
            (s + 0.01).abs() < 1e-9 && (lateral - 0.003).abs() < 1e-9,
            "{s} {lateral}"
        );
        // An end outside the footprint is not extended.
        assert_eq!(c.extensions_to_faces(0.15, 0.2).1, 0.0);
    }

    /// The test plan with the curve y = 0.1 on [0.02, 0.18]: 20 mm from each face.
    fn short_curve_plan() -> Plan {
        let mut plan = crate::sim::tests::test_plan();
        plan.curve.x_start_m = 0.02;
        plan.curve.x_end_m = 0.18;
        plan
    }

    #[test]
    fn the_material_runs_face_to_face_and_only_a_cut_from_face_to_face_separates_it() {
        let plan = short_curve_plan();
        let h = plan.object.size.z;
        let mut m = test_material(&plan);
        let (lo, hi) = m.extent();
        assert!(
            (lo + 0.02).abs() < 1e-9 && (hi - 0.18).abs() < 1e-9,
            "{lo} {hi}"
        );
        assert!(
            (m.uncut_area() - 0.2 * h).abs() < 1e-9,
            "{}",
            m.uncut_area()
        );
        // A full-height blade from outside the near face to past the far face: through.
        drive(&mut m, 0.1, h, -0.003, 0.203, 0.01, -0.01, 0.0);
        assert!(m.separated());
        assert_eq!(m.uncut_area(), 0.0);
        assert!(m.deviation().0 < 1e-12);
    }

    #[test]
    fn a_blade_plunged_inside_the_block_leaves_the_wall_to_the_face_uncut() {
        // The curve y = 0.1 from x = b to 0.18; the blade descends from above the top at b, then
        // cuts along the curve and out through the far face. Also at b = 5 mm, less than the
        // initiation indentation R/k = 10 mm from the face: the blade never pressed the wall.
        for b in [0.005, 0.02] {
            let mut plan = short_curve_plan();
            plan.curve.x_start_m = b;
            let h = plan.object.size.z;
            let mut m = test_material(&plan);
            for i in 0..=1100 {
                let z_tip = h + 0.01 - 1e-4 * i as f64;
                m.step(
                    &blade_pose(b, 0.1, z_tip.max(0.0)),
                    &Vector3::new(0.0, 0.0, 0.1),
                    0.0,
                );
            }
            drive(&mut m, 0.1, h, b, 0.203, 0.01, -0.01, 0.0);
            assert!(!m.separated(), "b = {b}");
            // Every row keeps its wall of b (a band b long and h high), the rest is cut.
            let wall = b * h;
            assert!(
                (m.uncut_area() - wall).abs() < 0.5e-3 * h,
                "b = {b}: {}",
                m.uncut_area()
            );
            assert!(
                m.starts().iter().all(|a| a.abs() < 1e-3),
                "{:?}",
                m.starts()
            );
            let s_hi = m.extent().1;
            assert!(m.fronts().iter().all(|f| *f == s_hi), "{:?}", m.fronts());
        }
    }

    #[test]
    fn a_ligament_thinner_than_the_self_tearing_one_tears_and_none_thicker_counts_as_cut() {
        let plan = crate::sim::tests::test_plan();
        let h = plan.object.size.z;
        let lig = 2e-3;
        let mut m = Material::new(&plan, 0.12, 0.005, 0.5e-3, 1e-3, lig).unwrap();
        let (_, s_hi) = m.extent();
        // Stop 3 mm short of the far face: the front lags the edge by the process zone
        // R / (20 k) = 0.5 mm, so 3.5 mm of ligament stay: not separated, 3.5 mm x h uncut.
        drive(&mut m, 0.1, h, -0.003, s_hi - 0.003, 0.01, 0.0, 0.0);
        assert!(!m.separated());
        let left = m.uncut_area() / h;
        assert!((left - 0.0035).abs() < 2e-4, "{left}");
        // 1.8 mm further the ligament is 1.7 mm < 2 mm: it tears, the block is through.
        drive(&mut m, 0.1, h, s_hi - 0.003, s_hi - 0.0012, 0.01, 0.0, 0.0);
        assert!(m.separated());
        assert_eq!(m.uncut_area(), 0.0);
        // Counted as separated, it is torn: the next passage meets no material to cut.
        let again = drive(&mut m, 0.1, h, 0.0, s_hi + 0.001, 0.01, 0.0, 0.0);
        assert!(again
            .iter()
            .all(|(_, c)| c.w_m == 0.0 && c.f_press_n == 0.0));
        // The ligament left ahead of the front when the blade stops 0.3 mm short of the face
        // is the process zone plus 0.3 mm, 0.8 mm: thinner than 2 mm, so it tears (at the
        // default 2 mm also the sub-0.5 mm ligament a sharp front leaves tears).
        let mut m = Material::new(&plan, 0.12, 0.005, 0.5e-3, 1e-3, lig).unwrap();
        drive(&mut m, 0.1, h, -0.003, s_hi - 0.0003, 0.01, -0.01, 0.0);
        assert!(m.separated());
    }

    #[test]
    fn pressing_beyond_the_tolerance_counts_one_deformation_event() {
        let plan = crate::sim::tests::test_plan();
        let mut m = test_material(&plan);
        let tol = m.params.deformation_tolerance;
        let R = plan.object.material.toughness_n_per_m;
        assert!(
            R / m.params.stiffness > tol,
            "test plan must deform when pressing"
        );
        drive(&mut m, 0.1, 0.01, 0.0, 0.1, 0.01, 0.0, 0.0);
        assert_eq!(m.deformation_events(), 1);
        // Slicing at xi = 2 keeps the indentation at R/(5k) below the tolerance: no event.
        let mut m2 = test_material(&plan);
        drive(&mut m2, 0.1, 0.01, 0.0, 0.1, 0.01, -0.02, 0.0);
        assert!(R / (5.0 * m2.params.stiffness) < tol);
        assert_eq!(m2.deformation_events(), 0);
    }
}
