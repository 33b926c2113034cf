# yaml-language-server: $schema=../schema/cell.schema.json
# The two-arm cell. World W: table top, z up. Cutter base B1 at the W origin; puller base B2
# across the table, rotated -90 deg about z so that it faces the block.
version: 1
cutter_base: { translation: [0, 0, 0] }
puller_base: { translation: ["550 mm", "700 mm", 0], rpy: [0, 0, "-90 deg"] }
# Blade cutting point T, 200 mm along the cutter's flange z axis.
cutter_tool: { translation: [0, 0, "200 mm"] }
# Hooks G, 120 mm along the puller's flange z axis.
puller_tool: { translation: [0, 0, "120 mm"] }
control_period: "1 ms"
joint_lag: "5 ms"
network:
  cutter_fri: "192.168.0.21:49938"
  puller_fri: "192.168.0.22:49939"
  netft: "192.168.1.1:49152"
