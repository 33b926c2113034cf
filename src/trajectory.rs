//! Trajectory generator of the cutting robot (paper Section IV-B-1, eqs. 9-15).
//!
//! The cutting curve C is the polynomial y = a0 + a1 x + ... + an x^n in the object frame O for x
//! between the extremities b (start) and a (end). The feed is constant along the curve: the
//! desired point is found from the distance travelled T(t) = r(t) D (eq. 9), with D the arc length
//! of C (eq. 10), by inverting the arc length f(x) - f(b) = T(t).
//!
//! The arc length has no closed form beyond degree 2: it is computed by adaptive Gauss-Legendre
//! quadrature on a table of panels (absolute error well under 1e-9 m), and inverted by a
//! safeguarded Newton iteration (bisection whenever a Newton step leaves the bracket).
#![allow(non_snake_case)]

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::plan::model::{self, CurveSpec};

/// Why a curve or an interpolation could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrajectoryError {
    #[error("the curve has no coefficients")]
    NoCoefficients,
    #[error("curve coefficient {index} is not finite ({value})")]
    NonFiniteCoefficient { index: usize, value: f64 },
    #[error("curve extremities must be finite with start < end (got b = {start}, a = {end})")]
    BadExtremities { start: f64, end: f64 },
    #[error("the arc length of the curve is not finite (coefficients too large?)")]
    NonFiniteLength,
    #[error("feed speed must be finite and > 0 (got {0} m/s)")]
    BadFeed(f64),
    #[error("interpolation ramp must be finite and >= 0 (got {0} s)")]
    BadRamp(f64),
}

/// A polynomial with ascending coefficients: `c[k]` multiplies x^k.
#[derive(Debug, Clone, PartialEq)]
pub struct Polynomial {
    coefficients: Vec<f64>,
}

impl Polynomial {
    /// Build from ascending coefficients (empty means the zero polynomial).
    pub fn new(coefficients: Vec<f64>) -> Self {
        Self { coefficients }
    }

    /// Ascending coefficients.
    pub fn coefficients(&self) -> &[f64] {
        &self.coefficients
    }

    /// Value at x (Horner).
    pub fn eval(&self, x: f64) -> f64 {
        self.coefficients
            .iter()
            .rev()
            .fold(0.0, |acc, c| acc * x + c)
    }

    /// First derivative at x (Horner on the derived coefficients).
    pub fn derivative(&self, x: f64) -> f64 {
        self.coefficients
            .iter()
            .enumerate()
            .skip(1)
            .rev()
            .fold(0.0, |acc, (k, c)| acc * x + (k as f64) * c)
    }

    /// Second derivative at x.
    pub fn second_derivative(&self, x: f64) -> f64 {
        self.coefficients
            .iter()
            .enumerate()
            .skip(2)
            .rev()
            .fold(0.0, |acc, (k, c)| {
                acc * x + (k as f64) * ((k - 1) as f64) * c
            })
    }
}

/// 10-point Gauss-Legendre nodes (positive half) and weights on [-1, 1].
const GL_NODES: [f64; 5] = [
    0.148_874_338_981_631_2,
    0.433_395_394_129_247_2,
    0.679_409_568_299_024_4,
    0.865_063_366_688_984_5,
    0.973_906_528_517_171_7,
];
const GL_WEIGHTS: [f64; 5] = [
    0.295_524_224_714_752_9,
    0.269_266_719_309_996_4,
    0.219_086_362_515_982,
    0.149_451_349_150_580_6,
    0.066_671_344_308_688_1,
];

/// Number of panels of the cumulative arc-length table.
const PANELS: usize = 64;
/// Target absolute error of one adaptive panel integral (m).
const PANEL_TOL: f64 = 1e-13;
/// Relative error at which a panel integral stops being refined whatever its size: rounding
/// alone exceeds the absolute tolerance on a curve far longer than a block (a bad plan's 1e6 m),
/// where the halving would then run to MAX_DEPTH everywhere (2^30 panels).
const PANEL_REL_TOL: f64 = 1e-15;
/// Maximum recursion depth of the adaptive quadrature.
const MAX_DEPTH: u32 = 30;

/// The cutting curve C with its arc-length table (eqs. 9-10).
#[derive(Debug, Clone)]
pub struct Curve {
    poly: Polynomial,
    derivative: Polynomial,
    x_start: f64,
    x_end: f64,
    /// Panel boundaries in x (PANELS + 1 values from b to a).
    knots: Vec<f64>,
    /// Arc length from b to each knot.
    cumulative: Vec<f64>,
}

