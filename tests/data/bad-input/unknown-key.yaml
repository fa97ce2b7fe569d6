mission_version: 1
name: unknown
waypoint: [[0, 0, -2]]
