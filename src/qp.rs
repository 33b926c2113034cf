//! The per-tick bounded-velocity QP (paper Section IV / Fig. 3: the joint velocities that realise
//! the Cartesian command V* = J_O qdot of eq. 1, as a bounded, damped pseudo-inverse).
//!
//! For one control period `dt` the decision variable is `qdot` (7 joints) and the problem is
//!
//! ```text
//! minimise   || W (J qdot - s V*) ||^2 + lambda^2 ||qdot||^2 + mu || qdot - k_null (q_pref - q) ||^2
//! subject to lo <= qdot <= hi   (per joint)
//! ```
//!
//! - `W = diag(weights)`, `s` the singularity speed scale (see below), `lambda` the adaptive damping
//!   (Nakamura/Chiaverini: `lambda^2 = lambda_max^2 (1 - (w/w0)^2)` below the manipulability
//!   threshold `w0`, `lambda_min^2` above), `mu` the weight of the redundancy task.
//! - The box intersects, per joint: the scaled velocity limit `|qdot| <= velocity_scale qd_max`;
//!   the position limit over the step `q + qdot dt in [q_min + margin, q_max - margin]`, tightened
//!   by the discrete braking bound `|qdot| <= sqrt(2 qdd_max d) - qdd_max dt / 2` towards a limit
//!   at distance `d` (so the acceleration bound can always stop the joint in time); and the acceleration limit
//!   `|qdot - qdot_prev| <= qdd_max dt`. A joint already outside the margin band may only move
//!   back inside (its outward bound becomes 0). When the box is still empty: [`QpError::EmptyBox`].
//! - Singularity handling (MoveIt Servo style): the condition number of the unit-normalised
//!   Jacobian `J_n = diag(1/L, 1/L, 1/L, 1, 1, 1) J` (L = `characteristic_length_m`) is computed
//!   every tick; `s = 1` below `cond_slowdown`, falls linearly to 0 at `cond_stop`. The task
//!   weights W are deliberately left out (a zero weight would make every J look singular). Unlike
//!   MoveIt Servo the scaling does not look at whether V* moves towards or away from the
//!   singularity: at `s = 0` only the redundancy task (towards `q_preferred`) and the damping act,
//!   and callers should treat it as a stop condition.
//!
//! Fast path: the unconstrained optimum (7x7 Cholesky) is returned as is when it lies inside the
//! box (it is then the QP's optimum). Otherwise one Clarabel solver, set up once with presolve and
//! iterative refinement off, is updated (P, q, b) and run; its answer is polished on the active set
//! it identifies (exact KKT check) and clamped into the box. Only this module knows Clarabel.
#![allow(non_snake_case)]

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, SupportedConeT,
};
use nalgebra::{Matrix6, SMatrix, Vector6};

use crate::cell::Joints;
use crate::plan::model::{LimitsSpec, RobotModel, DOF};

type Mat7 = SMatrix<f64, DOF, DOF>;
type Jac = SMatrix<f64, 6, DOF>;

/// Why the QP could not produce a command. The caller must stop the arm on any of these.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum QpError {
    #[error("non-finite value in {what}")]
    NonFinite { what: &'static str },
    #[error("invalid joint limits: {0}")]
    InvalidLimits(String),
    #[error("invalid QP settings: {0}")]
    InvalidSettings(String),
    #[error("control period must be finite and > 0, got {0} s")]
    InvalidPeriod(f64),
    /// The bounds of joint `joint` (0-based) admit no velocity: lower > upper (rad/s).
    #[error("joint {} has no admissible velocity: lower bound {lower:.6} > upper bound {upper:.6} rad/s", joint + 1)]
    EmptyBox {
        joint: usize,
        lower: f64,
        upper: f64,
    },
    #[error("QP solver setup failed: {0}")]
    Setup(String),
    #[error("QP solver failed: {0}")]
    Solver(String),
    /// The solver's answer lies outside the box by more than the tolerance.
    #[error("QP solution violates the bound of joint {} by {violation:.3e} rad/s", joint + 1)]
    BoundViolation { joint: usize, violation: f64 },
}

/// Joint limits the QP enforces as hard constraints (SI: rad, rad/s, rad/s^2).
#[derive(Debug, Clone, PartialEq)]
pub struct JointLimits {
    pub q_min: Joints,
    pub q_max: Joints,
    /// Data-sheet speed limits (before `velocity_scale`).
    pub qd_max: Joints,
    pub qdd_max: Joints,
    /// Margin kept from each position limit (rad).
    pub margin: f64,
    /// Fraction (0, 1] of `qd_max` the QP may use.
    pub velocity_scale: f64,
}

fn joints_from(v: &[f64], field: &str) -> Result<Joints, QpError> {
    if v.len() != DOF {
        return Err(QpError::InvalidLimits(format!(
            "{field} has {} entries, expected {DOF}",
            v.len()
        )));
    }
    Ok(Joints::from_iterator(v.iter().copied()))
}

impl JointLimits {
    /// Limits of `robot` with the plan's margin and velocity scale.
    pub fn from_model(robot: &RobotModel, limits: &LimitsSpec) -> Result<Self, QpError> {
        let l = JointLimits {
            q_min: joints_from(&robot.q_min, "q_min")?,
            q_max: joints_from(&robot.q_max, "q_max")?,
            qd_max: joints_from(&robot.qd_max, "qd_max")?,
            qdd_max: joints_from(&robot.qdd_max, "qdd_max")?,
            margin: limits.joint_margin_rad,
            velocity_scale: limits.velocity_scale,
        };
        l.validate()?;
        Ok(l)
    }

