//! The dry run's camera thread: renders the synthetic images beside the control loop.
//!
//! The simulated cell asks for a frame at the camera rate (capture time t_f, camera pose, dots);
//! the request goes to this thread, which renders it with [`Renderer`] while the loop goes on,
//! and the loop takes the image back when the frame is delivered, one camera period after its
//! capture (a real camera's frame also arrives a frame time later). Requests are rendered in
//! order by one thread from one seeded renderer, and the loop takes each image at a fixed
//! simulated time, so a run stays exactly repeatable: the thread changes when the work is done,
//! never what is computed.
#![allow(non_snake_case)]

use std::collections::VecDeque;
use std::sync::mpsc::{self, Receiver, SyncSender};
use std::thread::JoinHandle;

use nalgebra::Point3;

use crate::cell::GrayImage;
use crate::plan::model::Plan;
use crate::sim::camera::{Renderer, TopSurface};
use crate::sim::cell::{CameraProducer, CameraView};
use crate::sim::{SimCell, World};
use crate::vision::DotDetector;

/// The dots of one camera image, ready for the controller.
#[derive(Debug, Clone, PartialEq)]
pub struct Seen {
    /// Exposure time (s, cell clock).
    pub t_s: f64,
    /// Dot centres in the distorted image (pixels).
    pub points_px: Vec<[f64; 2]>,
    /// Candidates of the blade's foot line in the distorted image (pixels, [`crate::blade_foot`]).
    pub foot_px: Vec<[f64; 2]>,
    /// The image, for the recording (JPEG at its own rate), when the feed keeps it.
    pub image: Option<GrayImage>,
}

/// Where the loop gets its camera observations: the dry run's renderer thread and the OpenCV
/// pipeline, or a real camera's capture-and-detect thread. The loop never waits on a camera
/// beyond what the feed decides (the dry run waits for a rendering to keep runs repeatable).
pub trait VisionFeed {
    /// The cell captured a frame at `t_s` (`kept` false when a fault dropped it).
    fn captured(&mut self, t_s: f64, kept: bool);
    /// The observations ready at loop time `t_s`, oldest first; an error is a frame the pipeline
    /// could not read (recorded, and no dots for the controller).
    fn ready(&mut self, t_s: f64) -> Vec<Result<Seen, String>>;
    /// The run is over and the cell that captured frames is gone: let any thread of the feed
    /// finish, so that nothing is still inside OpenCV when the process exits.
    fn finish(&mut self) {}
}

/// The dry run's feed: frames rendered on the [`CameraThread`], detected in the loop's thread
/// (simulated time makes that harmless) by the same [`DotDetector`] a real camera uses.
pub struct RenderedVision {
    thread: CameraThread,
    detector: DotDetector,
}

impl RenderedVision {
    pub fn new(thread: CameraThread, detector: DotDetector) -> Self {
        RenderedVision { thread, detector }
    }
}

impl VisionFeed for RenderedVision {
    fn captured(&mut self, t_s: f64, kept: bool) {
        self.thread.captured(t_s, kept);
    }

    fn finish(&mut self) {
        self.thread.finish();
    }

    fn ready(&mut self, t_s: f64) -> Vec<Result<Seen, String>> {
        self.thread
            .deliver(t_s)
            .into_iter()
            .map(|(t_f, image)| match self.detector.detect(&image) {
                Ok(points_px) => Ok(Seen {
                    t_s: t_f,
                    points_px,
                    foot_px: crate::blade_foot::detect(&image, &Default::default()),
                    image: Some(image),
                }),
                Err(e) => Err(e.to_string()),
            })
            .collect()
    }
}

/// Standard deviation of the detector's centre error on rendered frames (px, each axis), as
/// measured by the test `projected_noise_is_the_detectors` on views of the paper's plan (blur,
/// noise, texture and perspective of the renderer, grey-weighted centroids of the detector):
/// 0.044 px across and 0.033 px along, with a bias of 0.02 px.
pub const DETECTOR_CENTRE_SIGMA_PX: f64 = 0.04;