impl Curve {
    /// Build the curve of a validated plan and tabulate its arc length.
    pub fn new(spec: &CurveSpec) -> Result<Curve, TrajectoryError> {
        if spec.coefficients.is_empty() {
            return Err(TrajectoryError::NoCoefficients);
        }
        for (index, &value) in spec.coefficients.iter().enumerate() {
            if !value.is_finite() {
                return Err(TrajectoryError::NonFiniteCoefficient { index, value });
            }
        }
        let (b, a) = (spec.x_start_m, spec.x_end_m);
        if !(b.is_finite() && a.is_finite() && b < a) {
            return Err(TrajectoryError::BadExtremities { start: b, end: a });
        }
        let poly = Polynomial::new(spec.coefficients.clone());
        let derivative = Polynomial::new(
            spec.coefficients
                .iter()
                .enumerate()
                .skip(1)
                .map(|(k, c)| k as f64 * c)
                .collect(),
        );
        let mut curve = Curve {
            poly,
            derivative,
            x_start: b,
            x_end: a,
            knots: Vec::with_capacity(PANELS + 1),
            cumulative: Vec::with_capacity(PANELS + 1),
        };
        let h = (a - b) / PANELS as f64;
        let mut acc = 0.0;
        curve.knots.push(b);
        curve.cumulative.push(0.0);
        for i in 0..PANELS {
            let x0 = b + h * i as f64;
            let x1 = if i + 1 == PANELS {
                a
            } else {
                b + h * (i + 1) as f64
            };
            acc += curve.integrate(x0, x1);
            curve.knots.push(x1);
            curve.cumulative.push(acc);
        }
        if !acc.is_finite() {
            return Err(TrajectoryError::NonFiniteLength);
        }
        Ok(curve)
    }

    /// Start extremity b.
    pub fn x_start(&self) -> f64 {
        self.x_start
    }

    /// End extremity a.
    pub fn x_end(&self) -> f64 {
        self.x_end
    }

    /// The polynomial y(x).
    pub fn polynomial(&self) -> &Polynomial {
        &self.poly
    }

    /// D of eq. 10: total arc length of the curve between b and a (m).
    pub fn length(&self) -> f64 {
        self.cumulative.last().copied().unwrap_or(0.0)
    }

    /// y(x) of C (eq. 9's curve).
    pub fn y(&self, x: f64) -> f64 {
        self.poly.eval(x)
    }

    /// dy/dx at x.
    pub fn slope(&self, x: f64) -> f64 {
        self.derivative.eval(x)
    }

    /// Curvature-related second derivative d2y/dx2 at x.
    pub fn second_derivative(&self, x: f64) -> f64 {
        self.poly.second_derivative(x)
    }

    /// Integrand of eq. 10 (with the misprint fixed: (dy/dx)^2): sqrt(1 + y'^2).
    fn speed(&self, x: f64) -> f64 {
        let d = self.slope(x);
        (1.0 + d * d).sqrt()
    }

    fn gauss(&self, x0: f64, x1: f64) -> f64 {
        let c = 0.5 * (x0 + x1);
        let r = 0.5 * (x1 - x0);
        let mut s = 0.0;
        for (n, w) in GL_NODES.iter().zip(GL_WEIGHTS.iter()) {
            s += w * (self.speed(c - r * n) + self.speed(c + r * n));
        }
        s * r
    }

    /// Adaptive Gauss-Legendre integral of sqrt(1 + y'^2) over [x0, x1] (x0 <= x1 or not).
    fn integrate(&self, x0: f64, x1: f64) -> f64 {
        let whole = self.gauss(x0, x1);
        self.adapt(x0, x1, whole, PANEL_TOL, 0)
    }

    fn adapt(&self, x0: f64, x1: f64, whole: f64, tol: f64, depth: u32) -> f64 {
        let m = 0.5 * (x0 + x1);
        let left = self.gauss(x0, m);
        let right = self.gauss(m, x1);
        let both = left + right;
        if !both.is_finite()
            || depth >= MAX_DEPTH
            || (both - whole).abs() <= tol.max(PANEL_REL_TOL * both.abs())
        {
            return both;
        }
        self.adapt(x0, m, left, 0.5 * tol, depth + 1)
            + self.adapt(m, x1, right, 0.5 * tol, depth + 1)
    }

    /// Index of the panel containing x (clamped to the curve).
    fn panel(&self, x: f64) -> usize {
        let h = (self.x_end - self.x_start) / PANELS as f64;
        let i = ((x - self.x_start) / h).floor();
        if i.is_nan() || i < 0.0 {
            0
        } else {
            (i as usize).min(PANELS - 1)
        }
    }

    /// f(x) - f(b) of eq. 10: arc length from the start b to x (m). x is clamped to [b, a];
    /// NaN gives NaN.
    pub fn arc_length(&self, x: f64) -> f64 {
        if x.is_nan() {
            return f64::NAN;
        }
        let x = x.clamp(self.x_start, self.x_end);
        let i = self.panel(x);
        let (Some(&k), Some(&c)) = (self.knots.get(i), self.cumulative.get(i)) else {
            return f64::NAN;
        };
        c + self.integrate(k, x)
    }