    /// Checks finiteness and consistency: a non-empty margin band, positive speed and
    /// acceleration limits, `velocity_scale` in (0, 1], `margin >= 0`.
    pub fn validate(&self) -> Result<(), QpError> {
        let finite = |v: &Joints| v.iter().all(|x| x.is_finite());
        if !(finite(&self.q_min)
            && finite(&self.q_max)
            && finite(&self.qd_max)
            && finite(&self.qdd_max)
            && self.margin.is_finite()
            && self.velocity_scale.is_finite())
        {
            return Err(QpError::NonFinite {
                what: "joint limits",
            });
        }
        if self.margin < 0.0 {
            return Err(QpError::InvalidLimits(format!(
                "margin {} rad is negative",
                self.margin
            )));
        }
        if !(self.velocity_scale > 0.0 && self.velocity_scale <= 1.0) {
            return Err(QpError::InvalidLimits(format!(
                "velocity_scale {} is not in (0, 1]",
                self.velocity_scale
            )));
        }
        for i in 0..DOF {
            let (lo, hi) = (self.q_min[i], self.q_max[i]);
            if lo + self.margin >= hi - self.margin {
                return Err(QpError::InvalidLimits(format!(
                    "joint {}: range [{lo}, {hi}] rad leaves nothing inside a margin of {} rad",
                    i + 1,
                    self.margin
                )));
            }
            if self.qd_max[i] <= 0.0 || self.qdd_max[i] <= 0.0 {
                return Err(QpError::InvalidLimits(format!(
                    "joint {}: speed and acceleration limits must be > 0",
                    i + 1
                )));
            }
        }
        Ok(())
    }
}

/// Tuning of the QP. All values SI; see the module documentation for the formulas.
#[derive(Debug, Clone, PartialEq)]
pub struct QpSettings {
    /// Damping lambda far from singularities (rad^-1-ish units of J; > 0 keeps P definite).
    pub damping_min: f64,
    /// Damping lambda at zero manipulability.
    pub damping_max: f64,
    /// Manipulability w0 below which the damping grows.
    pub manipulability_threshold: f64,
    /// Weight mu of the redundancy task.
    pub null_weight: f64,
    /// Gain k_null (1/s) towards the preferred posture.
    pub null_gain: f64,
    /// Characteristic length L (m) normalising the linear rows for the condition number.
    pub characteristic_length_m: f64,
    /// Condition number where V* starts being scaled down.
    pub cond_slowdown: f64,
    /// Condition number where V* is scaled to zero.
    pub cond_stop: f64,
    /// Largest accepted violation of a bound by the interior-point answer before clamping (rad/s).
    pub bound_tolerance: f64,
    /// Clarabel iteration cap.
    pub max_iterations: u32,
}

impl Default for QpSettings {
    /// lambda in [0.005, 0.1], w0 = 0.01 (about a tenth of the LWR's typical manipulability),
    /// mu = 1e-3, k_null = 1 /s, L = 0.5 m (LWR reach ~0.8 m), cond 17/30 as MoveIt Servo.
    fn default() -> Self {
        QpSettings {
            damping_min: 0.005,
            damping_max: 0.1,
            manipulability_threshold: 0.01,
            null_weight: 1e-3,
            null_gain: 1.0,
            characteristic_length_m: 0.5,
            cond_slowdown: 17.0,
            cond_stop: 30.0,
            bound_tolerance: 1e-6,
            max_iterations: 50,
        }
    }
}

impl QpSettings {
    fn validate(&self) -> Result<(), QpError> {
        let all = [
            self.damping_min,
            self.damping_max,
            self.manipulability_threshold,
            self.null_weight,
            self.null_gain,
            self.characteristic_length_m,
            self.cond_slowdown,
            self.cond_stop,
            self.bound_tolerance,
        ];
        if !all.iter().all(|v| v.is_finite()) {
            return Err(QpError::NonFinite {
                what: "QP settings",
            });
        }
        if self.damping_min < 0.0 || self.damping_max < self.damping_min {
            return Err(QpError::InvalidSettings(
                "need 0 <= damping_min <= damping_max".into(),
            ));
        }
        if self.damping_min <= 0.0 && self.null_weight <= 0.0 {
            return Err(QpError::InvalidSettings(
                "damping_min or null_weight must be > 0 (7 joints, 6 task rows)".into(),
            ));
        }
        if self.null_weight < 0.0 || self.null_gain < 0.0 || self.manipulability_threshold < 0.0 {
            return Err(QpError::InvalidSettings(
                "null_weight, null_gain and manipulability_threshold must be >= 0".into(),
            ));
        }
        if self.characteristic_length_m <= 0.0 {
            return Err(QpError::InvalidSettings(
                "characteristic_length_m must be > 0".into(),
            ));
        }
        if !(self.cond_slowdown >= 1.0 && self.cond_stop > self.cond_slowdown) {
            return Err(QpError::InvalidSettings(
                "need 1 <= cond_slowdown < cond_stop".into(),
            ));
        }
        if self.bound_tolerance < 0.0 || self.max_iterations == 0 {
            return Err(QpError::InvalidSettings(
                "bound_tolerance must be >= 0 and max_iterations > 0".into(),
            ));
        }
        Ok(())
    }
}

/// One tick's data.
#[derive(Debug, Clone, PartialEq)]
pub struct QpInput {
    /// Jacobian of the tool point in the frame V* is expressed in (e.g. J_O), linear rows first.
    pub J: Jac,
    /// Desired spatial velocity (v, w) of the tool point, same frame as J.
    pub V_star: Vector6<f64>,
    /// Diagonal of W (>= 0): relative importance of each task row.
    pub weights: Vector6<f64>,
    /// Measured joint positions.
    pub q: Joints,
    /// Previous joint velocity command (for the acceleration bound).
    pub qdot_prev: Joints,
    /// Preferred posture of the redundancy task.
    pub q_preferred: Joints,
    /// Control period (s).
    pub dt: f64,
}

/// How the solution was obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QpStatus {
    /// The unconstrained optimum satisfied every bound (no interior-point iteration).
    Unconstrained,
    /// Clarabel solved it; the answer was polished to the exact optimum on its active set.
    Solved,
    /// Clarabel solved it (possibly to reduced accuracy); clamped into the box, not polished.
    SolvedApproximately,
}

/// Which bound limits a joint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Bound {
    VelocityLower,
    VelocityUpper,
    PositionLower,
    PositionUpper,
    AccelerationLower,
    AccelerationUpper,
}

/// The QP's answer for one tick.
#[derive(Debug, Clone, PartialEq)]
pub struct QpSolution {
    /// Joint velocity command (rad/s), inside the box.
    pub qdot: Joints,
    pub status: QpStatus,
    /// Per joint: the bound the command sits on, if any.
    pub active: [Option<Bound>; DOF],
    /// sqrt(det(J J^T)) of the input J.
    pub manipulability: f64,
    /// Condition number of the unit-normalised J (infinite at a singularity).
    pub condition_number: f64,
    /// Factor applied to V* (1 far from singularities, 0 at `cond_stop` and beyond).
    pub speed_scale: f64,
    /// Interior-point iterations (0 on the fast path).
    pub iterations: u32,
}

