mission_version: 1
waypoints:
	- [0, 0, -2]