/// Pixels a dot's image must keep from the border to be returned (the detector's border margin
/// and its centroid margin).
const PROJECTED_BORDER_PX: f64 = 4.0;

/// Standard deviation of the foot detector's error across the foot line on rendered frames
/// (px), as measured by the test `projected_foot_is_the_detectors`.
pub const FOOT_SIGMA_PX: f64 = 0.12;

/// Spacing of the foot-line samples the fast model returns (m): about the detector's every
/// fourth column at the working distance.
const PROJECTED_FOOT_STEP_M: f64 = 0.5e-3;

/// The fast vision model of `softcut tune`: the dots the simulated cell exposes are projected
/// through the real camera (OpenCV `projectPoints`, the world's intrinsics, distortion and pose,
/// not the calibration's) and returned with Gaussian noise of the detector's measured spread,
/// one camera period after capture like the rendered feed. A dot is returned when its whole
/// image lies inside the frame (its projected radius plus the detector's margins); the
/// detector's losses beyond that (a dot merged with a dark edge) are not modelled, and the
/// summary's agreement with the image pipeline is bounded by the test
/// `projected_vision_gives_the_summary_of_the_images` (tests/tune.rs).
pub struct ProjectedVision {
    camera: crate::plan::model::CameraCalibration,
    dot_radius_m: f64,
    /// The block's top face where it really is (for the blade's foot line).
    top: TopSurface,
    jobs: Receiver<CameraView>,
    sender: Option<mpsc::Sender<CameraView>>,
    pending: VecDeque<Pending>,
    latency_s: f64,
    rng: rand_chacha::ChaCha8Rng,
    noise: rand_distr::Normal<f64>,
    noise_foot: rand_distr::Normal<f64>,
    /// The foot line's noise has a stream of its own, so that the dots' noise does not depend on
    /// how many foot samples a frame has.
    rng_foot: rand_chacha::ChaCha8Rng,
}

