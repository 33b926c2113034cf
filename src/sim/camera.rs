//! Synthetic eye-in-hand camera: renders what the calibrated camera sees of the foam's top face
//! and of the marker dots glued on it (the images the vision pipeline of eq. 17 step 1 runs on).
//!
//! Model: pinhole with Brown-Conrady distortion (k1 k2 p1 p2 k3, OpenCV convention: z forward,
//! x right, y down). The foam's top face `z = h` of the object frame O is ray-cast per pixel
//! (rays precomputed once by undistorting every pixel centre), with a light value-noise texture
//! attached to the surface; elsewhere a darker background. Each dot is drawn as the projection of
//! its circular outline (cv::projectPoints, with distortion), filled anti-aliased; then Gaussian
//! blur and Gaussian noise from a seeded ChaCha8 RNG (deterministic per seed).
#![allow(non_snake_case)]

use nalgebra::{Isometry3, Point3, Vector3};
use opencv::core::{self, Mat, Point, Point2d, Point3d, Scalar, Size, Vector};
use opencv::prelude::*;
use opencv::{calib3d, imgproc};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::cell::GrayImage;
use crate::plan::model::CameraCalibration;
use crate::vision::{camera_matrix, dist_coeffs, from_mat, validate_calibration, VisionError};

/// The foam block: pose of O in W and its size (length x, width y, height z = h), metres. The top
/// face is `0 <= x <= size.x, 0 <= y <= size.y, z = size.z` in O.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TopSurface {
    pub X_WO: Isometry3<f64>,
    pub size: Vector3<f64>,
}

/// Appearance of the synthetic images (grey levels 0..255).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderOptions {
    /// Mean grey level of the foam's top face.
    pub foam_level: f64,
    /// Peak amplitude of the foam's surface texture (grey levels).
    pub texture_amplitude: f64,
    /// Cell size of the value-noise texture on the surface (m).
    pub texture_cell_m: f64,
    /// Grey level where the top face is not in view.
    pub background_level: f64,
    /// Grey level of the dots.
    pub dot_level: f64,
    /// Standard deviation of the Gaussian blur (px); 0 disables it.
    pub blur_sigma_px: f64,
    /// Standard deviation of the additive Gaussian noise (grey levels); 0 disables it.
    pub noise_sigma: f64,
    /// Number of outline points projected per dot.
    pub outline_points: usize,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            foam_level: 190.0,
            texture_amplitude: 10.0,
            texture_cell_m: 0.002,
            background_level: 70.0,
            dot_level: 35.0,
            blur_sigma_px: 0.8,
            noise_sigma: 2.0,
            outline_points: 48,
        }
    }
}

/// Sub-pixel bits used by fillConvexPoly.
const SHIFT: i32 = 4;
/// Closest distance in front of the camera at which a dot outline point is drawn (m).
const NEAR_M: f64 = 1e-3;

/// The synthetic camera. Holds its buffers between frames.
pub struct Renderer {
    cam: CameraCalibration,
    opts: RenderOptions,
    rng: ChaCha8Rng,
    noise: Option<Normal<f64>>,
    texture_salt: u64,
    /// Undistorted normalized ray (x/z, y/z) of every pixel centre, row-major.
    rays: Vec<[f64; 2]>,
    /// Square of the largest normalized radius seen by the image (with a margin): beyond it the
    /// distortion polynomial is not trusted (it can fold far points back into the image).
    max_r2: f64,
    K: Mat,
    dist: Mat,
    canvas: Mat,
    blurred: Mat,
    obj_C: Vector<Point3d>,
    img_px: Vector<Point2d>,
    poly: Vector<Point>,
    zero3: Mat,
}

impl Renderer {
    /// A renderer for camera `cam` whose texture and noise are determined by `seed`.
    pub fn new(cam: &CameraCalibration, seed: u64) -> Result<Renderer, VisionError> {
        Self::with_options(cam, seed, RenderOptions::default())
    }