/// Per-joint box: bounds and which constraint produced each.
#[derive(Debug, Clone, Copy)]
struct JointBox {
    lo: Joints,
    hi: Joints,
    lo_kind: [Bound; DOF],
    hi_kind: [Bound; DOF],
}

/// The per-tick QP, holding one Clarabel solver that is updated every tick.
pub struct VelocityQp {
    limits: JointLimits,
    settings: QpSettings,
    solver: DefaultSolver<f64>,
    /// Upper triangle of P, column-major (column j holds rows 0..=j): 28 values.
    p_values: Vec<f64>,
    q_lin: Vec<f64>,
    b: Vec<f64>,
    /// The eigenvectors of the last tick's `J_n J_n^T`, to start this tick's from.
    eigen: WarmJacobi,
}

/// Eigenvalues of a symmetric 6x6 matrix by cyclic Jacobi rotations (Golub and Van Loan,
/// Matrix Computations, sec. 8.5), started from the eigenvectors found at the previous call.
///
/// `J_n J_n^T` changes little from one tick to the next, so `V^T G V` with the last `V` is
/// nearly diagonal and one or two sweeps finish it, where a cold decomposition takes six or
/// more. A sweep skips an off-diagonal entry below `JACOBI_TOL sqrt(|g_pp g_qq|)` (which keeps
/// small eigenvalues to their relative accuracy); the decomposition is done when a sweep
/// rotates nothing. Deterministic: the same sequence of matrices gives the same values.
#[derive(Debug, Clone)]
struct WarmJacobi {
    V: Matrix6<f64>,
    calls: u32,
}

/// Off-diagonal entries below this times `sqrt(|g_pp g_qq|)` count as zero.
const JACOBI_TOL: f64 = 1e-14;
/// Sweeps before giving up (the caller then decomposes from scratch).
const JACOBI_MAX_SWEEPS: usize = 30;
/// Calls between restarts from the identity, so that round-off never accumulates in `V`.
const JACOBI_RESTART: u32 = 1024;

impl WarmJacobi {
    fn new() -> WarmJacobi {
        WarmJacobi {
            V: Matrix6::identity(),
            calls: 0,
        }
    }

    /// The eigenvalues of the symmetric `G` (unordered), or None when `G` is not finite or the
    /// rotations did not converge (V is reset then).
    fn eigenvalues(&mut self, G: &Matrix6<f64>) -> Option<Vector6<f64>> {
        self.calls = self.calls.wrapping_add(1);
        if self.calls.is_multiple_of(JACOBI_RESTART) {
            self.V = Matrix6::identity();
        }
        if !G.iter().all(|v| v.is_finite()) {
            self.V = Matrix6::identity();
            return None;
        }
        let Bm: Matrix6<f64> = self.V.transpose() * G * self.V;
        // Row-major arrays: b[p][q]; v[p] is column p of V.
        let mut b = [[0.0; 6]; 6];
        let mut v = [[0.0; 6]; 6];
        for p in 0..6 {
            for q in 0..6 {
                // Symmetrised: V^T G V is symmetric only up to round-off.
                b[p][q] = 0.5 * (Bm[(p, q)] + Bm[(q, p)]);
                v[p][q] = self.V[(q, p)];
            }
        }
        for _ in 0..JACOBI_MAX_SWEEPS {
            let mut rotated = false;
            for p in 0..5 {
                for q in (p + 1)..6 {
                    let (bpp, bqq, bpq) = (b[p][p], b[q][q], b[p][q]);
                    // Negligible: below the relative size of the diagonal, or so small against
                    // the gap between the two diagonal entries that it moves neither by more
                    // than JACOBI_TOL of itself (the shift is bpq^2 / gap).
                    let gap = (bqq - bpp).abs();
                    let small = bpp.abs().min(bqq.abs());
                    if bpq == 0.0
                        || bpq.abs() <= JACOBI_TOL * (bpp * bqq).abs().sqrt()
                        || bpq * bpq <= JACOBI_TOL * small * gap
                    {
                        continue;
                    }
                    rotated = true;
                    let theta = (bqq - bpp) / (2.0 * bpq);
                    let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                    let c = 1.0 / (t * t + 1.0).sqrt();
                    let s = t * c;
                    #[allow(clippy::needless_range_loop)] // b[k][.] and b[.][k] both change
                    for k in 0..6 {
                        if k != p && k != q {
                            let (bkp, bkq) = (b[k][p], b[k][q]);
                            let (np, nq) = (c * bkp - s * bkq, s * bkp + c * bkq);
                            b[k][p] = np;
                            b[p][k] = np;
                            b[k][q] = nq;
                            b[q][k] = nq;
                        }
                    }
                    let (vp, vq) = (v[p], v[q]);
                    for k in 0..6 {
                        v[p][k] = c * vp[k] - s * vq[k];
                        v[q][k] = s * vp[k] + c * vq[k];
                    }
                    b[p][p] = bpp - t * bpq;
                    b[q][q] = bqq + t * bpq;
                    b[p][q] = 0.0;
                    b[q][p] = 0.0;
                }
            }
            if !rotated {
                if !v.iter().flatten().all(|x| x.is_finite()) {
                    break;
                }
                self.V = Matrix6::from_fn(|r, col| v[col][r]);
                return Some(Vector6::from_fn(|k, _| b[k][k]));
            }
        }
        self.V = Matrix6::identity();
        None
    }
}

impl std::fmt::Debug for VelocityQp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VelocityQp")
            .field("limits", &self.limits)
            .field("settings", &self.settings)
            .finish_non_exhaustive()
    }
}

const NNZ_P: usize = DOF * (DOF + 1) / 2;

fn upper_triangle_csc(values: Vec<f64>) -> CscMatrix<f64> {
    let mut colptr = Vec::with_capacity(DOF + 1);
    let mut rowval = Vec::with_capacity(NNZ_P);
    colptr.push(0);
    for j in 0..DOF {
        for i in 0..=j {
            rowval.push(i);
        }
        colptr.push(rowval.len());
    }
    CscMatrix::new(DOF, DOF, colptr, rowval, values)
}

