name: middleware
description: >
  Mission traffic against a background flow. A 400 kbit/s video stream runs from the
  northern relay r10 to home over the relay chain for the whole mission, while two UAVs
  photograph two targets in the north and the relays forward the pictures home. The video
  competes with the pictures for the 512 kbit/s radios: a mission-aware middleware sends
  mission payloads first and throttles the video during the transfers the plan implies;
  run it with middleware.mission_aware false to see pictures queue behind the video.
seed: 1
map: {width: 18, height: 18, spacing: 3, moves: 4}
radio: {range: 7.0}
home: {name: base, pos: [0, 0]}
relays:
  - {name: r1, pos: [3, 3]}
  - {name: r2, pos: [3, 9]}
  - {name: r3, pos: [9, 9]}
  - {name: r4, pos: [9, 15]}
  - {name: r10, pos: [15, 15]}
uavs:
  - {name: u1}
  - {name: u2}
targets:
  - {name: t1, pos: [3, 18]}
  - {name: t2, pos: [18, 18]}
traffic:
  - {name: video, from: r10, to: base, kbps: 400}
middleware: {mission_aware: true}
