#!/usr/bin/env python3
"""Regenerate the broken-file corpus from tasks/foam-block.yaml and calibrations/*.yaml.

Each case is a few edits of the paper's plan (tests/data/NAME.yaml) or of a calibration file
(tests/data/calibrations/NAME.yaml). The lines after the first (the yaml-language-server modeline,
kept first: it tells `softcut validate` the file's kind) are
`# expect: LINE:COLUMN PATH | MESSAGE-SUBSTRING` (positions in the generated file, header
included), read by tests/validate.rs. Run from anywhere: python3 tests/data/make_corpus.py
"""
import pathlib

root = pathlib.Path(__file__).resolve().parents[2]
data = root / "tests/data"


def plan_base():
    text = (root / "tasks/foam-block.yaml").read_text()
    text = text.replace("../calibrations/", "../../calibrations/")
    return text.replace("$schema=../schema/", "$schema=../../schema/")


def cal_base(name):
    text = (root / "calibrations" / name).read_text()
    return text.replace("$schema=../schema/", "$schema=../../../schema/")


DEPTHS = 'depths: ["100 mm"]'
FEED = 'feed: "10 mm/s"'
ANGLE = 'cutting_angle: "5 deg"'
K_Z = 'k_z: "6 (mm/s)/N"'
MAX_FORCE = 'max_force: "25 N"'
PULL = 'force: [0, "8 N", 0]'
MAX_PASSAGES = "max_passages: 40"
BOX_MAX = 'max: ["250 mm", "250 mm", "300 mm"]'
BOX_MIN = 'min: ["-50 mm", "-50 mm", "-2 mm"]'
CAMERA = "camera: ../../calibrations/camera.yaml"

