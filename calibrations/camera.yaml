# yaml-language-server: $schema=../schema/camera.schema.json
# Eye-in-hand camera on the cutter's flange, looking ahead of and down at the blade.
version: 1
image: { width: 640, height: 480 }
intrinsics: { fx: 600.0, fy: 600.0, cx: 320.0, cy: 240.0 }
# OpenCV order k1, k2, p1, p2, k3.
distortion: [-0.05, 0.01, 0.0, 0.0, 0.0]
# X_FC: 60 mm beside the flange axis, 150 mm down it, tilted 30 deg towards the blade's feed side.
hand_eye: { translation: ["60 mm", 0, "150 mm"], rpy: [0, "-30 deg", 0] }
