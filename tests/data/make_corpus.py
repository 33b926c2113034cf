#!/usr/bin/env python3
"""Regenerate the broken-plan corpus from tasks/foam-block.yaml.

Each case is one edit of the paper's plan. The first lines of each generated file are
`# expect: LINE:COLUMN PATH | MESSAGE-SUBSTRING` (positions in the generated file, header
included), read by tests/validate.rs. Run from the repository root: python3 tests/data/make_corpus.py
"""
import pathlib

root = pathlib.Path(__file__).resolve().parents[2]
base = (root / "tasks/foam-block.yaml").read_text().replace("../calibrations/", "../../calibrations/")
base = base.replace("$schema=../schema/", "$schema=../../schema/")
_d0 = base.index("  depths: [")
DEPTHS = base[_d0:base.index('"100 mm"]', _d0) + len('"100 mm"]')]

# name: (old text, new text, [(text to locate in new file, column offset within it, path, message)])
CASES = {
    "unknown-field": ('cutting_angle: "20 deg"', 'cutting_angel: "20 deg"',
                      [('cutting_angel', 0, "cutting_angel", "unknown field `cutting_angel`"),
                       ('version: 1', 0, "cutting_angle", "missing field `cutting_angle`")]),
    "wrong-unit": ('feed: "10 mm/s"', 'feed: "10 deg"',
                   [('"10 deg"', 0, "passages.feed", "unit of angle, this field is a speed")]),
    "unknown-unit": ('size: ["200 mm"', 'size: ["200 furlongs"',
                     [('"200 furlongs"', 0, "object.size[0]", "unknown unit `furlongs`")]),
    "nan": ('k_z: "1e-3 m/s/N"', 'k_z: .nan', [('.nan', 0, "force.k_z", "not a finite number")]),
    "infinity": ('max_force: "25 N"', 'max_force: -.inf', [('-.inf', 0, "limits.max_force", "not a finite number")]),
    "nan-string": ('max_force: "25 N"', 'max_force: "NaN N"', [('"NaN N"', 0, "limits.max_force", "not a number followed by a unit")]),
    "depth-decreasing": ('"15 mm", "20 mm"', '"15 mm", "12 mm"', [('"12 mm"', 0, "passages.depths[3]", "shallower than the previous")]),
    "depth-too-deep": ('"95 mm", "100 mm"]', '"95 mm", "120 mm"]', [('"95 mm", "120 mm"', 9, "passages.depths[19]", "outside the block height")]),
    "depths-empty": (DEPTHS, '  depths: []', [('depths: []', 8, "passages.depths", "the depth schedule is empty")]),
    "curve-off-face": ('coefficients: [0.096523,', 'coefficients: [0.246523,',
                       [('[0.246523', 0, "curve.coefficients", "leaves the block's top face")]),
    "curve-wrong-order": ('order: ascending ', 'order: descending',
                          [('[0.096523', 0, "curve.coefficients", "leaves the block's top face")]),
    "curve-reversed": ('end: "190 mm"', 'end: "5 mm"', [('"5 mm"', 0, "curve.end", "is not after start")]),
    "curve-beyond-block": ('end: "190 mm"', 'end: "250 mm"', [('"250 mm"', 0, "curve.end", "beyond the block length")]),
    "angle-range": ('cutting_angle: "20 deg"', 'cutting_angle: "75 deg"', [('"75 deg"', 0, "cutting_angle", "outside 0..60 deg")]),
    "pull-too-strong": ('force: [0, "8 N", 0]', 'force: [0, "45 N", 0]', [('[0, "45 N"', 0, "pull.force", "pull magnitude 45.00 N exceeds 30 N")]),
    "pull-over-limit": ('force: [0, "8 N", 0]', 'force: [0, "28 N", 0]', [('[0, "28 N"', 0, "pull.force", "exceeds limits.max_force 25 N")]),
    "negative-gain": ('k_z: "1e-3 m/s/N"', 'k_z: "-1e-3 m/s/N"', [('"-1e-3', 0, "force.k_z", "k_z -0.001 is outside")]),
    "velocity-scale": ('velocity_scale: 0.5', 'velocity_scale: 1.5', [('velocity_scale: 1.5', 16, "limits.velocity_scale", "outside the plausible range (0, 1]")]),
    "min-points": ('min_points: 3', 'min_points: 2', [('min_points: 2', 12, "vision.min_points", "below 3")]),
    "missing-calibration": ('camera: ../../calibrations/camera.yaml', 'camera: ../../calibrations/kamera.yaml',
                            [('../../calibrations/kamera.yaml', 0, "calibration.camera", "cannot read calibration file")]),
    "bad-calibration": ('camera: ../../calibrations/camera.yaml', 'camera: calibrations/bad-camera.yaml',
                        [('calibrations/bad-camera.yaml', 0, "calibration.camera", "calibration file `calibrations/bad-camera.yaml` is invalid")]),
    "missing-field": ('  feed: "10 mm/s"\n', '',
                      [('  interpolation', 2, "passages.feed", "missing field `feed` in `passages`")]),
    "wrong-type": ('max_passages: 22', 'max_passages: "twenty"', [('"twenty"', 0, "passages.max_passages", "expected a whole number, found a string")]),
    "integer-overflow": ('max_passages: 22', 'max_passages: 99999999999', [('99999999999', 0, "passages.max_passages", "too large")]),
    "huge-number": ('max_force: "25 N"', 'max_force: 1e400', [('1e400', 0, "limits.max_force", "the value is not finite")]),
    "string-without-unit": ('approach_height: "30 mm"', 'approach_height: "0.03"', [('"0.03"', 0, "passages.approach_height", "a string without a unit")]),
    "version": ('version: 1', 'version: 2', [('version: 2', 9, "version", "2 is not allowed here")]),
    "enum-typo": ('kind: constant_feed', 'kind: constant_fed', [('constant_fed', 0, "passages.interpolation.kind", "is not allowed here")]),
    "nested-unknown": ('damping_ratio: 0.9', 'dampingratio: 0.9', [('dampingratio', 0, "pull.dampingratio", "unknown field"),
                                                              ('  force: [0, "8 N"', 2, "pull.damping_ratio", "missing field `damping_ratio`")]),
    "workspace-inverted": ('max: ["250 mm", "250 mm", "300 mm"]', 'max: ["250 mm", "-60 mm", "300 mm"]',
                           [('"-60 mm"', 0, "limits.workspace.max[1]", "not above min")]),
    "duplicate-key": ('cutting_angle: "20 deg"', 'cutting_angle: "20 deg"\ncutting_angle: "25 deg"',
                      [('cutting_angle: "25 deg"', 0, "", "duplicate key `cutting_angle`")]),
    "syntax": ('  feed: "10 mm/s"', '   feed: "10 mm/s"', [('  interpolation: {', 15, "", "YAML syntax")]),
    "alias": ('cutting_angle: "20 deg"', 'cutting_angle: *theta', [('*theta', 0, "", "aliases (`*name`) are not allowed")]),
    "multiple": ('feed: "10 mm/s"', 'feed: "10 deg"',
                 [('"10 deg"', 0, "passages.feed", "unit of angle"),
                  ('cutting_angel', 0, "cutting_angel", "unknown field"),
                  ('.nan', 0, "force.k_z", "not a finite number"),
                  # semantic checks still run on the structurally sound sections
                  ('min_points: 2', 12, "vision.min_points", "below 3"),
                  ('"-60 mm"', 0, "limits.workspace.max[1]", "not above min")]),
}
EXTRA = {"multiple": [('cutting_angle: "20 deg"', 'cutting_angel: "20 deg"'), ('k_z: "1e-3 m/s/N"', 'k_z: .nan'),
                      ('min_points: 3', 'min_points: 2'),
                      ('max: ["250 mm", "250 mm", "300 mm"]', 'max: ["250 mm", "-60 mm", "300 mm"]')]}

