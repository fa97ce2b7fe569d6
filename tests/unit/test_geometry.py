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


def test_euler_rates_to_body_rates_agree_with_the_rotation_they_integrate_to():
    # level: the Euler rates are the body rates; at any attitude, turning the body by (p, q, r) dt changes the
    # ZYX angles by the rates the function inverts (checked through rotation matrices, to first order in dt)
    from companion.geometry import euler_rates_to_body
    from sitl.dynamics import rotation_body_to_ned

    assert euler_rates_to_body(0.0, 0.0, 0.1, -0.2, 0.3) == (0.1, -0.2, 0.3)
    roll, pitch, yaw, dt = 0.3, -0.2, 1.0, 1e-6
    rates = (0.4, -0.7, 0.25)
    p, q, r = euler_rates_to_body(roll, pitch, *rates)
    before = rotation_body_to_ned(roll, pitch, yaw)
    after = rotation_body_to_ned(roll + rates[0] * dt, pitch + rates[1] * dt, yaw + rates[2] * dt)
    omega = (before.T @ (after - before)) / dt      # the body-frame angular velocity's skew matrix
    assert np.allclose([omega[2, 1], omega[0, 2], omega[1, 0]], [p, q, r], atol=1e-5)
    assert math.isclose(p, 0.4 - 0.25 * math.sin(pitch))