# name: ([(old text, new text), ...], [(text to locate in the new file, column offset in it,
#        field path, message substring), ...])
PLANS = {
    "unknown-field": ([(ANGLE, 'cutting_angel: "5 deg"')],
                      [("cutting_angel", 0, "cutting_angel", "unknown field `cutting_angel`"),
                       ("version: 1", 0, "cutting_angle", "missing field `cutting_angle`")]),
    "wrong-unit": ([(FEED, 'feed: "10 deg"')],
                   [('"10 deg"', 0, "passages.feed", "unit `deg` is a unit of angle, this field is a speed")]),
    "unknown-unit": ([('size: ["200 mm"', 'size: ["200 furlongs"')],
                     [('"200 furlongs"', 0, "object.size[0]", "unknown unit `furlongs`")]),
    "nan": ([(K_Z, "k_z: .nan")], [(".nan", 0, "force.k_z", "not a finite number")]),
    "infinity": ([(MAX_FORCE, "max_force: -.inf")], [("-.inf", 0, "limits.max_force", "not a finite number")]),
    "nan-string": ([(MAX_FORCE, 'max_force: "NaN N"')],
                   [('"NaN N"', 0, "limits.max_force", "not a number followed by a unit")]),
    "depth-decreasing": ([(DEPTHS, 'depths: ["20 mm", "40 mm", "60 mm", "50 mm", "100 mm"]')],
                         [('"50 mm"', 0, "passages.depths[3]", "depth 50 mm is shallower than the previous passage's 60 mm")]),
    "depth-too-deep": ([(DEPTHS, 'depths: ["50 mm", "120 mm"]')],
                       [('depths: ["50 mm", "120 mm"]', 18, "passages.depths[1]",
                         "depth 120 mm puts the blade tip at z = -20 mm, below the support (block height 100 mm, slot 2 mm deep)")]),
    "depth-zero": ([(DEPTHS, "depths: [0]")],
                   [("[0]", 1, "passages.depths[0]", "passages.depths[0] = 0 mm is below the lower bound 0.1 mm")]),
    "depths-empty": ([(DEPTHS, "depths: []")], [("depths: []", 8, "passages.depths", "the depth schedule is empty")]),
    "curve-off-face": ([("coefficients: [0.096523,", "coefficients: [0.246523,")],
                       [("[0.246523", 0, "curve.coefficients", "leaves the block's top face")]),
    "curve-wrong-order": ([("order: ascending ", "order: descending")],
                          [("[0.096523", 0, "curve.coefficients", "leaves the block's top face")]),
    "curve-reversed": ([('end: "190 mm"', 'end: "5 mm"')],
                       [('"5 mm"', 0, "curve.end", "end a = 5 mm is not after start b = 10 mm")]),
    "curve-beyond-block": ([('end: "190 mm"', 'end: "250 mm"')],
                           [('"250 mm"', 0, "curve.end", "end a = 250 mm is beyond the block length 200 mm")]),
    # 1e-13 m after the start: it "separated" at once.
    "curve-too-short": ([('end: "190 mm"', 'end: "0.0100000000001 m"')],
                        [('"0.0100000000001 m"', 0, "curve.end", "mm long, shorter than the 10 mm minimum")]),
    "angle-range": ([(ANGLE, 'cutting_angle: "75 deg"')],
                    [('"75 deg"', 0, "cutting_angle", "cutting_angle = 75 deg is above the upper bound 60 deg")]),
    "pull-too-strong": ([(PULL, 'force: [0, "45 N", 0]')],
                        [('"45 N"', 0, "pull.force[1]", "pull.force[1] = 45 N is above the upper bound 30 N")]),
    "pull-magnitude": ([(PULL, 'force: ["25 N", "25 N", 0]')],
                       [('["25 N"', 0, "pull.force", "pull magnitude 35.36 N exceeds 30 N")]),
    "pull-over-limit": ([(PULL, 'force: [0, "28 N", 0]')],
                        [('[0, "28 N"', 0, "pull.force", "pull magnitude 28.00 N exceeds limits.max_force 25 N")]),
    "negative-gain": ([(K_Z, 'k_z: "-6 (mm/s)/N"')],
                      [('"-6', 0, "force.k_z", "force.k_z = -6 (mm/s)/N is below the lower bound 0.01 (mm/s)/N")]),
    "velocity-scale": ([("velocity_scale: 0.5", "velocity_scale: 1.5")],
                       [("velocity_scale: 1.5", 16, "limits.velocity_scale", "limits.velocity_scale = 1.5 is above the upper bound 1")]),
    "min-points": ([("min_points: 3", "min_points: 2")],
                   [("min_points: 2", 12, "vision.min_points", "vision.min_points = 2 is below the lower bound 3")]),
    # Issue 10: validated, then `plan` and `dry-run` never ended.
    "feed-too-slow": ([(FEED, 'feed: "1e-9 mm/s"')],
                      [('"1e-9 mm/s"', 0, "passages.feed", "passages.feed = 1e-9 mm/s is below the lower bound 1 mm/s")]),
    "travel-too-slow": ([('travel_speed: "50 mm/s"', 'travel_speed: "1e-9 mm/s"')],
                        [('"1e-9 mm/s"', 0, "passages.travel_speed",
                          "passages.travel_speed = 1e-9 mm/s is below the lower bound 1 mm/s")]),
    "camera-rate-negative": ([('camera_rate: "30 Hz"', "camera_rate: -30")],
                             [("camera_rate: -30", 13, "vision.camera_rate",
                               "vision.camera_rate = -30 Hz is below the lower bound 1 Hz")]),
    "run-too-long": ([(MAX_PASSAGES, "max_passages: 1000")],
                     [("max_passages: 1000", 14, "passages.max_passages", "more than the 4 h a run may last")]),
    "workspace-below-support": ([(BOX_MIN, 'min: ["-50 mm", "-50 mm", "-10 mm"]')],
                                [('"-10 mm"', 0, "limits.workspace.min[2]",
                                  "the workspace box reaches z = -10 mm, below the support the block stands on (its slot is 2 mm deep)")]),
    "max-force-beyond-sensor": ([(MAX_FORCE, 'max_force: "80 N"')],
                                [('"80 N"', 0, "limits.max_force", "limits.max_force 80 N is beyond the force sensor's range 65 N")]),
    "missing-calibration": ([(CAMERA, "camera: ../../calibrations/kamera.yaml")],
                            [("../../calibrations/kamera.yaml", 0, "calibration.camera", "cannot read calibration file")]),
    "bad-calibration": ([(CAMERA, "camera: calibrations/bad-camera.yaml")],
                        [("calibrations/bad-camera.yaml", 0, "calibration.camera",
                          "calibration file `calibrations/bad-camera.yaml` is invalid")]),
    "missing-field": ([('  feed: "10 mm/s"\n', "")],
                      [("  interpolation", 2, "passages.feed", "missing field `feed` in `passages`")]),
    "wrong-type": ([(MAX_PASSAGES, 'max_passages: "twenty"')],
                   [('"twenty"', 0, "passages.max_passages", "expected a whole number, found a string")]),
    "integer-overflow": ([(MAX_PASSAGES, "max_passages: 99999999999")],
                         [("99999999999", 0, "passages.max_passages", "too large")]),
    "huge-number": ([(MAX_FORCE, "max_force: 1e400")], [("1e400", 0, "limits.max_force", "the value is not finite")]),
    "string-without-unit": ([('approach_height: "30 mm"', 'approach_height: "0.03"')],
                            [('"0.03"', 0, "passages.approach_height", "a string without a unit")]),
    "version": ([("version: 1", "version: 2")], [("version: 2", 9, "version", "2 is not allowed here")]),
    "enum-typo": ([("kind: constant_feed", "kind: constant_fed")],
                  [("constant_fed", 0, "passages.interpolation.kind", "is not allowed here")]),
    "nested-unknown": ([("damping_ratio: 0.9", "dampingratio: 0.9")],
                       [("dampingratio", 0, "pull.dampingratio", "unknown field"),
                        ('  force: [0, "8 N"', 2, "pull.damping_ratio", "missing field `damping_ratio`")]),
    "workspace-inverted": ([(BOX_MAX, 'max: ["250 mm", "-60 mm", "300 mm"]')],
                           [('"-60 mm"', 0, "limits.workspace.max[1]", "not above min")]),
    # The box ends 3 mm before the deepest passage's run-out past the curve's end (x = 203 mm).
    "workspace-short-of-run-out": ([(BOX_MAX, 'max: ["200 mm", "250 mm", "300 mm"]')],
                                   [(BOX_MIN, 0, "limits.workspace", "run-out past the curve")]),
    "duplicate-key": ([(ANGLE, ANGLE + '\ncutting_angle: "6 deg"')],
                      [('cutting_angle: "6 deg"', 0, "cutting_angle", "duplicate key `cutting_angle`")]),
    "syntax": ([('  feed: "10 mm/s"', '   feed: "10 mm/s"')], [("  interpolation: {", 15, "", "YAML syntax")]),
    "alias": ([(ANGLE, "cutting_angle: *theta")], [("*theta", 0, "", "aliases (`*name`) are not allowed")]),
    "multiple": ([(FEED, 'feed: "10 deg"'), (ANGLE, 'cutting_angel: "5 deg"'), (K_Z, "k_z: .nan"),
                  ("min_points: 3", "min_points: 2"), (BOX_MAX, 'max: ["250 mm", "-60 mm", "300 mm"]')],
                 [('"10 deg"', 0, "passages.feed", "unit of angle"),
                  ("cutting_angel", 0, "cutting_angel", "unknown field"),
                  (".nan", 0, "force.k_z", "not a finite number"),
                  # semantic checks still run on the structurally sound sections
                  ("min_points: 2", 12, "vision.min_points", "below the lower bound 3"),
                  ('"-60 mm"', 0, "limits.workspace.max[1]", "not above min")]),
}

