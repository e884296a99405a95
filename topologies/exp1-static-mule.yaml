name: exp1-static-mule
description: >
  A static mule. One relay near home; two targets at the far end, out of its range but
  both within range of one waypoint that is itself within range of the relay. The
  network-aware plan parks one UAV there as a bridge while the other photographs both
  targets, so every picture reaches home the step it is taken (aware total staleness 0).
  The unaware plan flies the pictures home.
seed: 1
map: {width: 18, height: 8, spacing: 2, moves: 4}
radio: {range: 7.0}
home: {name: base, pos: [0, 0]}
relays:
  - {name: r1, pos: [6, 2]}
uavs:
  - {name: u1}
  - {name: u2}
targets:
  - {name: t1, pos: [18, 2]}
  - {name: t2, pos: [18, 6]}