    /// As [`Renderer::new`] with explicit appearance.
    pub fn with_options(
        cam: &CameraCalibration,
        seed: u64,
        opts: RenderOptions,
    ) -> Result<Renderer, VisionError> {
        validate_calibration(cam)?;
        let levels = [
            opts.foam_level,
            opts.background_level,
            opts.dot_level,
            opts.texture_amplitude,
        ];
        if levels
            .iter()
            .any(|v| !(v.is_finite() && (0.0..=255.0).contains(v)))
            || !(opts.texture_cell_m.is_finite() && opts.texture_cell_m > 0.0)
            || !(opts.blur_sigma_px.is_finite() && (0.0..=50.0).contains(&opts.blur_sigma_px))
            || !(opts.noise_sigma.is_finite() && opts.noise_sigma >= 0.0)
            || !(8..=1024).contains(&opts.outline_points)
        {
            return Err(VisionError::InvalidInput(format!(
                "render options out of range: {opts:?}"
            )));
        }
        let noise = if opts.noise_sigma > 0.0 {
            Some(
                Normal::new(0.0, opts.noise_sigma)
                    .map_err(|e| VisionError::InvalidInput(e.to_string()))?,
            )
        } else {
            None
        };
        let K = camera_matrix(cam)?;
        let dist = dist_coeffs(cam)?;
        let (w, h) = (cam.width as usize, cam.height as usize);
        let mut px: Vector<Point2d> = Vector::with_capacity(w * h);
        for r in 0..h {
            for c in 0..w {
                px.push(Point2d::new(c as f64, r as f64));
            }
        }
        let mut und: Vector<Point2d> = Vector::new();
        let criteria =
            core::TermCriteria::new(core::TermCriteria_COUNT + core::TermCriteria_EPS, 50, 1e-6)?;
        calib3d::undistort_points_iter(
            &px,
            &mut und,
            &K,
            &dist,
            &core::no_array(),
            &core::no_array(),
            criteria,
        )?;
        let rays: Vec<[f64; 2]> = und.iter().map(|p| [p.x, p.y]).collect();
        if rays.len() != w * h || rays.iter().flatten().any(|v| !v.is_finite()) {
            return Err(VisionError::InvalidCalibration(
                "the distortion model cannot be inverted over the image".into(),
            ));
        }
        let r2_edge = rays
            .iter()
            .map(|p| p[0] * p[0] + p[1] * p[1])
            .fold(0.0_f64, f64::max);
        let rows = i32::try_from(h).map_err(|_| VisionError::InvalidInput("height".into()))?;
        let cols = i32::try_from(w).map_err(|_| VisionError::InvalidInput("width".into()))?;
        let canvas = Mat::new_rows_cols_with_default(rows, cols, core::CV_8UC1, Scalar::all(0.0))?;
        Ok(Renderer {
            cam: cam.clone(),
            opts,
            rng: ChaCha8Rng::seed_from_u64(seed),
            noise,
            texture_salt: splitmix64(seed ^ 0x5EED_F0A4),
            rays,
            max_r2: r2_edge * 1.2 * 1.2,
            K,
            dist,
            canvas,
            blurred: Mat::default(),
            obj_C: Vector::new(),
            img_px: Vector::new(),
            poly: Vector::new(),
            zero3: Mat::from_slice(&[0.0_f64; 3])?.try_clone()?,
        })
    }

