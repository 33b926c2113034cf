# yaml-language-server: $schema=../schema/camera.schema.json
# Eye-in-hand camera on the cutter's flange, looking ahead of and down at the blade.
version: 1
image: { width: 640, height: 480 }
intrinsics: { fx: 600.0, fy: 600.0, cx: 320.0, cy: 240.0 }
# OpenCV order k1, k2, p1, p2, k3.
distortion: [-0.05, 0.01, 0.0, 0.0, 0.0]
# X_FC: the camera 48.4 mm behind the flange's axis (along -x_F), 30 mm to the side of the blade's
# plane where the dots are (-y_F, which is +y of O on a cut along +x of O) and 26.3 mm down the axis;
# its optical axis z_C tilted 27 deg from z_F towards +x_F, then rolled 10 deg about x_C towards the
# blade. The blade leans with the top of its edge ahead (the flange tilted back by the cutting angle
# theta), so the optical axis looks 27 deg - theta ahead of the vertical. It sees the marker dots
# 10-40 mm in front of the blade, and from beside it the blade's plate standing in the foam: the
# foot line, where the plate enters the top face, is what corrects the dots for this mounting's
# own error (control::vision, foot_offset).
hand_eye: { translation: ["-48.36 mm", "-30 mm", "26.33 mm"], rpy: ["-10 deg", "27 deg", 0] }
# Where `softcut run` reads frames from: a device index (0 = /dev/video0), a video file or image
# sequence relative to this file (cut.avi, frames/frame_%04d.png), a stream URL (rtsp://, http://),
# or softcut-sim://HOST:PORT (the simulated cell's camera, `softcut sim-cell`).
source: 0
# Exposure to frame available in memory: observations are time-stamped arrival - latency.
latency: "30 ms"
