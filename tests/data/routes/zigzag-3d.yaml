# Issue 13's 3-D zigzag: 4.5 m legs climbing and descending 1-1.5 m each, 50 deg turns.
mission_version: 1
name: zigzag-3d
frame: local_ned
periodic: false
yaw: {mode: hold}
waypoints:   # [north, east, down] m
  - [0.0, 0.0, -2.0]
  - [4.0, 2.0, -3.0]
  - [8.0, 0.0, -2.0]
  - [12.0, 2.0, -3.5]
  - [16.0, 0.0, -2.0]
