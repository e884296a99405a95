name: store-forward
description: >
  A relay cut off from home: u2 starts far away next to the target and can leave the
  picture with the relay, which u1 reaches sooner than u2 could carry it home.
map: {width: 7, height: 1}
radio: {range: 1.0}
home: {name: base, pos: [0, 0]}
relays:
  - {name: drop, pos: [4, 1]}
uavs:
  - {name: u1}
  - {name: u2, start: [7, 1]}
targets:
  - {name: t1, pos: [6, 0]}
planner: {horizon: 8}
clock: {max_steps: 12}
