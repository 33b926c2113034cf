//! [`CaptureFeed`]: OpenCV `VideoCapture` on a thread of its own (device, video file, image
//! sequence or stream URL), each frame turned grey and its dots detected there.

use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use opencv::core::{Mat, Vector};
use opencv::imgproc;
use opencv::prelude::*;
use opencv::videoio::{self, VideoCapture};

use super::{CameraError, Detected, EndGuard, FeedStats, Slot, Stamp, StopFlag};
use crate::plan::model::CameraSource;
use crate::runner::camera::{Seen, VisionFeed};
use crate::vision::{self, DotDetector};

/// Reads of a device or stream that may fail in a row before the feed gives up (at the retry
/// pause, about a second).
pub const MAX_READ_FAILURES: u32 = 30;
/// Pause after a failed read of a device or stream.
const RETRY_PAUSE: Duration = Duration::from_millis(33);
/// Frame rate a video file is played at when it does not say its own.
const FILE_FPS_DEFAULT: f64 = 30.0;
/// Frame rates a video file may claim (Hz); outside, [`FILE_FPS_DEFAULT`] is used.
const FILE_FPS_RANGE: (f64, f64) = (1.0, 1000.0);

/// A camera read by OpenCV `VideoCapture` on its own thread. A video file (or an image
/// sequence) is played back at its own frame rate, as a camera would deliver it, and ends the
/// feed at its last frame; a device or stream gives up after [`MAX_READ_FAILURES`] failed reads
/// in a row. Dropping the feed stops the thread at its next frame.
pub struct CaptureFeed {
    slot: Slot,
    stop: StopFlag,
    latency_s: f64,
    _thread: JoinHandle<()>,
}

impl CaptureFeed {
    /// Opens `source` (not the simulated cell's stream: [`super::SimCameraFeed`] reads that)
    /// and starts the capture thread. `latency_s` is the calibration's exposure-to-memory
    /// latency; `timeout` bounds opening and each read of a stream URL.
    pub fn open(
        source: &CameraSource,
        detector: DotDetector,
        latency_s: f64,
        timeout: Duration,
    ) -> Result<CaptureFeed, CameraError> {
        let name = source.to_string();
        let open_error = |reason: String| CameraError::Open {
            what: name.clone(),
            reason,
        };
        let ms = i32::try_from(timeout.as_millis())
            .unwrap_or(i32::MAX)
            .max(1);
        let opened = match source {
            CameraSource::Device(i) => {
                let index = i32::try_from(*i).map_err(|_| open_error("index too large".into()))?;
                VideoCapture::new(index, videoio::CAP_ANY)
            }
            CameraSource::File(p) => VideoCapture::from_file(p, videoio::CAP_ANY),
            CameraSource::Url(u) => {
                let params: Vector<i32> = Vector::from_slice(&[
                    videoio::CAP_PROP_OPEN_TIMEOUT_MSEC,
                    ms,
                    videoio::CAP_PROP_READ_TIMEOUT_MSEC,
                    ms,
                ]);
                VideoCapture::from_file_with_params(u, videoio::CAP_ANY, &params)
            }
            CameraSource::SimCell(_) => {
                return Err(open_error(
                    "the simulated cell's stream is read by SimCameraFeed, not OpenCV".into(),
                ))
            }
        };
        let mut cap = opened.map_err(|e| open_error(e.message))?;
        if !cap.is_opened().map_err(|e| open_error(e.message))? {
            return Err(open_error(
                "OpenCV opened nothing (no such device or file, or no backend reads it)".into(),
            ));
        }
        let file = matches!(source, CameraSource::File(_));
        let period = if file {
            let fps = cap.get(videoio::CAP_PROP_FPS).unwrap_or(0.0);
            let fps = if fps.is_finite() && (FILE_FPS_RANGE.0..=FILE_FPS_RANGE.1).contains(&fps) {
                fps
            } else {
                FILE_FPS_DEFAULT
            };
            Some(Duration::from_secs_f64(1.0 / fps))
        } else {
            // A device's driver queue of one frame: the grab returns the newest, not a stale one
            // (a backend that cannot set it keeps its own).
            let _ = cap.set(videoio::CAP_PROP_BUFFERSIZE, 1.0);
            None
        };
        let slot = Slot::default();
        let stop = StopFlag::default();
        let thread = {
            let (slot, stop) = (slot.clone(), stop.clone());
            std::thread::Builder::new()
                .name("softcut-capture".into())
                .spawn(move || capture_loop(cap, detector, period, slot, stop))
                .map_err(|e| CameraError::Thread(e.to_string()))?
        };
        Ok(CaptureFeed {
            slot,
            stop,
            latency_s: if latency_s.is_finite() && latency_s >= 0.0 {
                latency_s
            } else {
                0.0
            },
            _thread: thread,
        })
    }
}

