# yaml-language-server: $schema=../schema/connection.schema.json
# The simulated cell on loopback. `softcut sim-cell calibrations/sim-cell.yaml` serves it (two
# simulated KRCs speaking FRI, a simulated Net F/T, the camera stream of the simulator's
# renderer); `softcut run PLAN --cell calibrations/sim-cell.yaml --confirm` cuts on it.
version: 1
cutter_fri: { listen: "127.0.0.1:49938", krc: "127.0.0.1:49948" }
puller_fri: { listen: "127.0.0.1:49939", krc: "127.0.0.1:49949" }
netft: { listen: "127.0.0.1:49950", sensor: "127.0.0.1:49952" }
camera: "softcut-sim://127.0.0.1:49953"
# A simulator on a busy machine, and its lock-step camera handshake (the next FRI datagram waits
# until the frame was detected), answer more slowly than a KRC: the links get more time.
timeouts: { fri: "1000 ms", netft: "1000 ms", connect: "20 s" }
simulated:
  # The block on the simulated table, and the cell it stands in: that plan's object and its
  # calibration files, as the simulator perturbs them (model mismatch, from the seed).
  world: ../tasks/foam-block.yaml
  seed: 1