    /// Inverse of the arc length: the x whose arc length from b is s, i.e. the root of
    /// f(x) - (T + f(b)) = 0 (Section IV-B-1), by a safeguarded Newton iteration. s is clamped to
    /// [0, D]; NaN gives NaN. Accuracy: |arc_length(x) - s| < 1e-12 m.
    pub fn x_at(&self, s: f64) -> f64 {
        if s.is_nan() {
            return f64::NAN;
        }
        let s = s.clamp(0.0, self.length());
        // Bracket from the table: first knot whose cumulative length reaches s.
        let j = self.cumulative.partition_point(|&c| c < s).clamp(1, PANELS);
        let (Some(&lo0), Some(&hi0), Some(&c_lo)) = (
            self.knots.get(j - 1),
            self.knots.get(j),
            self.cumulative.get(j - 1),
        ) else {
            return f64::NAN;
        };
        let (mut lo, mut hi) = (lo0, hi0);
        // Initial guess: linear in the panel.
        let c_hi = self.cumulative.get(j).copied().unwrap_or(c_lo);
        let mut x = if c_hi > c_lo {
            lo + (hi - lo) * (s - c_lo) / (c_hi - c_lo)
        } else {
            lo
        };
        for _ in 0..100 {
            let g = c_lo + self.integrate(lo0, x) - s;
            if g.abs() < 1e-13 {
                break;
            }
            if g > 0.0 {
                hi = x;
            } else {
                lo = x;
            }
            let step = g / self.speed(x);
            let mut next = x - step;
            if !(next > lo && next < hi) {
                next = 0.5 * (lo + hi);
            }
            if (next - x).abs() < 1e-15 * (1.0 + x.abs()) {
                x = next;
                break;
            }
            x = next;
        }
        x
    }

    /// Point (x, y) of the curve at arc length s from the start.
    pub fn point_at(&self, s: f64) -> (f64, f64) {
        let x = self.x_at(s);
        (x, self.y(x))
    }

    /// Unit tangent (s of eq. 13) in the x-y plane at x.
    pub fn tangent(&self, x: f64) -> Vector3<f64> {
        let d = self.slope(x);
        let n = (1.0 + d * d).sqrt();
        Vector3::new(1.0 / n, d / n, 0.0)
    }

    /// Left normal (-y', 1)/N at x: the side the marker offset is measured along.
    pub fn left_normal(&self, x: f64) -> Vector3<f64> {
        let d = self.slope(x);
        let n = (1.0 + d * d).sqrt();
        Vector3::new(-d / n, 1.0 / n, 0.0)
    }
}

/// Rotation [s n a] of eqs. 13-15 for a curve slope y' (eq. 14 fixed: n = a x s = (y', -1, 0)/N).
pub fn curve_rotation(slope: f64) -> Rotation3<f64> {
    let n = (1.0 + slope * slope).sqrt();
    let s = Vector3::new(1.0 / n, slope / n, 0.0);
    let nn = Vector3::new(slope / n, -1.0 / n, 0.0);
    let a = Vector3::new(0.0, 0.0, -1.0);
    Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[s, nn, a]))
}

/// ^cT_t(theta) of eq. 11: the cutting angle theta about y_T, in the sense that leans the top of
/// the edge forward: RotY(-theta), so that z_T = cos(theta) a - sin(theta) s and
/// x_T = cos(theta) s + sin(theta) a.
///
/// Section III-B wants the angle and eq. 16's slice to raise the same press/slice ratio
/// xi = dz_T / dx_T (eq. 5) of the blade's motion, counted along -z_T, the direction eq. 16 moves
/// the blade (zdot_T = min(0, k_z f_x) <= 0). The feed v s moves the tool by v cos(theta) along
/// x_T and by -v sin(theta) along z_T: xi = tan(theta) from the angle alone, and
/// xi = tan(theta) + |zdot_T| / (v cos(theta)) with the slice. (With RotY(+theta) the feed moved the
/// edge along +z_T and the slice first cancelled it.) The edge runs from the tip along -z_T, up and
/// forward: at depth d its top leads the tip by d tan(theta).
pub fn cutting_tilt(theta: f64) -> Rotation3<f64> {
    Rotation3::from_axis_angle(&Vector3::y_axis(), -theta)
}

/// X_OT^d of eq. 11: [s n a p] * ^cT_t(theta) with p = (x, y(x), p_z) (eq. 12), the rotation of
/// eqs. 13-15 (eq. 14 fixed, n = a x s) evaluated at x, and theta the cutting angle about y_T
/// ([`cutting_tilt`]: the top of the edge leading).
pub fn desired_frame(curve: &Curve, x: f64, p_z: f64, theta: f64) -> Isometry3<f64> {
    let R = curve_rotation(curve.slope(x)) * cutting_tilt(theta);
    Isometry3::from_parts(
        Translation3::new(x, curve.y(x), p_z),
        UnitQuaternion::from_rotation_matrix(&R),
    )
}

/// Margin the tool point runs past the point where the whole engaged edge has left the curve's
/// end (m).
pub const RUN_OUT_MARGIN_M: f64 = 5e-3;

