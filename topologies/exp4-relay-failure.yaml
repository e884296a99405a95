name: exp4-relay-failure
description: >
  The paper's Example Instance 2. Ten relays on the west side: r1-r4 in the south around
  home, r8-r10 in the north, and r5, r6, r7 in the middle row, the only links between the
  two. Targets: t3 in the north within relay range, t1 and t2 far out in the east, out of
  every relay's range. The mission plan flies u1 east along the south to t2, then north to
  t1; u2 flies north along the relays, takes t3 and then meets u1 in the north-east as a
  data mule (step 11) and as a bridge to the northern relays (step 13). Between steps 5 and
  6 r5, r6 and r7 fail (the agents are not told). u2, in the north, sees home and r1-r7
  vanish from its routing table and explains it by exactly the three breaks; its best new
  plan dips south into r4's range so that t3 gets home at once, then fetches u1's pictures
  at step 13 and carries them south, so it is not where the plan puts it at step 11. u1, out
  of range of every relay at that time, only sees that u2 is missing: its simplest
  explanation is that u2 aborted. When u1 later hears u2 elsewhere and reaches the northern
  relays without reaching home, it withdraws that hypothesis for the breaks and an
  unpredictable u2; both complete the mission.
seed: 1
map: {width: 21, height: 18, spacing: 3, moves: 4}
radio: {range: 7.0}
home: {name: base, pos: [0, 0]}
relays:
  - {name: r1, pos: [3, 0]}
  - {name: r2, pos: [0, 3]}
  - {name: r3, pos: [3, 3]}
  - {name: r4, pos: [3, 6]}
  - {name: r5, pos: [0, 12]}
  - {name: r6, pos: [3, 12]}
  - {name: r7, pos: [6, 12]}
  - {name: r8, pos: [0, 18]}
  - {name: r9, pos: [3, 18]}
  - {name: r10, pos: [6, 18]}
uavs:
  - {name: u1}
  - {name: u2}
targets:
  - {name: t1, pos: [21, 15]}
  - {name: t2, pos: [21, 3]}
  - {name: t3, pos: [6, 15]}
events:
  - {step: 6, fail: [r5, r6, r7]}
