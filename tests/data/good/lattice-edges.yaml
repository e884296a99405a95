# Boundary values that are still valid: points on the map edge, a spacing that does not
# divide the width, event and traffic steps at their limits, names at 32 characters.
name: a-very-long-scenario-name_32chrs
map: {width: 9, height: 6, spacing: 3, moves: 4, blocked: [[3, 3]]}
radio: {range: 0.5, loss: 1, loss_edge: 1}
home: {name: h, pos: [9, 6]}
relays: []
uavs:
  - {name: u-1, start: [0, 0]}
  - {name: u_2, start: [9, 0]}
targets:
  - {name: t0, pos: [0, 6]}
clock: {max_steps: 1000}
events:
  - {step: 0, fail: [h]}
  - {step: 1000, recover: [h, u-1, u_2]}
traffic:
  - {name: f, from: u-1, to: h, kbps: 0.001, start_step: 0, stop_step: 1}
planner: {horizon: 1000}
