//! Dot detection on camera frames: the first step of the vision loop (paper Section III-B, eq. 17
//! step 1: "the image points of the marks are extracted").
//!
//! This is the only module of the crate (besides the synthetic renderer `sim::camera`) that knows
//! OpenCV. It turns a [`GrayImage`] into the sub-pixel centres of the dark marker dots, in
//! DISTORTED pixel coordinates (OpenCV convention: the centre of pixel column `u`, row `v` is at
//! `(u, v)`). Undistortion and the reconstruction on the top surface `z = h` (eqs. 17-19) are done
//! in pure Rust by `control::vision`; [`undistort_points_cv`] is the OpenCV reference its tests
//! compare against.
//!
//! Two detection methods are available ([`DetectionMethod`]):
//! - `Components` (default): one fixed threshold, the outer boundary of each 8-connected dark
//!   component wherever it lies, also inside a bright region that is itself inside a dark one
//!   (the dots on the foam's face when the whole block is in view, with the dark surroundings
//!   around it: `findContours` in two-level `RETR_CCOMP` mode, every outer boundary kept, the
//!   holes' boundaries skipped), filled back into a mask of its box with `drawContours`, shape
//!   filters from the second moments of each component, then a grey-level weighted centroid with
//!   local background removal over a window around the component (sub-pixel).
//! - `Blob`: OpenCV `SimpleBlobDetector` tuned to two threshold levels and `minRepeatability = 1`
//!   (its centre is the mean of binary contour centroids).
//!
//! Measured on rendered 640x480 frames (see the tests and benches/vision.rs): `Components` is both
//! the more accurate (grey-weighted centroid) and the faster one; the report of the vision branch
//! gives the numbers.
#![allow(non_snake_case)]

use opencv::boxed_ref::BoxedRef;
use opencv::core::{self, Mat, Point2d, Vector};
use opencv::prelude::*;
use opencv::{calib3d, features2d, imgcodecs, imgproc};

use crate::cell::GrayImage;
use crate::plan::model::CameraCalibration;

/// Largest image side accepted (pixels); guards the i32 arithmetic of OpenCV.
const MAX_SIDE_PX: u32 = 16_384;

/// Errors of the vision pipeline and of the synthetic camera.
#[derive(Debug, thiserror::Error)]
pub enum VisionError {
    /// An OpenCV call failed (its message is kept).
    #[error("OpenCV error: {0}")]
    OpenCv(String),
    /// The image buffer does not hold `width * height` bytes.
    #[error("corrupted image: {width}x{height} needs {expected} bytes, buffer has {len}")]
    CorruptedImage {
        width: u32,
        height: u32,
        expected: usize,
        len: usize,
    },
    /// The image size differs from the camera calibration's.
    #[error("image is {got_w}x{got_h} but the camera calibration says {want_w}x{want_h}")]
    SizeMismatch {
        got_w: u32,
        got_h: u32,
        want_w: u32,
        want_h: u32,
    },
    /// The camera calibration cannot be used (non-finite or non-positive values).
    #[error("invalid camera calibration: {0}")]
    InvalidCalibration(String),
    /// A non-finite or out-of-range argument.
    #[error("invalid input: {0}")]
    InvalidInput(String),
}

impl From<opencv::Error> for VisionError {
    fn from(e: opencv::Error) -> Self {
        VisionError::OpenCv(format!("{} (code {})", e.message, e.code))
    }
}

/// Checks a calibration before anything is built from it.
pub(crate) fn validate_calibration(cam: &CameraCalibration) -> Result<(), VisionError> {
    let bad = |m: &str| Err(VisionError::InvalidCalibration(m.to_string()));
    if cam.width == 0 || cam.height == 0 || cam.width > MAX_SIDE_PX || cam.height > MAX_SIDE_PX {
        return bad("image size must be 1..=16384 pixels per side");
    }
    if !(cam.fx.is_finite() && cam.fy.is_finite() && cam.fx > 0.0 && cam.fy > 0.0) {
        return bad("fx and fy must be finite and positive");
    }
    if !(cam.cx.is_finite() && cam.cy.is_finite()) {
        return bad("cx and cy must be finite");
    }
    if cam.distortion.iter().any(|k| !k.is_finite()) {
        return bad("distortion coefficients must be finite");
    }
    let t = cam.X_FC.translation.vector;
    let q = cam.X_FC.rotation.coords;
    if t.iter().chain(q.iter()).any(|v| !v.is_finite()) {
        return bad("hand-eye pose X_FC must be finite");
    }
    Ok(())
}

/// The 3x3 intrinsic matrix K as an OpenCV Mat (CV_64F).
pub(crate) fn camera_matrix(cam: &CameraCalibration) -> Result<Mat, VisionError> {
    Ok(Mat::from_slice_2d(&[
        [cam.fx, 0.0, cam.cx],
        [0.0, cam.fy, cam.cy],
        [0.0, 0.0, 1.0],
    ])?)
}

/// The distortion vector (k1, k2, p1, p2, k3) as an OpenCV Mat (CV_64F).
pub(crate) fn dist_coeffs(cam: &CameraCalibration) -> Result<Mat, VisionError> {
    Ok(Mat::from_slice(&cam.distortion)?.try_clone()?)
}

/// Checks that `img` holds exactly `width * height` bytes and returns (rows, cols) as i32.
fn checked_dims(img: &GrayImage) -> Result<(i32, i32), VisionError> {
    let expected = (img.width as usize).checked_mul(img.height as usize);
    match expected {
        Some(n) if n == img.data.len() && n > 0 => {}
        _ => {
            return Err(VisionError::CorruptedImage {
                width: img.width,
                height: img.height,
                expected: expected.unwrap_or(usize::MAX),
                len: img.data.len(),
            })
        }
    }
    let rows = i32::try_from(img.height).map_err(|_| VisionError::InvalidInput("height".into()))?;
    let cols = i32::try_from(img.width).map_err(|_| VisionError::InvalidInput("width".into()))?;
    Ok((rows, cols))
}

/// A borrowed CV_8UC1 Mat header over the image bytes (no copy). Errors on a corrupted image.
pub(crate) fn to_mat(img: &GrayImage) -> Result<BoxedRef<'_, Mat>, VisionError> {
    let (rows, cols) = checked_dims(img)?;
    Ok(Mat::new_rows_cols_with_data::<u8>(rows, cols, &img.data)?)
}

/// Copies a CV_8UC1 Mat into a [`GrayImage`].
pub(crate) fn from_mat(mat: &Mat) -> Result<GrayImage, VisionError> {
    if mat.typ() != core::CV_8UC1 {
        return Err(VisionError::InvalidInput(format!(
            "expected an 8-bit single-channel Mat, got type {}",
            mat.typ()
        )));
    }
    let width = u32::try_from(mat.cols()).map_err(|_| VisionError::InvalidInput("cols".into()))?;
    let height = u32::try_from(mat.rows()).map_err(|_| VisionError::InvalidInput("rows".into()))?;
    let data = if mat.is_continuous() {
        mat.data_bytes()?.to_vec()
    } else {
        mat.try_clone()?.data_bytes()?.to_vec()
    };
    Ok(GrayImage {
        width,
        height,
        data,
    })
}

