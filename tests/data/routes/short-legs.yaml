# Issue 13's short legs: 2 m legs with 90 and 135 deg turns (a stall turn where the arc would not fit), at 2.5 m.
mission_version: 1
name: short-legs
frame: local_ned
periodic: false
yaw: {mode: hold}
waypoints:   # [north, east, down] m
  - [0.0, 0.0, -2.5]
  - [2.0, 0.0, -2.5]      # 90 deg left
  - [2.0, 2.0, -2.5]      # 90 deg right
  - [4.0, 2.0, -2.5]      # 135 deg left
  - [2.5858, 3.4142, -2.5]   # 90 deg right
  - [4.0, 4.8284, -2.5]   # 135 deg right
  - [4.0, 2.8284, -2.5]
