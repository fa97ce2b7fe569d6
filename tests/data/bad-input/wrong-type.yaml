mission_version: 1
name: wrong
waypoints: "north"
