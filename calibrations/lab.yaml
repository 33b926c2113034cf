# yaml-language-server: $schema=../schema/connection.schema.json
# The real cell: `softcut run PLAN --cell calibrations/lab.yaml`. The KRCs' and the Net F/T's
# addresses are the cell calibration's `network` section (calibrations/cell.yaml); this file says
# where softcut listens. Each KRC's FRI configuration must send to the listen port given here.
version: 1
cutter_fri: { listen: "0.0.0.0:49938" }
puller_fri: { listen: "0.0.0.0:49939" }
netft: { listen: "0.0.0.0:0" }
timeouts: { fri: "10 ms", netft: "20 ms", connect: "30 s" }
