//! Synthetic eye-in-hand camera: renders what the calibrated camera sees of the foam's top face
//! and of the marker dots glued on it (the images the vision pipeline of eq. 17 step 1 runs on).
//!
//! Model: pinhole with Brown-Conrady distortion (k1 k2 p1 p2 k3, OpenCV convention: z forward,
//! x right, y down). The foam's top face `z = h` of the object frame O is a plane, so the map
//! pixel -> surface point is, on undistorted normalized coordinates (x, y), the homography
//! `p_O = o + t R_OC (x, y, 1)` with `t = (h - o_z) / (R_OC (x, y, 1))_z`. The undistorted rays are
//! precomputed once (every pixel centre and a 2-px node grid); per frame the homography is
//! evaluated exactly at the corners and centres of 8x8-pixel blocks only (one vectorized pass)
//! and bilinearly interpolated (fixed point) inside the blocks where the exact centre is within
//! 1/20 px of the interpolated one; other blocks are split in four down to 2x2 px, then ray-cast
//! per pixel (near the horizon). Blocks whose rays all pass far above the face are background.
//! The surface carries a light value-noise texture, precomputed once as a periodic tile (period
//! 64 texture cells, nearest texel of 1/8 cell) indexed by surface coordinates; elsewhere a
//! darker background. Each dot is drawn as the projection of its circular outline
//! (cv::projectPoints, with distortion, all dots in one call), filled anti-aliased; then Gaussian
//! blur (cv::GaussianBlur, kernel truncated at 2.5 sigma) and additive Gaussian noise. The noise
//! is drawn once at construction from a seeded ChaCha8 RNG into a bank of two frames of rounded
//! samples; each frame reads a cyclic window of one frame's length at an offset drawn from the
//! same RNG (deterministic per seed; within a frame the samples are independent, across frames
//! the windows coincide with probability 1 / (2 w h)).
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
    /// Grey level of the blade's plate (brushed steel seen against the foam).
    pub blade_level: f64,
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
            blade_level: 130.0,
            blur_sigma_px: 0.8,
            noise_sigma: 2.0,
            outline_points: 48,
        }
    }
}

/// The blade's plate as the camera sees it: a rectangle in the x-z plane of the blade frame T
/// (the plane the edge cuts in), its cutting edge from the tip T along -z_T for `length_m`, its
/// back `width_m` behind the edge (along -x_T), `thickness_m` thick about the plane (along y_T).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BladePlate {
    /// Pose of the blade frame T in W (where the blade really is).
    pub X_WT: Isometry3<f64>,
    pub length_m: f64,
    pub width_m: f64,
    pub thickness_m: f64,
}

impl BladePlate {
    /// The face of the plate that the camera at `p_W` looks at: its four corners in W (tip, top
    /// of the edge, top of the back, bottom of the back), on the side of the plate's mid-plane
    /// where the camera is.
    pub fn face_toward(&self, p_W: &Vector3<f64>) -> [Vector3<f64>; 4] {
        let side = (self.X_WT.inverse() * Point3::from(*p_W)).y.signum();
        let y = 0.5 * self.thickness_m * if side == 0.0 { 1.0 } else { side };
        let (l, w) = (self.length_m, self.width_m);
        [(0.0, 0.0), (0.0, -l), (-w, -l), (-w, 0.0)]
            .map(|(x, z)| (self.X_WT * Point3::new(x, y, z)).coords)
    }
}

/// The part of the convex polygon `poly` (in O) on or above the plane z = `h`
/// (Sutherland-Hodgman against one plane).
pub fn clip_above(poly: &[Vector3<f64>], h: f64) -> Vec<Vector3<f64>> {
    let mut out = Vec::with_capacity(poly.len() + 1);
    for (i, a) in poly.iter().enumerate() {
        let b = &poly[(i + 1) % poly.len()];
        let (da, db) = (a.z - h, b.z - h);
        if da >= 0.0 {
            out.push(*a);
        }
        if (da >= 0.0) != (db >= 0.0) {
            let t = da / (da - db);
            out.push(a + (b - a) * t);
        }
    }
    out
}

/// Points per edge of the blade's outline when it is projected (the distortion bends straight
/// edges slightly).
const BLADE_EDGE_POINTS: usize = 16;

