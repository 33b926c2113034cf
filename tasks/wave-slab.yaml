# yaml-language-server: $schema=../schema/plan.schema.json
# A thinner, longer slab: a quadratic arc (coefficients written highest power first), a steeper
# cutting angle, a quintic interpolation and a gentler pull than the paper's experiment.
version: 1
description: Quadratic arc through a 300 x 150 x 60 mm slab, 20 deg blade, 5 N pull

object:
  size: ["300 mm", "150 mm", "60 mm"]
  pose: { translation: ["490 mm", "150 mm", 0], rpy: [0, 0, "-85 deg"] }
  markers: { offset: "12 mm", spacing: "8 mm", diameter: "3 mm" }
  material:
    toughness: "300 N/m"
    stiffness: "30 kPa"
    friction_shear: "2 kPa"
    contact_length: "8 mm"
    blade_thickness: "0.5 mm"
    deformation_tolerance: "6 mm"
    pull_deformation: "2 mm"
    pull_reference: "5 N"          # the pull pull_deformation is stated at
    placement_error: { dx: "-2 mm", dy: "2 mm", yaw: "-1 deg" }

# y = -0.3 x^2 + 0.09 x + 0.05832 (metres): an arc 5 mm high about y = 60 mm.
curve:
  order: descending     # [a2, a1, a0]: highest power first
  coefficients: [-0.3, 0.09, 0.05832]
  start: 0              # face to face: the block separates only if the cut reaches both faces
  end: "300 mm"

passages:
  feed: "8 mm/s"
  interpolation: { kind: quintic }
  depths: ["4 mm", "8 mm", "12 mm", "16 mm", "20 mm", "25 mm", "30 mm", "35 mm", "40 mm", "45 mm",
           "50 mm", "55 mm", "60 mm"]
  max_passages: 30
  approach_height: "25 mm"
  travel_speed: "40 mm/s"

cutting_angle: "15 deg"

force: { k_z: "0.8 (mm/s)/N", filter_cutoff: "8 Hz", max_slice_speed: "15 mm/s" }

vision:
  k_p: "1.5 1/s"
  k_r: "0.8 1/s"
  lookahead: ["8 mm", "16 mm", "24 mm", "32 mm", "40 mm"]
  min_points: 4
  camera_rate: "25 Hz"
  max_age: "0.25 s"

tracking: { k_position: "8 1/s", k_orientation: "4 1/s" }

pull:
  force: [0, "5 N", 0]          # pull the +y side; the markers sit on the -y side
  stiffness:
    linear: ["400 N/m", "250 N/m", "400 N/m"]
    angular: ["15 Nm/rad", "15 Nm/rad", "15 Nm/rad"]
  damping_ratio: 1.0
  grasp: { translation: ["150 mm", "130 mm", "60 mm"], rpy: ["180 deg", 0, 0] }

limits:
  max_force: "20 N"
  joint_margin: "0.1 rad"
  velocity_scale: 0.4
  workspace:
    min: ["-30 mm", "-30 mm", "-2 mm"]     # the support's slot: calibrations/cell.yaml
    max: ["330 mm", "180 mm", "250 mm"]
  max_sensor_age: "5 ms"

calibration:
  cell: ../calibrations/cell.yaml
  cutter: ../calibrations/kuka-lwr4plus.yaml
  puller: ../calibrations/kuka-lwr4plus.yaml
  camera: ../calibrations/camera.yaml
  force_sensor: ../calibrations/force-sensor.yaml
