mission_version: 1
name: huge
waypoints:
  - [0, 0, -2]
  - [1e308, 0, -2]
