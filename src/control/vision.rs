//! Vision controller, geometry only (paper Section IV-B-3, eqs. 17-19).
//!
//! From the dot centres detected in the distorted image: undistort and normalize with the
//! intrinsics (eq. 17, A = K^-1 after removing distortion), reconstruct each dot on the top surface
//! z = h of O from the camera pose X_OC (step 3), keep the dots ahead of the tool, fit a straight
//! line through them (step 4), shift it by the marker offset onto the cut line, build the vision
//! frame (step 5) and compare it with the desired frame of C at the same x: dp_y = p_y^d - p_y^v
//! (eq. 18), dR = R^d (R^v)^T (eq. 19).
#![allow(non_snake_case)]

use nalgebra::{Isometry3, Point3, Vector2, Vector3};

use crate::plan::model::{CameraCalibration, Plan};
use crate::trajectory::{desired_frame, Curve};

/// Half-width of the band around the planned curve (after the marker offset) inside which a dot
/// is considered part of the cut's marker row (m). Larger than any deformation the pull causes.
pub const LATERAL_GATE_M: f64 = 0.02;

/// Why no fresh correction could be computed from an image.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum VisionError {
    #[error("{got} usable dots ahead of the tool, {need} needed")]
    TooFewPoints { got: usize, need: usize },
    #[error("the fitted line is degenerate (dots coincide or run across the feed)")]
    DegenerateLine,
    #[error("the camera pose or the image points are not finite")]
    NonFinite,
}

/// One fresh vision correction (eqs. 18-19), everything in O.
#[derive(Debug, Clone, PartialEq)]
pub struct VisionCorrection {
    /// Exposure time of the image (s).
    pub t_s: f64,
    /// x of point i where the frames are compared.
    pub x_i: f64,
    /// dp_y = p_y^d - p_y^v at x_i (eq. 18).
    pub dp_y: f64,
    /// Rotation vector of dR = R^d (R^v)^T (eq. 19).
    pub dR: Vector3<f64>,
    /// The vision-extracted cut-line points on the top surface (dots shifted by -offset).
    pub cut_points_O: Vec<[f64; 3]>,
}

/// Remove the lens distortion (OpenCV model k1, k2, p1, p2, k3) from a pixel and normalize it:
/// returns (x, y) with (x, y, 1) = A (u, v, 1) on the undistorted image (eq. 17, A = K^-1).
/// Fixed-point iteration as in OpenCV's undistortPoints, run to convergence (<= 50 iterations).
pub fn normalize_pixel(cam: &CameraCalibration, u: f64, v: f64) -> Option<Vector2<f64>> {
    if !(cam.fx.is_finite() && cam.fy.is_finite() && cam.fx != 0.0 && cam.fy != 0.0) {
        return None;
    }
    let [k1, k2, p1, p2, k3] = cam.distortion;
    let xd = (u - cam.cx) / cam.fx;
    let yd = (v - cam.cy) / cam.fy;
    let (mut x, mut y) = (xd, yd);
    for _ in 0..50 {
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        if radial.abs() < 1e-12 {
            return None;
        }
        let dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
        let dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
        let nx = (xd - dx) / radial;
        let ny = (yd - dy) / radial;
        let step = (nx - x).abs() + (ny - y).abs();
        x = nx;
        y = ny;
        if step < 1e-15 {
            break;
        }
    }
    (x.is_finite() && y.is_finite()).then(|| Vector2::new(x, y))
}

/// The OpenCV forward model: a point in the camera frame to a distorted pixel (None behind the
/// camera). Inverse of [`normalize_pixel`] composed with the ray; used by tests and by callers that
/// predict where a dot should appear.
pub fn project(cam: &CameraCalibration, p_C: &Vector3<f64>) -> Option<[f64; 2]> {
    if p_C.z <= 0.0 {
        return None;
    }
    let [k1, k2, p1, p2, k3] = cam.distortion;
    let (x, y) = (p_C.x / p_C.z, p_C.y / p_C.z);
    let r2 = x * x + y * y;
    let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
    let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
    let yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
    Some([cam.fx * xd + cam.cx, cam.fy * yd + cam.cy])
}

