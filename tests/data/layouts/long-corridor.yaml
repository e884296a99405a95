name: long-corridor
description: A narrow corridor with a relay in the middle; one UAV, pictures beyond the relay.
seed: 11
map: {width: 20, height: 2, spacing: 2, moves: 4, blocked: [[8, 2], [10, 2]]}
radio: {range: 6.0}
home: {name: station, pos: [0, 0]}
relays:
  - {name: mid, pos: [10, 0]}
uavs:
  - {name: scout, start: [0, 2]}
targets:
  - {name: far-end, pos: [20, 2]}
  - {name: middle, pos: [14, 0]}
clock: {step_seconds: 4.0, max_steps: 30}
