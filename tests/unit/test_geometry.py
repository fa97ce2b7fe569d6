import math

import numpy as np
import pytest

from companion.geometry import angle_near, body_to_world_xy, saturate_norm, world_to_body_xy, wrap_pi


@pytest.mark.parametrize("angle, expected", [(0.0, 0.0), (math.pi, -math.pi), (-math.pi, -math.pi),
                                             (3 * math.pi / 2, -math.pi / 2), (-3 * math.pi / 2, math.pi / 2),
                                             (7 * math.pi, -math.pi), (2 * math.pi + 0.1, 0.1), (-0.1, -0.1)])
def test_wrap_pi(angle, expected):
    assert wrap_pi(angle) == pytest.approx(expected, abs=1e-12)
    assert -math.pi <= wrap_pi(angle) < math.pi


def test_angle_near_unwraps_to_reference():
    assert angle_near(-3.1, 3.1) == pytest.approx(2 * math.pi - 3.1)
    assert angle_near(0.2, 0.0) == pytest.approx(0.2)


@pytest.mark.parametrize("yaw_deg", [0, 30, 90, 135, 180, -90, -170])
def test_world_body_rotation_round_trip_and_meaning(yaw_deg):
    yaw = math.radians(yaw_deg)
    # Given a vehicle heading yaw, a world vector pointing along its nose is (forward=1, right=0) in the body.
    forward, right = world_to_body_xy(math.cos(yaw), math.sin(yaw), yaw)
    assert (forward, right) == pytest.approx((1.0, 0.0), abs=1e-12)
    assert body_to_world_xy(*world_to_body_xy(0.3, -1.2, yaw), yaw) == pytest.approx((0.3, -1.2))


def test_east_is_right_when_facing_north():
    assert world_to_body_xy(0.0, 1.0, 0.0) == pytest.approx((0.0, 1.0))


def test_saturate_norm_keeps_direction():
    v = saturate_norm(np.array([3.0, 4.0]), 1.0)
    assert np.linalg.norm(v) == pytest.approx(1.0)
    assert v[1] / v[0] == pytest.approx(4.0 / 3.0)
    assert np.allclose(saturate_norm(np.array([0.1, 0.1]), 1.0), [0.1, 0.1])
