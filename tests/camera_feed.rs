//! `hw::camera`: the real cell's camera feeds, through the real OpenCV pipeline on rendered
//! images (`sim::camera::Renderer`), and the camera `source` of the calibration.
//!
//! - The simulated cell's stream over a loopback TCP port: the same dots as detecting the
//!   rendered image directly, the observation readable when its ack arrives, the bytes on the
//!   wire at the documented offsets, malformed and oversized frames refused.
//! - `CaptureFeed` on a video file written with OpenCV's VideoWriter (MJPG in .avi, or a PNG
//!   sequence when the build cannot write it): the dots within a pixel of the direct detection.
//!
//! Every wait is bounded by a deadline; no assertion depends on how fast anything ran.
#![allow(non_snake_case)]

mod common;

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Point3, Vector3};
use opencv::core::{Mat, Size};
use opencv::prelude::*;
use opencv::{imgcodecs, imgproc, videoio};

use softcut::cell::GrayImage;
use softcut::hw::camera::sim_stream::{Ack, FrameHeader, HEADER_LEN};
use softcut::hw::camera::{
    open_feed, CameraError, CameraFeed, CaptureFeed, FeedOptions, ProtocolError, SimCameraFeed,
    SimCameraServer,
};
use softcut::plan::model::{CameraCalibration, CameraCapture, CameraSource};
use softcut::runner::camera::{Seen, VisionFeed};
use softcut::sim::camera::{Renderer, TopSurface};
use softcut::vision::{self, DotDetector};

const DOT_D: f64 = 0.004;
const WAIT: Duration = Duration::from_secs(20);

fn camera() -> CameraCalibration {
    softcut::plan::load(&common::root().join("tasks/foam-block.yaml"))
        .expect("the paper's plan loads")
        .calibration
        .camera
}

fn detector(cam: &CameraCalibration) -> DotDetector {
    let range = vision::diameter_range_px(cam, DOT_D, (0.05, 1.0)).expect("range");
    DotDetector::new(cam, range).expect("detector")
}

/// `n` frames of a dot row seen from 0.2 m above the top surface, the camera moving 5 mm along
/// the row per frame (15 px at this depth: each frame's dots are its own).
fn frames(cam: &CameraCalibration, n: usize) -> Vec<GrayImage> {
    let top = TopSurface {
        X_WO: Isometry3::identity(),
        size: Vector3::new(0.2, 0.2, 0.1),
    };
    let dots: Vec<Point3<f64>> = (0..17)
        .map(|i| Point3::new(0.02 + 0.01 * i as f64, 0.1, 0.1))
        .collect();
    let mut r = Renderer::new(cam, 5).expect("renderer");
    (0..n)
        .map(|k| {
            let X_WC = Isometry3::new(
                Vector3::new(0.07 + 0.005 * k as f64, 0.102, 0.3),
                Vector3::new(std::f64::consts::PI, 0.0, 0.0),
            );
            r.render(&X_WC, &top, &dots, DOT_D).expect("render")
        })
        .collect()
}

