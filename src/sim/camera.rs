//! Synthetic eye-in-hand camera: renders what the calibrated camera sees of the foam's top face
//! and of the marker dots glued on it (the images the vision pipeline of eq. 17 step 1 runs on).
//!
//! Model: pinhole with Brown-Conrady distortion (k1 k2 p1 p2 k3, OpenCV convention: z forward,
//! x right, y down). The foam's top face `z = h` of the object frame O is a plane, so the map
//! pixel -> surface point is, on undistorted normalized coordinates (x, y), the homography
//! `p_O = o + t R_OC (x, y, 1)` with `t = (h - o_z) / (R_OC (x, y, 1))_z`. The undistorted rays are
//! precomputed once (pixel centres and the corners of an 8x8-pixel block grid); per frame the
//! homography is evaluated exactly at the block corners and centres only, and bilinearly
//! interpolated inside blocks where the centre check shows it is linear to 1/20 px (exactly
//! per pixel elsewhere, e.g. near the horizon). The surface carries a light value-noise texture,
//! precomputed once as a periodic tile indexed by surface coordinates (nearest texel, 1/8 of a
//! texture cell); elsewhere a darker background. Each dot is drawn as the projection of its
//! circular outline (cv::projectPoints, with distortion), filled anti-aliased; then Gaussian blur
//! (cv::GaussianBlur) and additive Gaussian noise. The noise is drawn once at construction from
//! a seeded ChaCha8 RNG into a bank of two frames of rounded samples; each frame reads a window of
//! one frame's length at an offset drawn from the same RNG (deterministic per seed; within a
//! frame the samples are independent, across frames the windows differ with probability
//! 1 - 1/(2 w h)).
#![allow(non_snake_case)]

use nalgebra::{Isometry3, Point3, Vector3};
use opencv::core::{self, Mat, Point, Point2d, Point3d, Scalar, Size, Vector};
use opencv::prelude::*;
use opencv::{calib3d, imgproc};
use rand::{Rng, SeedableRng};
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
/// Side of the blocks over which the surface coordinates are interpolated (px).
const BLOCK: usize = 8;
/// Largest interpolation error of the surface point at a block centre, in pixels of the local
/// footprint; blocks beyond it are ray-cast per pixel.
const INTERP_TOL_PX: f64 = 0.05;
/// Texels per texture cell (per axis) of the precomputed texture tile.
const TEXELS_PER_CELL: usize = 8;
/// Texture cells per tile side: the texture repeats every `TILE_CELLS * texture_cell_m`.
const TILE_CELLS: usize = 128;
/// Texels per tile side (a power of two, so that wrapping is a mask).
const TILE: usize = TEXELS_PER_CELL * TILE_CELLS;
const TILE_MASK: usize = TILE - 1;
/// Frames of noise held in the bank.
const NOISE_FRAMES: usize = 2;

/// The synthetic camera. Holds its precomputed rays, texture and noise, and its buffers.
pub struct Renderer {
    cam: CameraCalibration,
    opts: RenderOptions,
    rng: ChaCha8Rng,
    /// Undistorted normalized ray (x/z, y/z) of every pixel centre, row-major.
    rays: Vec<[f64; 2]>,
    /// Undistorted rays of the block corners (pixel (BLOCK gx, BLOCK gy)), row-major over
    /// `(grid_w + 1) x (grid_h + 1)`; None where the undistortion did not converge.
    grid_rays: Vec<Option<[f64; 2]>>,
    grid_w: usize,
    grid_h: usize,
    /// Surface point (texel units) of each block corner in the current frame.
    grid_uv: Vec<Option<[f64; 2]>>,
    /// Texture tile: grey level `foam + amplitude * value_noise` at texel centres, row-major
    /// (index `TILE * b + a` for texel column a along O's x and row b along O's y).
    texture: Box<[u8; TILE * TILE]>,
    /// Rounded Gaussian noise samples, `NOISE_FRAMES * w * h` of them (empty without noise).
    noise_bank: Vec<i16>,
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
    outline: Vec<Point3d>,
    drawn: Vec<usize>,
    zero3: Mat,
}

