# The 3 x 3 m square of the 2013 flight log PreTest01 (original-code-notes section 6), periodic.
mission_version: 1
name: pretest01-square
frame: local_ned
periodic: true
yaw: {mode: hold}
waypoints:
  - [0.0, 0.0, -1.0]
  - [3.0, 0.0, -1.0]
  - [3.0, 3.0, -1.0]
  - [0.0, 3.0, -1.0]
