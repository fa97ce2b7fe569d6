"""companion: GPS-denied waypoint navigation for multirotors on odometry alone.

Conventions used everywhere inside the package (conversions happen only at the edges):

* World frame: local NED, x north, y east, z down, metres.
* Body frame: FRD, x forward, y right, z down.
* Euler angles: roll (phi) about body x, positive right wing down; pitch (theta) about body y,
  positive nose up; yaw (psi) about world z, positive clockwise seen from above, 0 = north.
  Radians inside, degrees only in files, on the wire and in the UI (see ``companion.units``).
* Time: seconds, from an injected clock.
"""

__version__ = "0.1.0"