/// Run-out of a passage at `depth` below the top: how far the tool point continues past the
/// curve's end, along the end tangent, so that the whole edge leaves the cut surface.
///
/// With the cutting angle theta >= 0 the top of the edge leads the tip ([`cutting_tilt`]): the
/// tip is the last point of the edge to reach the curve's end, and only the margin is added. A
/// negative theta (not allowed by validation) leans the edge back: at the curve's end its top
/// still lies `depth tan(-theta)` behind the tip, and the run-out carries it past the end too.
pub fn run_out(depth: f64, theta: f64) -> f64 {
    let lean = if theta.is_finite() && theta < 0.0 {
        (-theta).tan()
    } else {
        0.0
    };
    depth.max(0.0) * lean + RUN_OUT_MARGIN_M
}

/// Run-in of a passage at `depth` below the top: how far before the curve's start, along the
/// start tangent (extended), the passage begins, so that the whole tilted edge enters the block
/// through the near face instead of being plunged into it.
///
/// With the top of the edge leading ([`cutting_tilt`], theta >= 0), an edge whose tip stands at
/// the curve's start reaches `depth tan(theta)` ahead of it at the top: descending there would
/// press that much of the edge straight down into the block (xi = 0). The passage therefore
/// descends `depth tan(theta)` plus [`RUN_OUT_MARGIN_M`] before the start, and the feed carries the
/// edge in. (On a curve that starts on the near face, b = 0, the descent is then outside the
/// block.)
pub fn run_in(depth: f64, theta: f64) -> f64 {
    let lean = if theta.is_finite() && theta > 0.0 {
        theta.tan()
    } else {
        0.0
    };
    depth.max(0.0) * lean + RUN_OUT_MARGIN_M
}

/// Samples of the curve over which [`edge_lead_deviation`] takes its largest curvature.
const EDGE_LEAD_SAMPLES: usize = 1000;

/// How far the straight, tilted edge of a passage at `depth` strays from the curve when its tip
/// follows it (issue 12's geometry the plan can predict). With the cutting angle theta the edge's
/// point at the top surface lies `L = depth tan|theta|` from the tip along the tip's tangent; a
/// tangent of length L leaves a curve of curvature `k = |y''| / (1 + y'^2)^(3/2)` by `k L^2 / 2`
/// (to second order in L). Returns the largest of that over the curve, and the x where it is.
/// A straight curve, or theta = 0, gives 0: the edge lies on the cut line.
pub fn edge_lead_deviation(curve: &Curve, depth: f64, theta: f64) -> (f64, f64) {
    let lead = depth.max(0.0) * theta.abs().tan();
    let (a, b) = (curve.x_start(), curve.x_end());
    let mut best = (0.0, a);
    if !(lead.is_finite() && a.is_finite() && b.is_finite()) {
        return best;
    }
    for i in 0..=EDGE_LEAD_SAMPLES {
        let x = a + (b - a) * i as f64 / EDGE_LEAD_SAMPLES as f64;
        let slope = curve.slope(x);
        let k = curve.second_derivative(x).abs() / (1.0 + slope * slope).powf(1.5);
        let d = 0.5 * k * lead * lead;
        if d.is_finite() && d > best.0 {
            best = (d, x);
        }
    }
    best
}

/// r(t) of a passage at `depth` (eq. 9): the plan's interpolation over the run-in, the curve and
/// the run-out past its end, [`run_in`] + D + [`run_out`], at the plan's feed. Its distance u
/// is the arc length s = u - [`run_in`] of [`cut_frame`] ([`passage_s`]).
pub fn cut_interpolation(
    plan: &model::Plan,
    curve: &Curve,
    depth: f64,
) -> Result<Interpolation, TrajectoryError> {
    let theta = plan.cutting_angle_rad;
    Interpolation::new(
        plan.passages.interpolation,
        run_in(depth, theta) + curve.length() + run_out(depth, theta),
        plan.passages.feed_m_s,
    )
}

/// The arc length s (negative on the run-in) reached at distance `u` of a passage's
/// [`cut_interpolation`] at `depth`.
pub fn passage_s(u: f64, depth: f64, theta: f64) -> f64 {
    u - run_in(depth, theta)
}

/// X_OT^d at arc length `s` of a passage at height `p_z` (eq. 11): on the curve for 0 <= s <= D;
/// before its start (the run-in, s < 0) the start frame translated along the start tangent by s;
/// beyond its end (the run-out) the end frame translated along the end tangent by s - D.
/// Returns the pose and the curve's x at the (clamped) point.
pub fn cut_frame(curve: &Curve, s: f64, p_z: f64, theta: f64) -> (Isometry3<f64>, f64) {
    let D = curve.length();
    if s < 0.0 {
        let x = curve.x_start();
        let mut X = desired_frame(curve, x, p_z, theta);
        X.translation.vector += curve.tangent(x) * s;
        return (X, x);
    }
    if s <= D {
        let x = curve.x_at(s);
        return (desired_frame(curve, x, p_z, theta), x);
    }
    let x = curve.x_end();
    let mut X = desired_frame(curve, x, p_z, theta);
    X.translation.vector += curve.tangent(x) * (s - D);
    (X, x)
}

