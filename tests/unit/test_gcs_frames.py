"""SET_POSITION_TARGET_LOCAL_NED frames -> the internal local NED (companion/gcs.py target_to_local)."""

import math

import pytest

from companion.gcs import target_to_local
from drivers.mavlink.conventions import mavlink

HERE = (10.0, -2.0, -3.0)
EAST = math.pi / 2  # the vehicle points east


@pytest.mark.parametrize("frame, position, expected", [
    (mavlink.MAV_FRAME_LOCAL_NED, (1.0, 2.0, -2.0), (1.0, 2.0, -2.0)),
    (mavlink.MAV_FRAME_LOCAL_OFFSET_NED, (1.0, 2.0, 0.5), (11.0, 0.0, -2.5)),
    (mavlink.MAV_FRAME_BODY_NED, (1.0, 2.0, -2.0), (1.0, 2.0, -2.0)),           # positions: as LOCAL_NED
    (mavlink.MAV_FRAME_BODY_OFFSET_NED, (2.0, 0.0, 0.0), (10.0, 0.0, -3.0)),     # 2 m forward = 2 m east
    (mavlink.MAV_FRAME_BODY_FRD, (0.0, 1.0, -1.0), (9.0, -2.0, -4.0)),          # 1 m right = 1 m south
])
def test_positions(frame, position, expected):
    point, _ = target_to_local(frame, position, None, HERE, EAST)
    assert point == pytest.approx(expected)


@pytest.mark.parametrize("frame, expected", [
    (mavlink.MAV_FRAME_LOCAL_NED, (1.0, 0.5, 0.0)),
    (mavlink.MAV_FRAME_LOCAL_OFFSET_NED, (1.0, 0.5, 0.0)),
    (mavlink.MAV_FRAME_BODY_NED, (-0.5, 1.0, 0.0)),  # forward 1 (east), right 0.5 (south)
    (mavlink.MAV_FRAME_BODY_FRD, (-0.5, 1.0, 0.0)),
])
def test_velocities(frame, expected):
    _, velocity = target_to_local(frame, None, (1.0, 0.5, 0.0), HERE, EAST)
    assert velocity == pytest.approx(expected)
