name: middleware-chain
description: >
  The paper's middleware set-up. A UAV parked at its target at the end of a relay chain
  u1 - r4 - r3 - r2 - r1 - base (five radio hops, four relays) takes its picture at step 0,
  while a video stream from the far-end relay r4 to home nearly saturates the 512 kbit/s
  radios of the chain. Plan-unaware (mission_aware false) the picture queues behind the
  video at every hop; mission-aware, mission payloads go first. Run it in paths mode
  (u1 stays where it is): scripts/middleware_experiment.py runs both variants.
seed: 1
map: {width: 20, height: 4, spacing: 4, moves: 4}
radio: {range: 4.5, bandwidth_kbps: 512}
home: {name: base, pos: [0, 0]}
relays:
  - {name: r1, pos: [4, 0]}
  - {name: r2, pos: [8, 0]}
  - {name: r3, pos: [12, 0]}
  - {name: r4, pos: [16, 0]}
uavs:
  - {name: u1, start: [20, 0]}
targets:
  - {name: t1, pos: [20, 0]}
images: {size_kb: 48}
clock: {step_seconds: 10.0, time_scale: 10.0, max_steps: 30}
traffic:
  - {name: video, from: r4, to: base, kbps: 480}
middleware: {mission_aware: true}
