name: home-outage
description: 'Exp-2 (the data mule) with home radio down from step 10 to step 12: the agents must
  explain it as break(base) and its repair, and never believe a picture home while home lacks it.'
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
events:
- step: 10
  fail:
  - base
- step: 13
  recover:
  - base
