name: exp4-relay-failure
description: >
  The paper's Example Instance 2. Ten relays: r1-r4 in the south around home, r8-r10 in
  the north next to the targets, and r5, r6, r7 in the middle row, the only links between
  the two. The mission plan sends pictures home through the relays; at step 6 r5, r6 and
  r7 fail (the agents are not told), the northern relays are cut off from home, and the
  UAVs must notice, explain it by the three breaks, and replan (e.g. a UAV bridges the
  gap where the relays were).
seed: 1
map: {width: 18, height: 18, spacing: 3, moves: 4}
radio: {range: 7.0}
home: {name: base, pos: [0, 0]}
relays:
  - {name: r1, pos: [3, 3]}
  - {name: r2, pos: [9, 3]}
  - {name: r3, pos: [15, 3]}
  - {name: r4, pos: [18, 6]}
  - {name: r5, pos: [3, 9]}
  - {name: r6, pos: [9, 9]}
  - {name: r7, pos: [15, 9]}
  - {name: r8, pos: [3, 15]}
  - {name: r9, pos: [9, 15]}
  - {name: r10, pos: [15, 15]}
uavs:
  - {name: u1}
  - {name: u2}
targets:
  - {name: t1, pos: [0, 18]}
  - {name: t2, pos: [9, 18]}
  - {name: t3, pos: [18, 18]}
events:
  - {step: 6, fail: [r5, r6, r7]}
