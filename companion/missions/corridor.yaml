# A straight 18 m corridor at 2 m, for the textureless-patch scenario: fly north, stop at the end.
mission_version: 1
name: corridor
frame: local_ned
periodic: false
yaw: {mode: hold}
waypoints:   # [north, east, down] m
  - [0.0, 0.0, -2.0]
  - [18.0, 0.0, -2.0]
