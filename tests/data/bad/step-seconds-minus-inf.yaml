# corpus base: a valid scenario; each file in this folder breaks exactly one thing
name: corpus
seed: 1
map:
  width: 10
  height: 10
  spacing: 2
  moves: 4
  blocked: [[4, 4]]
radio:
  range: 7
  loss: 0.1
home: {name: base, pos: [0, 0]}
relays:
  - {name: r1, pos: [4, 2]}
  - {name: r2, pos: [8, 2]}
  - {name: r3, pos: [8, 6]}
  - {name: r4, pos: [6, 8]}
uavs:
  - {name: u1}
  - {name: u2, start: [2, 0]}
targets:
  - {name: t1, pos: [10, 10]}
  - {name: t2, pos: [2, 8]}
clock:
  max_steps: 30
  step_seconds: -.inf
events:
  - {step: 6, fail: [r2]}
  - {step: 9, divert: u2, to: [6, 6]}
traffic:
  - {name: video, from: r3, to: base, kbps: 100, start_step: 2, stop_step: 20}
planner:
  horizon: 25