/// Step 3: the point of the top surface z = h (in O) seen along the normalized ray (x, y, 1) of the
/// camera at X_OC. None when the ray does not hit the plane in front of the camera.
pub fn reconstruct_on_plane(
    X_OC: &Isometry3<f64>,
    ray: &Vector2<f64>,
    h: f64,
) -> Option<Point3<f64>> {
    let d = X_OC.rotation * Vector3::new(ray.x, ray.y, 1.0);
    let o = X_OC.translation.vector;
    if d.z.abs() < 1e-12 {
        return None;
    }
    let lambda = (h - o.z) / d.z;
    if !(lambda.is_finite() && lambda > 0.0) {
        return None;
    }
    Some(Point3::from(o + d * lambda))
}

/// Step 4: total-least-squares line through points of the x-y plane: (centroid, unit direction).
pub fn fit_line(points: &[Vector2<f64>]) -> Option<(Vector2<f64>, Vector2<f64>)> {
    if points.len() < 2 {
        return None;
    }
    let n = points.len() as f64;
    let c = points.iter().fold(Vector2::zeros(), |a, p| a + p) / n;
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for p in points {
        let d = p - c;
        sxx += d.x * d.x;
        sxy += d.x * d.y;
        syy += d.y * d.y;
    }
    // principal axis angle of the 2x2 scatter matrix
    let angle = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    let spread = sxx + syy;
    if !(spread.is_finite() && spread > 1e-18) {
        return None;
    }
    Some((c, Vector2::new(angle.cos(), angle.sin())))
}

/// The geometry of the vision controller for one plan.
#[derive(Debug, Clone)]
pub struct VisionGeometry {
    cam: CameraCalibration,
    h: f64,
    offset: f64,
    spacing: f64,
    look_min: f64,
    look_max: f64,
    min_points: usize,
    theta: f64,
    /// Half the blade's thickness: the face the camera sees lies this far beside the plane the
    /// kinematics put the blade in.
    half_thickness: f64,
    /// Radius of a marker dot (m).
    dot_radius: f64,
}

/// The foot line is looked for this far behind the kinematic foot, along the feed (m): clear of
/// the leading edge's rise (and of the foot's position error along the feed) in front, within
/// the plate's width behind.
pub const FOOT_BEHIND_M: (f64, f64) = (2.0e-3, 20.0e-3);
/// Half-width of the band around the kinematic face line inside which a foot candidate counts
/// (m): more than the camera's and the blade's mounting errors. Narrowed to half the gap between
/// the line and the dots' rims when the dot row is closer than that.
pub const FOOT_GATE_M: f64 = 5.0e-3;
/// Margin around the image box of the foot window within which candidates are reconstructed
/// (px): the lens distortion bends the window's edges by less.
pub const FOOT_BOX_MARGIN_PX: f64 = 8.0;
/// Least number of foot candidates for a measurement of the blade's offset.
pub const FOOT_MIN_POINTS: usize = 5;
/// The tip must be this far below the top face for the plate to stand in it (m).
pub const FOOT_MIN_DEPTH_M: f64 = 1.0e-3;

/// The blade as the camera sees it against the blade the kinematics give: the lateral offset (along y_T, m) of the foot line
/// seen in the image from the foot line of the kinematics, and the number of points it rests on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FootSeen {
    pub offset_m: f64,
    pub points: usize,
}