/// Makes every OpenCV call run on the thread that calls it (`cv::setNumThreads(0)`): no pool of
/// worker threads. softcut already runs its camera work on threads of its own, beside a control
/// loop that must keep its period; OpenCV's workers, one per core, busy-wait between jobs and
/// take that loop's core (on the dry run's two cores, 6 % of the run's CPU time went to a
/// worker of the camera's blur and 3 % to those of the loop's detection). Results do not
/// depend on it. Process-wide; the command line sets it once at start.
pub fn single_threaded() -> Result<(), VisionError> {
    core::set_num_threads(0)?;
    Ok(())
}

/// Undistorts DISTORTED pixel points to normalized image coordinates (x/z, y/z) with OpenCV
/// `undistortPoints` (iterative inverse of the Brown-Conrady model k1 k2 p1 p2 k3; here with up
/// to 100 iterations and a 1e-10 px reprojection tolerance instead of OpenCV's default 5
/// iterations, so that it is a tight reference).
///
/// This is the OpenCV reference for the pure-Rust undistortion of `control::vision` (eq. 17 step
/// 1). Returns an empty vector for empty input; points that are not finite are an error.
pub fn undistort_points_cv(
    cam: &CameraCalibration,
    pts_px: &[[f64; 2]],
) -> Result<Vec<[f64; 2]>, VisionError> {
    validate_calibration(cam)?;
    if pts_px.is_empty() {
        return Ok(Vec::new());
    }
    if pts_px.iter().flatten().any(|v| !v.is_finite()) {
        return Err(VisionError::InvalidInput(
            "pixel points must be finite".into(),
        ));
    }
    let src: Vector<Point2d> = pts_px.iter().map(|p| Point2d::new(p[0], p[1])).collect();
    let mut dst: Vector<Point2d> = Vector::new();
    let k = camera_matrix(cam)?;
    let d = dist_coeffs(cam)?;
    let criteria = core::TermCriteria::new(
        core::TermCriteria_COUNT + core::TermCriteria_EPS,
        100,
        1e-10,
    )?;
    calib3d::undistort_points_iter(
        &src,
        &mut dst,
        &k,
        &d,
        &core::no_array(),
        &core::no_array(),
        criteria,
    )?;
    let out: Vec<[f64; 2]> = dst.iter().map(|p| [p.x, p.y]).collect();
    if out.len() != pts_px.len() || out.iter().flatten().any(|v| !v.is_finite()) {
        return Err(VisionError::OpenCv(
            "undistortPoints returned non-finite or missing points".into(),
        ));
    }
    Ok(out)
}

/// Where points given in the camera frame C (m, z forward) appear in the distorted image of `cam`
/// (OpenCV `projectPoints`, pinhole with k1, k2, p1, p2, k3). Points at or behind the camera plane
/// are left out: the result holds (index into `p_C`, pixel) pairs, in order.
pub fn project_points_cv(
    cam: &CameraCalibration,
    p_C: &[[f64; 3]],
) -> Result<Vec<(usize, [f64; 2])>, VisionError> {
    validate_calibration(cam)?;
    let ahead: Vec<usize> = (0..p_C.len())
        .filter(|&i| p_C[i].iter().all(|v| v.is_finite()) && p_C[i][2] > 1e-6)
        .collect();
    if ahead.is_empty() {
        return Ok(Vec::new());
    }
    let obj: Vector<core::Point3d> = ahead
        .iter()
        .map(|&i| core::Point3d::new(p_C[i][0], p_C[i][1], p_C[i][2]))
        .collect();
    let zero = Mat::from_slice(&[0.0_f64; 3])?.try_clone()?;
    let mut out: Vector<Point2d> = Vector::new();
    calib3d::project_points_def(
        &obj,
        &zero,
        &zero,
        &camera_matrix(cam)?,
        &dist_coeffs(cam)?,
        &mut out,
    )?;
    if out.len() != ahead.len() {
        return Err(VisionError::OpenCv(
            "projectPoints returned a different number of points".into(),
        ));
    }
    Ok(ahead
        .into_iter()
        .zip(out.iter())
        .filter(|(_, q)| q.x.is_finite() && q.y.is_finite())
        .map(|(i, q)| (i, [q.x, q.y]))
        .collect())
}

/// Encodes a grey image as PNG (OpenCV imgcodecs), for recording frames as
/// foxglove.CompressedImage.
pub fn encode_png(img: &GrayImage) -> Result<Vec<u8>, VisionError> {
    let mat = to_mat(img)?;
    let mut buf: Vector<u8> = Vector::new();
    let ok = imgcodecs::imencode(".png", &mat, &mut buf, &Vector::new())?;
    if !ok {
        return Err(VisionError::OpenCv(
            "imencode(.png) refused the image".into(),
        ));
    }
    Ok(buf.to_vec())
}

/// Encodes a frame as JPEG at `quality` (1..=100) for recording as foxglove.CompressedImage:
/// a tenth of the size of PNG for the textured foam, which keeps long recordings small.
pub fn encode_jpeg(img: &GrayImage, quality: i32) -> Result<Vec<u8>, VisionError> {
    if !(1..=100).contains(&quality) {
        return Err(VisionError::InvalidInput(format!(
            "JPEG quality must be in 1..=100, got {quality}"
        )));
    }
    let mat = to_mat(img)?;
    let mut buf: Vector<u8> = Vector::new();
    let params: Vector<i32> = Vector::from_slice(&[imgcodecs::IMWRITE_JPEG_QUALITY, quality]);
    let ok = imgcodecs::imencode(".jpg", &mat, &mut buf, &params)?;
    if !ok {
        return Err(VisionError::OpenCv(
            "imencode(.jpg) refused the image".into(),
        ));
    }
    Ok(buf.to_vec())
}

/// Range of image diameters (px) to give [`DotDetector::new`] for dots of diameter
/// `dot_diameter_m` seen at depths (along the optical axis) between `depth_range_m.0` and
/// `depth_range_m.1`. Pinhole: D_px = f D / z; the lower end allows the perspective squeeze down
/// to the default minimum axis ratio (the area-equivalent diameter is D sqrt(ratio)) and 20 %
/// for distortion; the upper end 25 %.
pub fn diameter_range_px(
    cam: &CameraCalibration,
    dot_diameter_m: f64,
    depth_range_m: (f64, f64),
) -> Result<(f64, f64), VisionError> {
    validate_calibration(cam)?;
    let (z0, z1) = depth_range_m;
    let ok = dot_diameter_m.is_finite()
        && dot_diameter_m > 0.0
        && z0.is_finite()
        && z1.is_finite()
        && z0 > 0.0
        && z1 >= z0;
    if !ok {
        return Err(VisionError::InvalidInput(format!(
            "dot diameter {dot_diameter_m} m and depth range ({z0}, {z1}) m must be positive"
        )));
    }
    let ratio = DetectorParams::default().min_axis_ratio;
    let lo = cam.fx.min(cam.fy) * dot_diameter_m / z1 * ratio.sqrt() * 0.8;
    let hi = cam.fx.max(cam.fy) * dot_diameter_m / z0 * 1.25;
    Ok((lo.max(1.0), hi.max(lo.max(1.0))))
}

