"""What the MAVLink telemetry decoder (drivers/mavlink/telemetry.py) makes of values it must not trust: real
pymavlink messages in, samples (or none) out."""

from __future__ import annotations

import math

import pytest

from companion.messages import AltitudeSample, AttitudeSample
from drivers.mavlink.conventions import mavlink as M
from drivers.mavlink.telemetry import Telemetry


def _attitude(roll=0.1, pitch=-0.2, yaw=3.0, rates=(0.0, 0.0, 0.0)):
    return M.MAVLink_attitude_message(1000, roll, pitch, yaw, *rates)


@pytest.mark.parametrize("message, usable", [
    (_attitude(), True),
    (_attitude(roll=math.pi, yaw=-math.pi), True),           # the ends of the range (float32 pi is above math.pi)
    (_attitude(roll=4.0), False),                             # beyond -pi..pi
    (_attitude(pitch=1.7), False),                            # an Euler pitch is within +/- pi/2
    (_attitude(yaw=7.0), False),
    (_attitude(rates=(0.0, 40.0, 0.0)), False),               # beyond a 2000 deg/s gyro
    (_attitude(roll=math.nan), False),
])
def test_an_attitude_out_of_its_range_gives_no_sample(message, usable):
    message = M.MAVLink(None).parse_buffer(message.pack(M.MAVLink(None)))[0]   # through the wire: float32 fields
    samples = Telemetry().handle(message, 1.0)
    assert bool([s for s in samples if isinstance(s, AttitudeSample)]) == usable


def _local(z):
    return M.MAVLink_local_position_ned_message(1000, 0.0, 0.0, z, 0.0, 0.0, 0.0)


def test_the_autopilots_height_counts_only_while_its_estimator_says_it_is_valid():
    telemetry = Telemetry()
    telemetry.handle(_attitude(), 0.0)
    telemetry.handle(M.MAVLink_extended_sys_state_message(0, M.MAV_LANDED_STATE_ON_GROUND), 0.0)
    telemetry.handle(M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0, 3, 3), 0.0)
    telemetry.handle(_local(0.0), 0.0)                               # on the ground, disarmed: its reference
    altitudes = lambda t: [s for s in telemetry.handle(_local(-2.0), t) if isinstance(s, AltitudeSample)]  # noqa: E731
    assert altitudes(0.1)                                            # no estimator status yet: taken as it comes
    telemetry.handle(M.MAVLink_estimator_status_message(0, 0xA7, 0, 0, 0, 0, 0, 0, 0, 0), 0.2)
    assert altitudes(0.3)                                            # POS_VERT_ABS (0x20) set: valid
    telemetry.handle(M.MAVLink_estimator_status_message(0, 0x87, 0, 0, 0, 0, 0, 0, 0, 0), 0.4)
    assert not altitudes(0.5)                                        # nothing gives the autopilot its height
