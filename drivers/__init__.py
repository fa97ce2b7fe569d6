"""Drone interface implementations, chosen by a connection string (docs/drivers.md).

- ``drivers.base``: the drone interface every vehicle implements (modes, command timeout, telemetry).
- ``drivers.mavlink``: PX4 (OFFBOARD) and ArduPilot (GUIDED_NOGPS) autopilots over UDP, TCP or serial.

The AR.Drone 2.0 and AscTec Pelican drivers come next; the navigation core produces
``companion.messages.AttitudeTarget``, which each driver converts at its edge.
"""