/// Undistorts pixel points (OpenCV iterative inverse of Brown-Conrady) to normalized (x, y).
fn undistort_all(px: &Vector<Point2d>, K: &Mat, dist: &Mat) -> Result<Vec<[f64; 2]>, VisionError> {
    let mut und: Vector<Point2d> = Vector::new();
    let criteria =
        core::TermCriteria::new(core::TermCriteria_COUNT + core::TermCriteria_EPS, 50, 1e-6)?;
    calib3d::undistort_points_iter(
        px,
        &mut und,
        K,
        dist,
        &core::no_array(),
        &core::no_array(),
        criteria,
    )?;
    Ok(und.iter().map(|p| [p.x, p.y]).collect())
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
        let K = camera_matrix(cam)?;
        let dist = dist_coeffs(cam)?;
        let (w, h) = (cam.width as usize, cam.height as usize);
        let mut px: Vector<Point2d> = Vector::with_capacity(w * h);
        for r in 0..h {
            for c in 0..w {
                px.push(Point2d::new(c as f64, r as f64));
            }
        }
        let rays = undistort_all(&px, &K, &dist)?;
        if rays.len() != w * h || rays.iter().flatten().any(|v| !v.is_finite()) {
            return Err(VisionError::InvalidCalibration(
                "the distortion model cannot be inverted over the image".into(),
            ));
        }
        let (grid_w, grid_h) = (w.div_ceil(BLOCK), h.div_ceil(BLOCK));
        let mut gpx: Vector<Point2d> = Vector::with_capacity((grid_w + 1) * (grid_h + 1));
        for gy in 0..=grid_h {
            for gx in 0..=grid_w {
                gpx.push(Point2d::new((gx * BLOCK) as f64, (gy * BLOCK) as f64));
            }
        }
        let grid_rays: Vec<Option<[f64; 2]>> = undistort_all(&gpx, &K, &dist)?
            .into_iter()
            .map(|p| p.iter().all(|v| v.is_finite()).then_some(p))
            .collect();
        if grid_rays.len() != (grid_w + 1) * (grid_h + 1) {
            return Err(VisionError::InvalidCalibration(
                "the distortion model cannot be inverted over the block grid".into(),
            ));
        }
        let r2_edge = rays
            .iter()
            .map(|p| p[0] * p[0] + p[1] * p[1])
            .fold(0.0_f64, f64::max);
        let rows = i32::try_from(h).map_err(|_| VisionError::InvalidInput("height".into()))?;
        let cols = i32::try_from(w).map_err(|_| VisionError::InvalidInput("width".into()))?;
        let canvas = Mat::new_rows_cols_with_default(rows, cols, core::CV_8UC1, Scalar::all(0.0))?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let noise_bank = if opts.noise_sigma > 0.0 {
            let normal = Normal::new(0.0, opts.noise_sigma)
                .map_err(|e| VisionError::InvalidInput(e.to_string()))?;
            (0..NOISE_FRAMES * w * h)
                .map(|_| {
                    let n: f64 = normal.sample(&mut rng);
                    n.round().clamp(-255.0, 255.0) as i16
                })
                .collect()
        } else {
            Vec::new()
        };
        let texture = texture_tile(&opts, splitmix64(seed ^ 0x5EED_F0A4))?;
        Ok(Renderer {
            cam: cam.clone(),
            opts,
            rng,
            rays,
            grid_rays,
            grid_w,
            grid_h,
            grid_uv: vec![None; (grid_w + 1) * (grid_h + 1)],
            texture,
            noise_bank,
            max_r2: r2_edge * 1.2 * 1.2,
            K,
            dist,
            canvas,
            blurred: Mat::default(),
            obj_C: Vector::new(),
            img_px: Vector::new(),
            poly: Vector::new(),
            outline: Vec::new(),
            drawn: Vec::new(),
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
        let src = if self.opts.blur_sigma_px > 0.0 {
            imgproc::gaussian_blur(
                &self.canvas,
                &mut self.blurred,
                Size::new(0, 0),
                self.opts.blur_sigma_px,
                self.opts.blur_sigma_px,
                core::BORDER_REPLICATE,
            )?;
            &self.blurred
        } else {
            &self.canvas
        };
        let bank = &self.noise_bank;
        if bank.is_empty() {
            return from_mat(src);
        }
        if src.typ() != core::CV_8UC1 || !src.is_continuous() {
            return Err(VisionError::InvalidInput(
                "blurred canvas is not a continuous 8-bit image".into(),
            ));
        }
        let src = src.data_bytes()?;
        let n = src.len();
        if bank.len() < n {
            return Err(VisionError::InvalidInput(
                "noise bank smaller than the image".into(),
            ));
        }
        // Window of n samples starting at a random offset of the (cyclic) bank.
        let start = self.rng.random_range(0..bank.len());
        let first = (bank.len() - start).min(n);
        let mut data = vec![0u8; n];
        let (d0, d1) = data.split_at_mut(first);
        let (s0, s1) = src.split_at(first);
        add_noise(d0, s0, &bank[start..start + first]);
        add_noise(d1, s1, &bank[..n - first]);
        Ok(GrayImage {
            width: self.cam.width,
            height: self.cam.height,
            data,
        })
    }

    /// Writes the top face z = h of O (textured) and the background into the canvas.
    fn draw_surface(&mut self, X_WC: &Isometry3<f64>, top: &TopSurface) -> Result<(), VisionError> {
        let (w, h) = (self.cam.width as usize, self.cam.height as usize);
        let X_OC = top.X_WO.inverse() * X_WC;
        let bg = self.opts.background_level.round().clamp(0.0, 255.0) as u8;
        let buf = self.canvas.data_bytes_mut()?;
        if buf.len() != w * h {
            return Err(VisionError::InvalidInput("canvas size".into()));
        }
        let hz = top.size.z;
        if X_OC.translation.vector.z <= hz {
            // Below (or in) the plane of the top face: it cannot be seen.
            buf.fill(bg);
            return Ok(());
        }
        let texels_per_m = TEXELS_PER_CELL as f64 / self.opts.texture_cell_m;
        let map = SurfaceMap::new(&X_OC, hz, texels_per_m);
        let (lu, lv) = (top.size.x * texels_per_m, top.size.y * texels_per_m);
        let inside = |q: &[f64; 2]| (0.0..=lu).contains(&q[0]) && (0.0..=lv).contains(&q[1]);
        for (uv, ray) in self.grid_uv.iter_mut().zip(self.grid_rays.iter()) {
            *uv = ray.and_then(|r| map.hit(r));
        }
        let tex = &*self.texture;
        let gw1 = self.grid_w + 1;
        for by in 0..self.grid_h {
            for bx in 0..self.grid_w {
                let (x0, y0) = (bx * BLOCK, by * BLOCK);
                let corner = |dx: usize, dy: usize| {
                    self.grid_uv
                        .get((by + dy) * gw1 + bx + dx)
                        .copied()
                        .flatten()
                };
                let corners = (corner(0, 0), corner(1, 0), corner(0, 1), corner(1, 1));
                let full = x0 + BLOCK <= w && y0 + BLOCK <= h;
                let linear = match corners {
                    (Some(a), Some(b), Some(c), Some(d)) if full => {
                        let centre = self
                            .rays
                            .get((y0 + BLOCK / 2) * w + x0 + BLOCK / 2)
                            .and_then(|r| map.hit(*r));
                        centre
                            .filter(|e| {
                                // Squared distances (no sqrt per block).
                                let sq = |x: f64, y: f64| x * x + y * y;
                                let err2 = sq(
                                    0.25 * (a[0] + b[0] + c[0] + d[0]) - e[0],
                                    0.25 * (a[1] + b[1] + c[1] + d[1]) - e[1],
                                );
                                let footprint2 = sq(b[0] - a[0], b[1] - a[1])
                                    .min(sq(c[0] - a[0], c[1] - a[1]))
                                    / (BLOCK * BLOCK) as f64;
                                err2 <= INTERP_TOL_PX * INTERP_TOL_PX * footprint2
                            })
                            .map(|_| (a, b, c, d))
                    }
                    _ => None,
                };
                let Some((a, b, c, d)) = linear else {
                    // Exact ray cast per pixel.
                    for y in y0..(y0 + BLOCK).min(h) {
                        for x in x0..(x0 + BLOCK).min(w) {
                            let i = y * w + x;
                            let level = match self.rays.get(i).and_then(|r| map.hit(*r)) {
                                Some(q) if inside(&q) => texel(tex, q[0], q[1]),
                                _ => bg,
                            };
                            if let Some(v) = buf.get_mut(i) {
                                *v = level;
                            }
                        }
                    }
                    continue;
                };
                let all_in = [a, b, c, d].iter().all(inside);
                // The interpolated patch lies in the convex hull of its corners, so if they are
                // all beyond one edge of the face, so is the whole block.
                let all_out = [a, b, c, d].iter().all(|q| q[0] < 0.0)
                    || [a, b, c, d].iter().all(|q| q[0] > lu)
                    || [a, b, c, d].iter().all(|q| q[1] < 0.0)
                    || [a, b, c, d].iter().all(|q| q[1] > lv);
                let step = 1.0 / BLOCK as f64;
                for j in 0..BLOCK {
                    let row0 = (y0 + j) * w + x0;
                    let Some(row) = buf.get_mut(row0..row0 + BLOCK) else {
                        continue;
                    };
                    if all_out {
                        row.fill(bg);
                        continue;
                    }
                    let t = j as f64 * step;
                    let l = [a[0] + t * (c[0] - a[0]), a[1] + t * (c[1] - a[1])];
                    let r = [b[0] + t * (d[0] - b[0]), b[1] + t * (d[1] - b[1])];
                    let (du, dv) = ((r[0] - l[0]) * step, (r[1] - l[1]) * step);
                    let (mut u, mut v) = (l[0], l[1]);
                    if all_in {
                        // Fixed point (16 fractional bits) modulo the tile: wrapping u32
                        // arithmetic is exact modulo 2^32 = 2^6 tiles.
                        let (mut uf, mut vf) = (to_fixed(u), to_fixed(v));
                        let (duf, dvf) = (step_fixed(du), step_fixed(dv));
                        for p in row.iter_mut() {
                            let a = (uf >> FRAC_BITS) as usize & TILE_MASK;
                            let b = (vf >> FRAC_BITS) as usize & TILE_MASK;
                            *p = tex[(b << TILE_BITS) | a];
                            uf = uf.wrapping_add(duf);
                            vf = vf.wrapping_add(dvf);
                        }
                    } else {
                        for p in row.iter_mut() {
                            *p = if inside(&[u, v]) {
                                texel(tex, u, v)
                            } else {
                                bg
                            };
                            u += du;
                            v += dv;
                        }
                    }
                }
            }
        }
        Ok(())
    }

    /// Projects each dot's circular outline (in the top face's plane) and fills it. All the
    /// outlines are projected by one cv::projectPoints call.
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
        self.obj_C.clear();
        self.drawn.clear();
        'dots: for (i, p_W) in dots_W.iter().enumerate() {
            let p_C = X_CW * p_W;
            if p_C.z <= NEAR_M {
                continue;
            }
            let (xn, yn) = (p_C.x / p_C.z, p_C.y / p_C.z);
            if xn * xn + yn * yn > self.max_r2 {
                continue;
            }
            self.outline.clear();
            for k in 0..n {
                let a = std::f64::consts::TAU * k as f64 / n as f64;
                let q_C = X_CW * (p_W + r * (a.cos() * u_W + a.sin() * v_W));
                if q_C.z <= NEAR_M {
                    continue 'dots;
                }
                self.outline.push(Point3d::new(q_C.x, q_C.y, q_C.z));
            }
            for o in &self.outline {
                self.obj_C.push(*o);
            }
            self.drawn.push(i);
        }
        if self.drawn.is_empty() {
            return Ok(());
        }
        calib3d::project_points_def(
            &self.obj_C,
            &self.zero3,
            &self.zero3,
            &self.K,
            &self.dist,
            &mut self.img_px,
        )?;
        if self.img_px.len() != self.drawn.len() * n {
            return Err(VisionError::InvalidInput(
                "projectPoints returned a wrong number of points".into(),
            ));
        }
        for d in 0..self.drawn.len() {
            let (mut xmin, mut xmax, mut ymin, mut ymax) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
            self.poly.clear();
            let mut ok = true;
            for k in d * n..(d + 1) * n {
                let q = self.img_px.get(k)?;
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

/// The map pixel -> top face (a homography on undistorted coordinates): for the normalized ray
/// (x, y, 1) in C, `d_O = R_OC (x, y, 1)`, `t = (h - o_z) / d_z`, `p_O = o + t d_O` (m), returned
/// in texel units; None if the ray does not descend onto the plane.
struct SurfaceMap {
    o: Vector3<f64>,
    c0: Vector3<f64>,
    c1: Vector3<f64>,
    c2: Vector3<f64>,
    hz: f64,
    k: f64,
}

impl SurfaceMap {
    fn new(X_OC: &Isometry3<f64>, hz: f64, texels_per_m: f64) -> SurfaceMap {
        let R = X_OC.rotation.to_rotation_matrix();
        let m = R.matrix();
        SurfaceMap {
            o: X_OC.translation.vector,
            c0: m.column(0).into_owned(),
            c1: m.column(1).into_owned(),
            c2: m.column(2).into_owned(),
            hz,
            k: texels_per_m,
        }
    }

    #[inline]
    fn hit(&self, ray: [f64; 2]) -> Option<[f64; 2]> {
        let (x, y) = (ray[0], ray[1]);
        let dz = self.c0.z * x + self.c1.z * y + self.c2.z;
        if dz < -1e-12 {
            let t = (self.hz - self.o.z) / dz;
            let px = self.o.x + t * (self.c0.x * x + self.c1.x * y + self.c2.x);
            let py = self.o.y + t * (self.c0.y * x + self.c1.y * y + self.c2.y);
            let q = [px * self.k, py * self.k];
            q.iter().all(|v| v.is_finite()).then_some(q)
        } else {
            None
        }
    }
}

/// Fractional bits of the fixed-point texel coordinates.
const FRAC_BITS: u32 = 16;
const TILE_BITS: u32 = TILE.trailing_zeros();

/// Texel coordinate u >= 0 as fixed point modulo the tile.
#[inline]
fn to_fixed(u: f64) -> u32 {
    (u.rem_euclid(TILE as f64) * (1u32 << FRAC_BITS) as f64) as u32
}

/// Texel step (any sign) as a wrapping fixed-point increment.
#[inline]
fn step_fixed(d: f64) -> u32 {
    (d * (1u32 << FRAC_BITS) as f64).round() as i64 as u32
}

/// Nearest texel of the tile at surface point (u, v) >= 0 in texel units (wraps periodically).
#[inline]
fn texel(tex: &[u8; TILE * TILE], u: f64, v: f64) -> u8 {
    let (a, b) = ((u as usize) & TILE_MASK, (v as usize) & TILE_MASK);
    tex[(b << TILE_BITS) | a]
}

/// `dst = clamp(src + noise, 0, 255)` elementwise.
fn add_noise(dst: &mut [u8], src: &[u8], noise: &[i16]) {
    for ((d, s), q) in dst.iter_mut().zip(src).zip(noise) {
        *d = (*s as i16 + *q).clamp(0, 255) as u8;
    }
}

/// The texture tile: `foam + amplitude * value_noise` sampled at the texel centres, rounded.
fn texture_tile(opts: &RenderOptions, salt: u64) -> Result<Box<[u8; TILE * TILE]>, VisionError> {
    let lat = lattice_table(salt);
    let mut tex = vec![0u8; TILE * TILE];
    for (b, row) in tex.chunks_exact_mut(TILE).enumerate() {
        let y = (b as f64 + 0.5) / TEXELS_PER_CELL as f64;
        for (a, v) in row.iter_mut().enumerate() {
            let x = (a as f64 + 0.5) / TEXELS_PER_CELL as f64;
            let level = opts.foam_level + opts.texture_amplitude * value_noise(&lat, x, y);
            *v = level.round().clamp(0.0, 255.0) as u8;
        }
    }
    tex.into_boxed_slice()
        .try_into()
        .map_err(|_| VisionError::InvalidInput("texture tile size".into()))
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

/// The lattice values of one period, row-major (`TILE_CELLS * j + i`).
fn lattice_table(salt: u64) -> Vec<f64> {
    (0..TILE_CELLS * TILE_CELLS)
        .map(|k| lattice((k % TILE_CELLS) as i64, (k / TILE_CELLS) as i64, salt))
        .collect()
}

/// Smooth value noise in [-1, 1] at lattice coordinates (x, y) >= 0: bilinear with smoothstep
/// between the lattice values, periodic with period `TILE_CELLS` in both axes.
fn value_noise(lat: &[f64], x: f64, y: f64) -> f64 {
    let (fx, fy) = (x.floor(), y.floor());
    let (i, j) = (fx as usize % TILE_CELLS, fy as usize % TILE_CELLS);
    let (i1, j1) = ((i + 1) % TILE_CELLS, (j + 1) % TILE_CELLS);
    let (tx, ty) = (x - fx, y - fy);
    let (sx, sy) = (tx * tx * (3.0 - 2.0 * tx), ty * ty * (3.0 - 2.0 * ty));
    let at = |i: usize, j: usize| lat.get(j * TILE_CELLS + i).copied().unwrap_or(0.0);
    let a = at(i, j);
    let b = at(i1, j);
    let c = at(i, j1);
    let d = at(i1, j1);
    let top = a + (b - a) * sx;
    let bot = c + (d - c) * sx;
    top + (bot - top) * sy
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::undistort_points_cv;
    use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion};

    fn calib(distortion: [f64; 5]) -> CameraCalibration {
        CameraCalibration {
            width: 640,
            height: 480,
            fx: 600.0,
            fy: 590.0,
            cx: 322.5,
            cy: 236.0,
            distortion,
            X_FC: Isometry3::identity(),
        }
    }

    fn look_at(eye: Vector3<f64>, target: Vector3<f64>) -> Isometry3<f64> {
        let z = (target - eye).normalize();
        let x = z.cross(&Vector3::z()).normalize();
        let y = z.cross(&x);
        let R = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
        Isometry3::from_parts(
            Translation3::from(eye),
            UnitQuaternion::from_rotation_matrix(&R),
        )
    }

    fn top() -> TopSurface {
        TopSurface {
            X_WO: Isometry3::translation(0.1, -0.05, 0.0),
            size: Vector3::new(0.4, 0.2, 0.05),
        }
    }

    /// Per-pixel reference: OpenCV undistortion of every pixel centre, the ray/plane intersection
    /// in O by hand and the continuous texture `foam + amplitude * value_noise(p / cell)`.
    /// None where the pixel does not see the top face.
    fn reference(
        cam: &CameraCalibration,
        opts: &RenderOptions,
        seed: u64,
        X_WC: &Isometry3<f64>,
        top: &TopSurface,
    ) -> Vec<Option<f64>> {
        let px: Vec<[f64; 2]> = (0..cam.height)
            .flat_map(|r| (0..cam.width).map(move |c| [c as f64, r as f64]))
            .collect();
        let und = undistort_points_cv(cam, &px).unwrap();
        let lat = lattice_table(splitmix64(seed ^ 0x5EED_F0A4));
        let X_OC = top.X_WO.inverse() * X_WC;
        und.iter()
            .map(|n| {
                let d_O = X_OC.rotation * Vector3::new(n[0], n[1], 1.0);
                let o = X_OC.translation.vector;
                if d_O.z >= 0.0 || o.z <= top.size.z {
                    return None;
                }
                let p = o + d_O * ((top.size.z - o.z) / d_O.z);
                let on = (0.0..=top.size.x).contains(&p.x) && (0.0..=top.size.y).contains(&p.y);
                on.then(|| {
                    let c = opts.texture_cell_m;
                    opts.foam_level + opts.texture_amplitude * value_noise(&lat, p.x / c, p.y / c)
                })
            })
            .collect()
    }

    #[test]
    fn interpolated_surface_matches_the_exact_ray_cast() {
        // Noise, blur and dots off: the image is the surface alone. Nearest texel (1/8 cell,
        // offset <= 1/16 cell per axis) on value noise of slope <= 3 amplitude per cell: error
        // <= 3 * 10 * 2/16 = 3.75 grey levels, plus 0.5 for rounding.
        let opts = RenderOptions {
            blur_sigma_px: 0.0,
            noise_sigma: 0.0,
            ..RenderOptions::default()
        };
        let scenes = [
            // Oblique, strongly distorted, face edges in view (the benchmark's scene).
            (
                calib([-0.28, 0.09, 0.001, -0.0015, 0.0]),
                look_at(
                    Vector3::new(0.12, 0.02, 0.30),
                    Vector3::new(0.27, 0.05, 0.05),
                ),
            ),
            // Grazing: the horizon of the face's plane crosses the image.
            (
                calib([-0.1, 0.0, 0.0, 0.0, 0.0]),
                look_at(
                    Vector3::new(0.05, 0.05, 0.08),
                    Vector3::new(0.6, 0.05, 0.07),
                ),
            ),
        ];
        for (k, (cam, X_WC)) in scenes.iter().enumerate() {
            let mut ren = Renderer::with_options(cam, 3, opts).unwrap();
            let img = ren.render(X_WC, &top(), &[], 0.006).unwrap();
            let truth = reference(cam, &opts, 3, X_WC, &top());
            // Edge pixels: a 4-neighbour is on the other side of the face's boundary.
            let (w, h) = (cam.width as usize, cam.height as usize);
            let on = |x: usize, y: usize| truth[y * w + x].is_some();
            let edge = |x: usize, y: usize| {
                (x > 0 && on(x - 1, y) != on(x, y))
                    || (x + 1 < w && on(x + 1, y) != on(x, y))
                    || (y > 0 && on(x, y - 1) != on(x, y))
                    || (y + 1 < h && on(x, y + 1) != on(x, y))
            };
            let edges = (0..w * h).filter(|i| edge(i % w, i / w)).count();
            let (mut mismatched, mut foam, mut worst, mut sum) = (0, 0, 0.0_f64, 0.0);
            for (i, (v, t)) in img.data.iter().zip(&truth).enumerate() {
                match t {
                    Some(t) if *v > 130 => {
                        let e = (*v as f64 - t).abs();
                        worst = worst.max(e);
                        sum += e;
                        foam += 1;
                    }
                    None if *v == 70 => {}
                    _ => {
                        assert!(edge(i % w, i / w), "scene {k}: pixel {i} misclassified");
                        mismatched += 1;
                    }
                }
            }
            let mean = sum / foam as f64;
            eprintln!(
                "scene {k}: {foam} foam px, {mismatched} of {edges} edge px misclassified, \
                 texture error max {worst:.2} mean {mean:.3}"
            );
            assert!(foam > 50_000, "scene {k}: only {foam} foam pixels");
            assert!(
                edges > 500,
                "scene {k}: the face's boundary should be in view"
            );
            // A boundary displaced by <= 0.05 px flips at most ~5% of the edge pixels.
            assert!(
                mismatched * 20 <= edges,
                "scene {k}: {mismatched} of {edges} edge pixels misclassified"
            );
            assert!(worst <= 4.25, "scene {k}: texture error {worst}");
            assert!(mean < 1.0, "scene {k}: mean texture error {mean}");
        }
    }

    #[test]
    fn noise_of_successive_frames_is_independent() {
        // Flat foam seen from above, noise only: the per-pixel noise of consecutive frames is
        // uncorrelated (|rho| < 0.01, the estimator's sd is 1/sqrt(n) = 0.0018) and each has
        // mean 0 and variance sigma^2 + 1/12.
        let cam = calib([0.0; 5]);
        let opts = RenderOptions {
            texture_amplitude: 0.0,
            blur_sigma_px: 0.0,
            noise_sigma: 4.0,
            ..RenderOptions::default()
        };
        let mut ren = Renderer::with_options(&cam, 21, opts).unwrap();
        let down = look_at(
            Vector3::new(0.3, 0.05, 0.25),
            Vector3::new(0.3, 0.0501, 0.05),
        );
        let frames: Vec<Vec<f64>> = (0..3)
            .map(|_| {
                let img = ren.render(&down, &top(), &[], 0.006).unwrap();
                img.data.iter().map(|&v| v as f64 - 190.0).collect()
            })
            .collect();
        let n = frames[0].len() as f64;
        for f in &frames {
            let mean = f.iter().sum::<f64>() / n;
            let var = f.iter().map(|e| e * e).sum::<f64>() / n - mean * mean;
            assert!(mean.abs() < 0.05, "mean {mean}");
            assert!((var - (16.0 + 1.0 / 12.0)).abs() < 0.3, "variance {var}");
        }
        for (a, b) in [(0, 1), (1, 2), (0, 2)] {
            let cov = frames[a]
                .iter()
                .zip(&frames[b])
                .map(|(x, y)| x * y)
                .sum::<f64>()
                / n;
            let rho = cov / (16.0 + 1.0 / 12.0);
            assert!(rho.abs() < 0.01, "frames {a},{b}: correlation {rho}");
        }
    }
}
