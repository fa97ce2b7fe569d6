mission_version: 1
name: nan
waypoints:
  - [0, 0, -2]
  - [.nan, 0, -2]