/// Sub-pixel bits used by fillConvexPoly.
const SHIFT: i32 = 4;
/// Closest distance in front of the camera at which a dot outline point is drawn (m).
const NEAR_M: f64 = 1e-3;
/// Side of the blocks over which the surface coordinates are interpolated (px); blocks that are
/// not linear enough are split in four, down to `FINE`.
const BLOCK: usize = 8;
/// Smallest interpolated patch (px); smaller patches are ray-cast per pixel.
const FINE: usize = 2;
/// Largest interpolation error of the surface point at a block centre, in pixels of the local
/// footprint; blocks beyond it are ray-cast per pixel.
const INTERP_TOL_PX: f64 = 0.05;
/// Texels per texture cell (per axis) of the precomputed texture tile.
const TEXELS_PER_CELL: usize = 8;
/// Texture cells per tile side: the texture repeats every `TILE_CELLS * texture_cell_m` (128 mm
/// by default); the 512 x 512 tile (256 KiB) stays in L2 cache.
const TILE_CELLS: usize = 64;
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
    /// Undistorted rays of the nodes (pixel (FINE i, FINE j)) of the sub-block grid, row-major
    /// over `(BLOCK / FINE * grid_w + 1) x (BLOCK / FINE * grid_h + 1)`; None where the
    /// undistortion did not converge.
    fine_rays: Vec<Option<[f64; 2]>>,
    /// The rays of the block corners (every `BLOCK / FINE`-th fine node, row-major over
    /// `(grid_w + 1) x (grid_h + 1)`) followed by those of the block centres (row-major over
    /// `grid_w x grid_h`), as separate x and y arrays (NaN where there is no ray, e.g. for
    /// partial blocks): evaluated every frame in one vectorizable pass.
    batch_x: Vec<f64>,
    batch_y: Vec<f64>,
    /// Per-frame scratch of that pass: d_z, u, v and the resulting nodes.
    batch_dz: Vec<f64>,
    batch_u: Vec<f64>,
    batch_v: Vec<f64>,
    batch_nodes: Vec<Node>,
    /// Blocks per row and per column.
    grid_w: usize,
    grid_h: usize,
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
    /// Buffers of the blade's coverage fill, kept between frames.
    coverage: CoverageScratch,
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
            opts.blade_level,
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
        let (fine_w, fine_h) = (grid_w * (BLOCK / FINE), grid_h * (BLOCK / FINE));
        let mut fpx: Vector<Point2d> = Vector::with_capacity((fine_w + 1) * (fine_h + 1));
        for j in 0..=fine_h {
            for i in 0..=fine_w {
                fpx.push(Point2d::new((i * FINE) as f64, (j * FINE) as f64));
            }
        }
        let fine_rays: Vec<Option<[f64; 2]>> = undistort_all(&fpx, &K, &dist)?
            .into_iter()
            .map(|p| p.iter().all(|v| v.is_finite()).then_some(p))
            .collect();
        if fine_rays.len() != (fine_w + 1) * (fine_h + 1) {
            return Err(VisionError::InvalidCalibration(
                "the distortion model cannot be inverted over the block grid".into(),
            ));
        }
        let step = BLOCK / FINE;
        let corner_rays = (0..(grid_w + 1) * (grid_h + 1)).map(|k| {
            let (gx, gy) = (k % (grid_w + 1), k / (grid_w + 1));
            fine_rays
                .get(gy * step * (fine_w + 1) + gx * step)
                .copied()
                .flatten()
        });
        let centre_rays = (0..grid_w * grid_h).map(|k| {
            let (x, y) = ((k % grid_w) * BLOCK, (k / grid_w) * BLOCK);
            if x + BLOCK <= w && y + BLOCK <= h {
                rays.get((y + BLOCK / 2) * w + x + BLOCK / 2).copied()
            } else {
                None
            }
        });
        let (batch_x, batch_y): (Vec<f64>, Vec<f64>) = corner_rays
            .chain(centre_rays)
            .map(|r| r.map_or((f64::NAN, f64::NAN), |r| (r[0], r[1])))
            .unzip();
        let nb = batch_x.len();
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
            fine_rays,
            batch_x,
            batch_y,
            batch_dz: vec![0.0; nb],
            batch_u: vec![0.0; nb],
            batch_v: vec![0.0; nb],
            batch_nodes: vec![Node::Miss; nb],
            grid_w,
            grid_h,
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
            coverage: CoverageScratch::default(),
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
        self.render_view(X_WC, top, dots_W, dot_diameter_m, None)
    }

    /// As [`Renderer::render`], with the blade's plate where it stands above the top face (the
    /// part below it is inside the foam, hidden) drawn over the scene.
    pub fn render_view(
        &mut self,
        X_WC: &Isometry3<f64>,
        top: &TopSurface,
        dots_W: &[Point3<f64>],
        dot_diameter_m: f64,
        blade: Option<&BladePlate>,
    ) -> Result<GrayImage, VisionError> {
        if let Some(b) = blade {
            let dims = [b.length_m, b.width_m, b.thickness_m];
            if !iso_finite(&b.X_WT) || dims.iter().any(|v| !(v.is_finite() && *v >= 0.0)) {
                return Err(VisionError::InvalidInput(
                    "the blade's pose and size must be finite".into(),
                ));
            }
        }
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
        if let Some(b) = blade {
            self.draw_blade(X_WC, top, b)?;
        }
        let src = if self.opts.blur_sigma_px > 0.0 {
            // Kernel truncated at 2.5 sigma (5 taps for sigma 0.8: the dropped taps at 3.75 sigma
            // weigh 0.04 %), not OpenCV's default 3 sigma (7 taps): half the time.
            let k = 2 * (2.5 * self.opts.blur_sigma_px).ceil() as i32 + 1;
            imgproc::gaussian_blur(
                &self.canvas,
                &mut self.blurred,
                Size::new(k, k),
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
        let mut data = Vec::with_capacity(n);
        let (s0, s1) = src.split_at(first);
        add_noise(&mut data, s0, &bank[start..start + first]);
        add_noise(&mut data, s1, &bank[..n - first]);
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
        let above = X_OC.translation.vector.z - hz;
        if above <= 0.0 {
            // Below (or in) the plane of the top face: it cannot be seen.
            buf.fill(bg);
            return Ok(());
        }
        let texels_per_m = TEXELS_PER_CELL as f64 / self.opts.texture_cell_m;
        // A ray d = R_OC (x, y, 1) (|d| >= 1) sees the face only if its hit point is at most
        // `far` away: t |d| <= far with t = -above / d_z, i.e. d_z <= -above / far.
        let o = X_OC.translation.vector;
        let far = [
            (0.0, 0.0),
            (top.size.x, 0.0),
            (0.0, top.size.y),
            (top.size.x, top.size.y),
        ]
        .iter()
        .map(|&(x, y)| (Vector3::new(x, y, hz) - o).norm())
        .fold(0.0_f64, f64::max);
        let surf = Surf {
            map: SurfaceMap::new(&X_OC, hz, texels_per_m, -0.5 * above / far),
            rays: &self.rays,
            fine_rays: &self.fine_rays,
            fine_w1: self.grid_w * (BLOCK / FINE) + 1,
            tex: &self.texture,
            w,
            bg,
            lu: top.size.x * texels_per_m,
            lv: top.size.y * texels_per_m,
        };
        surf.map.nodes(
            &self.batch_x,
            &self.batch_y,
            &mut self.batch_dz,
            &mut self.batch_u,
            &mut self.batch_v,
            &mut self.batch_nodes,
        );
        let gw1 = self.grid_w + 1;
        let (grid_nodes, centre_nodes) = self
            .batch_nodes
            .split_at(gw1 * (self.grid_h + 1).min(self.batch_nodes.len() / gw1));
        for by in 0..self.grid_h {
            for bx in 0..self.grid_w {
                let (x0, y0) = (bx * BLOCK, by * BLOCK);
                if x0 + BLOCK > w || y0 + BLOCK > h {
                    // A partial block at the image's right or bottom edge.
                    surf.exact(buf, x0, y0, (x0 + BLOCK).min(w), (y0 + BLOCK).min(h));
                    continue;
                }
                let node = |dx: usize, dy: usize| {
                    grid_nodes
                        .get((by + dy) * gw1 + bx + dx)
                        .copied()
                        .unwrap_or(Node::Miss)
                };
                let corners = [node(0, 0), node(1, 0), node(0, 1), node(1, 1)];
                let centre = match centre_nodes.get(by * self.grid_w + bx) {
                    Some(Node::Hit(q)) => Some(*q),
                    _ => None,
                };
                surf.patch(buf, x0, y0, BLOCK, corners, centre);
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
        self.project_outline()?;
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

impl Renderer {
    /// Projects the points of `obj_C` (in C) into `img_px`, with the distortion.
    fn project_outline(&mut self) -> Result<(), VisionError> {
        calib3d::project_points_def(
            &self.obj_C,
            &self.zero3,
            &self.zero3,
            &self.K,
            &self.dist,
            &mut self.img_px,
        )?;
        Ok(())
    }

    /// Fills the face of the blade's plate toward the camera, clipped to the half-space above the
    /// top face's plane (in front of the surface points it hides), projected with distortion.
    fn draw_blade(
        &mut self,
        X_WC: &Isometry3<f64>,
        top: &TopSurface,
        blade: &BladePlate,
    ) -> Result<(), VisionError> {
        let X_OW = top.X_WO.inverse();
        let face_O: Vec<Vector3<f64>> = blade
            .face_toward(&X_WC.translation.vector)
            .iter()
            .map(|p| (X_OW * Point3::from(*p)).coords)
            .collect();
        let visible = clip_above(&face_O, top.size.z);
        if visible.len() < 3 {
            return Ok(());
        }
        let X_CO = X_WC.inverse() * top.X_WO;
        self.obj_C.clear();
        for (i, a) in visible.iter().enumerate() {
            let b = visible[(i + 1) % visible.len()];
            for k in 0..BLADE_EDGE_POINTS {
                let p = a + (b - a) * (k as f64 / BLADE_EDGE_POINTS as f64);
                let q = X_CO * Point3::from(p);
                if q.z <= NEAR_M {
                    // A plate reaching behind the camera is not drawn (it cannot happen with
                    // the camera on the flange above the blade).
                    return Ok(());
                }
                let (xn, yn) = (q.x / q.z, q.y / q.z);
                if xn * xn + yn * yn > self.max_r2 {
                    // Beyond the trusted distortion: clamp onto the edge of that disc, far
                    // outside the image.
                    let k = (self.max_r2 / (xn * xn + yn * yn)).sqrt();
                    self.obj_C.push(Point3d::new(xn * k, yn * k, 1.0));
                } else {
                    self.obj_C.push(Point3d::new(q.x, q.y, q.z));
                }
            }
        }
        self.project_outline()?;
        let mut poly: Vec<[f64; 2]> = Vec::with_capacity(self.img_px.len());
        for q in self.img_px.iter() {
            if !(q.x.is_finite() && q.y.is_finite()) || q.x.abs() > 1e5 || q.y.abs() > 1e5 {
                return Ok(());
            }
            poly.push([q.x, q.y]);
        }
        let (w, h) = (self.cam.width as usize, self.cam.height as usize);
        let buf = self.canvas.data_bytes_mut()?;
        if buf.len() != w * h {
            return Err(VisionError::InvalidInput("canvas size".into()));
        }
        fill_coverage(
            buf,
            (w, h),
            &poly,
            self.opts.blade_level,
            &mut self.coverage,
        );
        Ok(())
    }
}

/// Sub-columns per pixel column over which [`fill_coverage`] samples a polygon's vertical extent.
const COVERAGE_SUBCOLUMNS: usize = 4;

/// Row and sub-column buffers of [`fill_coverage`], kept by the renderer between frames.
#[derive(Debug, Default)]
struct CoverageScratch {
    /// Per row of a column: the partly covered share; all zero between calls.
    part: Vec<f64>,
    /// Per row of a column, as differences: the sub-columns that cover it whole; all zero
    /// between calls.
    full: Vec<f64>,
    /// Per sub-column of the polygon's span: the least and greatest row coordinate where an
    /// edge crosses it.
    lo: Vec<f64>,
    hi: Vec<f64>,
    /// Per pixel column of the span: the rows [first, end) that every sub-column covers whole,
    /// written row by row after the columns (two arrays, so that the test of a row against them
    /// is vector code).
    whole_first: Vec<i16>,
    whole_end: Vec<i16>,
}

/// The abscissa of sub-column `k` of pixel column `c` (the pixel spans [c - 0.5, c + 0.5]).
#[inline]
fn subcolumn_x(c: usize, k: usize) -> f64 {
    c as f64 - 0.5 + (k as f64 + 0.5) / COVERAGE_SUBCOLUMNS as f64
}

/// Blends the (nearly convex) image polygon `poly` into `buf` at grey level `level`, weighted by
/// the share of each pixel it covers: exact along each of [`COVERAGE_SUBCOLUMNS`] sub-columns of
/// a pixel (the polygon's vertical extent there against the pixel's rows), averaged over them.
/// OpenCV's anti-aliased fill widens a polygon by about half a pixel, which would put the edge
/// the foot detector measures half a pixel off; this keeps every edge where it is.
///
/// The extent of each sub-column is gathered edge by edge (each edge visits only the
/// sub-columns it crosses), so the cost is the polygon's perimeter in sub-columns plus its area
/// in pixels, not its width times its number of edges.
fn fill_coverage(
    buf: &mut [u8],
    (w, h): (usize, usize),
    poly: &[[f64; 2]],
    level: f64,
    scratch: &mut CoverageScratch,
) {
    if poly.len() < 3 || buf.len() != w * h || w == 0 || h == 0 {
        return;
    }
    let (mut umin, mut umax) = (f64::MAX, f64::MIN);
    for p in poly {
        umin = umin.min(p[0]);
        umax = umax.max(p[0]);
    }
    let c0 = (umin + 0.5).floor().max(0.0) as usize;
    let c1 = ((umax + 0.5).ceil().max(0.0) as usize).min(w);
    if c0 >= c1 {
        return;
    }
    let CoverageScratch {
        part,
        full,
        lo,
        hi,
        whole_first,
        whole_end,
    } = scratch;
    part.resize(h + 1, 0.0);
    full.resize(h + 1, 0.0);
    let n_sub = (c1 - c0) * COVERAGE_SUBCOLUMNS;
    lo.clear();
    lo.resize(n_sub, f64::MAX);
    hi.clear();
    hi.resize(n_sub, f64::MIN);
    // Sub-column x crosses edge (a, b) where (a_x <= x) != (b_x <= x): x in [min, max).
    for (i, a) in poly.iter().enumerate() {
        let b = poly[(i + 1) % poly.len()];
        let (xa, xb) = (a[0].min(b[0]), a[0].max(b[0]));
        // NaN and vertical edges cross no sub-column.
        if xa.partial_cmp(&xb) != Some(std::cmp::Ordering::Less) {
            continue;
        }
        // First sub-column at or right of xa (one before the estimate, in case of rounding),
        // as an index from c0's first.
        let est = ((xa + 0.5) * COVERAGE_SUBCOLUMNS as f64 - 0.5).floor() - 1.0;
        let first = (est - (c0 * COVERAGE_SUBCOLUMNS) as f64).max(0.0);
        if first.partial_cmp(&(n_sub as f64)) != Some(std::cmp::Ordering::Less) {
            continue;
        }
        for j in first as usize..n_sub {
            let g = c0 * COVERAGE_SUBCOLUMNS + j;
            let x = subcolumn_x(g / COVERAGE_SUBCOLUMNS, g % COVERAGE_SUBCOLUMNS);
            if x >= xb {
                break;
            }
            if (a[0] <= x) != (b[0] <= x) {
                let v = a[1] + (b[1] - a[1]) * (x - a[0]) / (b[0] - a[0]);
                lo[j] = lo[j].min(v);
                hi[j] = hi[j].max(v);
            }
        }
    }
    let level_u8 = level.round().clamp(0.0, 255.0) as u8;
    let share = 1.0 / COVERAGE_SUBCOLUMNS as f64;
    whole_first.clear();
    whole_end.clear();
    // Per row of a column: the partly covered share (`part`) and, as differences, the sub-columns
    // that cover it whole (`full`), so each pixel is touched once. The rows every sub-column
    // covers whole are left to a pass in memory order.
    for c in c0..c1 {
        let (mut r_lo, mut r_hi) = (h, 0usize);
        // Rows strictly between every sub-column's first and last row touched.
        let (mut inner_lo, mut inner_hi, mut spans) = (0usize, h, 0usize);
        for k in 0..COVERAGE_SUBCOLUMNS {
            let j = (c - c0) * COVERAGE_SUBCOLUMNS + k;
            // Clipped to the image's rows [-0.5, h - 0.5].
            let (v0, v1) = (lo[j].max(-0.5), hi[j].min(h as f64 - 0.5));
            if v0.is_nan() || v1.is_nan() || v0 >= v1 {
                continue;
            }
            // Rows touched: the pixel row r spans [r - 0.5, r + 0.5].
            let ra = ((v0 + 0.5).floor().max(0.0) as usize).min(h - 1);
            let rb = ((v1 + 0.5).floor().max(0.0) as usize).min(h - 1);
            if ra == rb {
                part[ra] += (v1 - v0) * share;
            } else {
                part[ra] += (ra as f64 + 0.5 - v0) * share;
                part[rb] += (v1 - (rb as f64 - 0.5)) * share;
                if rb > ra + 1 {
                    full[ra + 1] += share;
                    full[rb] -= share;
                }
            }
            r_lo = r_lo.min(ra);
            r_hi = r_hi.max(rb + 1);
            inner_lo = inner_lo.max(ra + 1);
            inner_hi = inner_hi.min(rb);
            spans += 1;
        }
        // Rows [fa, fb) hold no part and no difference but at fa (the last sub-column's start):
        // their coverage is exactly 1.
        // Rows as i16 for the row pass (a camera's image has at most 10,000 rows; a taller one
        // is filled column by column).
        let fits = i16::try_from(inner_hi).is_ok();
        let (fa, fb) = if fits && spans == COVERAGE_SUBCOLUMNS && inner_lo < inner_hi {
            (inner_lo, inner_hi)
        } else {
            (0, 0)
        };
        whole_first.push(fa as i16);
        whole_end.push(fb as i16);
        let mut run = 0.0;
        let mut r = r_lo;
        while r < r_hi {
            if r == fa && fa < fb {
                run += full[fa];
                full[fa] = 0.0;
                r = fb;
                continue;
            }
            run += full[r];
            let a = (run + part[r]).clamp(0.0, 1.0);
            let px = &mut buf[r * w + c];
            if a >= 1.0 - 1e-9 {
                *px = level_u8;
            } else if a > 0.0 {
                *px = (f64::from(*px) * (1.0 - a) + level * a)
                    .round()
                    .clamp(0.0, 255.0) as u8;
            }
            part[r] = 0.0;
            full[r] = 0.0;
            r += 1;
        }
        if r_hi <= h {
            full[r_hi] = 0.0;
        }
    }
    let spans = whole_first
        .iter()
        .zip(whole_end.iter())
        .filter(|(a, b)| a < b);
    let (first, end) = spans.fold((h, 0), |(f, e), (a, b)| {
        (f.min(*a as usize), e.max(*b as usize))
    });
    for r in first..end {
        let row = &mut buf[r * w + c0..r * w + c1];
        // r < end, which came from an i16.
        let ri = r as i16;
        for ((px, a), b) in row.iter_mut().zip(whole_first.iter()).zip(whole_end.iter()) {
            // Branch-free (vector code): all ones where the row is inside the column's span.
            let mask = 0u8.wrapping_sub(u8::from((*a <= ri) & (ri < *b)));
            *px = (*px & !mask) | (level_u8 & mask);
        }
    }
}

/// What the ray of one grid node sees of the top face's plane.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Node {
    /// The surface point (texel units) where the ray meets the plane.
    Hit([f64; 2]),
    /// The ray passes so far above the plane's points near the face (d_z above half the
    /// threshold for seeing it) that neither it nor any ray of a block around it sees the face.
    Sky,
    /// Neither (no ray, or a non-finite intersection).
    Miss,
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
    /// d_z above which a ray is [`Node::Sky`] (negative).
    sky_dz: f64,
}

impl SurfaceMap {
    fn new(X_OC: &Isometry3<f64>, hz: f64, texels_per_m: f64, sky_dz: f64) -> SurfaceMap {
        let R = X_OC.rotation.to_rotation_matrix();
        let m = R.matrix();
        SurfaceMap {
            o: X_OC.translation.vector,
            c0: m.column(0).into_owned(),
            c1: m.column(1).into_owned(),
            c2: m.column(2).into_owned(),
            hz,
            k: texels_per_m,
            sky_dz,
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

    /// [`SurfaceMap::node`] of the rays (xs, ys) (NaN: no ray) in a branch-free, vectorizable
    /// pass; dz, u, v are scratch of the same length.
    fn nodes(
        &self,
        xs: &[f64],
        ys: &[f64],
        dz: &mut [f64],
        u: &mut [f64],
        v: &mut [f64],
        out: &mut [Node],
    ) {
        let (a, b, c) = (self.c0, self.c1, self.c2);
        let (num, k) = (self.hz - self.o.z, self.k);
        for ((((x, y), dz), u), v) in xs
            .iter()
            .zip(ys)
            .zip(dz.iter_mut())
            .zip(u.iter_mut())
            .zip(v.iter_mut())
        {
            let d = a.z * x + b.z * y + c.z;
            let t = num / d;
            *dz = d;
            *u = (self.o.x + t * (a.x * x + b.x * y + c.x)) * k;
            *v = (self.o.y + t * (a.y * x + b.y * y + c.y)) * k;
        }
        for (((n, dz), u), v) in out.iter_mut().zip(dz.iter()).zip(u.iter()).zip(v.iter()) {
            *n = if *dz > self.sky_dz {
                Node::Sky
            } else if *dz < -1e-12 && u.is_finite() && v.is_finite() {
                Node::Hit([*u, *v])
            } else {
                Node::Miss
            };
        }
    }

    #[inline]
    fn node(&self, ray: Option<[f64; 2]>) -> Node {
        let Some(r) = ray else {
            return Node::Miss;
        };
        if self.c0.z * r[0] + self.c1.z * r[1] + self.c2.z > self.sky_dz {
            return Node::Sky;
        }
        self.hit(r).map_or(Node::Miss, Node::Hit)
    }
}

/// One frame's surface rendering context.
struct Surf<'a> {
    map: SurfaceMap,
    rays: &'a [[f64; 2]],
    fine_rays: &'a [Option<[f64; 2]>],
    fine_w1: usize,
    tex: &'a [u8; TILE * TILE],
    w: usize,
    bg: u8,
    lu: f64,
    lv: f64,
}

impl Surf<'_> {
    #[inline]
    fn inside(&self, q: &[f64; 2]) -> bool {
        (0.0..=self.lu).contains(&q[0]) && (0.0..=self.lv).contains(&q[1])
    }

    /// The node at pixel (x, y), both multiples of FINE.
    fn node(&self, x: usize, y: usize) -> Node {
        let ray = self
            .fine_rays
            .get((y / FINE) * self.fine_w1 + x / FINE)
            .copied()
            .flatten();
        self.map.node(ray)
    }

    /// Exact ray cast of the pixels x0..x1, y0..y1.
    fn exact(&self, buf: &mut [u8], x0: usize, y0: usize, x1: usize, y1: usize) {
        for y in y0..y1 {
            for x in x0..x1 {
                let i = y * self.w + x;
                let level = match self.rays.get(i).and_then(|r| self.map.hit(*r)) {
                    Some(q) if self.inside(&q) => texel(self.tex, q[0], q[1]),
                    _ => self.bg,
                };
                if let Some(v) = buf.get_mut(i) {
                    *v = level;
                }
            }
        }
    }

    /// Renders the s x s patch at (x0, y0) (inside the image) whose corner nodes (x0, y0),
    /// (x0 + s, y0), (x0, y0 + s), (x0 + s, y0 + s) are `c` and whose centre pixel's surface
    /// point is `centre`: bilinear interpolation of the surface
    /// point if it is within INTERP_TOL_PX of the exact one at the centre, else split in four
    /// (down to FINE), else exact.
    fn patch(
        &self,
        buf: &mut [u8],
        x0: usize,
        y0: usize,
        s: usize,
        c: [Node; 4],
        centre: Option<[f64; 2]>,
    ) {
        if c.iter().all(|n| *n == Node::Sky) {
            for y in y0..y0 + s {
                if let Some(row) = buf.get_mut(y * self.w + x0..y * self.w + x0 + s) {
                    row.fill(self.bg);
                }
            }
            return;
        }
        if let [Node::Hit(a), Node::Hit(b), Node::Hit(cc), Node::Hit(d)] = c {
            if let Some(e) = centre {
                // Squared distances (no sqrt per block).
                let sq = |x: f64, y: f64| x * x + y * y;
                let err2 = sq(
                    0.25 * (a[0] + b[0] + cc[0] + d[0]) - e[0],
                    0.25 * (a[1] + b[1] + cc[1] + d[1]) - e[1],
                );
                let footprint2 = sq(b[0] - a[0], b[1] - a[1]).min(sq(cc[0] - a[0], cc[1] - a[1]))
                    / (s * s) as f64;
                if err2 <= INTERP_TOL_PX * INTERP_TOL_PX * footprint2 {
                    self.interpolate(buf, x0, y0, s, [a, b, cc, d]);
                    return;
                }
            }
        }
        if s > FINE {
            let hs = s / 2;
            let n = |x: usize, y: usize| self.node(x, y);
            let top = n(x0 + hs, y0);
            let left = n(x0, y0 + hs);
            let mid = n(x0 + hs, y0 + hs);
            let right = n(x0 + s, y0 + hs);
            let bottom = n(x0 + hs, y0 + s);
            let qs = hs / 2;
            let ray =
                |x: usize, y: usize| self.rays.get(y * self.w + x).and_then(|r| self.map.hit(*r));
            let (xa, xb, ya, yb) = (x0 + qs, x0 + hs + qs, y0 + qs, y0 + hs + qs);
            self.patch(buf, x0, y0, hs, [c[0], top, left, mid], ray(xa, ya));
            self.patch(buf, x0 + hs, y0, hs, [top, c[1], mid, right], ray(xb, ya));
            self.patch(buf, x0, y0 + hs, hs, [left, mid, c[2], bottom], ray(xa, yb));
            self.patch(
                buf,
                x0 + hs,
                y0 + hs,
                hs,
                [mid, right, bottom, c[3]],
                ray(xb, yb),
            );
        } else {
            self.exact(buf, x0, y0, x0 + s, y0 + s);
        }
    }

    /// Bilinear interpolation of the surface point between the corners q (order as in
    /// [`Surf::patch`]) over the s x s patch at (x0, y0), then nearest-texel lookup.
    fn interpolate(&self, buf: &mut [u8], x0: usize, y0: usize, s: usize, q: [[f64; 2]; 4]) {
        let [a, b, c, d] = q;
        let all_in = q.iter().all(|p| self.inside(p));
        // The interpolated patch lies in the convex hull of its corners, so if they are all
        // beyond one edge of the face, so is the whole patch.
        let all_out = q.iter().all(|p| p[0] < 0.0)
            || q.iter().all(|p| p[0] > self.lu)
            || q.iter().all(|p| p[1] < 0.0)
            || q.iter().all(|p| p[1] > self.lv);
        let inv = 1.0 / s as f64;
        // Per row j: start a + j (c - a) / s, step (b - a) / s + j ((d - c) - (b - a)) / s^2.
        let row_du = [(c[0] - a[0]) * inv, (c[1] - a[1]) * inv];
        let du0 = [(b[0] - a[0]) * inv, (b[1] - a[1]) * inv];
        let ddu = [
            ((d[0] - c[0]) - (b[0] - a[0])) * inv * inv,
            ((d[1] - c[1]) - (b[1] - a[1])) * inv * inv,
        ];
        // Fixed point (16 fractional bits) modulo the tile: wrapping u32 arithmetic is exact
        // modulo 2^32 = 2^6 tiles.
        let (su, sv) = (to_fixed(a[0]), to_fixed(a[1]));
        let (ru, rv) = (step_fixed(row_du[0]), step_fixed(row_du[1]));
        let (du, dv) = (step_fixed(du0[0]), step_fixed(du0[1]));
        let (ddu_f, ddv_f) = (step_fixed(ddu[0]), step_fixed(ddu[1]));
        for j in 0..s {
            let row0 = (y0 + j) * self.w + x0;
            let Some(row) = buf.get_mut(row0..row0 + s) else {
                continue;
            };
            if all_out {
                row.fill(self.bg);
            } else if all_in {
                let jj = j as u32;
                texel_row(
                    row,
                    self.tex,
                    [
                        su.wrapping_add(ru.wrapping_mul(jj)),
                        sv.wrapping_add(rv.wrapping_mul(jj)),
                    ],
                    [
                        du.wrapping_add(ddu_f.wrapping_mul(jj)),
                        dv.wrapping_add(ddv_f.wrapping_mul(jj)),
                    ],
                );
            } else {
                let t = j as f64;
                let mut u = a[0] + t * row_du[0];
                let mut v = a[1] + t * row_du[1];
                let (du, dv) = (du0[0] + t * ddu[0], du0[1] + t * ddu[1]);
                for p in row.iter_mut() {
                    *p = if self.inside(&[u, v]) {
                        texel(self.tex, u, v)
                    } else {
                        self.bg
                    };
                    u += du;
                    v += dv;
                }
            }
        }
    }
}

/// Fractional bits of the fixed-point texel coordinates.
const FRAC_BITS: u32 = 16;
const TILE_BITS: u32 = TILE.trailing_zeros();

/// Texel coordinate u >= 0 as fixed point modulo 2^(32 - FRAC_BITS) texels (a multiple of the
/// tile).
#[inline]
fn to_fixed(u: f64) -> u32 {
    (u * (1u32 << FRAC_BITS) as f64) as u64 as u32
}

/// Texel step (any sign) as a wrapping fixed-point increment (truncated: error < 2^-16 texel).
#[inline]
fn step_fixed(d: f64) -> u32 {
    (d * (1u32 << FRAC_BITS) as f64) as i64 as u32
}

/// Pixels of a row whose texel indices [`texel_row`] computes together (two SSE lanes of four).
const ROW_CHUNK: usize = 8;

/// Writes into `row` the nearest texels along a line of the tile: pixel p reads the texel at the
/// fixed-point surface point `start + p step` (both coordinates, wrapping). The indices of
/// [`ROW_CHUNK`] pixels are computed as one vector before their lookups.
#[inline]
fn texel_row(row: &mut [u8], tex: &[u8; TILE * TILE], start: [u32; 2], step: [u32; 2]) {
    let offsets: [[u32; ROW_CHUNK]; 2] =
        step.map(|d| std::array::from_fn(|k| d.wrapping_mul(k as u32)));
    let index = |u: u32, v: u32| {
        (((v >> FRAC_BITS) as usize & TILE_MASK) << TILE_BITS)
            | ((u >> FRAC_BITS) as usize & TILE_MASK)
    };
    let [mut uf, mut vf] = start;
    let mut chunks = row.chunks_exact_mut(ROW_CHUNK);
    for chunk in &mut chunks {
        let idx: [usize; ROW_CHUNK] = std::array::from_fn(|k| {
            index(
                uf.wrapping_add(offsets[0][k]),
                vf.wrapping_add(offsets[1][k]),
            )
        });
        for (p, i) in chunk.iter_mut().zip(idx) {
            *p = tex[i];
        }
        uf = uf.wrapping_add(step[0].wrapping_mul(ROW_CHUNK as u32));
        vf = vf.wrapping_add(step[1].wrapping_mul(ROW_CHUNK as u32));
    }
    for p in chunks.into_remainder() {
        *p = tex[index(uf, vf)];
        uf = uf.wrapping_add(step[0]);
        vf = vf.wrapping_add(step[1]);
    }
}

/// Nearest texel of the tile at surface point (u, v) >= 0 in texel units (wraps periodically).
#[inline]
fn texel(tex: &[u8; TILE * TILE], u: f64, v: f64) -> u8 {
    let (a, b) = ((u as usize) & TILE_MASK, (v as usize) & TILE_MASK);
    tex[(b << TILE_BITS) | a]
}

/// Appends `clamp(src + noise, 0, 255)` elementwise to `dst` (no zeroing of the frame first).
fn add_noise(dst: &mut Vec<u8>, src: &[u8], noise: &[i16]) {
    dst.extend(
        src.iter()
            .zip(noise)
            .map(|(s, q)| (*s as i16 + *q).clamp(0, 255) as u8),
    );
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

    /// Coverage of pixel (c, r) by `poly` by its definition: the mean over the pixel's
    /// sub-columns of the length of [r - 0.5, r + 0.5] inside the polygon's vertical extent
    /// there (every edge tested at every sub-column), clipped to the image's rows.
    fn coverage_by_definition(poly: &[[f64; 2]], c: usize, r: usize, h: usize) -> f64 {
        (0..COVERAGE_SUBCOLUMNS)
            .map(|k| {
                let x = subcolumn_x(c, k);
                let vs: Vec<f64> = (0..poly.len())
                    .filter_map(|i| {
                        let (a, b) = (poly[i], poly[(i + 1) % poly.len()]);
                        ((a[0] <= x) != (b[0] <= x))
                            .then(|| a[1] + (b[1] - a[1]) * (x - a[0]) / (b[0] - a[0]))
                    })
                    .collect();
                if vs.is_empty() {
                    return 0.0;
                }
                let v0 = vs.iter().copied().fold(f64::MAX, f64::min).max(-0.5);
                let v1 = vs
                    .iter()
                    .copied()
                    .fold(f64::MIN, f64::max)
                    .min(h as f64 - 0.5);
                let (top, bottom) = (v0.max(r as f64 - 0.5), v1.min(r as f64 + 0.5));
                (bottom - top).max(0.0)
            })
            .sum::<f64>()
            / COVERAGE_SUBCOLUMNS as f64
    }

    #[test]
    fn coverage_fill_blends_each_pixel_by_its_covered_share() {
        let (w, h) = (64usize, 48usize);
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut scratch = CoverageScratch::default();
        let (mut partial, mut whole) = (0usize, 0usize);
        for trial in 0..40 {
            // A convex polygon (a distorted quadrilateral's outline, as draw_blade gives):
            // points on an ellipse, centred anywhere from inside to half off the image.
            let (cx, cy) = (rng.random_range(-20.0..84.0), rng.random_range(-15.0..63.0));
            let (ax, ay) = (rng.random_range(2.0..40.0), rng.random_range(0.3..30.0));
            let n = rng.random_range(3..80);
            let phase: f64 = rng.random_range(0.0..6.3);
            let poly: Vec<[f64; 2]> = (0..n)
                .map(|i| {
                    let t = phase + std::f64::consts::TAU * i as f64 / n as f64;
                    [cx + ax * t.cos(), cy + ay * t.sin()]
                })
                .collect();
            let under: Vec<u8> = (0..w * h).map(|_| rng.random_range(0..=255u8)).collect();
            let mut buf = under.clone();
            let level = 130.0;
            fill_coverage(&mut buf, (w, h), &poly, level, &mut scratch);
            for r in 0..h {
                for c in 0..w {
                    let a = coverage_by_definition(&poly, c, r, h).clamp(0.0, 1.0);
                    let before = f64::from(under[r * w + c]);
                    let want = before * (1.0 - a) + level * a;
                    let got = f64::from(buf[r * w + c]);
                    // Rounded once, from sums taken in another order.
                    assert!(
                        (got - want).abs() <= 0.5 + 1e-6,
                        "trial {trial}, pixel ({c}, {r}): {got} against {want} (coverage {a})"
                    );
                    if a > 1e-3 && a < 1.0 - 1e-3 {
                        partial += 1;
                    } else if a >= 1.0 - 1e-3 {
                        whole += 1;
                    }
                }
            }
            // The scratch rows are left zero for the next polygon.
            assert!(scratch.part.iter().chain(&scratch.full).all(|v| *v == 0.0));
        }
        // The trials exercised both edges and interiors.
        assert!(
            partial > 1000 && whole > 1000,
            "{partial} partial, {whole} whole"
        );
    }
}
