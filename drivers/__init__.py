"""Drone interface implementations (MAVLink autopilot, AR.Drone 2.0, AscTec Pelican).

Not implemented yet: the drivers arrive with the SITL and the app (issue 3). The navigation core
produces ``companion.messages.AttitudeTarget``, which each driver converts at its edge.
"""