impl ProjectedVision {
    /// The model of `world`'s real camera, plugged into `sim` (frames delivered one camera
    /// period of `plan` after capture); its noise is drawn from `seed`.
    pub fn attach(
        sim: &mut SimCell,
        world: &World,
        plan: &Plan,
        seed: u64,
    ) -> Result<ProjectedVision, crate::vision::VisionError> {
        use rand::SeedableRng;
        let camera = world.calibration.camera.clone();
        crate::vision::validate_calibration(&camera)?;
        let (tx, rx) = mpsc::channel::<CameraView>();
        let noise = rand_distr::Normal::new(0.0, DETECTOR_CENTRE_SIGMA_PX)
            .map_err(|e| crate::vision::VisionError::InvalidInput(e.to_string()))?;
        let latency_s = 1.0 / plan.vision.camera_rate_hz;
        let mut v = ProjectedVision {
            camera,
            dot_radius_m: 0.5 * plan.object.markers.diameter_m,
            top: TopSurface {
                X_WO: sim.X_WM(),
                size: plan.object.size,
            },
            jobs: rx,
            sender: Some(tx),
            pending: VecDeque::new(),
            latency_s: if latency_s.is_finite() && latency_s > 0.0 {
                latency_s
            } else {
                0.0
            },
            rng: rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x005e_ed0f_d075),
            noise,
            rng_foot: rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x0f00_7ee7),
            noise_foot: rand_distr::Normal::new(0.0, FOOT_SIGMA_PX)
                .map_err(|e| crate::vision::VisionError::InvalidInput(e.to_string()))?,
        };
        if let Some(tx) = v.sender.take() {
            sim.set_camera(Box::new(move |view| {
                let _ = tx.send(view.clone());
                placeholder()
            }));
        }
        Ok(v)
    }

    /// The blade's foot line of one exposure as the foot detector would return it: the line
    /// where the plate's face toward the camera meets the top face, sampled every
    /// [`PROJECTED_FOOT_STEP_M`] where it lies on the block and its image inside the frame, with
    /// the detector's measured noise across the line.
    fn observe_foot(&mut self, job: &CameraView) -> Vec<[f64; 2]> {
        use rand::distr::Distribution;
        let X_OW = self.top.X_WO.inverse();
        let face_O: Vec<nalgebra::Vector3<f64>> = job
            .blade
            .face_toward(&job.X_WC.translation.vector)
            .iter()
            .map(|p| (X_OW * Point3::from(*p)).coords)
            .collect();
        let (lx, ly, h) = (self.top.size.x, self.top.size.y, self.top.size.z);
        let on_top: Vec<nalgebra::Vector3<f64>> = crate::sim::camera::clip_above(&face_O, h)
            .into_iter()
            .filter(|p| (p.z - h).abs() < 1e-9)
            .collect();
        // The two points of the face on the top face's plane farthest apart (a vertex on the
        // plane can appear twice).
        let mut ends: Option<(nalgebra::Vector3<f64>, nalgebra::Vector3<f64>)> = None;
        for (i, p) in on_top.iter().enumerate() {
            for q in &on_top[i + 1..] {
                if ends.is_none_or(|(a, b)| (q - p).norm() > (b - a).norm()) {
                    ends = Some((*p, *q));
                }
            }
        }
        let Some((a, b)) = ends else {
            return Vec::new();
        };
        let n = (((b - a).norm() / PROJECTED_FOOT_STEP_M).floor() as usize).clamp(1, 1000);
        let X_CO = job.X_WC.inverse() * self.top.X_WO;
        let p_C: Vec<[f64; 3]> = (0..=n)
            .map(|k| a + (b - a) * (k as f64 / n as f64))
            .filter(|p| p.x >= 0.0 && p.x <= lx && p.y >= 0.0 && p.y <= ly)
            .map(|p| {
                let q = X_CO * Point3::from(p);
                [q.x, q.y, q.z]
            })
            .collect();
        let Ok(seen) = crate::vision::project_points_cv(&self.camera, &p_C) else {
            return Vec::new();
        };
        let (w, hh) = (self.camera.width as f64, self.camera.height as f64);
        let m = PROJECTED_BORDER_PX + 4.0;
        seen.into_iter()
            .filter(|(_, [u, v])| *u >= m && *v >= m && *u <= w - 1.0 - m && *v <= hh - 1.0 - m)
            .map(|(_, [u, v])| [u, v + self.noise_foot.sample(&mut self.rng_foot)])
            .collect()
    }

    /// The dots of one exposure as the detector would return them.
    fn observe(&mut self, job: &CameraView) -> Vec<[f64; 2]> {
        use rand::distr::Distribution;
        let X_CW = job.X_WC.inverse();
        let p_C: Vec<[f64; 3]> = job
            .dots_W
            .iter()
            .map(|p| {
                let q = X_CW * p;
                [q.x, q.y, q.z]
            })
            .collect();
        let Ok(seen) = crate::vision::project_points_cv(&self.camera, &p_C) else {
            return Vec::new();
        };
        let (w, h) = (self.camera.width as f64, self.camera.height as f64);
        let f = self.camera.fx.max(self.camera.fy);
        let mut out = Vec::with_capacity(seen.len());
        for (i, [u, v]) in seen {
            let r = f * self.dot_radius_m / p_C[i][2] + PROJECTED_BORDER_PX;
            if u - r < 0.0 || v - r < 0.0 || u + r > w - 1.0 || v + r > h - 1.0 {
                continue;
            }
            let du = self.noise.sample(&mut self.rng);
            let dv = self.noise.sample(&mut self.rng);
            out.push([u + du, v + dv]);
        }
        out
    }
}

