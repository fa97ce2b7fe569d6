# Paper Table 1 pseudo-hexagon: 7.75 m sides, waypoint altitudes 5.5-8.5 m, 3 laps.
mission_version: 1
name: hexagon
frame: local_ned
periodic: true
laps: 3
yaw: {mode: hold}
waypoints:   # [north, east, down] m; down < 0 is above the ground
  - [0.000, 0.000, -5.50]
  - [-3.875, 6.712, -7.75]
  - [-11.625, 6.712, -7.75]
  - [-15.500, 0.000, -5.50]
  - [-11.625, -6.712, -7.75]
  - [-3.875, -6.712, -7.75]