/// z in O of the desired tool point for passage `k` (0-based): top surface h minus the scheduled
/// depth (the schedule's last entry repeating, Section V).
pub fn passage_z(plan: &model::Plan, k: usize) -> f64 {
    plan.object.size.z - plan.passages.depth(k)
}

/// The trajectory interpolation r(t) of eq. 9, scaled to distance: T(t) = r(t) D.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Interpolation {
    kind: model::Interpolation,
    length: f64,
    feed: f64,
    /// Ramp time actually used (constant feed; shortened when the curve is too short).
    ramp: f64,
    /// Peak speed (constant feed: `feed` unless the curve is too short for the ramps).
    peak: f64,
    duration: f64,
}

impl Interpolation {
    /// r(t) for a curve of length `length` (D) at the tangential feed `feed` (m/s).
    ///
    /// Constant feed: a trapezoid in speed: accelerate over `ramp_s` to `feed`, cruise, decelerate
    /// over `ramp_s`; duration D/v + ramp. When D < v ramp the profile becomes a triangle with the
    /// same acceleration v / ramp_s and peak speed sqrt(D v / ramp_s). Quintic: 10 tau^3 - 15 tau^4 + 6 tau^5 with
    /// tau = t / (D / v).
    pub fn new(
        kind: model::Interpolation,
        length: f64,
        feed: f64,
    ) -> Result<Interpolation, TrajectoryError> {
        if !(feed.is_finite() && feed > 0.0) {
            return Err(TrajectoryError::BadFeed(feed));
        }
        if !(length.is_finite() && length >= 0.0) {
            return Err(TrajectoryError::NonFiniteLength);
        }
        match kind {
            model::Interpolation::ConstantFeed { ramp_s } => {
                if !(ramp_s.is_finite() && ramp_s >= 0.0) {
                    return Err(TrajectoryError::BadRamp(ramp_s));
                }
                let (ramp, peak) = if length >= feed * ramp_s {
                    (ramp_s, feed)
                } else {
                    // Triangle: accelerate at a = v / ramp_s until D/2.
                    let acc = if ramp_s > 0.0 {
                        feed / ramp_s
                    } else {
                        f64::INFINITY
                    };
                    let peak = (acc * length).sqrt();
                    (if acc.is_finite() { peak / acc } else { 0.0 }, peak)
                };
                let duration = if peak > 0.0 {
                    length / peak + ramp
                } else {
                    0.0
                };
                Ok(Interpolation {
                    kind,
                    length,
                    feed,
                    ramp,
                    peak,
                    duration,
                })
            }
            model::Interpolation::Quintic => Ok(Interpolation {
                kind,
                length,
                feed,
                ramp: 0.0,
                peak: 1.875 * feed,
                duration: length / feed,
            }),
        }
    }

    /// Duration of the passage along the curve (s).
    pub fn duration(&self) -> f64 {
        self.duration
    }

    /// r(t) in [0, 1] (eq. 9); t is the time since the start of the cut, clamped.
    pub fn r(&self, t: f64) -> f64 {
        if self.length <= 0.0 {
            return 1.0;
        }
        (self.distance(t) / self.length).clamp(0.0, 1.0)
    }

    /// T(t) = r(t) D (eq. 9): distance travelled along the curve at time t (m).
    pub fn distance(&self, t: f64) -> f64 {
        if t.is_nan() {
            return f64::NAN;
        }
        let t = t.clamp(0.0, self.duration);
        match self.kind {
            model::Interpolation::ConstantFeed { .. } => {
                let (v, tr, d) = (self.peak, self.ramp, self.duration);
                if tr <= 0.0 {
                    (v * t).min(self.length)
                } else if t < tr {
                    0.5 * v * t * t / tr
                } else if t <= d - tr {
                    0.5 * v * tr + v * (t - tr)
                } else {
                    let u = d - t;
                    self.length - 0.5 * v * u * u / tr
                }
            }
            model::Interpolation::Quintic => {
                if self.duration <= 0.0 {
                    return self.length;
                }
                let tau = t / self.duration;
                self.length * tau * tau * tau * (10.0 - 15.0 * tau + 6.0 * tau * tau)
            }
        }
    }

    /// dT/dt: tangential speed along the curve at time t (m/s), the feed-forward.
    pub fn speed(&self, t: f64) -> f64 {
        if t.is_nan() {
            return f64::NAN;
        }
        if t <= 0.0 || t >= self.duration {
            return 0.0;
        }
        match self.kind {
            model::Interpolation::ConstantFeed { .. } => {
                let (v, tr, d) = (self.peak, self.ramp, self.duration);
                if tr <= 0.0 {
                    v
                } else if t < tr {
                    v * t / tr
                } else if t <= d - tr {
                    v
                } else {
                    v * (d - t) / tr
                }
            }
            model::Interpolation::Quintic => {
                let tau = t / self.duration;
                self.length / self.duration * 30.0 * tau * tau * (1.0 - tau) * (1.0 - tau)
            }
        }
    }

