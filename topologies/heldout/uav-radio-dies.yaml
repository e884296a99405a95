name: uav-radio-dies
description: 'Exp-2 with the data mule u2 losing its radio for good at step 8: u1 must take the pictures
  home itself, and explain the silence as break(u2).'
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
- step: 8
  fail:
  - u2
