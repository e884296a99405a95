name: relay-cut-apart
description: 'Exp-3 with relay r3 cut at step 7, while the two UAVs are out of range of each other:
  each explains it on its own and replans in its own part of the network.'
seed: 1
map:
  width: 18
  height: 18
  spacing: 3
  moves: 4
radio:
  range: 7.0
home:
  name: base
  pos:
  - 0
  - 0
relays:
- name: r1
  pos:
  - 6
  - 0
- name: r2
  pos:
  - 0
  - 6
- name: r3
  pos:
  - 6
  - 6
uavs:
- name: u1
- name: u2
targets:
- name: t1
  pos:
  - 18
  - 15
- name: t2
  pos:
  - 15
  - 18
- name: t3
  pos:
  - 18
  - 18
- name: t4
  pos:
  - 18
  - 9
- name: t5
  pos:
  - 9
  - 18
events:
- step: 7
  fail:
  - r3
