name: diagonal-blocked
description: Eight-neighbour moves around a blocked ridge; node names unlike the examples.
seed: 7
map: {width: 12, height: 12, spacing: 2, moves: 8, blocked: [[6, 4], [6, 6], [6, 8]]}
radio: {range: 5.0}
home: {name: hq, pos: [0, 0]}
relays:
  - {name: relay-a, pos: [4, 2]}
uavs:
  - {name: drone_1}
  - {name: drone_2, start: [2, 0]}
targets:
  - {name: ridge-north, pos: [10, 10]}
  - {name: ridge-east, pos: [12, 4]}
clock: {step_seconds: 4.0, max_steps: 30}