impl VisionFeed for ProjectedVision {
    fn captured(&mut self, t_s: f64, kept: bool) {
        self.pending.push_back(Pending { t_s, keep: kept });
    }

    fn ready(&mut self, t_s: f64) -> Vec<Result<Seen, String>> {
        let mut out = Vec::new();
        while let Some(p) = self.pending.front().copied() {
            if t_s + 1e-9 < p.t_s + self.latency_s {
                break;
            }
            self.pending.pop_front();
            // The cell sent the exposure when it captured it; a frame without one shows no dot.
            let (points_px, foot_px) = match self.jobs.try_recv() {
                Ok(job) => (self.observe(&job), self.observe_foot(&job)),
                Err(_) => (Vec::new(), Vec::new()),
            };
            if p.keep {
                out.push(Ok(Seen {
                    t_s: p.t_s,
                    points_px,
                    foot_px,
                    image: None,
                }));
            }
        }
        out
    }
}

/// Frames the thread may be asked for ahead of the loop.
const QUEUE: usize = 8;

/// What a producer hands the simulated cell in place of the image (which the feed delivers).
fn placeholder() -> GrayImage {
    GrayImage {
        width: 0,
        height: 0,
        data: Vec::new(),
    }
}

/// A frame captured by the simulated camera and not yet delivered.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Pending {
    t_s: f64,
    /// False when a fault dropped the frame: it is rendered (the order must hold) but not used.
    keep: bool,
}

/// The camera thread and the frames in flight.
pub struct CameraThread {
    jobs: Option<SyncSender<CameraView>>,
    images: Receiver<GrayImage>,
    /// The thread ends by itself once every sender of requests (this one and the cell's
    /// producer) is dropped; it is not joined, so that dropping this first cannot wait on it.
    _handle: Option<JoinHandle<()>>,
    pending: VecDeque<Pending>,
    latency_s: f64,
    black: GrayImage,
}

impl CameraThread {
    /// Starts the thread with its renderer; frames are delivered `latency_s` after capture.
    pub fn spawn(
        mut renderer: Renderer,
        top: TopSurface,
        dot_diameter_m: f64,
        (width, height): (u32, u32),
        latency_s: f64,
    ) -> CameraThread {
        let black = GrayImage {
            width,
            height,
            data: vec![0; (width as usize) * (height as usize)],
        };
        let (job_tx, job_rx) = mpsc::sync_channel::<CameraView>(QUEUE);
        let (img_tx, img_rx) = mpsc::channel::<GrayImage>();
        let fallback = black.clone();
        let handle = std::thread::Builder::new()
            .name("softcut-camera".into())
            .spawn(move || {
                for job in job_rx {
                    let img = renderer
                        .render_view(
                            &job.X_WC,
                            &top,
                            &job.dots_W,
                            dot_diameter_m,
                            Some(&job.blade),
                        )
                        .unwrap_or_else(|_| fallback.clone());
                    if img_tx.send(img).is_err() {
                        break;
                    }
                }
            })
            .ok();
        CameraThread {
            jobs: Some(job_tx),
            images: img_rx,
            _handle: handle,
            pending: VecDeque::new(),
            latency_s: if latency_s.is_finite() && latency_s > 0.0 {
                latency_s
            } else {
                0.0
            },
            black,
        }
    }

    /// The simulated cell's camera: the renderer of the camera as it really is (`world`'s, not
    /// the calibration's), the block's top face where the block really is, frames delivered one
    /// camera period of `plan` after capture; plugged into `sim`. The dry run and `sim-cell`
    /// both see the cell through it.
    pub fn attach(
        sim: &mut SimCell,
        world: &World,
        plan: &Plan,
        seed: u64,
    ) -> Result<CameraThread, crate::vision::VisionError> {
        let real_camera = &world.calibration.camera;
        let renderer = Renderer::new(real_camera, seed)?;
        // The face where the block really is (its placement error; the dots also carry the
        // pull's shift, which the face's outline does not).
        let top = TopSurface {
            X_WO: sim.X_WM(),
            size: plan.object.size,
        };
        let thread = CameraThread::spawn(
            renderer,
            top,
            plan.object.markers.diameter_m,
            (real_camera.width, real_camera.height),
            1.0 / plan.vision.camera_rate_hz,
        );
        sim.set_camera(thread.producer());
        Ok(thread)
    }

