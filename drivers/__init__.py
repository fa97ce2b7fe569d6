"""Drone interface implementations, chosen by a connection string (docs/drivers.md).

- ``drivers.base``: the drone interface every vehicle implements (modes, command timeout, telemetry).
- ``drivers.mavlink``: PX4 (OFFBOARD) and ArduPilot (GUIDED_NOGPS) autopilots over UDP, TCP or serial.
- ``drivers.ardrone``: the Parrot AR.Drone 2.0 over its own protocol (AT commands, navdata).

- ``drivers.pelican``: the AscTec Pelican over the AutoPilot's stock serial protocol (``pelican:DEVICE[:BAUD]``).

The navigation core produces ``companion.messages.AttitudeTarget``, which each driver converts at its edge.
"""


def connection_kind(connection: str) -> str:
    """Which driver ``connection`` is for, "ardrone" (``ardrone:HOST[:AT_PORT[:NAVDATA_PORT]]``), "pelican"
    (``pelican:DEVICE[:BAUD]``) or "mavlink" (anything ``drivers.mavlink.link.parse_connection`` takes), after
    checking it: ValueError naming what is wrong, so a bad connection fails before anything starts."""
    if connection.startswith("pelican:"):
        from drivers.pelican.driver import parse_pelican_connection
        parse_pelican_connection(connection)
        return "pelican"
    if connection.startswith("ardrone:"):
        from drivers.ardrone.driver import parse_ardrone_connection
        parse_ardrone_connection(connection)
        return "ardrone"
    from drivers.mavlink.link import parse_connection
    parse_connection(connection)
    return "mavlink"