impl VisionGeometry {
    pub fn new(plan: &Plan) -> Self {
        let look = &plan.vision.lookahead_m;
        let look_min = look.iter().copied().fold(f64::INFINITY, f64::min);
        let look_max = look.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let (look_min, look_max) = if look_min.is_finite() && look_max.is_finite() {
            (look_min, look_max)
        } else {
            (0.0, 0.05)
        };
        Self {
            cam: plan.calibration.camera.clone(),
            h: plan.object.size.z,
            offset: plan.object.markers.offset_m,
            spacing: plan.object.markers.spacing_m.abs(),
            look_min,
            look_max,
            min_points: plan.vision.min_points.max(2),
            theta: plan.cutting_angle_rad,
            half_thickness: 0.5 * plan.object.material.blade_thickness_m.max(0.0),
            dot_radius: 0.5 * plan.object.markers.diameter_m.max(0.0),
        }
    }

    /// The blade's foot seen in the image against the foot the kinematics give: `foot_px` the
    /// foot detector's candidates (distorted pixels, [`crate::blade_foot`]), X_OC and X_OT the
    /// camera and the blade as the calibration and the measured joints put them at the
    /// exposure. Each candidate is reconstructed on the top face (eq. 17, step 3, as the dots
    /// are) and kept if it lies [`FOOT_BEHIND_M`] behind the kinematic foot (where the edge
    /// crosses z = h) and within [`FOOT_GATE_M`] of the kinematic line of the plate's face toward
    /// the camera. The offset is the median of the kept candidates' distances from that line,
    /// along y_T. Seen through the same X_OC as the dots, it carries the same error of the
    /// camera's mounting (and of the joint zeros and the blade's mounting between the camera and
    /// the blade): subtracting it from the dots puts them where they are relative to the real
    /// blade. None when the tip is not in the block or too few candidates are kept.
    pub fn foot_offset(
        &self,
        foot_px: &[[f64; 2]],
        X_OC: &Isometry3<f64>,
        X_OT: &Isometry3<f64>,
    ) -> Option<FootSeen> {
        let p_T = X_OT.translation.vector;
        let (x_T, y_T, z_T) = (
            X_OT.rotation * Vector3::x(),
            X_OT.rotation * Vector3::y(),
            X_OT.rotation * Vector3::z(),
        );
        let in_block = p_T.z < self.h - FOOT_MIN_DEPTH_M;
        if !in_block || z_T.z > -1e-3 {
            return None;
        }
        // The edge runs from the tip along -z_T: it crosses the top face here.
        let foot = p_T + (-z_T) * ((self.h - p_T.z) / -z_T.z);
        let feed = Vector3::new(x_T.x, x_T.y, 0.0);
        let feed = feed.try_normalize(1e-9)?;
        let side = (X_OC.translation.vector - p_T).dot(&y_T).signum();
        let face = side * self.half_thickness;
        // Never as far out as the dots' rims (rising steps too), however close the row is.
        let gate = FOOT_GATE_M.min(0.5 * (self.offset.abs() - self.dot_radius));
        // The window's corners on the top face, in the image: candidates well outside their box
        // are not undistorted at all (most are other rising steps, e.g. the dots' rims).
        let X_CO = X_OC.inverse();
        let mut corners = Vec::with_capacity(4);
        for behind in [FOOT_BEHIND_M.0, FOOT_BEHIND_M.1] {
            for d in [-gate, gate] {
                let p = foot - feed * behind + y_T * (face + d);
                corners.push(project(&self.cam, &(X_CO * Point3::from(p)).coords)?);
            }
        }
        let (mut u0, mut u1, mut v0, mut v1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for [u, v] in &corners {
            u0 = u0.min(*u - FOOT_BOX_MARGIN_PX);
            u1 = u1.max(*u + FOOT_BOX_MARGIN_PX);
            v0 = v0.min(*v - FOOT_BOX_MARGIN_PX);
            v1 = v1.max(*v + FOOT_BOX_MARGIN_PX);
        }
        let mut lateral: Vec<f64> = foot_px
            .iter()
            .filter(|&&[u, v]| u >= u0 && u <= u1 && v >= v0 && v <= v1)
            .filter_map(|&[u, v]| {
                let ray = normalize_pixel(&self.cam, u, v)?;
                let P = reconstruct_on_plane(X_OC, &ray, self.h)?.coords;
                let behind = -(P - foot).dot(&feed);
                let d = (P - foot).dot(&y_T) - face;
                (behind >= FOOT_BEHIND_M.0 && behind <= FOOT_BEHIND_M.1 && d.abs() <= gate)
                    .then_some(d)
            })
            .filter(|d| d.is_finite())
            .collect();
        if lateral.len() < FOOT_MIN_POINTS {
            return None;
        }
        lateral.sort_by(f64::total_cmp);
        let n = lateral.len();
        let median = if n % 2 == 1 {
            lateral[n / 2]
        } else {
            0.5 * (lateral[n / 2 - 1] + lateral[n / 2])
        };
        Some(FootSeen {
            offset_m: median,
            points: n,
        })
    }

    /// Height of the block's top face in O (m).
    pub fn top_height(&self) -> f64 {
        self.h
    }

    /// Largest lookahead distance (m).
    pub fn lookahead_max(&self) -> f64 {
        self.look_max
    }

    /// Eqs. 17-19 for one image: `points_px` (all detected dots, distorted pixels), the camera pose
    /// X_OC at the exposure, and the arc length `s_tool` of the tool point along C. With
    /// `blade_shift` (the seen-minus-kinematic offset of the blade, a horizontal vector in O from
    /// [`Self::foot_offset`]), the reconstructed dots are moved by its opposite first. With
    /// `opening` (the cut's opening the controller's model predicts at each dot, and whether the
    /// pull is on), each dot is moved back by the shift of its side
    /// ([`crate::control::opening::OpeningEstimate::dot_shift`]) before the line is fitted.
    #[allow(clippy::too_many_arguments)]
    pub fn correction(
        &self,
        curve: &Curve,
        t_s: f64,
        points_px: &[[f64; 2]],
        X_OC: &Isometry3<f64>,
        s_tool: f64,
        blade_shift: Option<Vector3<f64>>,
        opening: Option<(&crate::control::opening::OpeningEstimate, bool)>,
    ) -> Result<VisionCorrection, VisionError> {
        let finite_pose = X_OC.translation.vector.iter().all(|v| v.is_finite())
            && X_OC.rotation.coords.iter().all(|v| v.is_finite());
        if !finite_pose || !s_tool.is_finite() {
            return Err(VisionError::NonFinite);
        }
        let lo = self.look_min - 0.5 * self.spacing;
        let hi = self.look_max + 0.5 * self.spacing;
        let mut dots: Vec<(f64, Vector2<f64>)> = Vec::new();
        for &[u, v] in points_px {
            if !(u.is_finite() && v.is_finite()) {
                continue;
            }
            let Some(ray) = normalize_pixel(&self.cam, u, v) else {
                continue;
            };
            let Some(mut P) = reconstruct_on_plane(X_OC, &ray, self.h) else {
                continue;
            };
            // Where the dot lies relative to the blade as the camera sees it (see
            // [`Self::foot_offset`]).
            if let Some(b) = &blade_shift {
                P -= Vector3::new(b.x, b.y, 0.0);
            }
            // Cut-line estimate with the planned normal, to locate the dot along C.
            let c = P.coords - curve.left_normal(P.x) * self.offset;
            if c.x < curve.x_start() || c.x > curve.x_end() {
                continue;
            }
            if (c.y - curve.y(c.x)).abs() > LATERAL_GATE_M {
                continue;
            }
            let s_dot = curve.arc_length(c.x);
            // The dot moved with its side of the opened cut: back onto where it was placed.
            if let Some((model, pulling)) = opening {
                P -= curve.left_normal(c.x) * model.dot_shift(s_dot, pulling);
            }
            let ahead = s_dot - s_tool;
            if ahead >= lo && ahead <= hi {
                dots.push((ahead, Vector2::new(P.x, P.y)));
            }
        }
        if dots.len() < self.min_points {
            return Err(VisionError::TooFewPoints {
                got: dots.len(),
                need: self.min_points,
            });
        }
        dots.sort_by(|a, b| a.0.total_cmp(&b.0));
        let pts: Vec<Vector2<f64>> = dots.iter().map(|d| d.1).collect();
        let (centroid, mut dir) = fit_line(&pts).ok_or(VisionError::DegenerateLine)?;
        let t0 = curve.tangent(centroid.x);
        if dir.x * t0.x + dir.y * t0.y < 0.0 {
            dir = -dir;
        }
        if dir.x < 1e-6 {
            return Err(VisionError::DegenerateLine);
        }
        // Left normal of the fitted line; the cut line is the dot line shifted by -offset on it.
        let left = Vector2::new(-dir.y, dir.x);
        let shift = -left * self.offset;
        let cut_points_O: Vec<[f64; 3]> = pts
            .iter()
            .map(|p| {
                let q = p - left * (left.dot(&(p - centroid))) + shift;
                [q.x, q.y, self.h]
            })
            .collect();
        let first = pts.first().ok_or(VisionError::DegenerateLine)? + shift;
        let x_i = first.x;
        let base = centroid + shift;
        let y_v = base.y + (x_i - base.x) * dir.y / dir.x;
        let slope_v = dir.y / dir.x;
        let X_d = desired_frame(curve, x_i, self.h, self.theta);
        let R_v = crate::trajectory::curve_rotation(slope_v)
            * crate::trajectory::cutting_tilt(self.theta);
        let dp_y = X_d.translation.y - y_v;
        let dR = (X_d.rotation.to_rotation_matrix() * R_v.inverse()).scaled_axis();
        if !(dp_y.is_finite() && dR.iter().all(|v| v.is_finite())) {
            return Err(VisionError::NonFinite);
        }
        Ok(VisionCorrection {
            t_s,
            x_i,
            dp_y,
            dR,
            cut_points_O,
        })
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::plan::model::CurveSpec;
    use nalgebra::{Translation3, UnitQuaternion};

    pub(crate) fn camera() -> CameraCalibration {
        CameraCalibration {
            width: 1280,
            height: 960,
            fx: 1100.0,
            fy: 1090.0,
            cx: 640.0,
            cy: 480.0,
            distortion: [-0.25, 0.08, 0.001, -0.0005, -0.01],
            X_FC: Isometry3::identity(),
        }
    }

    #[test]
    fn undistort_inverts_the_opencv_model() {
        let cam = camera();
        for &(x, y) in &[(0.0, 0.0), (0.2, -0.1), (-0.3, 0.25), (0.4, 0.3)] {
            let px = project(&cam, &Vector3::new(x, y, 1.0)).expect("in front");
            let n = normalize_pixel(&cam, px[0], px[1]).expect("converges");
            assert!(
                (n.x - x).abs() < 1e-10 && (n.y - y).abs() < 1e-10,
                "{x} {y} -> {n}"
            );
        }
    }

    #[test]
    fn line_fit_recovers_a_known_line() {
        let a = 0.3f64;
        let pts: Vec<Vector2<f64>> = (0..5)
            .map(|i| Vector2::new(0.1 + 0.01 * i as f64, 0.02 + a.tan() * 0.01 * i as f64))
            .collect();
        let (c, d) = fit_line(&pts).expect("line");
        assert!(
            (d.y.atan2(d.x).abs() - a).abs() < 1e-12
                || (d.y.atan2(d.x) + std::f64::consts::PI - a).abs() < 1e-12
        );
        assert!((c - Vector2::new(0.12, 0.02 + a.tan() * 0.02)).norm() < 1e-14);
        assert!(fit_line(&[Vector2::new(1.0, 1.0), Vector2::new(1.0, 1.0)]).is_none());
    }

    fn geometry(offset: f64) -> VisionGeometry {
        VisionGeometry {
            cam: camera(),
            h: 0.1,
            offset,
            spacing: 0.01,
            look_min: 0.01,
            look_max: 0.04,
            min_points: 3,
            theta: 0.3,
            half_thickness: 0.25e-3,
            dot_radius: 2e-3,
        }
    }

    /// Camera 0.25 m above the top, looking down (z_C = -z_O), slightly tilted.
    fn camera_pose(x: f64, y: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(x, y, 0.35),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
                * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.1),
        )
    }

