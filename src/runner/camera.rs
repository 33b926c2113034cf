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

use nalgebra::{Isometry3, Point3};

use crate::cell::GrayImage;
use crate::plan::model::Plan;
use crate::sim::camera::{Renderer, TopSurface};
use crate::sim::cell::CameraProducer;
use crate::sim::{SimCell, World};
use crate::vision::DotDetector;

/// The dots of one camera image, ready for the controller.
#[derive(Debug, Clone, PartialEq)]
pub struct Seen {
    /// Exposure time (s, cell clock).
    pub t_s: f64,
    /// Dot centres in the distorted image (pixels).
    pub points_px: Vec<[f64; 2]>,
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

    fn ready(&mut self, t_s: f64) -> Vec<Result<Seen, String>> {
        self.thread
            .deliver(t_s)
            .into_iter()
            .map(|(t_f, image)| match self.detector.detect(&image) {
                Ok(points_px) => Ok(Seen {
                    t_s: t_f,
                    points_px,
                    image: Some(image),
                }),
                Err(e) => Err(e.to_string()),
            })
            .collect()
    }
}

/// Frames the thread may be asked for ahead of the loop.
const QUEUE: usize = 8;

struct Job {
    X_WC: Isometry3<f64>,
    dots_W: Vec<Point3<f64>>,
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
    jobs: Option<SyncSender<Job>>,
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
        let (job_tx, job_rx) = mpsc::sync_channel::<Job>(QUEUE);
        let (img_tx, img_rx) = mpsc::channel::<GrayImage>();
        let fallback = black.clone();
        let handle = std::thread::Builder::new()
            .name("softcut-camera".into())
            .spawn(move || {
                for job in job_rx {
                    let img = renderer
                        .render(&job.X_WC, &top, &job.dots_W, dot_diameter_m)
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
        Box::new(move |X_WC, dots_W| {
            if let Some(tx) = &jobs {
                // A full queue waits for the thread; a dead thread is seen at delivery.
                let _ = tx.send(Job {
                    X_WC: *X_WC,
                    dots_W: dots_W.to_vec(),
                });
            }
            GrayImage {
                width: 0,
                height: 0,
                data: Vec::new(),
            }
        })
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

    fn camera() -> CameraCalibration {
        crate::sim::tests::test_plan().calibration.camera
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
        let mut inline = Renderer::new(&cam, 3).expect("renderer");
        let expect: Vec<GrayImage> = poses
            .iter()
            .map(|X| inline.render(X, &top, &dots, 0.004).expect("render"))
            .collect();
        let mut thread = CameraThread::spawn(
            Renderer::new(&cam, 3).expect("renderer"),
            top,
            0.004,
            (cam.width, cam.height),
            0.03,
        );
        let mut produce = thread.producer();
        for (k, X) in poses.iter().enumerate() {
            let placeholder = produce(X, &dots);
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
