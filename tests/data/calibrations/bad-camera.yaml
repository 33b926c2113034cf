# yaml-language-server: $schema=../../../schema/camera.schema.json
# broken on purpose: negative focal length and a principal point outside the image
version: 1
image: { width: 640, height: 480 }
intrinsics: { fx: -600.0, fy: 600.0, cx: 320.0, cy: 900.0 }
distortion: [-0.05, 0.01, 0.0, 0.0, 0.0]
hand_eye: { translation: ["60 mm", 0, "150 mm"], rpy: [0, "-30 deg", 0] }