    #[test]
    fn shifted_and_rotated_line_gives_eq18_and_eq19() {
        // planned straight curve y = 0.1; the real cut line is y = 0.1 + d + tan(delta) (x - 0.1).
        let curve = Curve::new(&CurveSpec {
            coefficients: vec![0.1],
            x_start_m: 0.0,
            x_end_m: 0.2,
        })
        .expect("curve");
        let (d, delta, offset) = (0.004f64, 0.05f64, 0.01);
        let X_OC = camera_pose(0.12, 0.1);
        let geo = geometry(offset);
        let left = Vector3::new(-delta.sin(), delta.cos(), 0.0);
        let mut px = Vec::new();
        for i in 0..12 {
            let x = 0.06 + 0.01 * i as f64;
            let cut = Vector3::new(x, 0.1 + d + delta.tan() * (x - 0.1), 0.1);
            let dot = cut + left * offset;
            let p_C = X_OC.inverse_transform_point(&Point3::from(dot)).coords;
            px.push(project(&camera(), &p_C).expect("visible"));
        }
        // tool at x = 0.08: s_tool = 0.08; dots 0.09 .. 0.125 ahead are used.
        let c = geo
            .correction(&curve, 1.0, &px, &X_OC, 0.08, None, None)
            .expect("correction");
        assert_eq!(c.cut_points_O.len(), 4);
        // dots at x_dot = x - offset sin(delta): the first used cut point is near x = 0.09.
        let truth_y = 0.1 + d + delta.tan() * (c.x_i - 0.1);
        assert!((c.dp_y - (0.1 - truth_y)).abs() < 1e-9, "dp_y = {}", c.dp_y);
        // dR = R_d R_v^T = RotZ(-delta) (the cutting angle cancels).
        assert!(
            (c.dR - Vector3::new(0.0, 0.0, -delta)).norm() < 1e-9,
            "dR = {}",
            c.dR
        );
        for p in &c.cut_points_O {
            let y = 0.1 + d + delta.tan() * (p[0] - 0.1);
            assert!((p[1] - y).abs() < 1e-9);
            assert!((p[2] - 0.1).abs() < 1e-15);
        }
        // Too few dots ahead: typed error.
        let e = geo.correction(&curve, 1.0, &px[..3], &X_OC, 0.08, None, None);
        assert!(matches!(e, Err(VisionError::TooFewPoints { .. })));
        let e = geo.correction(&curve, 1.0, &px, &X_OC, f64::NAN, None, None);
        assert_eq!(e, Err(VisionError::NonFinite));
    }