for name, (old, new, expects) in CASES.items():
    assert old in base, name
    text = base.replace(old, new, 1)
    for o, n in EXTRA.get(name, []):
        text = text.replace(o, n, 1)
    # The header shifts every line by len(expects) + 1; compute positions in the final file.
    header_len = len(expects) + 1
    lines = text.split("\n")
    # The first line stays the yaml-language-server modeline.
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
    out = [lines[0], "# broken on purpose: " + name] + header + lines[1:]
    (root / "tests/data" / f"{name}.yaml").write_text("\n".join(out))

# Hostile inputs: no expectation of a position, only of a located error and no panic.
laughs = ["a: &a [\"lol\", \"lol\", \"lol\", \"lol\", \"lol\", \"lol\", \"lol\", \"lol\", \"lol\"]"]
for i, c in enumerate("bcdefghi"):
    prev = "abcdefghi"[i]
    laughs.append(f"{c}: &{c} [" + ", ".join([f"*{prev}"] * 9) + "]")
(root / "tests/data/hostile-billion-laughs.yaml").write_text("\n".join(laughs) + "\n")
(root / "tests/data/hostile-deep-nesting.yaml").write_text("a: " + "[" * 5000 + "]" * 5000 + "\n")
(root / "tests/data/hostile-deep-block.yaml").write_text(
    "".join("  " * i + f"k{i}:\n" for i in range(200)) + "  " * 200 + "v: 1\n")
(root / "tests/data/hostile-binary.yaml").write_bytes(b"version: 1\n\x00\x01\x02\xff\xfe binary\n")
(root / "tests/data/hostile-not-a-mapping.yaml").write_text("- 1\n- 2\n")
(root / "tests/data/hostile-empty.yaml").write_text("")