/// `A = [I; -I]` (14 x 7): `A qdot + s = b`, `s >= 0` encodes `qdot <= hi`, `-qdot <= -lo`.
fn box_constraint_matrix() -> CscMatrix<f64> {
    let mut colptr = Vec::with_capacity(DOF + 1);
    let mut rowval = Vec::with_capacity(2 * DOF);
    let mut nzval = Vec::with_capacity(2 * DOF);
    colptr.push(0);
    for j in 0..DOF {
        rowval.push(j);
        nzval.push(1.0);
        rowval.push(DOF + j);
        nzval.push(-1.0);
        colptr.push(rowval.len());
    }
    CscMatrix::new(2 * DOF, DOF, colptr, rowval, nzval)
}

/// Largest speed towards a limit at distance `d` from which braking at `a` per period `dt`
/// (v, v - a dt, ...) stops within `d`: `(v + a dt / 2)^2 <= 2 a d`, i.e.
/// `v <= sqrt(2 a d) - a dt / 2` (clamped at 0). The bound is invariant under one braking step
/// (`v - a dt <= braking_speed(a, d - v dt, dt)`), so a box built from a previous command of this
/// QP on exactly integrated positions is never empty.
fn braking_speed(a: f64, d: f64, dt: f64) -> f64 {
    ((2.0 * a * d).sqrt() - 0.5 * a * dt).max(0.0)
}

fn all_finite<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> bool {
    m.iter().all(|v| v.is_finite())
}

impl VelocityQp {
    /// Validates the limits and settings and sets up the Clarabel solver once.
    pub fn new(limits: JointLimits, settings: QpSettings) -> Result<Self, QpError> {
        limits.validate()?;
        settings.validate()?;
        // A well-scaled placeholder problem: identity P, zero q, unit box.
        let mut p_values = vec![0.0; NNZ_P];
        for j in 0..DOF {
            // Diagonal entry of column j is the last of its j + 1 entries.
            if let Some(v) = p_values.get_mut(j * (j + 1) / 2 + j) {
                *v = 1.0;
            }
        }
        let P = upper_triangle_csc(p_values.clone());
        let A = box_constraint_matrix();
        let q_lin = vec![0.0; DOF];
        let b = vec![1.0; 2 * DOF];
        let cones: [SupportedConeT<f64>; 1] = [NonnegativeConeT(2 * DOF)];
        let clarabel_settings = DefaultSettings {
            verbose: false,
            presolve_enable: false,
            iterative_refinement_enable: false,
            input_sparse_dropzeros: false,
            max_iter: settings.max_iterations,
            // The answer is polished on its active set; equilibration is computed once on the
            // placeholder, so keep it off to avoid a stale scaling on every later tick.
            equilibrate_enable: false,
            ..DefaultSettings::default()
        };
        let solver = DefaultSolver::new(&P, &q_lin, &A, &b, &cones, clarabel_settings)
            .map_err(|e| QpError::Setup(e.to_string()))?;
        if !solver.is_data_update_allowed() {
            return Err(QpError::Setup(
                "Clarabel does not accept data updates with these settings".into(),
            ));
        }
        Ok(VelocityQp {
            limits,
            settings,
            solver,
            p_values,
            q_lin,
            b,
            eigen: WarmJacobi::new(),
        })
    }

    /// The limits this QP enforces.
    pub fn limits(&self) -> &JointLimits {
        &self.limits
    }

    /// The settings this QP uses.
    pub fn settings(&self) -> &QpSettings {
        &self.settings
    }

    /// Replaces the tuning (validated). The Clarabel solver is set up once, so its iteration cap
    /// stays the one given to [`VelocityQp::new`]: `settings.max_iterations` is ignored here.
    pub fn set_settings(&mut self, settings: QpSettings) -> Result<(), QpError> {
        settings.validate()?;
        self.settings = QpSettings {
            max_iterations: self.settings.max_iterations,
            ..settings
        };
        Ok(())
    }

    /// Condition number of `diag(1/L,1/L,1/L,1,1,1) J` from the eigenvalues of `J_n J_n^T`.
    fn condition_number(&mut self, J: &Jac) -> f64 {
        let mut Jn = *J;
        let inv_L = 1.0 / self.settings.characteristic_length_m;
        for mut row in Jn.row_iter_mut().take(3) {
            row *= inv_L;
        }
        let G: Matrix6<f64> = Jn * Jn.transpose();
        let eig = self
            .eigen
            .eigenvalues(&G)
            .unwrap_or_else(|| G.symmetric_eigenvalues());
        let max = eig.max();
        let min = eig.min();
        if !(max.is_finite() && min.is_finite()) || max <= 0.0 {
            return f64::INFINITY;
        }
        if min <= max * 1e-24 {
            return f64::INFINITY;
        }
        (max / min).sqrt()
    }

    /// Linear ramp 1 -> 0 between `cond_slowdown` and `cond_stop`.
    fn speed_scale(&self, cond: f64) -> f64 {
        let (a, b) = (self.settings.cond_slowdown, self.settings.cond_stop);
        if cond <= a {
            1.0
        } else if cond >= b {
            0.0
        } else {
            (b - cond) / (b - a)
        }
    }

    /// Adaptive damping lambda^2: `lambda_min^2` at or above w0, growing quadratically to
    /// `lambda_max^2` as the manipulability w falls to 0 (Chiaverini-style).
    fn damping_sq(&self, w: f64) -> f64 {
        let s = &self.settings;
        let w0 = s.manipulability_threshold;
        let lmin2 = s.damping_min * s.damping_min;
        if w >= w0 || w0 <= 0.0 {
            return lmin2;
        }
        let r = w / w0;
        let lmax2 = s.damping_max * s.damping_max;
        lmin2 + (lmax2 - lmin2) * (1.0 - r * r)
    }