    /// Nominal feed v (m/s).
    pub fn feed(&self) -> f64 {
        self.feed
    }
}

#[cfg(test)]
mod tests {

    /// y = 0.1 + 2 x^2: curvature 4 1/m at the vertex x = 0, less everywhere else. The top of an
    /// edge tilted 10 deg at 100 mm depth is L = 0.1 tan(10 deg) along the vertex's tangent
    /// (y = 0.1), where the parabola has risen 2 L^2 = k L^2 / 2: exactly the prediction. The
    /// edge of the real tool, placed with `cut_frame` and followed to the top, agrees.
    #[test]
    fn the_tilted_edge_strays_from_a_curve_by_its_curvature_times_half_the_lead_squared() {
        let spec = CurveSpec {
            coefficients: vec![0.1, 0.0, 2.0],
            x_start_m: 0.0,
            x_end_m: 0.2,
        };
        let curve = Curve::new(&spec).expect("curve");
        let (depth, theta) = (0.1, 10f64.to_radians());
        let lead = depth * theta.tan();
        let (d, x) = edge_lead_deviation(&curve, depth, theta);
        assert_eq!(x, 0.0);
        assert!((d - 2.0 * lead * lead).abs() < 1e-15, "{d}");
        let (X, _) = cut_frame(&curve, 0.0, 0.1 - depth, theta);
        let top = X.translation.vector - X.rotation * Vector3::z() * (depth / theta.cos());
        assert!((top.z - 0.1).abs() < 1e-12 && (top.x - lead).abs() < 1e-12);
        // The parabola above the edge's top: the exact gap, to second order the prediction.
        let gap = curve.y(top.x) - top.y;
        assert!((gap - d).abs() < 1e-12, "gap {gap} vs {d}");
        // A straight curve, or an upright edge, keeps the edge on the line.
        let line = Curve::new(&CurveSpec {
            coefficients: vec![0.1, 0.3],
            x_start_m: 0.0,
            x_end_m: 0.2,
        })
        .expect("line");
        assert_eq!(edge_lead_deviation(&line, depth, theta).0, 0.0);
        assert_eq!(edge_lead_deviation(&curve, depth, 0.0).0, 0.0);
    }

    #[test]
    fn run_out_clears_the_tilted_edge_and_continues_along_the_end_tangent() {
        let spec = CurveSpec {
            coefficients: vec![0.1, 0.2, -1.0],
            x_start_m: 0.0,
            x_end_m: 0.2,
        };
        let curve = Curve::new(&spec).expect("curve");
        let theta = 0.3_f64;
        // The edge's top at depth d leads the tip: the tip is the last to reach the end.
        assert_eq!(run_out(0.1, theta), RUN_OUT_MARGIN_M);
        assert_eq!(run_out(0.1, 0.0), RUN_OUT_MARGIN_M);
        // Leaning back (theta < 0), the top trails by d tan(-theta).
        assert!((run_out(0.1, -0.2) - (0.1 * 0.2f64.tan() + RUN_OUT_MARGIN_M)).abs() < 1e-15);
        // The edge point at the top surface, d above the tip along -z_T, is d tan(theta) ahead
        // of the tip along the tangent when the tip is at the curve's end.
        let d = 0.1;
        let (X_end, _) = cut_frame(&curve, curve.length(), 0.1 - d, theta);
        let top = X_end.translation.vector - X_end.rotation * Vector3::z() * (d / theta.cos());
        assert!((top.z - 0.1).abs() < 1e-12);
        let ahead = (top - X_end.translation.vector).dot(&curve.tangent(0.2));
        assert!((ahead - d * theta.tan()).abs() < 1e-12, "{ahead}");
        let D = curve.length();
        // Continuous at D, and beyond it a straight line along the end tangent y'(0.2) = -0.2.
        let (at_end, _) = cut_frame(&curve, D, 0.05, theta);
        let (before, _) = cut_frame(&curve, D - 1e-7, 0.05, theta);
        assert!((at_end.translation.vector - before.translation.vector).norm() < 2e-7);
        for ds in [0.001, 0.01, 0.04] {
            let (X, x) = cut_frame(&curve, D + ds, 0.05, theta);
            assert_eq!(x, 0.2);
            let d = X.translation.vector - at_end.translation.vector;
            let t = Vector3::new(1.0, -0.2, 0.0) / (1.0f64 + 0.04).sqrt();
            assert!((d - t * ds).norm() < 1e-12, "{d}");
            assert!(X.rotation.angle_to(&at_end.rotation) < 1e-12);
        }
    }

    use super::*;

    fn curve(c: Vec<f64>, b: f64, a: f64) -> Curve {
        Curve::new(&CurveSpec {
            coefficients: c,
            x_start_m: b,
            x_end_m: a,
        })
        .expect("valid curve")
    }

