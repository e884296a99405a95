# Only the required keys: every other value comes from the defaults of topology-format.md.
name: minimal
map: {width: 4, height: 4}
radio: {range: 3}
home: {name: base, pos: [0, 0]}
uavs:
  - {name: u1}
targets:
  - {name: t1, pos: [4, 4]}