fn until<T>(what: &str, mut f: impl FnMut() -> Option<T>) -> T {
    let t0 = Instant::now();
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(t0.elapsed() < WAIT, "{what}: not within {WAIT:?}");
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// A server and a connected feed.
fn connected(cam: &CameraCalibration) -> (SimCameraServer, SimCameraFeed) {
    let mut server = SimCameraServer::bind("127.0.0.1:0").expect("bind");
    let addr = server.local_addr().expect("addr").to_string();
    let feed = SimCameraFeed::connect(&addr, detector(cam), (cam.width, cam.height), WAIT)
        .expect("connect");
    until("accept", || server.accept().expect("accept").then_some(()));
    (server, feed)
}

#[test]
fn streamed_frames_give_the_dots_of_the_rendered_images_and_are_readable_at_their_ack() {
    let cam = camera();
    let images = frames(&cam, 12);
    let mut direct = detector(&cam);
    let (mut server, mut feed) = connected(&cam);
    let mut total_dots = 0;
    for (k, img) in images.iter().enumerate() {
        let want = direct.detect(img).expect("direct detection");
        assert!(want.len() >= 5, "frame {k}: {} dots", want.len());
        total_dots += want.len();
        let t = 0.5 + k as f64 / 30.0;
        let seq = server.send(t, img).expect("send").expect("a client");
        assert_eq!(seq, k as u64 + 1);
        assert!(
            server.wait_ack(seq, WAIT).expect("ack"),
            "frame {seq} acked"
        );
        // No wait between the ack and the read: the feed stored the observation first.
        let got = feed.ready(100.0);
        assert_eq!(got.len(), 1, "frame {seq}: {got:?}");
        let seen: &Seen = got[0].as_ref().expect("an observation");
        assert_eq!(seen.t_s, t, "the exposure time in cell seconds, unchanged");
        assert_eq!(
            seen.points_px, want,
            "frame {seq}: the same pipeline, the same dots"
        );
        assert_eq!(
            seen.image.as_ref(),
            Some(img),
            "the image for the recording"
        );
        assert!(feed.ready(100.0).is_empty(), "each observation once");
    }
    assert!(total_dots > 60);
    assert_eq!((server.last_sent(), server.last_acked()), (12, 12));
    assert_eq!(server.refused(), 0);
    let stats = feed.stats();
    assert_eq!((stats.detected, stats.taken, stats.replaced), (12, 12, 0));
    // The server going away ends the feed; the loop hears it once.
    drop(server);
    until("end", || feed.ended().then_some(()));
    let got = feed.ready(101.0);
    assert_eq!(got.len(), 1);
    let e = got[0].as_ref().expect_err("the end");
    assert!(e.contains("closed the camera stream"), "{e}");
    assert!(feed.ready(102.0).is_empty());
}

#[test]
fn frame_and_ack_bytes_are_the_documented_layout() {
    let mut server = SimCameraServer::bind("127.0.0.1:0").expect("bind");
    let mut client = TcpStream::connect(server.local_addr().expect("addr")).expect("connect");
    client.set_read_timeout(Some(WAIT)).expect("timeout");
    until("accept", || server.accept().expect("accept").then_some(()));
    let img = GrayImage {
        width: 4,
        height: 3,
        data: (0..12).map(|i| 20 * i as u8).collect(),
    };
    assert_eq!(server.send(1.5, &img).expect("send"), Some(1));
    let mut b = vec![0u8; HEADER_LEN + 12];
    client.read_exact(&mut b).expect("frame");
    assert_eq!(&b[0..4], &[0x53, 0x43, 0x46, 0x52], "magic SCFR");
    assert_eq!(&b[4..6], &[1, 0], "version 1");
    assert_eq!(&b[6..8], &[1, 0], "pixel format 1");
    assert_eq!(&b[8..16], &[1, 0, 0, 0, 0, 0, 0, 0], "sequence 1");
    // 1.5 = 0x3FF8000000000000
    assert_eq!(&b[16..24], &[0, 0, 0, 0, 0, 0, 0xF8, 0x3F], "exposure f64");
    assert_eq!(&b[24..28], &[4, 0, 0, 0], "width");
    assert_eq!(&b[28..32], &[3, 0, 0, 0], "height");
    assert_eq!(&b[32..36], &[12, 0, 0, 0], "payload length");
    assert_eq!(&b[36..40], &[0, 0, 0, 0], "reserved");
    assert_eq!(&b[40..], &img.data[..], "pixels, row-major");

    // Nothing acknowledged yet: a zero wait says so at once.
    assert!(!server.wait_ack(1, Duration::ZERO).expect("no ack yet"));
    // A hand-written ack, in two pieces: the first half stays buffered.
    let ack: [u8; 16] = [0x53, 0x43, 0x41, 0x4B, 1, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0];
    assert_eq!(
        ack,
        Ack {
            seq: 1,
            detected: true
        }
        .encode()
    );
    client.write_all(&ack[..7]).expect("half an ack");
    assert!(!server.wait_ack(1, Duration::from_millis(20)).expect("half"));
    client.write_all(&ack[7..]).expect("the rest");
    assert!(server.wait_ack(1, WAIT).expect("ack"));
    assert!(server.wait_ack(1, Duration::ZERO).expect("acked before"));
    // Asking for a frame never sent is refused.
    assert!(matches!(
        server.wait_ack(2, Duration::ZERO),
        Err(CameraError::Protocol(ProtocolError::AckNotSent {
            seq: 2,
            last_sent: 1
        }))
    ));
    // A refused frame (status 1) is counted; an ack for an unsent frame drops the client.
    assert_eq!(server.send(1.6, &img).expect("send"), Some(2));
    client.read_exact(&mut b).expect("frame 2");
    assert_eq!(&b[8..16], &[2, 0, 0, 0, 0, 0, 0, 0]);
    let refused = Ack {
        seq: 2,
        detected: false,
    }
    .encode();
    assert_eq!(&refused[6..8], &[1, 0]);
    client.write_all(&refused).expect("ack 2");
    assert!(server.wait_ack(2, WAIT).expect("ack 2"));
    assert_eq!(server.refused(), 1);
    assert_eq!(server.send(1.7, &img).expect("send"), Some(3));
    client
        .write_all(
            &Ack {
                seq: 9,
                detected: true,
            }
            .encode(),
        )
        .expect("bad ack");
    assert!(matches!(
        server.wait_ack(3, WAIT),
        Err(CameraError::Protocol(ProtocolError::AckNotSent {
            seq: 9,
            last_sent: 3
        }))
    ));
    assert!(!server.is_connected());
    // With no client, a frame is not sent, and there is no ack to wait for.
    assert!(matches!(server.send(1.8, &img), Ok(None)));
    assert!(matches!(
        server.wait_ack(3, Duration::ZERO),
        Err(CameraError::NotConnected)
    ));
    // Frames the server must not send.
    let short = GrayImage {
        width: 4,
        height: 3,
        data: vec![0; 11],
    };
    assert!(matches!(
        server.send(1.9, &short),
        Err(CameraError::Protocol(ProtocolError::LengthMismatch { .. }))
    ));
    assert!(matches!(
        server.send(f64::NAN, &img),
        Err(CameraError::Protocol(ProtocolError::NonFiniteTime(_)))
    ));
}

#[test]
fn a_client_that_goes_away_is_a_typed_error_for_the_server() {
    let mut server = SimCameraServer::bind("127.0.0.1:0").expect("bind");
    let client = TcpStream::connect(server.local_addr().expect("addr")).expect("connect");
    until("accept", || server.accept().expect("accept").then_some(()));
    let img = GrayImage {
        width: 2,
        height: 2,
        data: vec![1, 2, 3, 4],
    };
    let seq = server.send(0.1, &img).expect("send").expect("a client");
    let mut half = client;
    // The frame read, so that the close is an orderly one (with it unread, the kernel resets
    // the connection: that is Disconnected, below).
    let mut frame = [0u8; HEADER_LEN + 4];
    half.set_read_timeout(Some(WAIT)).expect("timeout");
    half.read_exact(&mut frame).expect("frame");
    half.write_all(
        &Ack {
            seq,
            detected: true,
        }
        .encode()[..5],
    )
    .expect("half an ack");
    drop(half);
    assert!(matches!(
        server.wait_ack(seq, WAIT),
        Err(CameraError::Protocol(ProtocolError::Truncated {
            what: "ack",
            got: 5,
            want: 16
        }))
    ));
    assert!(!server.is_connected());
    // A new client is taken by the next send itself (the kernel completed its connection
    // before connect returned), and starts at sequence 1.
    let client = TcpStream::connect(server.local_addr().expect("addr")).expect("again");
    let seq = server.send(0.2, &img).expect("send");
    assert_eq!(seq, Some(1), "a new client starts at sequence 1");
    let seq = 1;
    drop(client);
    assert!(matches!(
        server.wait_ack(seq, WAIT),
        Err(CameraError::Disconnected)
    ));
}

/// The frame stream `softcut sim-cell` drives (its trait, as the lead wrote it), and the
/// adapter onto `SimCameraServer` it needs: what `hw::camera`'s module docs promise.
trait FrameStream {
    fn send(&mut self, t_s: f64, image: &GrayImage) -> std::io::Result<Option<u32>>;
    fn wait_ack(&mut self, seq: u32, timeout: Duration) -> std::io::Result<bool>;
}

impl FrameStream for SimCameraServer {
    fn send(&mut self, t_s: f64, image: &GrayImage) -> std::io::Result<Option<u32>> {
        SimCameraServer::send(self, t_s, image)?
            .map(|seq| u32::try_from(seq).map_err(std::io::Error::other))
            .transpose()
    }
    fn wait_ack(&mut self, seq: u32, timeout: Duration) -> std::io::Result<bool> {
        Ok(SimCameraServer::wait_ack(self, u64::from(seq), timeout)?)
    }
}

#[test]
fn the_run_and_sim_cell_wiring_carries_the_plan_s_dots_and_says_when_the_client_left() {
    let plan = softcut::plan::load(&common::root().join("tasks/foam-block.yaml")).expect("plan");
    let cam = plan.calibration.camera.clone();
    // The plan's own detector, built as the dry run builds it (its markers' diameter).
    let range = vision::diameter_range_px(
        &cam,
        plan.object.markers.diameter_m,
        softcut::hw::camera::DOT_DEPTH_RANGE_M,
    )
    .expect("range");
    let mut direct = DotDetector::new(&cam, range).expect("detector");
    let images = frames(&cam, 4);
    let mut server = SimCameraServer::bind("127.0.0.1:0").expect("bind");
    let stream: &mut dyn FrameStream = &mut server;
    assert_eq!(
        stream
            .send(0.1, &images[0])
            .expect("no client: nothing sent"),
        None
    );
    // The plan's source is device 0; a connection file's camera overrides it.
    let addr = server.local_addr().expect("addr");
    let source =
        CameraSource::parse(&format!("softcut-sim://{addr}"), Path::new(".")).expect("source");
    assert_eq!(source, CameraSource::SimCell(addr.to_string()));
    let feed = softcut::hw::camera::open_plan_feed(
        &plan,
        Some(&source),
        FeedOptions {
            connect_timeout: WAIT,
        },
    )
    .expect("connect");
    // What the loop holds: a plain VisionFeed (the summary may keep the CameraFeed instead).
    let mut eyes: Box<dyn VisionFeed> = feed;
    let stream: &mut dyn FrameStream = &mut server;
    for (k, img) in images.iter().enumerate() {
        let t = 1.0 + k as f64 / 30.0;
        let seq = stream.send(t, img).expect("send");
        assert_eq!(seq, Some(k as u32 + 1), "the send took the client itself");
        assert!(stream.wait_ack(k as u32 + 1, WAIT).expect("ack"));
        let got = eyes.ready(50.0);
        assert_eq!(got.len(), 1, "frame {k}: {got:?}");
        let seen = got[0].as_ref().expect("an observation");
        assert_eq!(seen.t_s, t);
        let want = direct.detect(img).expect("direct");
        assert!(want.len() >= 5, "frame {k}: {} dots", want.len());
        assert_eq!(seen.points_px, want, "frame {k}");
    }
    // The run ends: its feed is dropped, the next frame or its ack is a ConnectionAborted.
    drop(eyes);
    let err = until("the client's departure", || {
        match stream.send(2.0, &images[0]) {
            Err(e) => Some(e),
            Ok(None) => panic!("the client was dropped without an error"),
            Ok(Some(seq)) => match stream.wait_ack(seq, Duration::from_millis(200)) {
                Err(e) => Some(e),
                Ok(acked) => {
                    assert!(!acked, "a dropped feed acknowledged frame {seq}");
                    None
                }
            },
        }
    });
    assert_eq!(
        err.kind(),
        std::io::ErrorKind::ConnectionAborted,
        "{err}: the client closed the connection"
    );
    assert!(!server.is_connected());
}

/// A hand-written server that sends `bytes` to a `SimCameraFeed`, keeps the connection open
/// (unless `close`), and returns what the feed reported when it ended, and what it acked.
fn feed_refuses(bytes: &[u8], close: bool) -> (String, Vec<u8>) {
    let cam = camera();
    let listener = TcpListener::bind("127.0.0.1:0").expect("bind");
    let addr = listener.local_addr().expect("addr").to_string();
    let mut feed = SimCameraFeed::connect(&addr, detector(&cam), (cam.width, cam.height), WAIT)
        .expect("connect");
    let (mut peer, _) = listener.accept().expect("accept");
    peer.write_all(bytes).expect("write");
    if close {
        peer.shutdown(std::net::Shutdown::Write).expect("shutdown");
    }
    until("the feed ends", || feed.ended().then_some(()));
    let mut acks = Vec::new();
    peer.set_read_timeout(Some(Duration::from_millis(200)))
        .expect("timeout");
    let mut buf = [0u8; 64];
    while let Ok(n) = peer.read(&mut buf) {
        if n == 0 {
            break;
        }
        acks.extend_from_slice(&buf[..n]);
    }
    let mut reasons: Vec<String> = feed
        .ready(0.0)
        .into_iter()
        .filter_map(|r| r.err())
        .collect();
    assert_eq!(reasons.len(), 1, "{reasons:?}");
    (reasons.remove(0), acks)
}

fn header(seq: u64, width: u32, height: u32) -> [u8; HEADER_LEN] {
    FrameHeader {
        seq,
        t_exposure_s: 0.25,
        width,
        height,
    }
    .encode()
}

#[test]
fn malformed_and_oversized_frames_are_refused() {
    let cam = camera();
    let mut bad = header(1, 640, 480);
    bad[0] = b'X';
    let (why, acks) = feed_refuses(&bad, false);
    assert!(why.contains("bad magic"), "{why}");
    assert!(acks.is_empty());

    // Larger than the calibration's 640x480: refused from the header, the pixels never awaited
    // (the server sends none and keeps the connection open).
    let (why, _) = feed_refuses(&header(1, 641, 480), false);
    assert!(
        why.contains("641x480 is larger than the camera's 640x480"),
        "{why}"
    );
    let (why, _) = feed_refuses(&header(1, 640, 100_000), false);
    assert!(why.contains("larger than"), "{why}");

    let mut len = header(1, 640, 480);
    len[32..36].copy_from_slice(&5u32.to_le_bytes());
    let (why, _) = feed_refuses(&len, false);
    assert!(why.contains("payload length 5"), "{why}");

    // Half the pixels, then the server closes.
    let img = &frames(&cam, 1)[0];
    let mut half = header(1, 640, 480).to_vec();
    half.extend_from_slice(&img.data[..1000]);
    let (why, _) = feed_refuses(&half, true);
    assert!(
        why.contains("closed the stream in the middle of a frame's pixels (1000 of 307200"),
        "{why}"
    );

    // A whole frame is detected and acked; the same sequence again is refused.
    let mut twice = header(4, 640, 480).to_vec();
    twice.extend_from_slice(&img.data);
    twice.extend_from_slice(&header(4, 640, 480));
    let (why, acks) = feed_refuses(&twice, false);
    assert!(why.contains("sequence 4 after 4"), "{why}");
    assert_eq!(
        acks,
        Ack {
            seq: 4,
            detected: true
        }
        .encode()
    );

    // A smaller frame is read whole and refused by the pipeline: an error observation and
    // a status-1 ack, the feed goes on.
    let listener = TcpListener::bind("127.0.0.1:0").expect("bind");
    let addr = listener.local_addr().expect("addr").to_string();
    let mut feed = SimCameraFeed::connect(&addr, detector(&cam), (cam.width, cam.height), WAIT)
        .expect("connect");
    let (mut peer, _) = listener.accept().expect("accept");
    peer.set_read_timeout(Some(WAIT)).expect("timeout");
    let mut small = header(1, 320, 240).to_vec();
    small.extend_from_slice(&vec![200u8; 320 * 240]);
    peer.write_all(&small).expect("small frame");
    let mut ack = [0u8; 16];
    peer.read_exact(&mut ack).expect("ack");
    assert_eq!(
        Ack::decode(&ack),
        Ok(Ack {
            seq: 1,
            detected: false
        })
    );
    let got = feed.ready(0.0);
    assert_eq!(got.len(), 1);
    let e = got[0].as_ref().expect_err("refused by the detector");
    assert!(e.contains("frame 1") && e.contains("320x240"), "{e}");
    assert!(!feed.ended());
}

/// Writes `images` as MJPG in an .avi (3-channel, as cameras deliver) or, when this OpenCV
/// cannot write that, as a PNG sequence; returns what to open.
fn write_video(dir: &Path, images: &[GrayImage], png: bool) -> PathBuf {
    let (w, h) = (images[0].width as i32, images[0].height as i32);
    let avi = dir.join("clip.avi");
    let fourcc = videoio::VideoWriter::fourcc('M', 'J', 'P', 'G').expect("fourcc");
    let mut writer =
        videoio::VideoWriter::new(&avi, fourcc, 30.0, Size::new(w, h), true).expect("VideoWriter");
    let to_mat = |img: &GrayImage| {
        Mat::new_rows_cols_with_data::<u8>(h, w, &img.data)
            .expect("mat")
            .try_clone()
            .expect("clone")
    };
    if !png && writer.is_opened().expect("is_opened") {
        for img in images {
            let mut bgr = Mat::default();
            imgproc::cvt_color_def(&to_mat(img), &mut bgr, imgproc::COLOR_GRAY2BGR).expect("bgr");
            writer.write(&bgr).expect("write");
        }
        writer.release().expect("release");
        return avi;
    }
    if !png {
        eprintln!("this OpenCV cannot write MJPG .avi: using a PNG sequence");
    }
    for (k, img) in images.iter().enumerate() {
        let p = dir.join(format!("frame_{k:04}.png"));
        assert!(imgcodecs::imwrite_def(p.to_str().expect("utf-8"), &to_mat(img)).expect("png"));
    }
    dir.join("frame_%04d.png")
}

#[test]
fn a_video_file_read_through_capture_feed_gives_the_dots_within_a_pixel() {
    capture_matches_direct_detection(false);
}

#[test]
fn an_image_sequence_read_through_capture_feed_gives_the_dots_within_a_pixel() {
    capture_matches_direct_detection(true);
}

fn capture_matches_direct_detection(png: bool) {
    let cam = camera();
    let images = frames(&cam, 10);
    let mut direct = detector(&cam);
    let want: Vec<Vec<[f64; 2]>> = images
        .iter()
        .map(|i| direct.detect(i).expect("detect"))
        .collect();
    let dir = tempfile::tempdir().expect("tmp");
    let path = write_video(dir.path(), &images, png);
    let capture = CameraCapture {
        source: CameraSource::File(path),
        latency_s: 0.03,
    };
    // Cell time 3 s at t0, before the thread can grab anything.
    let t0 = Instant::now();
    let mut feed =
        open_feed(&capture, &cam, detector(&cam), FeedOptions::default()).expect("open the file");
    // What the loop holds: the feed as a plain VisionFeed.
    let eyes: &mut dyn VisionFeed = &mut *feed;
    let mut seen: Vec<(usize, f64, f64)> = Vec::new();
    let mut worst_px: f64 = 0.0;
    let mut end = None;
    until("the end of the file", || {
        let t = 3.0 + t0.elapsed().as_secs_f64();
        for r in eyes.ready(t) {
            match r {
                Ok(s) => {
                    // The frame whose direct detection it matches, every dot within a pixel.
                    let k = want
                        .iter()
                        .position(|w| {
                            w.len() == s.points_px.len()
                                && w.iter()
                                    .zip(&s.points_px)
                                    .all(|(a, b)| (a[0] - b[0]).hypot(a[1] - b[1]) < 1.0)
                        })
                        .unwrap_or_else(|| panic!("no frame matches {:?}", s.points_px));
                    for (a, b) in want[k].iter().zip(&s.points_px) {
                        worst_px = worst_px.max((a[0] - b[0]).hypot(a[1] - b[1]));
                    }
                    seen.push((k, s.t_s, t));
                    assert_eq!(
                        s.image.as_ref().map(|i| (i.width, i.height)),
                        Some((640, 480))
                    );
                }
                Err(e) => end = Some(e),
            }
        }
        end.clone()
    });
    eprintln!(
        "capture feed ({}): {} of {} frames taken by the polling loop, largest dot offset {worst_px:.3} px",
        if png { "PNG sequence" } else { "MJPG .avi" },
        seen.len(),
        images.len()
    );
    let end = end.expect("ended");
    assert!(end.contains("end of the video file"), "{end}");
    assert!(!seen.is_empty());
    for w in seen.windows(2) {
        assert!(w[0].0 < w[1].0, "frames in order: {seen:?}");
    }
    for &(k, t_exposure, t_taken) in &seen {
        // grabbed before it was taken, exposed the latency before the grab
        assert!(
            t_exposure <= t_taken - 0.03,
            "frame {k}: {t_exposure} vs {t_taken}"
        );
        assert!(
            t_exposure >= 3.0 - 0.03 - 1e-9,
            "frame {k}: grabbed after t0"
        );
    }
    assert!(eyes.ready(1e3).is_empty(), "nothing after the end");
    let stats = feed.stats();
    assert!(feed.ended());
    assert_eq!(
        stats.detected,
        images.len() as u64,
        "every frame detected once"
    );
    assert_eq!(stats.errors, 0);
    assert_eq!(stats.taken, seen.len() as u64);
}

#[test]
fn sources_that_cannot_be_opened_are_typed_errors() {
    let cam = camera();
    let missing = CameraCapture {
        source: CameraSource::File(PathBuf::from("/nonexistent/softcut/clip.avi")),
        latency_s: 0.03,
    };
    match open_feed(&missing, &cam, detector(&cam), FeedOptions::default()) {
        Err(CameraError::Open { what, .. }) => assert!(what.contains("clip.avi"), "{what}"),
        Err(e) => panic!("{e}"),
        Ok(_) => panic!("a missing file opened"),
    }
    // Nothing listens on the port: refused until the deadline. The port is free once its
    // listener is dropped, so another test of this binary (a simulated camera's server) may take
    // it before the connection: then another port is tried.
    let mut refused = false;
    for _ in 0..5 {
        let port = TcpListener::bind("127.0.0.1:0")
            .expect("bind")
            .local_addr()
            .expect("addr")
            .port();
        let sim = CameraCapture {
            source: CameraSource::SimCell(format!("127.0.0.1:{port}")),
            latency_s: 0.03,
        };
        let opts = FeedOptions {
            connect_timeout: Duration::from_millis(300),
        };
        match open_feed(&sim, &cam, detector(&cam), opts) {
            Err(CameraError::Connect { addr, .. }) => {
                assert!(addr.ends_with(&port.to_string()));
                refused = true;
                break;
            }
            Err(e) => panic!("{e}"),
            Ok(_) => continue,
        }
    }
    assert!(
        refused,
        "every free port had a server by the time it was tried"
    );
    assert!(matches!(
        CaptureFeed::open(
            &CameraSource::SimCell("127.0.0.1:1".into()),
            detector(&cam),
            0.03,
            Duration::from_millis(100)
        ),
        Err(CameraError::Open { .. })
    ));
}

/// The plan and its calibrations copied to a temporary folder, the camera file's last lines
/// (`source`, `latency`) replaced by `tail`.
fn plan_with_camera(tail: &str) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().expect("tmp");
    let root = common::root();
    std::fs::create_dir(dir.path().join("tasks")).expect("tasks");
    std::fs::create_dir(dir.path().join("calibrations")).expect("calibrations");
    std::fs::copy(
        root.join("tasks/foam-block.yaml"),
        dir.path().join("tasks/foam-block.yaml"),
    )
    .expect("plan");
    for f in ["cell", "kuka-lwr4plus", "force-sensor"] {
        let name = format!("calibrations/{f}.yaml");
        std::fs::copy(root.join(&name), dir.path().join(&name)).expect("calibration");
    }
    let camera = std::fs::read_to_string(root.join("calibrations/camera.yaml")).expect("camera");
    let head: String = camera
        .lines()
        .filter(|l| !l.starts_with("source:") && !l.starts_with("latency:"))
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(
        dir.path().join("calibrations/camera.yaml"),
        format!("{head}{tail}"),
    )
    .expect("write camera");
    let plan = dir.path().join("tasks/foam-block.yaml");
    (dir, plan)
}