    /// Renders one frame seen from camera pose `X_WC` (pose of the camera in W): the top face of
    /// `top`, the dots centred at `dots_W` (on the top face, diameter `dot_diameter_m`), blur
    /// and noise. Dots behind the camera, outside the field of view or off-image are skipped.
    pub fn render(
        &mut self,
        X_WC: &Isometry3<f64>,
        top: &TopSurface,
        dots_W: &[Point3<f64>],
        dot_diameter_m: f64,
    ) -> Result<GrayImage, VisionError> {
        if !iso_finite(X_WC) || !iso_finite(&top.X_WO) {
            return Err(VisionError::InvalidInput("poses must be finite".into()));
        }
        if top.size.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
            return Err(VisionError::InvalidInput(
                "top surface size must be finite and positive".into(),
            ));
        }
        if !(dot_diameter_m.is_finite() && dot_diameter_m > 0.0) {
            return Err(VisionError::InvalidInput(
                "dot diameter must be finite and positive".into(),
            ));
        }
        if dots_W
            .iter()
            .any(|p| p.coords.iter().any(|v| !v.is_finite()))
        {
            return Err(VisionError::InvalidInput(
                "dot positions must be finite".into(),
            ));
        }
        self.draw_surface(X_WC, top)?;
        self.draw_dots(X_WC, top, dots_W, dot_diameter_m)?;
        if self.opts.blur_sigma_px > 0.0 {
            imgproc::gaussian_blur(
                &self.canvas,
                &mut self.blurred,
                Size::new(0, 0),
                self.opts.blur_sigma_px,
                self.opts.blur_sigma_px,
                core::BORDER_REPLICATE,
            )?;
        } else {
            self.canvas.copy_to(&mut self.blurred)?;
        }
        let mut img = from_mat(&self.blurred)?;
        if let Some(noise) = self.noise {
            for v in img.data.iter_mut() {
                let n = noise.sample(&mut self.rng);
                *v = (*v as f64 + n).round().clamp(0.0, 255.0) as u8;
            }
        }
        Ok(img)
    }

    /// Ray-casts the top face z = h of O for every pixel.
    fn draw_surface(&mut self, X_WC: &Isometry3<f64>, top: &TopSurface) -> Result<(), VisionError> {
        let X_OC = top.X_WO.inverse() * X_WC;
        let o = X_OC.translation.vector;
        let R = X_OC.rotation.to_rotation_matrix();
        let (c0, c1, c2) = (
            R.matrix().column(0).into_owned(),
            R.matrix().column(1).into_owned(),
            R.matrix().column(2).into_owned(),
        );
        let (lx, ly, hz) = (top.size.x, top.size.y, top.size.z);
        let above = o.z > hz;
        let bg = self.opts.background_level;
        let (foam, amp) = (self.opts.foam_level, self.opts.texture_amplitude);
        let inv_cell = 1.0 / self.opts.texture_cell_m;
        let salt = self.texture_salt;
        let buf = self.canvas.data_bytes_mut()?;
        for (v, ray) in buf.iter_mut().zip(self.rays.iter()) {
            let mut level = bg;
            if above {
                // d_O = R_OC (x, y, 1)
                let dz = c0.z * ray[0] + c1.z * ray[1] + c2.z;
                if dz < -1e-12 {
                    let t = (hz - o.z) / dz;
                    let px = o.x + t * (c0.x * ray[0] + c1.x * ray[1] + c2.x);
                    let py = o.y + t * (c0.y * ray[0] + c1.y * ray[1] + c2.y);
                    if (0.0..=lx).contains(&px) && (0.0..=ly).contains(&py) {
                        level = foam + amp * value_noise(px * inv_cell, py * inv_cell, salt);
                    }
                }
            }
            *v = level.round().clamp(0.0, 255.0) as u8;
        }
        Ok(())
    }

    /// Projects each dot's circular outline (in the top face's plane) and fills it.
    fn draw_dots(
        &mut self,
        X_WC: &Isometry3<f64>,
        top: &TopSurface,
        dots_W: &[Point3<f64>],
        dot_diameter_m: f64,
    ) -> Result<(), VisionError> {
        let X_CW = X_WC.inverse();
        let R_WO = top.X_WO.rotation;
        let (u_W, v_W) = (R_WO * Vector3::x(), R_WO * Vector3::y());
        let r = dot_diameter_m / 2.0;
        let n = self.opts.outline_points;
        let (w, h) = (self.cam.width as f64, self.cam.height as f64);
        let scale = (1 << SHIFT) as f64;
        let color = Scalar::all(self.opts.dot_level);
        for p_W in dots_W {
            let p_C = X_CW * p_W;
            if p_C.z <= NEAR_M {
                continue;
            }
            let (xn, yn) = (p_C.x / p_C.z, p_C.y / p_C.z);
            if xn * xn + yn * yn > self.max_r2 {
                continue;
            }
            self.obj_C.clear();
            let mut behind = false;
            for k in 0..n {
                let a = std::f64::consts::TAU * k as f64 / n as f64;
                let q_C = X_CW * (p_W + r * (a.cos() * u_W + a.sin() * v_W));
                if q_C.z <= NEAR_M {
                    behind = true;
                    break;
                }
                self.obj_C.push(Point3d::new(q_C.x, q_C.y, q_C.z));
            }
            if behind {
                continue;
            }
            calib3d::project_points_def(
                &self.obj_C,
                &self.zero3,
                &self.zero3,
                &self.K,
                &self.dist,
                &mut self.img_px,
            )?;
            let (mut xmin, mut xmax, mut ymin, mut ymax) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
            self.poly.clear();
            let mut ok = true;
            for q in self.img_px.iter() {
                if !(q.x.is_finite() && q.y.is_finite()) || q.x.abs() > 1e6 || q.y.abs() > 1e6 {
                    ok = false;
                    break;
                }
                xmin = xmin.min(q.x);
                xmax = xmax.max(q.x);
                ymin = ymin.min(q.y);
                ymax = ymax.max(q.y);
                self.poly.push(Point::new(
                    (q.x * scale).round() as i32,
                    (q.y * scale).round() as i32,
                ));
            }
            if !ok || xmax < -1.0 || ymax < -1.0 || xmin > w || ymin > h {
                continue;
            }
            imgproc::fill_convex_poly(
                &mut self.canvas,
                &self.poly,
                color,
                imgproc::LINE_AA,
                SHIFT,
            )?;
        }
        Ok(())
    }
}

fn iso_finite(X: &Isometry3<f64>) -> bool {
    X.translation
        .vector
        .iter()
        .chain(X.rotation.coords.iter())
        .all(|v| v.is_finite())
}

fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Pseudo-random value in [-1, 1] attached to the integer lattice cell (i, j).
fn lattice(i: i64, j: i64, salt: u64) -> f64 {
    let hsh = splitmix64((i as u64).wrapping_mul(0x9E37_79B1) ^ (j as u64).rotate_left(32) ^ salt);
    (hsh >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
}

/// Smooth value noise in [-1, 1] at lattice coordinates (x, y): bilinear with smoothstep.
fn value_noise(x: f64, y: f64, salt: u64) -> f64 {
    let (fx, fy) = (x.floor(), y.floor());
    let (i, j) = (fx as i64, fy as i64);
    let (tx, ty) = (x - fx, y - fy);
    let (sx, sy) = (tx * tx * (3.0 - 2.0 * tx), ty * ty * (3.0 - 2.0 * ty));
    let a = lattice(i, j, salt);
    let b = lattice(i + 1, j, salt);
    let c = lattice(i, j + 1, salt);
    let d = lattice(i + 1, j + 1, salt);
    let top = a + (b - a) * sx;
    let bot = c + (d - c) * sx;
    top + (bot - top) * sy
}
