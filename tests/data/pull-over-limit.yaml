# yaml-language-server: $schema=../../schema/plan.schema.json
# broken on purpose: pull-over-limit
# expect: 68:10 pull.force | pull magnitude 28.00 N exceeds limits.max_force 25 N
# The paper's experiment (Long, Khalil & Martinet, IROS 2014, Section V): a 200 x 200 x 100 mm foam
# block, a curved cut across it, about 20 passages. Every passage cuts at the full depth: the blade
# slices up and out where the material resists, and the passage restarts (Section V), each one
# getting further along the curve. Object frame O: origin at a bottom corner of the
# block, x along its length, y across, z up; top surface at z = 100 mm. Quantities are SI numbers or
# strings with a unit.
version: 1
description: Curved cut across a 200 x 200 x 100 mm foam block (paper, Section V)

object:
  size: ["200 mm", "200 mm", "100 mm"]
  # X_WO: the block sits 450 mm in front of the cutter's base, centred on y_W = 0.
  pose: { translation: ["450 mm", "100 mm", 0], rpy: [0, 0, "-90 deg"] }   # x of O along -y of W
  markers:
    offset: "15 mm"     # dot row 15 mm on the +y side of the cut line
    spacing: "10 mm"
    diameter: "4 mm"
  material:             # dry-run only; no published toughness for the paper's foam
    toughness: "200 N/m"
    regions:
      - { from: "120 mm", to: "150 mm", toughness: "300 N/m" }   # a denser patch
    stiffness: "20 kPa"          # F = k w delta
    friction_shear: "1.5 kPa"    # tau_f of eq. 6
    contact_length: "10 mm"      # L of eq. 6 without pulling
    blade_thickness: "0.5 mm"      # the cut's faces rub on the blade where the pull opens it less
    deformation_tolerance: "10 mm" # line load / stiffness beyond which the whole block deforms
    pull_deformation: "3 mm"
    placement_error: { dx: "2 mm", dy: "2 mm", yaw: "1.5 deg" }

# y = a0 + a1 x + a2 x^2 + a3 x^3 in O (metres), a cubic bending +-5 mm about y = 100 mm.
curve:
  order: ascending      # coefficients[k] multiplies x^k
  coefficients: [0.096523, 0.40077, -5.49, 18.3]
  start: "10 mm"        # b
  end: "190 mm"         # a

passages:
  feed: "10 mm/s"
  interpolation: { kind: constant_feed, ramp: "0.5 s" }
  depths: ["100 mm"]   # p_z^d at the bottom for every passage (the last entry repeats)
  max_passages: 40
  approach_height: "30 mm"
  travel_speed: "50 mm/s"

cutting_angle: "5 deg"    # the edge trails the tip by depth x tan(theta): small on a curved cut

force:
  k_z: "6 (mm/s)/N"     # eq. 16: zdot_T = min(0, k_z f_x)
  filter_cutoff: "10 Hz"
  max_slice_speed: "20 mm/s"

vision:
  k_p: "2 1/s"
  k_r: "1 1/s"
  lookahead: ["10 mm", "20 mm", "30 mm", "40 mm"]
  min_points: 3
  camera_rate: "30 Hz"
  max_age: "0.2 s"

tracking:
  k_position: "10 1/s"
  k_orientation: "5 1/s"

pull:
  force: [0, "28 N", 0]          # f_p in O: pull the +y half away from the cut
  torque: [0, 0, 0]
  stiffness:
    linear: ["500 N/m", "300 N/m", "500 N/m"]
    angular: ["20 Nm/rad", "20 Nm/rad", "20 Nm/rad"]
  damping_ratio: 0.9
  grasp: { translation: ["100 mm", "170 mm", "100 mm"], rpy: ["180 deg", 0, 0] }

limits:
  max_force: "25 N"
  joint_margin: "5 deg"
  velocity_scale: 0.5
  workspace:
    min: ["-50 mm", "-50 mm", "-2 mm"]     # the support's slot: calibrations/cell.yaml
    max: ["250 mm", "250 mm", "300 mm"]
  max_sensor_age: "5 ms"

calibration:                    # relative to this file
  cell: ../../calibrations/cell.yaml
  cutter: ../../calibrations/kuka-lwr4plus.yaml
  puller: ../../calibrations/kuka-lwr4plus.yaml
  camera: ../../calibrations/camera.yaml
  force_sensor: ../../calibrations/force-sensor.yaml