#[test]
fn the_camera_source_is_typed_and_resolved_against_the_calibration_file() {
    let plan = softcut::plan::load(&common::root().join("tasks/foam-block.yaml")).expect("plan");
    assert_eq!(
        plan.calibration.camera_capture,
        CameraCapture {
            source: CameraSource::Device(0),
            latency_s: 0.03
        }
    );
    // Omitted: the defaults.
    let (_d, p) = plan_with_camera("");
    let plan = softcut::plan::load(&p).expect("plan");
    assert_eq!(plan.calibration.camera_capture, CameraCapture::default());
    let (d, p) = plan_with_camera("source: clips/cut.avi\nlatency: \"45 ms\"\n");
    std::fs::create_dir(d.path().join("calibrations/clips")).expect("clips");
    std::fs::write(d.path().join("calibrations/clips/cut.avi"), b"").expect("clip");
    let plan = softcut::plan::load(&p).expect("plan");
    let c = &plan.calibration.camera_capture;
    assert_eq!(
        c.source,
        CameraSource::File(d.path().join("tasks/../calibrations/clips/cut.avi"))
    );
    assert!((c.latency_s - 0.045).abs() < 1e-15);
    for (tail, want) in [
        (
            "source: \"rtsp://10.0.0.5:554/stream\"\n",
            CameraSource::Url("rtsp://10.0.0.5:554/stream".into()),
        ),
        (
            "source: softcut-sim://127.0.0.1:49950\n",
            CameraSource::SimCell("127.0.0.1:49950".into()),
        ),
        ("source: 2\n", CameraSource::Device(2)),
    ] {
        let (_d, p) = plan_with_camera(tail);
        let plan = softcut::plan::load(&p).unwrap_or_else(|e| panic!("{tail}: {e:?}"));
        assert_eq!(plan.calibration.camera_capture.source, want, "{tail}");
    }
}

