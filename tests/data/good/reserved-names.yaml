# Names that are words elsewhere: a clingo keyword (not), the emulator's own processes
# (broker, clock), the air's namespace (air), an ASP predicate (at) and a name that is not an
# ASP constant (u-1). Every one is valid, and a mission with them runs end to end.
name: not
map: {width: 8, height: 2, spacing: 2}
radio: {range: 4.5}
home: {name: not, pos: [0, 0]}
relays:
  - {name: broker, pos: [4, 0]}
uavs:
  - {name: clock, start: [8, 0]}
  - {name: air, start: [8, 2]}
targets:
  - {name: at, pos: [8, 0]}
  - {name: u-1, pos: [6, 2]}
images: {size_kb: 16}
clock: {step_seconds: 3.0, max_steps: 6}