    /// The per-joint box (see the module documentation).
    fn joint_box(&self, q: &Joints, qdot_prev: &Joints, dt: f64) -> Result<JointBox, QpError> {
        let l = &self.limits;
        let mut bx = JointBox {
            lo: Joints::zeros(),
            hi: Joints::zeros(),
            lo_kind: [Bound::VelocityLower; DOF],
            hi_kind: [Bound::VelocityUpper; DOF],
        };
        for i in 0..DOF {
            let vmax = l.velocity_scale * l.qd_max[i];
            let amax = l.qdd_max[i];
            let band_lo = l.q_min[i] + l.margin;
            let band_hi = l.q_max[i] - l.margin;
            let mut lo = -vmax;
            let mut hi = vmax;
            let mut lo_kind = Bound::VelocityLower;
            let mut hi_kind = Bound::VelocityUpper;
            // Position: stay in the band after the step, and never faster towards a limit than
            // the acceleration bound can stop before it. Outside the band: outward speed 0.
            let d_lo = q[i] - band_lo;
            let pos_lo = if d_lo <= 0.0 {
                0.0
            } else {
                -(d_lo / dt).min(braking_speed(amax, d_lo, dt))
            };
            let d_hi = band_hi - q[i];
            let pos_hi = if d_hi <= 0.0 {
                0.0
            } else {
                (d_hi / dt).min(braking_speed(amax, d_hi, dt))
            };
            if pos_lo > lo {
                lo = pos_lo;
                lo_kind = Bound::PositionLower;
            }
            if pos_hi < hi {
                hi = pos_hi;
                hi_kind = Bound::PositionUpper;
            }
            let acc_lo = qdot_prev[i] - amax * dt;
            let acc_hi = qdot_prev[i] + amax * dt;
            if acc_lo > lo {
                lo = acc_lo;
                lo_kind = Bound::AccelerationLower;
            }
            if acc_hi < hi {
                hi = acc_hi;
                hi_kind = Bound::AccelerationUpper;
            }
            if !(lo.is_finite() && hi.is_finite()) {
                return Err(QpError::NonFinite {
                    what: "joint velocity bounds",
                });
            }
            if lo > hi && lo - hi <= 1e-9 * (1.0 + lo.abs().max(hi.abs())) {
                // Round-off on a bound met with equality (the braking bound is exactly invariant):
                // collapse onto the bound that is not the acceleration one (position and speed
                // limits take precedence).
                let v = if matches!(lo_kind, Bound::AccelerationLower) {
                    hi
                } else {
                    lo
                };
                lo = v;
                hi = v;
            }
            if lo > hi {
                return Err(QpError::EmptyBox {
                    joint: i,
                    lower: lo,
                    upper: hi,
                });
            }
            bx.lo[i] = lo;
            bx.hi[i] = hi;
            bx.lo_kind[i] = lo_kind;
            bx.hi_kind[i] = hi_kind;
        }
        Ok(bx)
    }

    /// Solves one tick (see the module documentation for the problem).
    pub fn solve(&mut self, input: &QpInput) -> Result<QpSolution, QpError> {
        if !all_finite(&input.J) {
            return Err(QpError::NonFinite { what: "Jacobian" });
        }
        if !all_finite(&input.V_star) {
            return Err(QpError::NonFinite { what: "V*" });
        }
        if !all_finite(&input.weights) || input.weights.iter().any(|w| *w < 0.0) {
            return Err(QpError::NonFinite {
                what: "task weights (must be finite and >= 0)",
            });
        }
        if !all_finite(&input.q) || !all_finite(&input.qdot_prev) {
            return Err(QpError::NonFinite {
                what: "joint state",
            });
        }
        if !all_finite(&input.q_preferred) {
            return Err(QpError::NonFinite {
                what: "preferred posture",
            });
        }
        if !(input.dt.is_finite() && input.dt > 0.0) {
            return Err(QpError::InvalidPeriod(input.dt));
        }

        let manipulability = crate::kinematics::manipulability(&input.J);
        let condition_number = self.condition_number(&input.J);
        let speed_scale = self.speed_scale(condition_number);
        let lambda2 = self.damping_sq(manipulability);
        let mu = self.settings.null_weight;
        let qdot_null = (input.q_preferred - input.q) * self.settings.null_gain;

        // 1/2 x^T P x + c^T x with P = J^T W^2 J + (lambda^2 + mu) I,
        // c = -(J^T W^2 s V* + mu qdot_null).
        let mut WJ = input.J;
        let mut WV = input.V_star * speed_scale;
        for (k, w) in input.weights.iter().enumerate() {
            WJ.row_mut(k).scale_mut(*w);
            WV[k] *= *w;
        }
        let mut P: Mat7 = WJ.transpose() * WJ;
        for i in 0..DOF {
            P[(i, i)] += lambda2 + mu;
        }
        let c: Joints = -(WJ.transpose() * WV + qdot_null * mu);
        if !all_finite(&P) || !all_finite(&c) {
            return Err(QpError::NonFinite { what: "QP cost" });
        }

        let bx = self.joint_box(&input.q, &input.qdot_prev, input.dt)?;

        let chol = nalgebra::Cholesky::new(P)
            .ok_or_else(|| QpError::Solver("cost matrix is not positive definite".into()))?;
        let x_free = chol.solve(&(-c));
        let finish = |qdot: Joints, status: QpStatus, iterations: u32| {
            let mut active = [None; DOF];
            for (i, a) in active.iter_mut().enumerate() {
                let scale = 1.0 + bx.lo[i].abs().max(bx.hi[i].abs());
                if qdot[i] <= bx.lo[i] + 1e-9 * scale {
                    *a = Some(bx.lo_kind[i]);
                } else if qdot[i] >= bx.hi[i] - 1e-9 * scale {
                    *a = Some(bx.hi_kind[i]);
                }
            }
            QpSolution {
                qdot,
                status,
                active,
                manipulability,
                condition_number,
                speed_scale,
                iterations,
            }
        };
        if all_finite(&x_free) && (0..DOF).all(|i| x_free[i] >= bx.lo[i] && x_free[i] <= bx.hi[i]) {
            return Ok(finish(x_free, QpStatus::Unconstrained, 0));
        }

        // Interior point.
        let mut k = 0;
        for j in 0..DOF {
            for i in 0..=j {
                if let Some(v) = self.p_values.get_mut(k) {
                    *v = P[(i, j)];
                }
                k += 1;
            }
        }
        for (slot, v) in self.q_lin.iter_mut().zip(c.iter()) {
            *slot = *v;
        }
        for i in 0..DOF {
            if let Some(v) = self.b.get_mut(i) {
                *v = bx.hi[i];
            }
            if let Some(v) = self.b.get_mut(DOF + i) {
                *v = -bx.lo[i];
            }
        }
        self.solver
            .update_P(&self.p_values)
            .map_err(|e| QpError::Solver(e.to_string()))?;
        self.solver
            .update_q(&self.q_lin)
            .map_err(|e| QpError::Solver(e.to_string()))?;
        self.solver
            .update_b(&self.b)
            .map_err(|e| QpError::Solver(e.to_string()))?;
        self.solver.solve();
        let sol = &self.solver.solution;
        let iterations = sol.iterations;
        match sol.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {}
            other => return Err(QpError::Solver(format!("Clarabel status {other:?}"))),
        }
        if sol.x.len() != DOF {
            return Err(QpError::Solver(
                "Clarabel returned a wrong-sized solution".into(),
            ));
        }
        let x_ip = Joints::from_iterator(sol.x.iter().copied());
        if !all_finite(&x_ip) {
            return Err(QpError::NonFinite {
                what: "QP solution",
            });
        }
        for i in 0..DOF {
            let violation = (bx.lo[i] - x_ip[i]).max(x_ip[i] - bx.hi[i]);
            if violation > self.settings.bound_tolerance {
                return Err(QpError::BoundViolation {
                    joint: i,
                    violation,
                });
            }
        }
        let x_clamped = Joints::from_fn(|i, _| x_ip[i].clamp(bx.lo[i], bx.hi[i]));
        match polish(&P, &c, &bx, &x_clamped) {
            Some(x) => Ok(finish(x, QpStatus::Solved, iterations)),
            None => Ok(finish(x_clamped, QpStatus::SolvedApproximately, iterations)),
        }
    }
}