    /// The producer to plug into the simulated cell: it sends the request to the thread and
    /// returns an empty placeholder image (the real one comes from [`CameraThread::deliver`]).
    pub fn producer(&self) -> CameraProducer {
        let jobs = self.jobs.clone();
        Box::new(move |view| {
            if let Some(tx) = &jobs {
                // A full queue waits for the thread; a dead thread is seen at delivery.
                let _ = tx.send(view.clone());
            }
            placeholder()
        })
    }

    /// Ends the thread and waits for it, once the simulated cell holding the producer is dropped
    /// (then at most the queued frames, milliseconds each, are still rendered).
    pub fn finish(&mut self) {
        self.jobs = None;
        if let Some(h) = self._handle.take() {
            let _ = h.join();
        }
    }

    /// Notes a frame the cell captured at `t_s`; `keep` is false when a fault dropped it.
    pub fn captured(&mut self, t_s: f64, keep: bool) {
        self.pending.push_back(Pending { t_s, keep });
    }

    /// The frames due at loop time `t_s` (captured at least the latency ago), oldest first, as
    /// (capture time, image). Waits for the thread when it has not finished them yet. A frame
    /// whose rendering failed, or a thread that is gone, gives a black image (no dots: the
    /// vision supervisor reacts).
    pub fn deliver(&mut self, t_s: f64) -> Vec<(f64, GrayImage)> {
        let mut out = Vec::new();
        while let Some(p) = self.pending.front().copied() {
            if t_s + 1e-9 < p.t_s + self.latency_s {
                break;
            }
            self.pending.pop_front();
            let img = self.images.recv().unwrap_or_else(|_| self.black.clone());
            if p.keep {
                out.push((p.t_s, img));
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::model::CameraCalibration;
    use nalgebra::Isometry3;

    fn camera() -> CameraCalibration {
        crate::sim::tests::test_plan().calibration.camera
    }

    /// The detector's centre error on rendered frames of the paper's plan, seen from the start
    /// pose of a dry run and from poses moved along and across the cut: per-axis spread (the
    /// model's [`DETECTOR_CENTRE_SIGMA_PX`]), mean bias and the share of projected dots found.
    #[test]
    fn projected_noise_is_the_detectors() {
        use nalgebra::{Translation3, UnitQuaternion, Vector3};
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tasks/foam-block.yaml");
        let plan = crate::plan::load(&path).expect("paper plan loads");
        let (q_c, q_p) = crate::runner::start_configurations(&plan).expect("start");
        let sim = SimCell::new(&plan, crate::sim::SimOptions::default(), q_c, q_p).expect("sim");
        let cam = plan.calibration.camera.clone();
        let top = TopSurface {
            X_WO: sim.X_WM(),
            size: plan.object.size,
        };
        let dots = sim.dots_W();
        let mut renderer = Renderer::new(&cam, 11).expect("renderer");
        let mut detector = crate::hw::camera::plan_detector(&plan).expect("detector");
        let X_WC0 = sim.camera_pose_W();
        let (mut errs, mut expected, mut found) = (Vec::new(), 0usize, 0usize);
        for k in 0..12 {
            // Moved along x and y of W by up to 40 mm, tilted by up to 3 deg.
            let t = k as f64;
            let shift = Translation3::new(0.04 * (t / 11.0 - 0.5), 0.01 * (t % 3.0 - 1.0), 0.0);
            let tilt =
                UnitQuaternion::from_scaled_axis(Vector3::new(0.05 * (t % 2.0 - 0.5), 0.0, 0.0));
            let X_WC =
                nalgebra::Isometry3::from_parts(shift * X_WC0.translation, tilt * X_WC0.rotation);
            let img = renderer
                .render(&X_WC, &top, &dots, plan.object.markers.diameter_m)
                .unwrap();
            let seen = detector.detect(&img).unwrap();
            let X_CW = X_WC.inverse();
            let p_C: Vec<[f64; 3]> = dots
                .iter()
                .map(|p| {
                    let q = X_CW * p;
                    [q.x, q.y, q.z]
                })
                .collect();
            let f = cam.fx.max(cam.fy);
            for (i, [u, v]) in crate::vision::project_points_cv(&cam, &p_C).unwrap() {
                let r = f * 0.5 * plan.object.markers.diameter_m / p_C[i][2] + PROJECTED_BORDER_PX;
                if u - r < 0.0
                    || v - r < 0.0
                    || u + r > cam.width as f64 - 1.0
                    || v + r > cam.height as f64 - 1.0
                {
                    continue;
                }
                expected += 1;
                if let Some(d) = seen
                    .iter()
                    .map(|s| [s[0] - u, s[1] - v])
                    .find(|d| d[0].hypot(d[1]) < 2.0)
                {
                    found += 1;
                    errs.push(d);
                }
            }
        }
        assert!(expected > 100, "{expected} dots in view");
        let n = errs.len() as f64;
        let mean = |k: usize| errs.iter().map(|e| e[k]).sum::<f64>() / n;
        let sd = |k: usize| {
            let m = mean(k);
            (errs.iter().map(|e| (e[k] - m).powi(2)).sum::<f64>() / n).sqrt()
        };
        let (sx, sy) = (sd(0), sd(1));
        eprintln!(
            "detector vs projection: {found}/{expected} found, bias ({:.4}, {:.4}) px, sd ({sx:.4}, {sy:.4}) px",
            mean(0),
            mean(1)
        );
        // Nearly every dot the model returns, the detector finds (240 of 252 here: the model's
        // known optimism, bounded at the summary by tests/tune.rs).
        assert!(found as f64 >= 0.9 * expected as f64, "{found}/{expected}");
        // The model's spread is the detector's within a factor 2, and its bias is negligible
        // against it.
        for s in [sx, sy] {
            assert!(
                (0.5 * DETECTOR_CENTRE_SIGMA_PX..=2.0 * DETECTOR_CENTRE_SIGMA_PX).contains(&s),
                "sd {s} px against the model's {DETECTOR_CENTRE_SIGMA_PX} px"
            );
        }
        assert!(mean(0).abs() < 0.1 && mean(1).abs() < 0.1);
    }

    /// The foot detector on rendered frames of the paper's plan: the blade standing in the block
    /// at depths from 5 to 100 mm, at the paper's 5 deg and at 15 deg, seen by the calibrated
    /// camera and by cameras off their mounting by 2 mm and 0.5 deg. Every candidate in the
    /// controller's window behind the foot lies on the projection of the true foot line (the
    /// plate's face toward the camera meeting the top face) within the spread the fast model's
    /// [`FOOT_SIGMA_PX`] states, without bias; and the fast model returns points on that
    /// projection.
    #[test]
    fn projected_foot_is_the_detectors() {
        use crate::sim::camera::{clip_above, BladePlate};
        use nalgebra::{Translation3, UnitQuaternion, Vector3};
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tasks/foam-block.yaml");
        let plan = crate::plan::load(&path).expect("paper plan loads");
        let cam = plan.calibration.camera.clone();
        let h = plan.object.size.z;
        let top = TopSurface {
            X_WO: plan.object.X_WO,
            size: plan.object.size,
        };
        let curve = crate::trajectory::Curve::new(&plan.curve).expect("curve");
        let X_FT = plan.calibration.cell.X_FT_cutter;
        let mut renderer = Renderer::new(&cam, 5).expect("renderer");
        let mounting = [
            Isometry3::identity(),
            Isometry3::from_parts(
                Translation3::new(0.0, 2e-3, 0.0),
                UnitQuaternion::from_scaled_axis(Vector3::new(0.5_f64.to_radians(), 0.0, 0.0)),
            ),
            Isometry3::from_parts(
                Translation3::new(-1e-3, -1e-3, 1.4e-3),
                UnitQuaternion::from_scaled_axis(
                    Vector3::new(0.0, -0.3, 0.4) * 0.5_f64.to_radians(),
                ),
            ),
        ];
        let (mut errs, mut views) = (Vec::new(), 0);
        for theta in [5.0_f64.to_radians(), 15.0_f64.to_radians()] {
            for depth in [0.005, 0.03, 0.06, 0.1] {
                for (m, err_C) in mounting.iter().enumerate() {
                    let X_OT = crate::trajectory::desired_frame(&curve, 0.1, h - depth, theta);
                    let X_WT = top.X_WO * X_OT;
                    let X_WC = X_WT * X_FT.inverse() * cam.X_FC * err_C;
                    let blade = BladePlate {
                        X_WT,
                        length_m: 0.12,
                        width_m: 0.025,
                        thickness_m: plan.object.material.blade_thickness_m,
                    };
                    let img = renderer
                        .render_view(&X_WC, &top, &[], 0.004, Some(&blade))
                        .expect("render");
                    // The true foot line, densely projected.
                    let face_O: Vec<Vector3<f64>> = blade
                        .face_toward(&X_WC.translation.vector)
                        .iter()
                        .map(|p| (top.X_WO.inverse() * Point3::from(*p)).coords)
                        .collect();
                    let on: Vec<Vector3<f64>> = clip_above(&face_O, h)
                        .into_iter()
                        .filter(|p| (p.z - h).abs() < 1e-9)
                        .collect();
                    assert_eq!(on.len(), 2, "the plate crosses the top face");
                    let (a, b) = (on[0], on[1]);
                    // The controller's window: 2-20 mm behind the edge's crossing.
                    let foot = if a.x > b.x { a } else { b };
                    let X_CO = X_WC.inverse() * top.X_WO;
                    let line: Vec<[f64; 3]> = (0..=400)
                        .map(|k| {
                            let p = foot + (a + b - 2.0 * foot) * (k as f64 / 400.0);
                            let q = X_CO * Point3::from(p);
                            [q.x, q.y, q.z]
                        })
                        .collect();
                    let mut proj: Vec<[f64; 2]> = crate::vision::project_points_cv(&cam, &line)
                        .unwrap()
                        .into_iter()
                        .map(|(_, p)| p)
                        .collect();
                    proj.sort_by(|p, q| p[0].total_cmp(&q[0]));
                    // The window's ends in the image.
                    let end = |d: f64| {
                        let p = foot + (a + b - 2.0 * foot).normalize() * d;
                        let q = X_CO * Point3::from(p);
                        crate::vision::project_points_cv(&cam, &[[q.x, q.y, q.z]]).unwrap()[0].1
                    };
                    let (u0, u1) = {
                        let (p, q) = (end(2.5e-3), end(19.5e-3));
                        (p[0].min(q[0]), p[0].max(q[0]))
                    };
                    let v_true = |u: f64| {
                        let k = proj.partition_point(|p| p[0] < u);
                        let (p, q) = (proj[k.max(1) - 1], proj[k.min(proj.len() - 1)]);
                        p[1] + (q[1] - p[1]) * (u - p[0]) / (q[0] - p[0])
                    };
                    // The candidates near the foot line (the others are other rising steps,
                    // which the controller's window on the top face rejects).
                    let found: Vec<f64> = crate::blade_foot::detect(&img, &Default::default())
                        .into_iter()
                        .filter(|[u, _]| *u > u0 && *u < u1)
                        .map(|[u, v]| v - v_true(u))
                        .filter(|e| e.abs() < 3.0)
                        .collect();
                    assert!(
                        found.len() >= 8,
                        "theta {theta}, depth {depth}, mounting {m}: {} candidates in [{u0}, {u1}]",
                        found.len()
                    );
                    assert!(
                        found.iter().all(|e| e.abs() < 0.5),
                        "theta {theta}, depth {depth}, mounting {m}: {found:?}"
                    );
                    errs.extend(found);
                    views += 1;
                }
            }
        }
        let n = errs.len() as f64;
        let mean = errs.iter().sum::<f64>() / n;
        let sd = (errs.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / n).sqrt();
        eprintln!("foot detector vs projection over {views} views: {n} points, bias {mean:.4} px, sd {sd:.4} px");
        assert!(
            (0.5 * FOOT_SIGMA_PX..=2.0 * FOOT_SIGMA_PX).contains(&sd),
            "sd {sd} px against the model's {FOOT_SIGMA_PX} px"
        );
        assert!(mean.abs() < 0.05, "bias {mean} px");
    }

    #[test]
    fn frames_come_back_in_order_after_the_latency_and_equal_inline_rendering() {
        let cam = camera();
        let top = TopSurface {
            X_WO: Isometry3::identity(),
            size: nalgebra::Vector3::new(0.2, 0.2, 0.1),
        };
        let poses: Vec<Isometry3<f64>> = (0..5)
            .map(|k| {
                Isometry3::new(
                    nalgebra::Vector3::new(0.05 + 0.01 * k as f64, 0.1, 0.3),
                    nalgebra::Vector3::new(std::f64::consts::PI, 0.0, 0.0),
                )
            })
            .collect();
        let dots = vec![Point3::new(0.07, 0.1, 0.1), Point3::new(0.09, 0.1, 0.1)];
        // A blade standing in the block under each camera.
        let views: Vec<CameraView> = poses
            .iter()
            .map(|X| CameraView {
                X_WC: *X,
                dots_W: dots.clone(),
                blade: crate::sim::camera::BladePlate {
                    X_WT: Isometry3::translation(X.translation.x, 0.09, 0.05),
                    length_m: 0.12,
                    width_m: 0.025,
                    thickness_m: 0.5e-3,
                },
            })
            .collect();
        let mut inline = Renderer::new(&cam, 3).expect("renderer");
        let expect: Vec<GrayImage> = views
            .iter()
            .map(|v| {
                inline
                    .render_view(&v.X_WC, &top, &v.dots_W, 0.004, Some(&v.blade))
                    .expect("render")
            })
            .collect();
        let mut thread = CameraThread::spawn(
            Renderer::new(&cam, 3).expect("renderer"),
            top,
            0.004,
            (cam.width, cam.height),
            0.03,
        );
        let mut produce = thread.producer();
        for (k, view) in views.iter().enumerate() {
            let placeholder = produce(view);
            assert_eq!(placeholder.data.len(), 0);
            // frame 2 is dropped by a fault: rendered, never delivered
            thread.captured(k as f64 * 0.01, k != 2);
        }
        assert!(thread.deliver(0.025).is_empty(), "nothing is 30 ms old yet");
        let first = thread.deliver(0.035);
        assert_eq!(first.len(), 1);
        assert_eq!(first[0].0, 0.0);
        assert_eq!(first[0].1, expect[0]);
        let rest = thread.deliver(1.0);
        let times: Vec<f64> = rest.iter().map(|(t, _)| *t).collect();
        assert_eq!(times, vec![0.01, 0.03, 0.04]);
        for ((_, img), k) in rest.iter().zip([1usize, 3, 4]) {
            assert_eq!(*img, expect[k], "frame {k}");
        }
    }
}
