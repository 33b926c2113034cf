# yaml-language-server: $schema=../schema/camera.schema.json
# Eye-in-hand camera on the cutter's flange, looking ahead of and down at the blade.
version: 1
image: { width: 640, height: 480 }
intrinsics: { fx: 600.0, fy: 600.0, cx: 320.0, cy: 240.0 }
# OpenCV order k1, k2, p1, p2, k3.
distortion: [-0.05, 0.01, 0.0, 0.0, 0.0]
# X_FC: 60 mm along x_F (the feed side of the flange) and 30 mm down its axis, so that the camera sits
# above the blade tip when the blade leans at 20 deg, high enough to stay above the top surface at
# full depth; optical axis z_C tilted 8 deg from z_F back towards -x_F, i.e. 12 deg ahead of the
# vertical at a 20 deg cutting angle: it sees the marker dots 10-40 mm in front of the blade.
hand_eye: { translation: ["60 mm", 0, "30 mm"], rpy: [0, "-8 deg", 0] }