/// Exact optimum of the box QP from the active set suggested by an approximate solution `x`
/// (a few primal-dual active-set steps): fix the joints near a bound, solve the reduced
/// equality-constrained problem by Cholesky, and repeat with the set corrected until the KKT
/// conditions hold (free joints inside the box, multipliers of the fixed ones with the right
/// sign). Returns `None` when that does not happen within a few steps.
fn polish(P: &Mat7, c: &Joints, bx: &JointBox, x: &Joints) -> Option<Joints> {
    const FIX: f64 = 1e-6;
    // -1 fixed at the lower bound, +1 at the upper, 0 free.
    let mut set = [0i8; DOF];
    for i in 0..DOF {
        let tol = FIX * (1.0 + bx.hi[i] - bx.lo[i]);
        if x[i] - bx.lo[i] <= tol {
            set[i] = -1;
        } else if bx.hi[i] - x[i] <= tol {
            set[i] = 1;
        }
    }
    let gtol = 1e-10 * (1.0 + c.amax() + P.amax());
    for _ in 0..8 {
        let value = |i: usize| if set[i] < 0 { bx.lo[i] } else { bx.hi[i] };
        // M x = r with the fixed rows/columns replaced by identity.
        let mut M = *P;
        let mut r = -c;
        for i in (0..DOF).filter(|&i| set[i] != 0) {
            let v = value(i);
            for k in (0..DOF).filter(|&k| set[k] == 0) {
                r[k] -= P[(k, i)] * v;
            }
        }
        for i in (0..DOF).filter(|&i| set[i] != 0) {
            for k in 0..DOF {
                M[(i, k)] = 0.0;
                M[(k, i)] = 0.0;
            }
            M[(i, i)] = 1.0;
            r[i] = value(i);
        }
        let xs = nalgebra::Cholesky::new(M)?.solve(&r);
        if !all_finite(&xs) {
            return None;
        }
        // Gradient of the cost; at a lower bound optimality needs g_i >= 0, at an upper g_i <= 0.
        let g = P * xs + c;
        let mut changed = false;
        for i in 0..DOF {
            match set[i] {
                0 if xs[i] < bx.lo[i] => {
                    set[i] = -1;
                    changed = true;
                }
                0 if xs[i] > bx.hi[i] => {
                    set[i] = 1;
                    changed = true;
                }
                -1 if g[i] < -gtol && bx.lo[i] < bx.hi[i] => {
                    set[i] = 0;
                    changed = true;
                }
                1 if g[i] > gtol && bx.lo[i] < bx.hi[i] => {
                    set[i] = 0;
                    changed = true;
                }
                _ => {}
            }
        }
        if !changed {
            return Some(xs);
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::Chain;
    use crate::testing::lwr4;
    use nalgebra::Isometry3;
    use proptest::prelude::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn limits() -> JointLimits {
        let r = lwr4("lwr4");
        let spec = LimitsSpec {
            max_force_n: 20.0,
            joint_margin_rad: 0.1,
            velocity_scale: 0.5,
            workspace_min_O: nalgebra::Vector3::zeros(),
            workspace_max_O: nalgebra::Vector3::repeat(1.0),
            max_sensor_age_s: 0.1,
        };
        JointLimits::from_model(&r, &spec).unwrap()
    }

    fn posture() -> Joints {
        Joints::from_column_slice(&[0.1, 0.6, -0.2, -1.3, 0.3, 0.9, 0.2])
    }

    fn input_at(q: Joints, V: Vector6<f64>) -> QpInput {
        let chain =
            Chain::<7>::new(&lwr4("lwr4"), Isometry3::identity(), Isometry3::identity()).unwrap();
        let (_, J) = chain.fk_jacobian(&q);
        QpInput {
            J,
            V_star: V,
            weights: Vector6::repeat(1.0),
            q,
            qdot_prev: Joints::zeros(),
            q_preferred: q,
            dt: 0.001,
        }
    }

    /// Projected gradient descent on the same box QP: an independent reference.
    fn projected_gradient(P: &Mat7, c: &Joints, lo: &Joints, hi: &Joints) -> Joints {
        let L = P.symmetric_eigenvalues().max();
        let mut x = Joints::from_fn(|i, _| 0.5 * (lo[i] + hi[i]));
        for _ in 0..200_000 {
            let g = P * x + c;
            x = Joints::from_fn(|i, _| (x[i] - g[i] / L).clamp(lo[i], hi[i]));
        }
        x
    }

    /// The eigenvalues sorted, for comparison.
    fn sorted(v: Vector6<f64>) -> Vec<f64> {
        let mut v: Vec<f64> = v.iter().copied().collect();
        v.sort_by(f64::total_cmp);
        v
    }

    #[test]
    fn warm_jacobi_finds_the_eigenvalues_of_a_moving_arm_and_of_random_matrices() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut jacobi = WarmJacobi::new();
        // Random symmetric PSD matrices, one cold start each (also ill-conditioned ones: a
        // column scaled by 1e-6 gives eigenvalues 12 orders of magnitude apart).
        for k in 0..200 {
            let mut A = Matrix6::from_fn(|_, _| rng.random_range(-1.0..1.0));
            if k % 3 == 0 {
                A.column_mut(k % 6).scale_mut(1e-6);
            }
            let G = A * A.transpose();
            let mut cold = WarmJacobi::new();
            let got = sorted(cold.eigenvalues(&G).expect("converges"));
            let want = sorted(G.symmetric_eigenvalues());
            for (g, w) in got.iter().zip(&want) {
                // Relative to each eigenvalue, and to the largest for round-off (which neither
                // method resolves below about 1e-15 of it).
                assert!(
                    (g - w).abs() <= 1e-10 * w.abs() + 1e-14 * want[5],
                    "{got:?} {want:?}"
                );
            }
        }
        // An arm moving along a path: each call starts from the last eigenvectors.
        let chain =
            Chain::<7>::new(&lwr4("lwr4"), Isometry3::identity(), Isometry3::identity()).unwrap();
        let q0 = posture();
        for i in 0..3000 {
            let q = q0 + Joints::repeat(1e-3 * i as f64);
            let (_, J) = chain.fk_jacobian(&q);
            let G: Matrix6<f64> = J * J.transpose();
            let got = sorted(jacobi.eigenvalues(&G).expect("converges"));
            let want = sorted(G.symmetric_eigenvalues());
            for (g, w) in got.iter().zip(&want) {
                assert!(
                    (g - w).abs() <= 1e-11 * w.abs() + 1e-14 * want[5],
                    "tick {i}: {got:?} {want:?}"
                );
            }
        }
        // Not finite: None, and the next call starts afresh.
        let mut bad = Matrix6::identity();
        bad[(2, 3)] = f64::NAN;
        assert!(jacobi.eigenvalues(&bad).is_none());
        assert_eq!(jacobi.V, Matrix6::identity());
    }

    #[test]
    fn unconstrained_equals_damped_least_squares_closed_form() {
        let mut qp = VelocityQp::new(limits(), QpSettings::default()).unwrap();
        let q = posture();
        let V = Vector6::new(0.01, -0.005, 0.002, 0.01, 0.0, -0.01);
        let mut input = input_at(q, V);
        // 10 ms at 10 rad/s^2 from rest allows 0.1 rad/s: not binding for these few mm/s.
        input.dt = 0.01;
        let sol = qp.solve(&input).unwrap();
        assert_eq!(sol.status, QpStatus::Unconstrained);
        assert_eq!(sol.iterations, 0);
        assert!(sol.speed_scale == 1.0, "cond {}", sol.condition_number);
        // q_preferred = q: the null task pulls to qdot = 0, so the optimum is the damped
        // least-squares solution with lambda'^2 = lambda^2 + mu:
        // qdot = J^T (J J^T + lambda'^2 I)^-1 V*.
        let s = QpSettings::default();
        assert!(sol.manipulability > s.manipulability_threshold);
        let l2 = s.damping_min * s.damping_min + s.null_weight;
        let J = input.J;
        let G = J * J.transpose() + Matrix6::identity() * l2;
        let expected = J.transpose() * G.try_inverse().unwrap() * V;
        assert!(
            (sol.qdot - expected).norm() < 1e-12,
            "{}",
            sol.qdot - expected
        );
        assert!(sol.active.iter().all(|a| a.is_none()));
    }

    #[test]
    fn clarabel_agrees_with_projected_gradient_reference() {
        let mut qp = VelocityQp::new(limits(), QpSettings::default()).unwrap();
        let q = posture();
        // Demands far above the speed limits.
        let V = Vector6::new(2.0, -1.0, 0.5, 0.0, 3.0, -1.0);
        let mut input = input_at(q, V);
        input.dt = 0.01;
        input.qdot_prev = Joints::from_column_slice(&[0.3, -0.2, 0.1, 0.0, 0.2, -0.1, 0.4]);
        let sol = qp.solve(&input).unwrap();
        assert_ne!(sol.status, QpStatus::Unconstrained);
        assert!(sol.iterations > 0);
        // Rebuild the same problem independently.
        let s = QpSettings::default();
        let l2 = qp.damping_sq(sol.manipulability);
        let mut P = input.J.transpose() * input.J;
        for i in 0..DOF {
            P[(i, i)] += l2 + s.null_weight;
        }
        let c = -(input.J.transpose() * V);
        let bx = qp.joint_box(&input.q, &input.qdot_prev, input.dt).unwrap();
        let x_ref = projected_gradient(&P, &c, &bx.lo, &bx.hi);
        assert!(
            (sol.qdot - x_ref).amax() < 1e-7,
            "{} vs {}",
            sol.qdot,
            x_ref
        );
        assert_eq!(sol.status, QpStatus::Solved);
        assert!(sol.active.iter().any(|a| a.is_some()));
        // The acceleration bound (0.1 rad/s at 10 rad/s^2 over 10 ms) is tighter than the scaled
        // velocity bound everywhere here.
        for (i, a) in sol.active.iter().enumerate() {
            if let Some(b) = a {
                assert!(
                    matches!(b, Bound::AccelerationLower | Bound::AccelerationUpper),
                    "joint {i}: {b:?}"
                );
                let expect = if *b == Bound::AccelerationLower {
                    input.qdot_prev[i] - 0.1
                } else {
                    input.qdot_prev[i] + 0.1
                };
                assert!((sol.qdot[i] - expect).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn outside_the_margin_only_motion_back_inside() {
        let mut qp = VelocityQp::new(limits(), QpSettings::default()).unwrap();
        let mut q = posture();
        let l = limits();
        q[1] = l.q_max[1] - 0.05; // inside the range, outside the 0.1 rad margin
        let mut input = input_at(q, Vector6::zeros());
        // Null task pushes joint 2 further out.
        input.q_preferred = q;
        input.q_preferred[1] = l.q_max[1] + 1.0;
        input.dt = 0.01;
        let sol = qp.solve(&input).unwrap();
        assert!(sol.qdot[1] <= 0.0);
        assert_eq!(sol.active[1], Some(Bound::PositionUpper));
        // And it may move back inside.
        input.q_preferred[1] = 0.0;
        let sol = qp.solve(&input).unwrap();
        assert!(sol.qdot[1] < 0.0);
    }

    #[test]
    fn empty_box_is_a_typed_error() {
        let mut qp = VelocityQp::new(limits(), QpSettings::default()).unwrap();
        let q = posture();
        let mut input = input_at(q, Vector6::zeros());
        // Previous command 2 rad/s on joint 1: beyond the scaled speed limit (0.96 rad/s) by more
        // than one period of acceleration can recover.
        input.qdot_prev[0] = 2.0;
        match qp.solve(&input) {
            Err(QpError::EmptyBox {
                joint,
                lower,
                upper,
            }) => {
                assert_eq!(joint, 0);
                assert!((lower - (2.0 - 10.0 * 0.001)).abs() < 1e-12);
                assert!((upper - 0.5 * 110f64.to_radians()).abs() < 1e-12);
            }
            other => panic!("expected EmptyBox, got {other:?}"),
        }
    }

    #[test]
    fn non_finite_inputs_are_errors() {
        let mut qp = VelocityQp::new(limits(), QpSettings::default()).unwrap();
        let base = input_at(posture(), Vector6::zeros());
        let mut i1 = base.clone();
        i1.J[(2, 3)] = f64::NAN;
        let mut i2 = base.clone();
        i2.V_star[0] = f64::INFINITY;
        let mut i3 = base.clone();
        i3.q[6] = f64::NAN;
        let mut i4 = base.clone();
        i4.dt = 0.0;
        let mut i5 = base.clone();
        i5.qdot_prev[0] = f64::NAN;
        for i in [i1, i2, i3, i5] {
            assert!(matches!(qp.solve(&i), Err(QpError::NonFinite { .. })));
        }
        assert!(matches!(qp.solve(&i4), Err(QpError::InvalidPeriod(_))));
        let mut l = limits();
        l.qd_max[2] = f64::NAN;
        assert!(VelocityQp::new(l, QpSettings::default()).is_err());
    }

    #[test]
    fn singular_jacobian_scales_speed_to_zero() {
        let mut qp = VelocityQp::new(limits(), QpSettings::default()).unwrap();
        // Stretched arm: q = 0 is singular.
        let input = input_at(Joints::zeros(), Vector6::new(0.1, 0.0, 0.0, 0.0, 0.0, 0.0));
        let sol = qp.solve(&input).unwrap();
        assert!(sol.condition_number > 30.0);
        assert_eq!(sol.speed_scale, 0.0);
        assert!(sol.manipulability < 1e-9);
        // V* scaled to zero and q_preferred = q: no motion at all.
        assert!(sol.qdot.norm() < 1e-12);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(16))]
        /// Closed loop on exactly integrated positions, with demands far beyond the limits: the
        /// box never becomes empty and every joint stays inside the margin band.
        #[test]
        fn closed_loop_never_empties_the_box(seed in any::<u64>()) {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let l = limits();
            let mut qp = VelocityQp::new(l.clone(), QpSettings::default()).unwrap();
            let chain = Chain::<7>::new(&lwr4("lwr4"), Isometry3::identity(), Isometry3::identity()).unwrap();
            let mut q = Joints::from_fn(|i, _| rng.random_range((l.q_min[i] + 0.2)..(l.q_max[i] - 0.2)));
            let mut qdot = Joints::zeros();
            let V = Vector6::from_fn(|_, _| rng.random_range(-3.0..3.0));
            let q_pref = Joints::from_fn(|i, _| if rng.random_bool(0.5) { l.q_max[i] + 1.0 } else { l.q_min[i] - 1.0 });
            let dt = 0.01;
            for _ in 0..400 {
                let (_, J) = chain.fk_jacobian(&q);
                let sol = qp.solve(&QpInput { J, V_star: V, weights: Vector6::repeat(1.0), q, qdot_prev: qdot, q_preferred: q_pref, dt });
                prop_assert!(sol.is_ok(), "{:?}", sol);
                if let Ok(sol) = sol {
                    qdot = sol.qdot;
                    q += qdot * dt;
                }
                for i in 0..DOF {
                    prop_assert!(q[i] >= l.q_min[i] + l.margin - 1e-12 && q[i] <= l.q_max[i] - l.margin + 1e-12);
                }
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn output_always_inside_the_box(seed in any::<u64>(), v_scale in 0.0f64..5.0, dt in 0.0005f64..0.05) {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let l = limits();
            let mut qp = VelocityQp::new(l.clone(), QpSettings::default()).unwrap();
            let q = Joints::from_fn(|i, _| rng.random_range((l.q_min[i] + 0.3)..(l.q_max[i] - 0.3)));
            let V = Vector6::from_fn(|_, _| rng.random_range(-1.0..1.0) * v_scale);
            let mut input = input_at(q, V);
            input.dt = dt;
            input.qdot_prev = Joints::from_fn(|i, _| rng.random_range(-0.4..0.4) * l.qd_max[i]);
            input.q_preferred = Joints::from_fn(|i, _| rng.random_range(l.q_min[i]..l.q_max[i]));
            let sol = qp.solve(&input).unwrap();
            let bx = qp.joint_box(&input.q, &input.qdot_prev, dt).unwrap();
            for i in 0..DOF {
                prop_assert!(sol.qdot[i] >= bx.lo[i] && sol.qdot[i] <= bx.hi[i]);
                prop_assert!(sol.qdot[i].abs() <= l.velocity_scale * l.qd_max[i]);
                prop_assert!((sol.qdot[i] - input.qdot_prev[i]).abs() <= l.qdd_max[i] * dt + 1e-12);
                let q_next = input.q[i] + sol.qdot[i] * dt;
                prop_assert!(q_next >= l.q_min[i] + l.margin - 1e-12);
                prop_assert!(q_next <= l.q_max[i] - l.margin + 1e-12);
            }
            // Independent optimality certificate (KKT of the box QP, q_preferred as given).
            let s = QpSettings::default();
            let mut P = input.J.transpose() * input.J;
            for i in 0..DOF {
                P[(i, i)] += qp.damping_sq(sol.manipulability) + s.null_weight;
            }
            let c = -(input.J.transpose() * (V * sol.speed_scale)
                + (input.q_preferred - input.q) * (s.null_gain * s.null_weight));
            let g = P * sol.qdot + c;
            let tol = 1e-8 * (1.0 + g.amax());
            for i in 0..DOF {
                let at_lo = sol.qdot[i] <= bx.lo[i] + 1e-12;
                let at_hi = sol.qdot[i] >= bx.hi[i] - 1e-12;
                if !at_lo && !at_hi {
                    prop_assert!(g[i].abs() < tol, "joint {i} free with gradient {}", g[i]);
                } else if at_lo && !at_hi {
                    prop_assert!(g[i] > -tol);
                } else if at_hi && !at_lo {
                    prop_assert!(g[i] < tol);
                }
            }
        }
    }
}
