# yaml-language-server: $schema=../schema/force-sensor.schema.json
# ATI Net F/T on the cutter's flange (sensor frame S aligned with the flange, 30 mm along z).
version: 1
mounting: { translation: [0, 0, "30 mm"] }
counts_per_force: 1000000
counts_per_torque: 1000000
# Measuring range of each axis: ATI Gamma SI-65-5. The bias may be at most 1/4 of it, and
# limits.max_force of a plan at most the force range.
range: { force: "65 N", torque: "5 N*m" }
bias:
  force: ["0.12 N", "-0.08 N", "0.35 N"]
  torque: ["0.002 N*m", "0.001 N*m", "-0.003 N*m"]
noise: "0.05 N"
rate: "1000 Hz"
# Everything below the sensor: blade and holder, 0.3 kg, centre of mass 80 mm below S on its axis.
# The controller removes this weight from every reading at the measured orientation, and tares
# the sensor above the block before the first cut (the bias above is the fallback and the check).
tool_mass_kg: 0.3
tool_com_m: [0, 0, 0.08]
