# yaml-language-server: $schema=../schema/camera.schema.json
# Eye-in-hand camera on the cutter's flange, looking ahead of and down at the blade.
version: 1
image: { width: 640, height: 480 }
intrinsics: { fx: 600.0, fy: 600.0, cx: 320.0, cy: 240.0 }
# OpenCV order k1, k2, p1, p2, k3.
distortion: [-0.05, 0.01, 0.0, 0.0, 0.0]
# X_FC: 29.6 mm along x_F (the feed side of the flange) and 22.2 mm down its axis, so that the camera
# sits above and ahead of the blade tip when the blade leans at 10 deg, high enough to stay above the
# top surface at full depth; optical axis z_C tilted 2 deg from z_F towards +x_F, i.e. 12 deg ahead
# of the vertical at a 10 deg cutting angle: it sees the marker dots 10-40 mm in front of the blade.
# (The pose of the camera relative to the blade tip T is (60 mm, 0, -170 mm) at -8 deg, rotated by
# 10 deg about y_T.)
hand_eye: { translation: ["13.96 mm", 0, "20.26 mm"], rpy: [0, "7 deg", 0] }
# Where `softcut run` reads frames from: a device index (0 = /dev/video0), a video file or image
# sequence relative to this file (cut.avi, frames/frame_%04d.png), a stream URL (rtsp://, http://),
# or softcut-sim://HOST:PORT (the simulated cell's camera, `softcut sim-cell`).
source: 0
# Exposure to frame available in memory: observations are time-stamped arrival - latency.
latency: "30 ms"