    /// Closed form of the parabola y = k x^2 arc length from 0 to x.
    fn parabola_len(k: f64, x: f64) -> f64 {
        let u = 2.0 * k * x;
        ((u * (1.0 + u * u).sqrt()) + (u + (1.0 + u * u).sqrt()).ln()) / (4.0 * k)
    }

    #[test]
    fn line_arc_length_is_the_closed_form() {
        let c = curve(vec![0.02, 0.5], 0.01, 0.19);
        let m = (1.0f64 + 0.25).sqrt();
        assert!((c.length() - 0.18 * m).abs() < 1e-12);
        for &x in &[0.01, 0.05, 0.123, 0.19] {
            assert!((c.arc_length(x) - (x - 0.01) * m).abs() < 1e-12);
        }
        let (x, y) = c.point_at(0.1);
        assert!((x - (0.01 + 0.1 / m)).abs() < 1e-12);
        assert!((y - (0.02 + 0.5 * x)).abs() < 1e-15);
    }

    /// A plan whose curve starts a million metres away is refused by the bounds table, but the
    /// loader still builds its curve to check the rest: the quadrature must end (it used to
    /// halve every panel down to 2^30 pieces, rounding never meeting the absolute tolerance).
    #[test]
    fn a_line_a_million_metres_long_has_its_closed_form_length() {
        let c = curve(vec![0.1, 2.0], -1e6, 0.2);
        let m = 5.0f64.sqrt();
        assert!((c.length() - (1e6 + 0.2) * m).abs() < 1e-9 * c.length());
        assert!((c.arc_length(0.0) - 1e6 * m).abs() < 1e-9 * c.length());
        let x = c.x_at(0.5 * c.length());
        assert!((x - (0.5 * (0.2 - 1e6))).abs() < 1e-6, "{x}");
    }

    #[test]
    fn parabola_arc_length_and_inverse_match_closed_form() {
        let k = 8.0;
        let c = curve(vec![0.0, 0.0, k], -0.1, 0.2);
        let f = |x| parabola_len(k, x);
        assert!((c.length() - (f(0.2) - f(-0.1))).abs() < 1e-10);
        for i in 0..=30 {
            let x = -0.1 + 0.01 * i as f64;
            let truth = f(x) - f(-0.1);
            assert!((c.arc_length(x) - truth).abs() < 1e-10, "x = {x}");
            let back = c.x_at(truth);
            assert!((back - x).abs() < 1e-10, "x = {x}, back = {back}");
        }
    }

    #[test]
    fn high_degree_arc_length_matches_dense_simpson_and_inverts() {
        // degree 5: no closed form; compare with a dense composite Simpson rule (error ~h^4).
        let c = curve(vec![0.1, 0.3, -2.0, 15.0, -40.0, 60.0], 0.0, 0.2);
        let n = 200_000;
        let h = 0.2 / n as f64;
        let g = |x: f64| (1.0 + c.slope(x).powi(2)).sqrt();
        let mut s = g(0.0) + g(0.2);
        for i in 1..n {
            s += if i % 2 == 1 { 4.0 } else { 2.0 } * g(i as f64 * h);
        }
        let simpson = s * h / 3.0;
        assert!((c.length() - simpson).abs() < 1e-11);
        for i in 0..=20 {
            let s = c.length() * i as f64 / 20.0;
            let x = c.x_at(s);
            assert!((c.arc_length(x) - s).abs() < 1e-12);
        }
    }

    #[test]
    fn x_at_clamps_and_rejects_nan() {
        let c = curve(vec![0.0, 1.0], 0.0, 1.0);
        assert_eq!(c.x_at(-1.0), 0.0);
        assert!((c.x_at(10.0) - 1.0).abs() < 1e-12);
        assert!(c.x_at(f64::NAN).is_nan());
        assert!(c.arc_length(f64::NAN).is_nan());
    }

    #[test]
    fn bad_curves_are_errors() {
        let e = |c: Vec<f64>, b, a| {
            Curve::new(&CurveSpec {
                coefficients: c,
                x_start_m: b,
                x_end_m: a,
            })
        };
        assert_eq!(
            e(vec![], 0.0, 1.0).unwrap_err(),
            TrajectoryError::NoCoefficients
        );
        assert!(e(vec![f64::NAN], 0.0, 1.0).is_err());
        assert!(e(vec![0.0], 1.0, 1.0).is_err());
        assert!(e(vec![0.0], 0.0, f64::INFINITY).is_err());
    }

