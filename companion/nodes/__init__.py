"""The companion's nodes, one job each, wired by the composition root (companion/app.py):

- ``estimator``: every telemetry sample and camera flow sample into the EKF; says when a horizontal
  velocity or position was fused (the control loop's trigger) and what the flight is missing;
- ``envelope``: the odometry envelope, the fastest speed the camera's flow can measure now;
- ``route``: the route being flown and its plan: planned and re-planned off the control loop, swapped in
  at a cycle boundary, the mission's items reached;
- ``control``: the control loop: each cycle the integrity monitor's verdict (companion.integrity), the
  failsafe policy's response (companion.policy), the planner and the mid-level controller, the command
  to the driver, one row of flight.csv;
- ``executor``: the mission executor: take-off, the phases of the flight, ground-station commands,
  landing; it carries out what the policy decides and decides nothing about integrity itself.
"""