impl super::CameraFeed for CaptureFeed {
    fn stats(&self) -> FeedStats {
        self.slot.stats()
    }
    fn ended(&self) -> bool {
        self.slot.ended()
    }
}

impl Drop for CaptureFeed {
    fn drop(&mut self) {
        self.stop.stop();
    }
}

impl VisionFeed for CaptureFeed {
    /// A real camera captures by itself: the cell's capture events are not used.
    fn captured(&mut self, _t_s: f64, _kept: bool) {}

    fn ready(&mut self, t_s: f64) -> Vec<Result<Seen, String>> {
        self.slot.take(t_s, self.latency_s)
    }
}

/// The thread: grab (blocking on a device, paced at the file's rate for a file), stamp, decode,
/// grey, detect, hand over. `period` is `Some` for a file.
fn capture_loop(
    mut cap: VideoCapture,
    mut detector: DotDetector,
    period: Option<Duration>,
    slot: Slot,
    stop: StopFlag,
) {
    let mut guard = EndGuard {
        slot: slot.clone(),
        reason: "stopped".into(),
    };
    let mut frame = Mat::default();
    let mut gray = Mat::default();
    let mut failures = 0u32;
    let start = Instant::now();
    let mut k = 0u32;
    while !stop.is_set() {
        if let Some(p) = period {
            // Frame k of a file is delivered at k periods after the start, as a camera would.
            let due = start + p.saturating_mul(k);
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
            k = k.saturating_add(1);
        }
        let grabbed = cap.grab();
        let t_grab = Instant::now();
        match grabbed {
            Ok(true) => failures = 0,
            Ok(false) if period.is_some() => {
                guard.reason = "end of the video file".into();
                break;
            }
            Ok(false) | Err(_) => {
                failures += 1;
                let why = match grabbed {
                    Err(e) => e.message,
                    _ => "no frame".into(),
                };
                slot.put(Err(format!(
                    "camera read failed ({why}; {failures} in a row)"
                )));
                if failures >= MAX_READ_FAILURES {
                    guard.reason = format!("{failures} camera reads failed in a row");
                    break;
                }
                std::thread::sleep(RETRY_PAUSE);
                continue;
            }
        }
        let result = match cap.retrieve(&mut frame, 0) {
            Ok(true) => detect(&frame, &mut gray, &mut detector, t_grab),
            Ok(false) => Err("the grabbed frame could not be decoded".into()),
            Err(e) => Err(format!("decoding the frame: {}", e.message)),
        };
        slot.put(result);
    }
}

/// A decoded frame (grey, BGR or BGRA, 8 bits) to grey, then its dots.
fn detect(
    frame: &Mat,
    gray: &mut Mat,
    detector: &mut DotDetector,
    t_grab: Instant,
) -> Result<Detected, String> {
    let code = match (frame.depth(), frame.channels()) {
        (opencv::core::CV_8U, 1) => None,
        (opencv::core::CV_8U, 3) => Some(imgproc::COLOR_BGR2GRAY),
        (opencv::core::CV_8U, 4) => Some(imgproc::COLOR_BGRA2GRAY),
        (depth, channels) => {
            return Err(format!(
                "unsupported frame format: depth {depth}, {channels} channels (8-bit grey, BGR or BGRA expected)"
            ))
        }
    };
    let image = match code {
        None => vision::from_mat(frame),
        Some(code) => imgproc::cvt_color_def(frame, gray, code)
            .map_err(vision::VisionError::from)
            .and_then(|_| vision::from_mat(gray)),
    }
    .map_err(|e| e.to_string())?;
    let points_px = detector.detect(&image).map_err(|e| e.to_string())?;
    let foot_px = crate::blade_foot::detect(&image, &Default::default());
    Ok(Detected {
        stamp: Stamp::Grabbed(t_grab),
        points_px,
        foot_px,
        image,
    })
}
