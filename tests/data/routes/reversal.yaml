# Issue 13's reversal: 8 m north, back 4 m over the same line (a 180 deg stall turn), then 4 m east.
mission_version: 1
name: reversal
frame: local_ned
periodic: false
yaw: {mode: hold}
waypoints:   # [north, east, down] m
  - [0.0, 0.0, -2.0]
  - [8.0, 0.0, -2.0]
  - [4.0, 0.0, -2.0]
  - [4.0, 4.0, -2.0]
