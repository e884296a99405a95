name: mesh
description: Three relays in a mesh around home; two UAVs, two targets just out of the mesh's reach.
map: {width: 4, height: 3}
radio: {range: 1.5}
home: {name: base, pos: [0, 0]}
relays:
  - {name: r1, pos: [1, 1]}
  - {name: r2, pos: [2, 0]}
  - {name: r3, pos: [2, 2]}
uavs:
  - {name: u1}
  - {name: u2}
targets:
  - {name: t1, pos: [4, 3]}
  - {name: t2, pos: [4, 0]}
planner: {horizon: 8}
clock: {max_steps: 12}
