# Paper Table 1 pseudo-square: 7.75 m sides, waypoint altitudes 2.5-5.5 m, 3 laps.
mission_version: 1
name: square
frame: local_ned
periodic: true
laps: 3
yaw: {mode: hold}
waypoints:   # [north, east, down] m; down < 0 is above the ground
  - [0.000, 0.000, -2.50]
  - [-5.480, 5.480, -5.50]
  - [-10.960, 0.000, -4.00]
  - [-5.480, -5.480, -4.50]
