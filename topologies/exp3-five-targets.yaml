name: exp3-five-targets
description: >
  Exp-2 (the paper's Example Instance 1) with five targets instead of three: the same
  relay mesh around home, the same two UAVs, targets spread along the far edges, out of
  range of every relay. The network-aware plan again relays pictures through a UAV
  (bridging or carrying), the unaware plan carries every picture home.
seed: 1
map: {width: 18, height: 18, spacing: 3, moves: 4}
radio: {range: 7.0}
home: {name: base, pos: [0, 0]}
relays:
  - {name: r1, pos: [6, 0]}
  - {name: r2, pos: [0, 6]}
  - {name: r3, pos: [6, 6]}
uavs:
  - {name: u1}
  - {name: u2}
targets:
  - {name: t1, pos: [18, 15]}
  - {name: t2, pos: [15, 18]}
  - {name: t3, pos: [18, 18]}
  - {name: t4, pos: [18, 9]}
  - {name: t5, pos: [9, 18]}
