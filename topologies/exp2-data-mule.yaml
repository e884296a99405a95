name: exp2-data-mule
description: >
  The paper's Example Instance 1. Two UAVs start at home in the lower-left corner; three
  relays form a mesh around home; three targets lie in the upper-right, more than twice
  the radio range (7 grid units) from every relay, so no UAV parked in between can bridge
  them. The network-aware plan makes one UAV a data mule: it visits no target and
  shuttles between contact with the other UAV and contact with the relays. The unaware
  plan flies both UAVs back home with their pictures.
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
