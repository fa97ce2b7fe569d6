# Paper Table 1 pseudo-octagon: 7.75 m sides, waypoint altitudes 3.0-6.0 m, 3 laps.
mission_version: 1
name: octagon
frame: local_ned
periodic: true
laps: 3
yaw: {mode: hold}
waypoints:   # [north, east, down] m; down < 0 is above the ground
  - [0.000, 0.000, -3.00]
  - [-2.966, 7.160, -4.50]
  - [-10.126, 10.126, -6.00]
  - [-17.286, 7.160, -4.50]
  - [-20.252, 0.000, -3.00]
  - [-17.286, -7.160, -4.50]
  - [-10.126, -10.126, -6.00]
  - [-2.966, -7.160, -4.50]