    /// The pull opens the cut and the dots move with their side by half the opening (the
    /// simulated material's law, at the depth the cut reached): fitted as they are seen, the line
    /// is off by that much and turned where the depth changes along the cut; with the opening
    /// estimate, eqs. 18-19 give the true line's dp_y and dR again.
    #[test]
    fn dots_moved_by_the_opening_cut_are_moved_back_before_the_line_is_fitted() {
        let curve = Curve::new(&CurveSpec {
            coefficients: vec![0.1],
            x_start_m: 0.0,
            x_end_m: 0.2,
        })
        .expect("curve");
        // The paper's block and pull on the straight curve y = 0.1 (s = x): 8 N on 20 kPa over
        // 100 mm open the cut by 4 mm sqrt(D / 100 mm).
        let mut plan = crate::testing::sim_plan();
        plan.object.material.stiffness_n_per_m2 = 20_000.0;
        plan.pull.wrench_O = nalgebra::Vector6::new(0.0, 8.0, 0.0, 0.0, 0.0, 0.0);
        let offset = 0.01;
        plan.object.markers.offset_m = offset;
        let depth = |s: f64| 0.010 + 0.3 * s;
        let mut opening = crate::control::opening::OpeningEstimate::new(&plan, 0.2);
        // The depth reached at the dots (in the middle of the estimate's 1 mm bins), after a
        // first passage ran out through the curve's end.
        let xs: Vec<f64> = (0..12).map(|i| 0.0655 + 0.01 * i as f64).collect();
        opening.record_edge(0.2, 1e-6, 0.2);
        for &x in &xs {
            opening.record(x, depth(x));
        }
        let d = 0.002;
        let X_OC = camera_pose(0.12, 0.1);
        let geo = geometry(offset);
        let mut px = Vec::new();
        for &x in &xs {
            let half = 0.5 * crate::cut_opening::opening_m(8.0, 20_000.0, 0.1, depth(x));
            let dot = Vector3::new(x, 0.1 + d + offset + half, 0.1);
            let p_C = X_OC.inverse_transform_point(&Point3::from(dot)).coords;
            px.push(project(&camera(), &p_C).expect("visible"));
        }
        let blind = geo
            .correction(&curve, 1.0, &px, &X_OC, 0.08, None, None)
            .expect("correction");
        let seen = geo
            .correction(&curve, 1.0, &px, &X_OC, 0.08, None, Some((&opening, true)))
            .expect("correction");
        // The true cut line is y = 0.1 + d: dp_y = -d, no turn.
        assert!((seen.dp_y + d).abs() < 1e-9, "dp_y = {}", seen.dp_y);
        // (dR's angle comes through a rotation matrix: ~sqrt(eps) near zero.)
        assert!(seen.dR.norm() < 1e-7, "dR = {}", seen.dR);
        // Blind, the dots 35-45 mm deep put the line 1.1-1.3 mm beside the cut, turned.
        let err = -d - blind.dp_y;
        assert!(err > 1.0e-3 && err < 1.4e-3, "blind error {err}");
        assert!(blind.dR.z.abs() > 1e-3, "blind dR = {}", blind.dR);
    }