# name: (calibration file, edits, expectations); written to tests/data/calibrations/.
CALIBRATIONS = {
    "bad-camera": ("camera.yaml", [("fx: 600.0", "fx: -600.0"), ("cy: 240.0", "cy: 900.0")],
                   [("-600.0", 0, "intrinsics.fx", "intrinsics.fx = -600 px is below the lower bound 10 px"),
                    ("900.0", 0, "intrinsics.cy", "principal point intrinsics.cy = 900 px is outside the image (height 480 px)")]),
    "camera-far": ("camera.yaml", [('translation: ["13.96 mm"', 'translation: ["600 mm"')],
                   [('"600 mm"', 0, "hand_eye.translation[0]", "hand_eye.translation[0] = 600 mm is above the upper bound 500 mm")]),
    # Issue 10: froze simulated time.
    "cell-period": ("cell.yaml", [('control_period: "1 ms"', 'control_period: "1e-12 s"')],
                    [('"1e-12 s"', 0, "control_period", "control_period = 1e-9 ms is below the lower bound 1 ms")]),
    "cell-slot": ("cell.yaml", [('slot_depth: "2 mm"', 'slot_depth: "50 mm"')],
                  [('"50 mm"', 0, "support.slot_depth", "support.slot_depth = 50 mm is above the upper bound 30 mm")]),
    "cell-tool": ("cell.yaml", [('cutter_tool: { translation: [0, 0, "200 mm"] }', 'cutter_tool: { translation: [0, 0, "2 m"] }')],
                  [('"2 m"', 0, "cutter_tool.translation[2]", "cutter_tool.translation[2] = 2000 mm is above the upper bound 500 mm")]),
    # Issue 10: blinded the supervisor's force limit.
    "force-bias-huge": ("force-sensor.yaml", [('"0.12 N"', '"1e20 N"')],
                        [('"1e20 N"', 0, "bias.force[0]", "bias.force[0] = 1e20 N is above the upper bound 625 N")]),
    "force-bias-large": ("force-sensor.yaml", [('"0.35 N"', '"20 N"')],
                         [('"20 N"', 0, "bias.force[2]", "bias 20 N is more than 25 % of the sensor's range 65 N (16.25 N)")]),
    "force-counts": ("force-sensor.yaml", [("counts_per_force: 1000000", "counts_per_force: 100000000")],
                     [("100000000", 0, "counts_per_force",
                       "counts_per_force 1e8 x the range 65 N = 6.5e9 counts, more than the 32-bit RDT record holds")]),
    "robot-range": ("kuka-lwr4plus.yaml", [('q_max: ["170 deg", "120 deg"', 'q_max: ["170 deg", "130 deg"')],
                    [('"130 deg"', 0, "q_max[1]", "q_max[1] = 130 deg is above the upper bound 120 deg")]),
    "robot-speed": ("kuka-lwr4plus.yaml", [('"204 deg/s"', '"300 deg/s"')],
                    [('"300 deg/s"', 0, "qd_max[4]", "qd_max[4] = 300 deg/s is above the upper bound 204 deg/s")]),
    "robot-link": ("kuka-lwr4plus.yaml", [('r: "400 mm"', 'r: "4000 mm"')],
                   [('"4000 mm"', 0, "joints[2].r", "joints[2].r = 4000 mm is above the upper bound 600 mm")]),
}