/// Which detection pipeline [`DotDetector`] runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DetectionMethod {
    /// Threshold + connected components + moment filters + grey-weighted centroid (default).
    Components,
    /// OpenCV SimpleBlobDetector, 2 threshold levels, minRepeatability 1.
    Blob,
}

/// Tuning of [`DotDetector`]. Grey levels are 0..255; dots are darker than the foam.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectorParams {
    pub method: DetectionMethod,
    /// Pixels strictly darker than this are dot candidates.
    pub threshold: f64,
    /// Smallest accepted minor/major axis ratio of a dot's image ellipse (perspective squeeze).
    pub min_axis_ratio: f64,
    /// Accepted relative deviation of a component's area from that of the ellipse with the same
    /// second moments (`|A / (4 pi sqrt(det C)) - 1| <= fill_tolerance`).
    pub fill_tolerance: f64,
    /// Components closer than this to the image border are rejected (cut-off dots bias centres).
    pub border_margin_px: u32,
    /// Extra pixels around a component's bounding box for the grey-weighted centroid (covers the
    /// blurred edge ramp).
    pub centroid_margin_px: u32,
}

impl Default for DetectorParams {
    fn default() -> Self {
        DetectorParams {
            method: DetectionMethod::Components,
            threshold: 110.0,
            min_axis_ratio: 0.3,
            fill_tolerance: 0.25,
            border_margin_px: 2,
            centroid_margin_px: 2,
        }
    }
}

/// Finds marker dots in camera frames. Keeps its OpenCV buffers between frames.
pub struct DotDetector {
    width: u32,
    height: u32,
    min_area_px: f64,
    max_area_px: f64,
    params: DetectorParams,
    bin: Mat,
    contours: Vector<Vector<core::Point>>,
    /// OpenCV's contour hierarchy: (next, previous, first child, parent) per contour.
    hierarchy: Vector<core::Vec4i>,
    blob: Option<core::Ptr<features2d::SimpleBlobDetector>>,
    keypoints: Vector<core::KeyPoint>,
}

impl DotDetector {
    /// A detector for frames of camera `cam`, for dots whose image diameter lies in
    /// `expected_diameter_px_range` (min, max) pixels, with default [`DetectorParams`].
    pub fn new(
        cam: &CameraCalibration,
        expected_diameter_px_range: (f64, f64),
    ) -> Result<DotDetector, VisionError> {
        Self::with_params(cam, expected_diameter_px_range, DetectorParams::default())
    }

    /// As [`DotDetector::new`] with explicit parameters.
    pub fn with_params(
        cam: &CameraCalibration,
        expected_diameter_px_range: (f64, f64),
        params: DetectorParams,
    ) -> Result<DotDetector, VisionError> {
        validate_calibration(cam)?;
        let (dmin, dmax) = expected_diameter_px_range;
        if !(dmin.is_finite() && dmax.is_finite() && dmin >= 1.0 && dmax >= dmin) {
            return Err(VisionError::InvalidInput(format!(
                "expected dot diameter range must satisfy 1 <= min <= max, got ({dmin}, {dmax})"
            )));
        }
        let params_ok = params.threshold.is_finite()
            && params.threshold > 0.0
            && params.threshold < 255.0
            && params.min_axis_ratio.is_finite()
            && (0.0..=1.0).contains(&params.min_axis_ratio)
            && params.fill_tolerance.is_finite()
            && params.fill_tolerance > 0.0;
        if !params_ok {
            return Err(VisionError::InvalidInput(format!(
                "detector parameters out of range: {params:?}"
            )));
        }
        let min_area_px = std::f64::consts::FRAC_PI_4 * dmin * dmin;
        let max_area_px = std::f64::consts::FRAC_PI_4 * dmax * dmax;
        let blob = match params.method {
            DetectionMethod::Components => None,
            DetectionMethod::Blob => {
                let mut p = features2d::SimpleBlobDetector_Params::default()?;
                // Two threshold levels: threshold - 10 and threshold (OpenCV loops t < max).
                p.threshold_step = 10.0;
                p.min_threshold = (params.threshold - 10.0) as f32;
                p.max_threshold = (params.threshold + 1.0) as f32;
                p.min_repeatability = 1;
                p.min_dist_between_blobs = (dmin / 2.0) as f32;
                p.filter_by_color = true;
                p.blob_color = 0;
                p.filter_by_area = true;
                p.min_area = min_area_px as f32;
                p.max_area = max_area_px as f32;
                p.filter_by_circularity = true;
                p.min_circularity = 0.5;
                p.max_circularity = f32::MAX;
                p.filter_by_inertia = true;
                p.min_inertia_ratio = (params.min_axis_ratio * params.min_axis_ratio) as f32;
                p.max_inertia_ratio = f32::MAX;
                p.filter_by_convexity = true;
                p.min_convexity = 0.8;
                p.max_convexity = f32::MAX;
                Some(features2d::SimpleBlobDetector::create(p)?)
            }
        };
        Ok(DotDetector {
            width: cam.width,
            height: cam.height,
            min_area_px,
            max_area_px,
            params,
            bin: Mat::default(),
            contours: Vector::new(),
            hierarchy: Vector::new(),
            blob,
            keypoints: Vector::new(),
        })
    }

    /// Dot centres in DISTORTED pixel coordinates, sub-pixel (eq. 17 step 1: image points of
    /// the marks). Components touching the border margin, too small or too large, too elongated
    /// or not ellipse-shaped are rejected. Order: raster order of each dot's
    /// first pixel for `Components`, detector order for `Blob`.
    ///
    /// Note on bias: the centroid of a dot's image ellipse is not exactly the projection of the
    /// dot's centre (perspective); for dots a few mm wide seen from tens of cm the difference is
    /// a few hundredths of a pixel (see the tests).
    pub fn detect(&mut self, img: &GrayImage) -> Result<Vec<[f64; 2]>, VisionError> {
        let src = to_mat(img)?;
        if img.width != self.width || img.height != self.height {
            return Err(VisionError::SizeMismatch {
                got_w: img.width,
                got_h: img.height,
                want_w: self.width,
                want_h: self.height,
            });
        }
        match self.params.method {
            DetectionMethod::Components => self.detect_components(&src, &img.data),
            DetectionMethod::Blob => self.detect_blob(&src),
        }
    }