    #[test]
    fn desired_frame_is_a_rotation_with_s_tangent_to_c() {
        let c = curve(vec![0.05, 0.2, 3.0, -10.0], 0.0, 0.2);
        for i in 0..=10 {
            let x = 0.02 * i as f64;
            for &theta in &[0.0, 0.35, -0.2] {
                let X = desired_frame(&c, x, 0.07, theta);
                let R = X.rotation.to_rotation_matrix().into_inner();
                assert!((R.transpose() * R - Matrix3::identity()).norm() < 1e-12);
                assert!((R.determinant() - 1.0).abs() < 1e-12);
                // Undo the cutting angle: [s n a] itself.
                let S = R * Rotation3::from_axis_angle(&Vector3::y_axis(), theta).into_inner();
                let s = S.column(0).into_owned();
                // tangent by central finite differences of the curve
                let h = 1e-6;
                let d = Vector3::new(2.0 * h, c.y(x + h) - c.y(x - h), 0.0).normalize();
                assert!((s - d).norm() < 1e-8);
                assert!((S.column(2) - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
                let n = S.column(1).into_owned();
                assert!((n - Vector3::new(0.0, 0.0, -1.0).cross(&s)).norm() < 1e-12);
                assert!((X.translation.vector - Vector3::new(x, c.y(x), 0.07)).norm() < 1e-15);
            }
        }
    }

    #[test]
    fn constant_feed_is_a_trapezoid_and_quintic_matches_its_polynomial() {
        let it = Interpolation::new(
            model::Interpolation::ConstantFeed { ramp_s: 0.5 },
            0.2,
            0.01,
        )
        .expect("ok");
        assert!((it.duration() - 20.5).abs() < 1e-12);
        assert!((it.distance(0.25) - 0.5 * 0.01 * 0.0625 / 0.5).abs() < 1e-15);
        assert!((it.distance(10.0) - (0.0025 + 0.01 * 9.5)).abs() < 1e-12);
        assert!((it.speed(10.0) - 0.01).abs() < 1e-15);
        assert!((it.distance(100.0) - 0.2).abs() < 1e-15);
        assert!((it.r(20.5) - 1.0).abs() < 1e-15);
        // speed is the derivative of distance
        for &t in &[0.1, 0.4, 3.0, 20.2] {
            let h = 1e-6;
            let fd = (it.distance(t + h) - it.distance(t - h)) / (2.0 * h);
            assert!((fd - it.speed(t)).abs() < 1e-8, "t = {t}");
        }
        let q = Interpolation::new(model::Interpolation::Quintic, 0.2, 0.01).expect("ok");
        assert!((q.duration() - 20.0).abs() < 1e-12);
        let tau: f64 = 0.3;
        let r = 10.0 * tau.powi(3) - 15.0 * tau.powi(4) + 6.0 * tau.powi(5);
        assert!((q.r(6.0) - r).abs() < 1e-14);
        let h = 1e-6;
        let fd = (q.distance(6.0 + h) - q.distance(6.0 - h)) / (2.0 * h);
        assert!((fd - q.speed(6.0)).abs() < 1e-9);
        // short curve: triangular profile still ends at D
        let short = Interpolation::new(
            model::Interpolation::ConstantFeed { ramp_s: 2.0 },
            0.001,
            0.01,
        )
        .expect("ok");
        assert!((short.distance(short.duration()) - 0.001).abs() < 1e-15);
        assert!(short.speed(short.duration() / 2.0) <= 0.01 + 1e-15);
        assert!(Interpolation::new(model::Interpolation::Quintic, 0.2, 0.0).is_err());
    }

    /// Eq. 5's xi of the feed and eq. 16's slice, from the desired frame itself: the velocity of
    /// the tool at the feed v along s plus the slice zdot_T along z_T, expressed in T, has
    /// xi = -v_z / v_x = tan(theta) + |zdot_T| / (v cos(theta)): both raise it, and xi grows
    /// with the resistive force at every angle. (The old RotY(+theta) gave
    /// xi = -tan(theta) + |zdot_T| / (v cos(theta)): 0 at k_z |f_x| = v sin(theta).)
    #[test]
    fn the_feed_and_the_slice_both_raise_xi() {
        let c = curve(vec![0.1, 0.3, -2.0], 0.0, 0.2);
        let v = 0.01;
        for &theta in &[0.0f64, 0.087, 0.26, 0.6] {
            for &x in &[0.02, 0.1, 0.18] {
                let X = desired_frame(&c, x, 0.05, theta);
                let R_TO = X.rotation.inverse();
                let z_T = X.rotation * Vector3::z();
                let mut last = f64::NEG_INFINITY;
                for &zdot in &[0.0, -0.0005, -0.002, -0.01] {
                    // feed along the tangent plus the slice along z_T (eq. 16), in O
                    let v_O = c.tangent(x) * v + z_T * zdot;
                    let v_T = R_TO * v_O;
                    let xi = -v_T.z / v_T.x;
                    let want = theta.tan() + zdot.abs() / (v * theta.cos());
                    assert!((xi - want).abs() < 1e-12, "theta {theta} zdot {zdot}: {xi}");
                    assert!(xi >= theta.tan() - 1e-12 && xi > last);
                    last = xi;
                }
                // the feed alone moves the edge along -z_T, as the slice does
                assert!(z_T.dot(&c.tangent(x)) <= 1e-15);
                assert!((z_T.dot(&c.tangent(x)) + theta.sin()).abs() < 1e-12);
            }
        }
    }
}
