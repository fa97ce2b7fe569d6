# Issue 13's out-and-back: 20 m north and back over the same line (40 m), a reversal at the far end.
# The return leg overlaps the outbound one: the report must measure each against itself.
mission_version: 1
name: out-and-back
frame: local_ned
periodic: false
yaw: {mode: hold}
waypoints:   # [north, east, down] m
  - [0.0, 0.0, -2.0]
  - [20.0, 0.0, -2.0]
  - [0.0, 0.0, -2.0]
