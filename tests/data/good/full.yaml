# Every key of topology-format.md, each set to a value other than its default.
name: exp2-data-mule
description: >
  Two UAVs, three targets out of relay range: one UAV becomes a data mule.
seed: 7
map:
  width: 20
  height: 20
  spacing: 2
  moves: 8
  blocked: [[10, 10], [12, 10]]
radio:
  range: 7.5
  bandwidth_kbps: 256
  delay_ms: 10
  loss: 0.05
  loss_edge: 0.3
  queue_kb: 128
home:
  name: base
  pos: [0, 0]
relays:
  - {name: r1, pos: [4, 2]}
  - {name: r2, pos: [8, 4]}
  - {name: r3, pos: [12, 6]}
uavs:
  - {name: u1}
  - {name: u2, start: [2, 0]}
targets:
  - {name: t1, pos: [16, 18]}
  - {name: t2, pos: [20, 0]}
  - {name: t3, pos: [0, 20]}
images:
  size_kb: 96
clock:
  mode: realtime
  step_seconds: 2.5
  time_scale: 4
  max_steps: 80
routing:
  hello_interval: 0.5
  tc_interval: 1.0
  hold_factor: 4
events:
  - {step: 6, fail: [r2, r3]}
  - {step: 14, recover: [r3]}
  - {step: 8, abort: u1}
  - {step: 9, divert: u2, to: [6, 6]}
traffic:
  - {name: video, from: r3, to: base, kbps: 100, start_step: 3, stop_step: 40}
  - {name: telemetry, from: u1, to: r1, kbps: 8}
middleware:
  mission_aware: false
planner:
  horizon: 40
  time_limit_s: 12.5
  network: instant