#[test]
fn bad_camera_sources_are_located_errors_through_the_binary() {
    // (what the file says, the message, the help)
    let cases = [
        (
            "source: -1",
            "source = -1 is below the lower bound 0",
            "0 to 99",
        ),
        ("source: 100", "above the upper bound 99", "device index"),
        ("source: \"0\"", "is a quoted number", "source: 0"),
        (
            "source: \"\"",
            "the camera source is empty",
            "softcut-sim://HOST:PORT",
        ),
        (
            "source: \"ftp://cam/1\"",
            "`ftp://` is not a camera source",
            "rtsp://",
        ),
        (
            "source: \"softcut-sim://localhost\"",
            "is not a host:port address",
            "softcut-sim://127.0.0.1:49950",
        ),
        ("source: \"http://\"", "names no host", "http://"),
        (
            "source: \"a\\u0000b.avi\"",
            "control character",
            "video file",
        ),
        ("source: [0]", "expected", ""),
        (
            "latency: \"2 s\"",
            "latency = 2000 ms is above the upper bound 1000 ms",
            "0 ms to 1000 ms",
        ),
    ];
    for (line, message, help) in cases {
        let (_d, plan) = plan_with_camera(&format!("{line}\n"));
        let out = common::softcut()
            .args(["validate", "--format", "json"])
            .arg(&plan)
            .output()
            .expect("run");
        assert_eq!(out.status.code(), Some(1), "{line}");
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
        let ds = v["diagnostics"].as_array().expect("diagnostics");
        let d = ds
            .iter()
            .find(|d| {
                d["file"]
                    .as_str()
                    .is_some_and(|f| f.ends_with("camera.yaml"))
            })
            .unwrap_or_else(|| panic!("{line}: no camera diagnostic in {v}"));
        let field = line.split(':').next().expect("field");
        assert_eq!(d["path"], field, "{line}");
        assert_eq!(d["severity"], "error", "{line}");
        // the appended line is the file's last
        let camera =
            std::fs::read_to_string(plan.parent().unwrap().join("../calibrations/camera.yaml"))
                .expect("camera");
        assert_eq!(
            d["line"].as_u64(),
            Some(camera.lines().count() as u64),
            "{line}"
        );
        let m = d["message"].as_str().unwrap_or_default();
        assert!(m.contains(message), "{line}: {m}");
        let h = d["help"].as_str().unwrap_or_default();
        assert!(h.contains(help), "{line}: {h}");
    }
    // A video file that is not there is a warning (only `softcut run` opens it): still valid.
    let (_d, plan) = plan_with_camera("source: missing.avi\n");
    let out = common::softcut()
        .args(["validate", "--format", "json"])
        .arg(&plan)
        .output()
        .expect("run");
    assert_eq!(out.status.code(), Some(0));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    assert_eq!(v["warning_count"], 1, "{v}");
    let m = v["diagnostics"][0]["message"].as_str().unwrap_or_default();
    assert!(m.contains("missing.avi does not exist"), "{m}");
}
