name: diagonal-blocked
description: Eight-neighbour moves around blocked points; one UAV, two targets, one relay.
map: {width: 4, height: 4, moves: 8, blocked: [[1, 1], [2, 2], [3, 1]]}
radio: {range: 2.0}
home: {name: base, pos: [0, 0]}
relays:
  - {name: r1, pos: [2, 1]}
uavs:
  - {name: u1}
targets:
  - {name: t1, pos: [4, 2]}
  - {name: t2, pos: [1, 4]}
planner: {horizon: 10}
clock: {max_steps: 12}