    fn detect_blob(&mut self, src: &impl core::ToInputArray) -> Result<Vec<[f64; 2]>, VisionError> {
        let Some(blob) = self.blob.as_mut() else {
            return Err(VisionError::InvalidInput("blob detector not built".into()));
        };
        self.keypoints.clear();
        features2d::Feature2DTrait::detect(blob, src, &mut self.keypoints, &core::no_array())?;
        let m = self.params.border_margin_px as f64;
        let (w, h) = (self.width as f64, self.height as f64);
        let mut out = Vec::with_capacity(self.keypoints.len());
        for kp in self.keypoints.iter() {
            let (x, y, r) = (kp.pt().x as f64, kp.pt().y as f64, kp.size() as f64 / 2.0);
            if !(x.is_finite() && y.is_finite() && r.is_finite()) {
                continue;
            }
            if x - r < m || y - r < m || x + r > w - 1.0 - m || y + r > h - 1.0 - m {
                continue;
            }
            out.push([x, y]);
        }
        Ok(out)
    }

    fn detect_components(
        &mut self,
        src: &impl core::ToInputArray,
        data: &[u8],
    ) -> Result<Vec<[f64; 2]>, VisionError> {
        imgproc::threshold(
            src,
            &mut self.bin,
            self.params.threshold - 0.5,
            255.0,
            imgproc::THRESH_BINARY_INV,
        )?;
        let w = self.width as usize;
        let h = self.height as usize;
        if data.len() != w * h || self.bin.total() != w * h || !self.bin.is_continuous() {
            return Err(VisionError::OpenCv(
                "binary image has the wrong size".into(),
            ));
        }
        // The boundaries of every dark component (8-connected) and of its holes, traced by
        // OpenCV; only the boundaries are walked, so the large dark background costs its
        // perimeter, not its area. RETR_CCOMP puts every component's outer boundary at the top
        // level, also a dot inside the bright face inside the dark background (a hole's
        // component), and the holes' boundaries below it: those are skipped.
        self.contours.clear();
        self.hierarchy.clear();
        imgproc::find_contours_with_hierarchy(
            &self.bin,
            &mut self.contours,
            &mut self.hierarchy,
            imgproc::RETR_CCOMP,
            imgproc::CHAIN_APPROX_SIMPLE,
            core::Point::new(0, 0),
        )?;
        if self.hierarchy.len() != self.contours.len() {
            return Err(VisionError::OpenCv(
                "findContours returned a hierarchy of the wrong length".into(),
            ));
        }
        let bin: &[u8] = self.bin.data_bytes()?;
        let margin = self.params.border_margin_px as i64;
        let cm = self.params.centroid_margin_px as i64;
        // A component fits in a box of side at most this (the largest accepted dot, with room
        // for the shape filters to judge it).
        let max_side =
            (2.0 * (self.max_area_px / std::f64::consts::FRAC_PI_4).sqrt()).ceil() as i64 + 2;
        let mut found: Vec<((i64, i64), [f64; 2])> = Vec::new();
        for idx in 0..self.contours.len() {
            // A hole's boundary (it has a parent): the bright region inside a component.
            if self.hierarchy.get(idx)?[3] >= 0 {
                continue;
            }
            let contour = self.contours.get(idx)?;
            let r = imgproc::bounding_rect(&contour)?;
            let (l, t, bw, bh) = (r.x as i64, r.y as i64, r.width as i64, r.height as i64);
            if bw < 1 || bh < 1 || bw > max_side || bh > max_side {
                continue;
            }
            if ((bw * bh) as f64) < self.min_area_px {
                continue;
            }
            if l < margin || t < margin || l + bw > w as i64 - margin || t + bh > h as i64 - margin
            {
                continue;
            }
            // The component's pixels: the filled outer boundary, where the image is dark.
            let mut mask = Mat::zeros(bh as i32, bw as i32, core::CV_8UC1)?.to_mat()?;
            imgproc::draw_contours(
                &mut mask,
                &self.contours,
                idx as i32,
                core::Scalar::all(255.0),
                imgproc::FILLED,
                imgproc::LINE_8,
                &core::no_array(),
                0,
                core::Point::new(-r.x, -r.y),
            )?;
            let mask_px: &[u8] = mask.data_bytes()?;
            let member = |row: i64, col: i64| -> bool {
                if row < t || row >= t + bh || col < l || col >= l + bw {
                    return false;
                }
                let m = mask_px.get(((row - t) * bw + (col - l)) as usize);
                let b = bin.get(row as usize * w + col as usize);
                matches!((m, b), (Some(&m), Some(&b)) if m != 0 && b != 0)
            };
            // Second moments of the binary component: shape filters.
            let (mut s1x, mut s1y, mut sxx, mut syy, mut sxy, mut cnt) =
                (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
            let mut first: Option<(i64, i64)> = None;
            for row in t..t + bh {
                for col in l..l + bw {
                    if member(row, col) {
                        first.get_or_insert((row, col));
                        let (x, y) = ((col - l) as f64, (row - t) as f64);
                        s1x += x;
                        s1y += y;
                        sxx += x * x;
                        syy += y * y;
                        sxy += x * y;
                        cnt += 1.0;
                    }
                }
            }
            let Some(first) = first else {
                continue;
            };
            if cnt < self.min_area_px || cnt > self.max_area_px {
                continue;
            }
            let (mx, my) = (s1x / cnt, s1y / cnt);
            // Covariance with the 1/12 pixel-area term (a pixel is a unit square).
            let cxx = sxx / cnt - mx * mx + 1.0 / 12.0;
            let cyy = syy / cnt - my * my + 1.0 / 12.0;
            let cxy = sxy / cnt - mx * my;
            let tr = cxx + cyy;
            let det = cxx * cyy - cxy * cxy;
            let disc = ((cxx - cyy) * (cxx - cyy) / 4.0 + cxy * cxy).sqrt();
            let (l1, l2) = (tr / 2.0 + disc, tr / 2.0 - disc);
            if !(det > 0.0 && l2 > 0.0 && l1 > 0.0) {
                continue;
            }
            if (l2 / l1).sqrt() < self.params.min_axis_ratio {
                continue;
            }
            let fill = cnt / (4.0 * std::f64::consts::PI * det.sqrt());
            if (fill - 1.0).abs() > self.params.fill_tolerance {
                continue;
            }
            // Grey-weighted centroid over the bbox grown by the centroid margin, with the
            // background level estimated on the window's perimeter; dark pixels of any other
            // component in the window are left out.
            let x0 = (l - cm).max(0) as usize;
            let y0 = (t - cm).max(0) as usize;
            let x1 = ((l + bw + cm) as usize).min(w) - 1;
            let y1 = ((t + bh + cm) as usize).min(h) - 1;
            let (mut bg_sum, mut bg_n) = (0.0, 0.0);
            for row in y0..=y1 {
                for col in x0..=x1 {
                    if row == y0 || row == y1 || col == x0 || col == x1 {
                        if let Some(&v) = data.get(row * w + col) {
                            bg_sum += v as f64;
                            bg_n += 1.0;
                        }
                    }
                }
            }
            if bg_n < 1.0 {
                continue;
            }
            let bg = bg_sum / bg_n;
            let (mut sw, mut swx, mut swy) = (0.0, 0.0, 0.0);
            for row in y0..=y1 {
                for col in x0..=x1 {
                    let i = row * w + col;
                    let (Some(&v), Some(&b)) = (data.get(i), bin.get(i)) else {
                        continue;
                    };
                    if b != 0 && !member(row as i64, col as i64) {
                        continue;
                    }
                    let wgt = bg - v as f64;
                    if wgt > 0.0 {
                        sw += wgt;
                        swx += wgt * col as f64;
                        swy += wgt * row as f64;
                    }
                }
            }
            if sw <= 0.0 {
                continue;
            }
            let (u, v) = (swx / sw, swy / sw);
            if u.is_finite() && v.is_finite() {
                found.push((first, [u, v]));
            }
        }
        // Raster order of each dot's first pixel, whatever order the boundaries were traced in.
        found.sort_by_key(|(first, _)| *first);
        Ok(found.into_iter().map(|(_, p)| p).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::camera::{RenderOptions, Renderer, TopSurface};
    use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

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

    /// Camera at `eye` looking at `target` (OpenCV axes: z forward, x right, y down; W z up).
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

    /// A row of dots on the top face (z = 0.05 in W), y = 0.05 in W, every 30 mm.
    fn dots() -> Vec<Point3<f64>> {
        (0..12)
            .map(|i| Point3::new(0.12 + 0.03 * i as f64, 0.05, 0.05))
            .collect()
    }

    fn camera_pose() -> Isometry3<f64> {
        look_at(
            Vector3::new(0.12, 0.02, 0.30),
            Vector3::new(0.27, 0.05, 0.05),
        )
    }

    /// OpenCV projectPoints of world points (independent reference for the detector).
    fn project_cv(
        cam: &CameraCalibration,
        X_WC: &Isometry3<f64>,
        p_W: &[Point3<f64>],
    ) -> Vec<[f64; 2]> {
        let X_CW = X_WC.inverse();
        let obj: Vector<core::Point3d> = p_W
            .iter()
            .map(|p| {
                let q = X_CW * p;
                core::Point3d::new(q.x, q.y, q.z)
            })
            .collect();
        let zero = Mat::from_slice(&[0.0_f64; 3]).unwrap().try_clone().unwrap();
        let mut out: Vector<Point2d> = Vector::new();
        calib3d::project_points_def(
            &obj,
            &zero,
            &zero,
            &camera_matrix(cam).unwrap(),
            &dist_coeffs(cam).unwrap(),
            &mut out,
        )
        .unwrap();
        out.iter().map(|p| [p.x, p.y]).collect()
    }

    /// Expected dot centres: in front of the camera and at least `m` px inside the image.
    fn expected(cam: &CameraCalibration, X_WC: &Isometry3<f64>, m: f64) -> Vec<[f64; 2]> {
        let X_CW = X_WC.inverse();
        let pts: Vec<Point3<f64>> = dots().into_iter().filter(|p| (X_CW * p).z > 0.0).collect();
        project_cv(cam, X_WC, &pts)
            .into_iter()
            .filter(|p| {
                p[0] > m && p[1] > m && p[0] < cam.width as f64 - m && p[1] < cam.height as f64 - m
            })
            .collect()
    }

    /// Every expected (well inside) dot must be found, and every detection must be the projection
    /// of some dot (none spurious, even near the border). Returns the largest distance.
    fn max_match_error(expected: &[[f64; 2]], all: &[[f64; 2]], found: &[[f64; 2]]) -> f64 {
        let dist =
            |a: &[f64; 2], b: &[f64; 2]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
        let nearest = |p: &[f64; 2], set: &[[f64; 2]]| {
            set.iter().map(|q| dist(p, q)).fold(f64::MAX, f64::min)
        };
        let mut worst: f64 = 0.0;
        for e in expected {
            worst = worst.max(nearest(e, found));
        }
        for f in found {
            worst = worst.max(nearest(f, all));
        }
        assert!(found.len() >= expected.len() && found.len() <= all.len());
        worst
    }

    #[test]
    fn detected_centres_match_projection_with_blur_and_noise() {
        let cam = calib([0.0; 5]);
        let X_WC = camera_pose();
        let mut ren = Renderer::new(&cam, 7).unwrap();
        let img = ren.render(&X_WC, &top(), &dots(), 0.006).unwrap();
        let exp = expected(&cam, &X_WC, 15.0);
        let all = expected(&cam, &X_WC, -1e9);
        assert!(
            exp.len() >= 6,
            "scene should show several dots, got {}",
            exp.len()
        );
        for method in [DetectionMethod::Components, DetectionMethod::Blob] {
            let params = DetectorParams {
                method,
                ..DetectorParams::default()
            };
            let mut det = DotDetector::with_params(&cam, (4.0, 40.0), params).unwrap();
            let found = det.detect(&img).unwrap();
            let err = max_match_error(&exp, &all, &found);
            eprintln!("{method:?}: {} dots, max error {err:.4} px", found.len());
            let tol = if method == DetectionMethod::Components {
                0.3
            } else {
                0.5
            };
            assert!(err < tol, "{method:?}: max error {err} px");
        }
    }

    /// Area centroid of a closed polygon (shoelace formula).
    fn polygon_centroid(p: &[[f64; 2]]) -> [f64; 2] {
        let (mut a, mut cx, mut cy) = (0.0, 0.0, 0.0);
        for i in 0..p.len() {
            let (q, r) = (p[i], p[(i + 1) % p.len()]);
            let c = q[0] * r[1] - r[0] * q[1];
            a += c;
            cx += (q[0] + r[0]) * c;
            cy += (q[1] + r[1]) * c;
        }
        [cx / (3.0 * a), cy / (3.0 * a)]
    }

    #[test]
    fn centroid_is_the_image_ellipse_centre_and_perspective_bias_is_small() {
        // Without noise and texture the detector must find the area centroid of the projected
        // outline (shoelace truth) to a few hundredths of a pixel; that centroid differs from the
        // projection of the dot's centre only by the perspective bias, which is measured here.
        let cam = calib([-0.28, 0.09, 0.0, 0.0, 0.0]);
        let X_WC = camera_pose();
        let opts = RenderOptions {
            texture_amplitude: 0.0,
            noise_sigma: 0.0,
            ..RenderOptions::default()
        };
        let d = 0.008;
        let mut ren = Renderer::with_options(&cam, 1, opts).unwrap();
        let img = ren.render(&X_WC, &top(), &dots(), d).unwrap();
        let mut det = DotDetector::new(&cam, (4.0, 40.0)).unwrap();
        let found = det.detect(&img).unwrap();
        let centres = expected(&cam, &X_WC, 15.0);
        assert!(centres.len() >= 6);
        let (mut worst_fit, mut worst_bias) = (0.0_f64, 0.0_f64);
        for p in dots() {
            let c = project_cv(&cam, &X_WC, &[p])[0];
            if !centres.iter().any(|e| e == &c) {
                continue;
            }
            let outline: Vec<Point3<f64>> = (0..720)
                .map(|k| {
                    let a = std::f64::consts::TAU * k as f64 / 720.0;
                    p + Vector3::new(a.cos(), a.sin(), 0.0) * (d / 2.0)
                })
                .collect();
            let g = polygon_centroid(&project_cv(&cam, &X_WC, &outline));
            let f = found
                .iter()
                .copied()
                .min_by(|a, b| {
                    let da = (a[0] - g[0]).hypot(a[1] - g[1]);
                    let db = (b[0] - g[0]).hypot(b[1] - g[1]);
                    da.total_cmp(&db)
                })
                .unwrap();
            worst_fit = worst_fit.max((f[0] - g[0]).hypot(f[1] - g[1]));
            worst_bias = worst_bias.max((c[0] - g[0]).hypot(c[1] - g[1]));
        }
        eprintln!("centroid error {worst_fit:.4} px, perspective bias {worst_bias:.4} px");
        assert!(worst_fit < 0.05, "centroid error {worst_fit} px");
        assert!(worst_bias < 0.1, "perspective bias {worst_bias} px");
    }

    #[test]
    fn distorted_centres_and_undistortion_reference() {
        let cam = calib([-0.28, 0.09, 0.001, -0.0015, 0.0]);
        let X_WC = camera_pose();
        let mut ren = Renderer::new(&cam, 11).unwrap();
        let img = ren.render(&X_WC, &top(), &dots(), 0.006).unwrap();
        let exp = expected(&cam, &X_WC, 15.0);
        let all = expected(&cam, &X_WC, -1e9);
        assert!(exp.len() >= 6);
        let mut det = DotDetector::new(&cam, (4.0, 40.0)).unwrap();
        let found = det.detect(&img).unwrap();
        let err = max_match_error(&exp, &all, &found);
        assert!(err < 0.3, "max error {err} px");
        // The distortion is not negligible here: the pinhole projection is pixels away.
        let cam0 = calib([0.0; 5]);
        let pin = expected(&cam0, &X_WC, -1e9);
        let und = undistort_points_cv(&cam, &found).unwrap();
        let X_CW = X_WC.inverse();
        let normalized: Vec<[f64; 2]> = dots()
            .iter()
            .map(|p| X_CW * p)
            .filter(|q| q.z > 0.0)
            .map(|q| [q.x / q.z, q.y / q.z])
            .collect();
        assert_eq!(pin.len(), normalized.len());
        let mut shifted = 0;
        for (f, n) in found.iter().zip(und.iter()) {
            let best = normalized
                .iter()
                .map(|m| ((m[0] - n[0]).powi(2) + (m[1] - n[1]).powi(2)).sqrt())
                .fold(f64::MAX, f64::min);
            assert!(
                best < 1e-3,
                "undistorted {n:?} is {best} from the pinhole point"
            );
            let pin_px = [cam.fx * n[0] + cam.cx, cam.fy * n[1] + cam.cy];
            if ((pin_px[0] - f[0]).powi(2) + (pin_px[1] - f[1]).powi(2)).sqrt() > 2.0 {
                shifted += 1;
            }
        }
        assert!(
            shifted >= 3,
            "distortion should move several dots by > 2 px"
        );
    }

    #[test]
    fn undistort_inverts_closed_form_distortion() {
        // Brown-Conrady by hand: x_d = x (1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2).
        let k = [-0.2, 0.05, 0.002, -0.001, 0.01];
        let cam = calib(k);
        let pts = [[0.0, 0.0], [0.3, -0.2], [-0.4, 0.25], [0.1, 0.35]];
        let px: Vec<[f64; 2]> = pts
            .iter()
            .map(|&[x, y]| {
                let r2 = x * x + y * y;
                let radial = 1.0 + k[0] * r2 + k[1] * r2 * r2 + k[4] * r2 * r2 * r2;
                let xd = x * radial + 2.0 * k[2] * x * y + k[3] * (r2 + 2.0 * x * x);
                let yd = y * radial + k[2] * (r2 + 2.0 * y * y) + 2.0 * k[3] * x * y;
                [cam.fx * xd + cam.cx, cam.fy * yd + cam.cy]
            })
            .collect();
        let und = undistort_points_cv(&cam, &px).unwrap();
        for (u, p) in und.iter().zip(pts.iter()) {
            assert!(
                (u[0] - p[0]).abs() < 1e-8 && (u[1] - p[1]).abs() < 1e-8,
                "{u:?} vs {p:?}"
            );
        }
        assert!(undistort_points_cv(&cam, &[]).unwrap().is_empty());
        assert!(undistort_points_cv(&cam, &[[f64::NAN, 1.0]]).is_err());
    }

    #[test]
    fn out_of_view_dots_are_not_drawn() {
        let cam = calib([-0.28, 0.09, 0.0, 0.0, 0.0]);
        let X_WC = camera_pose();
        let X_CW = X_WC.inverse();
        // Behind the camera, far to the side (beyond the field of view, where the distortion
        // polynomial would fold them back into the image), and below the image.
        let hidden = [
            X_WC * Point3::new(0.0, 0.0, -0.2),
            X_WC * Point3::new(0.05, 0.0, -0.01),
            X_WC * Point3::new(3.0, 0.1, 0.5),
            X_WC * Point3::new(-2.0, -2.0, 0.4),
            Point3::new(0.12, 0.05, 0.05),
        ];
        for p in &hidden[..2] {
            assert!((X_CW * p).z < 0.0);
        }
        let mut a = Renderer::new(&cam, 3).unwrap();
        let mut b = Renderer::new(&cam, 3).unwrap();
        let with = a.render(&X_WC, &top(), &hidden, 0.006).unwrap();
        let without = b.render(&X_WC, &top(), &[], 0.006).unwrap();
        assert_eq!(with, without);
        let mut det = DotDetector::new(&cam, (4.0, 40.0)).unwrap();
        assert!(det.detect(&without).unwrap().is_empty());
    }

    /// A block of `size` (x, y, h) at yaw `yaw` about its corner, a curved row of 4 mm dots
    /// 10 mm apart across its top face, seen from 0.3 m above the face's centre (slightly
    /// off-axis): the view, the dots in W and the block.
    fn block_scene(
        size: (f64, f64),
        yaw: f64,
        shift: (f64, f64),
    ) -> (Isometry3<f64>, TopSurface, Vec<Point3<f64>>) {
        let (sx, sy, h) = (size.0, size.1, 0.08);
        let top = TopSurface {
            X_WO: Isometry3::from_parts(
                Translation3::new(0.4, -0.1, 0.0),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
            ),
            size: Vector3::new(sx, sy, h),
        };
        let dots: Vec<Point3<f64>> = (0..)
            .map(|k| 0.01 + 0.01 * k as f64)
            .take_while(|x| *x <= sx - 0.01)
            .map(|x| {
                let y = 0.5 * sy + 0.015 + 0.01 * (x / sx * std::f64::consts::PI).sin();
                top.X_WO * Point3::new(x, y, h)
            })
            .collect();
        let centre = top.X_WO * Point3::new(0.5 * sx, 0.5 * sy, h);
        // (never straight down: look_at needs the view off the vertical)
        let eye = centre.coords + Vector3::new(shift.0, shift.1 - 0.01, 0.30);
        (look_at(eye, centre.coords), top, dots)
    }

    #[test]
    fn dots_are_found_wherever_they_lie_also_on_a_block_fully_in_view() {
        let cam = calib([-0.05, 0.01, 0.0, 0.0, 0.0]);
        let range = diameter_range_px(&cam, 0.004, (0.2, 0.5)).unwrap();
        let dim = RenderOptions {
            foam_level: 140.0,
            texture_amplitude: 8.0,
            background_level: 30.0,
            dot_level: 15.0,
            ..RenderOptions::default()
        };
        let bright = RenderOptions {
            foam_level: 230.0,
            texture_amplitude: 12.0,
            background_level: 150.0,
            dot_level: 60.0,
            noise_sigma: 3.0,
            ..RenderOptions::default()
        };
        let lights = [
            ("default", RenderOptions::default()),
            ("dim", dim),
            ("bright", bright),
        ];
        // (size, yaw, camera offset, whole block in view)
        let scenes = [
            ((0.15, 0.12), 0.0, (0.0, 0.0), true),
            ((0.15, 0.12), 0.5, (0.02, -0.03), true),
            ((0.10, 0.08), -0.3, (-0.03, 0.02), true),
            ((0.20, 0.20), 0.2, (0.01, 0.0), true),
            ((0.20, 0.20), 0.0, (0.12, 0.0), true),
            ((0.40, 0.30), 0.0, (0.0, 0.0), false),
        ];
        for (name, opts) in lights {
            for (k, (size, yaw, shift, whole)) in scenes.iter().enumerate() {
                let (X_WC, top, dots_W) = block_scene(*size, *yaw, *shift);
                let mut ren = Renderer::with_options(&cam, 11 + k as u64, opts).unwrap();
                let img = ren.render(&X_WC, &top, &dots_W, 0.004).unwrap();
                // The scene is what it claims: the image's corners see the block or not.
                let corner = img.data[0].max(img.data[img.data.len() - 1]) as f64;
                let dark_around = corner < 0.5 * (opts.background_level + opts.foam_level);
                assert_eq!(dark_around, *whole, "{name} scene {k}: corner {corner}");
                let all = project_cv(&cam, &X_WC, &dots_W);
                let m = 15.0;
                let exp: Vec<[f64; 2]> = all
                    .iter()
                    .copied()
                    .filter(|p| {
                        p[0] > m
                            && p[1] > m
                            && p[0] < cam.width as f64 - m
                            && p[1] < cam.height as f64 - m
                    })
                    .collect();
                assert!(
                    exp.len() >= 8,
                    "{name} scene {k}: {} dots in view",
                    exp.len()
                );
                let mut det = DotDetector::new(&cam, range).unwrap();
                let found = det.detect(&img).unwrap();
                let err = max_match_error(&exp, &all, &found);
                assert!(
                    err < 0.3,
                    "{name} scene {k}: {} of {} dots, max error {err} px",
                    found.len(),
                    exp.len()
                );
            }
        }
    }

    #[test]
    fn empty_scenes_give_no_dots() {
        let cam = calib([0.0; 5]);
        let mut det = DotDetector::new(&cam, (4.0, 40.0)).unwrap();
        let mut ren = Renderer::new(&cam, 5).unwrap();
        // Foam only (textured, noisy), seen from above; then foam and background, oblique.
        let down = look_at(
            Vector3::new(0.3, 0.05, 0.25),
            Vector3::new(0.3, 0.0501, 0.05),
        );
        let img = ren.render(&down, &top(), &[], 0.006).unwrap();
        assert!(img.data.iter().all(|&v| v > 160));
        let mean = img.data.iter().map(|&v| v as f64).sum::<f64>() / img.data.len() as f64;
        assert!(
            (mean - 190.0).abs() < 15.0,
            "mostly foam expected, mean {mean}"
        );
        assert!(det.detect(&img).unwrap().is_empty());
        let img = ren.render(&camera_pose(), &top(), &[], 0.006).unwrap();
        assert!(det.detect(&img).unwrap().is_empty());
        // Looking at the sky: background only; and straddling the block's edge.
        let sky = look_at(Vector3::new(0.2, 0.0, 0.3), Vector3::new(0.2, 0.01, 1.0));
        let img = ren.render(&sky, &top(), &dots(), 0.006).unwrap();
        assert!(img.data.iter().all(|&v| (50..=90).contains(&v)));
        assert!(det.detect(&img).unwrap().is_empty());
        let edge = look_at(
            Vector3::new(0.2, -0.05, 0.3),
            Vector3::new(0.2, -0.0499, 0.05),
        );
        let img = ren.render(&edge, &top(), &[], 0.006).unwrap();
        assert!(det.detect(&img).unwrap().is_empty());
    }

    #[test]
    fn corrupted_and_mismatched_images_are_errors() {
        let cam = calib([0.0; 5]);
        let mut det = DotDetector::new(&cam, (4.0, 40.0)).unwrap();
        let bad = GrayImage {
            width: 640,
            height: 480,
            data: vec![200; 640 * 480 - 1],
        };
        assert!(matches!(
            det.detect(&bad),
            Err(VisionError::CorruptedImage { .. })
        ));
        assert!(matches!(
            encode_png(&bad),
            Err(VisionError::CorruptedImage { .. })
        ));
        let huge = GrayImage {
            width: u32::MAX,
            height: u32::MAX,
            data: vec![],
        };
        assert!(det.detect(&huge).is_err());
        let small = GrayImage {
            width: 320,
            height: 240,
            data: vec![200; 320 * 240],
        };
        assert!(matches!(
            det.detect(&small),
            Err(VisionError::SizeMismatch { .. })
        ));
        assert!(DotDetector::new(&cam, (f64::NAN, 3.0)).is_err());
        assert!(DotDetector::new(&cam, (10.0, 3.0)).is_err());
        let mut bad_cam = cam.clone();
        bad_cam.fx = f64::NAN;
        assert!(DotDetector::new(&bad_cam, (4.0, 40.0)).is_err());
        assert!(Renderer::new(&bad_cam, 1).is_err());
        let mut ren = Renderer::new(&cam, 1).unwrap();
        let nan_pose = Isometry3::translation(f64::NAN, 0.0, 0.0);
        assert!(ren.render(&nan_pose, &top(), &dots(), 0.006).is_err());
        assert!(ren.render(&camera_pose(), &top(), &dots(), -1.0).is_err());
    }

    #[test]
    fn arbitrary_images_never_panic_and_give_finite_in_image_points() {
        use rand::{Rng, SeedableRng};
        let cam = calib([0.0; 5]);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(99);
        for method in [DetectionMethod::Components, DetectionMethod::Blob] {
            let params = DetectorParams {
                method,
                ..DetectorParams::default()
            };
            let mut det = DotDetector::with_params(&cam, (4.0, 40.0), params).unwrap();
            let images = [
                (0..640 * 480)
                    .map(|_| rng.random::<u8>())
                    .collect::<Vec<u8>>(),
                vec![0; 640 * 480],
                vec![255; 640 * 480],
                (0..640 * 480)
                    .map(|i| {
                        if (i / 640 / 8 + i % 640 / 8) % 2 == 0 {
                            0
                        } else {
                            255
                        }
                    })
                    .collect(),
            ];
            for data in images {
                let img = GrayImage {
                    width: 640,
                    height: 480,
                    data,
                };
                let pts = det.detect(&img).unwrap();
                assert!(pts
                    .iter()
                    .all(|p| (0.0..640.0).contains(&p[0]) && (0.0..480.0).contains(&p[1])));
            }
        }
    }

    #[test]
    fn diameter_range_from_marker_size_and_depths() {
        let cam = calib([0.0; 5]);
        // 6 mm dots between 0.2 m and 0.5 m: f D / z = 590*0.006/0.5 = 7.08 px (times
        // sqrt(0.3)*0.8 = 0.43818) and 600*0.006/0.2 = 18 px (times 1.25).
        let (lo, hi) = diameter_range_px(&cam, 0.006, (0.2, 0.5)).unwrap();
        assert!((lo - 7.08 * 0.3_f64.sqrt() * 0.8).abs() < 1e-12, "{lo}");
        assert!((hi - 22.5).abs() < 1e-12, "{hi}");
        // The rendered test scene's dots (depths about 0.25..0.45 m) fall inside that range.
        let mut det = DotDetector::new(&cam, (lo, hi)).unwrap();
        let mut ren = Renderer::new(&cam, 4).unwrap();
        let X_WC = camera_pose();
        let img = ren.render(&X_WC, &top(), &dots(), 0.006).unwrap();
        let exp = expected(&cam, &X_WC, 15.0);
        let all = expected(&cam, &X_WC, -1e9);
        assert!(max_match_error(&exp, &all, &det.detect(&img).unwrap()) < 0.3);
        assert!(diameter_range_px(&cam, 0.006, (0.5, 0.2)).is_err());
        assert!(diameter_range_px(&cam, f64::NAN, (0.2, 0.5)).is_err());
    }

    #[test]
    fn same_seed_same_bytes() {
        let cam = calib([-0.1, 0.0, 0.0, 0.0, 0.0]);
        let mut a = Renderer::new(&cam, 42).unwrap();
        let mut b = Renderer::new(&cam, 42).unwrap();
        let mut c = Renderer::new(&cam, 43).unwrap();
        for _ in 0..2 {
            let ia = a.render(&camera_pose(), &top(), &dots(), 0.006).unwrap();
            let ib = b.render(&camera_pose(), &top(), &dots(), 0.006).unwrap();
            let ic = c.render(&camera_pose(), &top(), &dots(), 0.006).unwrap();
            assert_eq!(ia.data, ib.data);
            assert_ne!(ia.data, ic.data);
        }
    }

    #[test]
    fn noise_and_blur_have_the_requested_statistics() {
        // Uniform foam (no texture) seen straight down: the pixel spread is the noise sigma.
        let cam = calib([0.0; 5]);
        let opts = RenderOptions {
            texture_amplitude: 0.0,
            noise_sigma: 4.0,
            ..RenderOptions::default()
        };
        let mut ren = Renderer::with_options(&cam, 9, opts).unwrap();
        let down = look_at(
            Vector3::new(0.3, 0.05, 0.25),
            Vector3::new(0.3, 0.0501, 0.05),
        );
        let img = ren.render(&down, &top(), &[], 0.006).unwrap();
        let n = img.data.len() as f64;
        let mean = img.data.iter().map(|&v| v as f64).sum::<f64>() / n;
        let var = img
            .data
            .iter()
            .map(|&v| (v as f64 - mean).powi(2))
            .sum::<f64>()
            / n;
        assert!((mean - 190.0).abs() < 0.1, "mean {mean}");
        // Rounding to integers adds 1/12 to the variance.
        assert!((var - (16.0 + 1.0 / 12.0)).abs() < 0.3, "variance {var}");
    }

    #[test]
    fn png_round_trip() {
        let cam = calib([0.0; 5]);
        let mut ren = Renderer::new(&cam, 2).unwrap();
        let img = ren.render(&camera_pose(), &top(), &dots(), 0.006).unwrap();
        let png = encode_png(&img).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
        let buf: Vector<u8> = Vector::from_slice(&png);
        let dec = imgcodecs::imdecode(&buf, imgcodecs::IMREAD_GRAYSCALE).unwrap();
        assert_eq!(from_mat(&dec).unwrap(), img);
    }

    #[test]
    fn jpeg_round_trip_is_close_and_small() {
        let cam = calib([0.0; 5]);
        let mut ren = Renderer::new(&cam, 2).unwrap();
        let img = ren.render(&camera_pose(), &top(), &dots(), 0.006).unwrap();
        let jpg = encode_jpeg(&img, 80).unwrap();
        assert_eq!(&jpg[..3], b"\xff\xd8\xff", "JPEG SOI marker");
        let png = encode_png(&img).unwrap();
        assert!(jpg.len() < png.len(), "{} vs {}", jpg.len(), png.len());
        let buf: Vector<u8> = Vector::from_slice(&jpg);
        let dec =
            from_mat(&imgcodecs::imdecode(&buf, imgcodecs::IMREAD_GRAYSCALE).unwrap()).unwrap();
        assert_eq!((dec.width, dec.height), (img.width, img.height));
        let mean_abs = img
            .data
            .iter()
            .zip(&dec.data)
            .map(|(a, b)| (*a as f64 - *b as f64).abs())
            .sum::<f64>()
            / img.data.len() as f64;
        assert!(mean_abs < 4.0, "mean absolute error {mean_abs}");
        assert!(encode_jpeg(&img, 0).is_err());
        assert!(encode_jpeg(&img, 101).is_err());
    }
}
