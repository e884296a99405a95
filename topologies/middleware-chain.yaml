name: middleware-chain
description: >
  The paper's middleware set-up. A relay chain base - r1 - r2 - r3 - r4 with 512 kbit/s
  radios, and a video stream from the far-end relay r4 to home at the radio rate, which
  saturates the chain for the whole run. u1 waits at the chain's end, flies one waypoint out to t1 (out
  of everyone's range), and brings the picture back at step 2: five radio hops to home
  through queues the video has filled. Plan-unaware (middleware.mission_aware false) the
  picture and even the routing messages queue behind the video at every hop; mission-aware,
  control and mission traffic go first, and every node throttles the video in the steps the
  plan (which home sends to all of them) moves a picture across it.
  scripts/middleware_experiment.py runs both variants side by side.
seed: 1
map: {width: 24, height: 4, spacing: 4, moves: 4}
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
  - {name: t1, pos: [24, 0]}
images: {size_kb: 48}
clock: {step_seconds: 10.0, time_scale: 10.0, max_steps: 30}
traffic:
  - {name: video, from: r4, to: base, kbps: 512}
middleware: {mission_aware: true}
