mission_version: 1
name: far
waypoints:
  - [0, 0, -2]
  - [1000000, 0, -2]