def write_case(out, name, base, edits, expects):
    text = base
    for old, new in edits:
        assert old in text, f"{name}: {old!r} not in the base"
        text = text.replace(old, new, 1)
    lines = text.split("\n")
    header_len = len(expects) + 1
    header = []
    for needle, dcol, path, msg in expects:
        for i, l in enumerate(lines):
            if needle in l:
                line = i + 1 + header_len if i > 0 else i + 1
                col = l.index(needle) + 1 + dcol
                break
        else:
            raise SystemExit(f"{name}: {needle!r} not found")
        header.append(f"# expect: {line}:{col} {path} | {msg}")
    body = [lines[0], "# broken on purpose: " + name] + header + lines[1:]
    (out / f"{name}.yaml").write_text("\n".join(body))


for name, (edits, expects) in PLANS.items():
    write_case(data, name, plan_base(), edits, expects)
for name, (source, edits, expects) in CALIBRATIONS.items():
    write_case(data / "calibrations", name, cal_base(source), edits, expects)

# Hostile inputs: no expectation of a position, only of a located error and no panic.
laughs = ["a: &a [\"lol\", \"lol\", \"lol\", \"lol\", \"lol\", \"lol\", \"lol\", \"lol\", \"lol\"]"]
for i, c in enumerate("bcdefghi"):
    prev = "abcdefghi"[i]
    laughs.append(f"{c}: &{c} [" + ", ".join([f"*{prev}"] * 9) + "]")
(data / "hostile-billion-laughs.yaml").write_text("\n".join(laughs) + "\n")
(data / "hostile-deep-nesting.yaml").write_text("a: " + "[" * 5000 + "]" * 5000 + "\n")
(data / "hostile-deep-block.yaml").write_text(
    "".join("  " * i + f"k{i}:\n" for i in range(200)) + "  " * 200 + "v: 1\n")
(data / "hostile-binary.yaml").write_bytes(b"version: 1\n\x00\x01\x02\xff\xfe binary\n")
(data / "hostile-not-a-mapping.yaml").write_text("- 1\n- 2\n")
(data / "hostile-empty.yaml").write_text("")