    /// The camera's mounting error moves the dots and the blade's foot alike in what the
    /// controller reconstructs: the seen-minus-kinematic foot offset measures it and, taken out
    /// of the dots, leaves eq. 18's dp_y free of it. The world: the paper's plan and camera, the
    /// blade exactly on the cut line (true dp_y = 0) at 5 and 60 mm deep; the controller's
    /// camera off by up to 2 mm and 0.5 deg in several directions (the model mismatch's bounds).
    /// A pure lateral error cancels (within 0.05 mm); the others shrink by a third or more
    /// (from 0.75 to 0.46 mm for 1.2 mm along x_C and 1.4 mm along z_C with a 0.5 deg turn, to
    /// 0.02-0.11 mm where the error is mostly lateral).
    #[test]
    fn the_seen_foot_removes_the_camera_mounting_error_from_dp_y() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tasks/foam-block.yaml");
        let plan = crate::plan::load(&path).expect("paper plan loads");
        let geo = VisionGeometry::new(&plan);
        let cam = plan.calibration.camera.clone();
        let h = plan.object.size.z;
        let curve = Curve::new(&plan.curve).expect("curve");
        let X_TC = plan.calibration.cell.X_FT_cutter.inverse() * cam.X_FC;
        let errors = [
            (Vector3::new(0.0, 2e-3, 0.0), Vector3::zeros()),
            (Vector3::new(0.0, 2e-3, 0.0), Vector3::new(0.5, 0.0, 0.0)),
            (Vector3::new(0.0, -2e-3, 0.0), Vector3::new(-0.3, 0.2, 0.3)),
            (
                Vector3::new(1.2e-3, 0.8e-3, -1.4e-3),
                Vector3::new(0.0, 0.4, -0.3),
            ),
            (Vector3::new(1.2e-3, 0.8e-3, -1.4e-3), Vector3::zeros()),
        ];
        for depth in [0.005, 0.06] {
            for (k, (t, r)) in errors.iter().enumerate() {
                let x = 0.08;
                let X_OT = desired_frame(&curve, x, h - depth, plan.cutting_angle_rad);
                let X_OC_true = X_OT * X_TC;
                let err = Isometry3::from_parts(
                    Translation3::from(*t),
                    UnitQuaternion::from_scaled_axis(*r * 1f64.to_radians()),
                );
                // What the controller believes: its calibrated mounting, the real one being off.
                let X_OC = X_OC_true * err.inverse();
                let px_of = |p: Vector3<f64>| {
                    let q = X_OC_true.inverse_transform_point(&Point3::from(p)).coords;
                    project(&cam, &q).expect("in front")
                };
                let dots: Vec<[f64; 2]> = (0..8)
                    .map(|i| {
                        let xd = x + 0.005 + 0.01 * i as f64;
                        let c = Vector3::new(xd, curve.y(xd), h);
                        px_of(c + curve.left_normal(xd) * plan.object.markers.offset_m)
                    })
                    .collect();
                // The real foot line: the plate's face toward the camera on the top face.
                let p_T = X_OT.translation.vector;
                let (x_T, y_T, z_T) = (
                    X_OT.rotation * Vector3::x(),
                    X_OT.rotation * Vector3::y(),
                    X_OT.rotation * Vector3::z(),
                );
                let side = (X_OC_true.translation.vector - p_T).dot(&y_T).signum();
                let foot = p_T - z_T * ((h - p_T.z) / -z_T.z)
                    + y_T * (side * 0.5 * plan.object.material.blade_thickness_m);
                let back = Vector3::new(x_T.x, x_T.y, 0.0).normalize();
                let feet: Vec<[f64; 2]> = (0..30)
                    .map(|i| px_of(foot - back * (0.003 + 0.0005 * i as f64)))
                    .collect();
                let s_tool = curve.arc_length(x);
                let blind = geo
                    .correction(&curve, 1.0, &dots, &X_OC, s_tool, None, None)
                    .unwrap();
                let seen = geo
                    .foot_offset(&feet, &X_OC, &X_OT)
                    .expect("the foot is seen");
                assert_eq!(seen.points, 30);
                let fixed = geo
                    .correction(
                        &curve,
                        1.0,
                        &dots,
                        &X_OC,
                        s_tool,
                        Some(y_T * seen.offset_m),
                        None,
                    )
                    .unwrap();
                assert!(
                    blind.dp_y.abs() > 0.3e-3,
                    "depth {depth}, error {k}: the mounting error shows in dp_y ({})",
                    blind.dp_y
                );
                // A lateral shift of the camera cancels. What is left of the others is the part
                // of the error that differs between the dots' lines of sight and the foot's: a
                // translation along the rays (reconstructed on the plane through rays of
                // different slopes: the dots lie 15 mm nearer the camera's side than the foot)
                // and a rotation about the vertical (the dots ahead of the foot, on a lever).
                let bound = if k == 0 {
                    0.05e-3
                } else {
                    0.65 * blind.dp_y.abs() + 0.05e-3
                };
                assert!(
                    fixed.dp_y.abs() < bound,
                    "depth {depth}, error {k}: dp_y {} after the foot's {} (blind {})",
                    fixed.dp_y,
                    seen.offset_m,
                    blind.dp_y
                );
                // Nothing near the foot: no measurement.
                assert!(geo.foot_offset(&dots, &X_OC, &X_OT).is_none());
            }
        }
        // A tip above the top face has no foot.
        let X_OT = desired_frame(&curve, 0.08, h + 0.01, plan.cutting_angle_rad);
        assert!(geo
            .foot_offset(&[[320.0, 300.0]; 10], &(X_OT * X_TC), &X_OT)
            .is_none());
    }
}
