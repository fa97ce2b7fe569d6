"""Frame and mode conventions at the MAVLink edge (drivers/mavlink/conventions.py)."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.geometry import frd_to_heading_frame
from drivers.mavlink.conventions import (FlightMode, ardupilot_thrust_to_climb_rate, climb_rate_to_ardupilot_thrust,
                                         custom_from_set_mode_params, euler_to_quaternion, mavlink, mode_from_custom,
                                         mode_to_custom, quaternion_to_euler, set_mode_params)
from sitl.dynamics import rotation_body_to_ned

PX4, AP = mavlink.MAV_AUTOPILOT_PX4, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
angles = st.floats(-1.4, 1.4)


def test_zero_rotation_is_identity_quaternion():
    assert euler_to_quaternion(0.0, 0.0, 0.0) == (1.0, 0.0, 0.0, 0.0)


def test_pure_yaw_quaternion():
    w, x, y, z = euler_to_quaternion(0.0, 0.0, math.pi / 2)
    assert (w, x, y, z) == pytest.approx((math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)))


@given(angles, angles, st.floats(-3.1, 3.1))
def test_quaternion_round_trip(roll, pitch, yaw):
    assert quaternion_to_euler(euler_to_quaternion(roll, pitch, yaw)) == pytest.approx((roll, pitch, yaw), abs=1e-9)


@given(angles, angles, st.floats(-3.1, 3.1))
def test_quaternion_matches_the_rotation_matrix(roll, pitch, yaw):
    # The quaternion rotates NED into FRD: its matrix is the transpose of body-to-NED.
    w, x, y, z = euler_to_quaternion(roll, pitch, yaw)
    r = [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
         [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
         [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]
    expected = rotation_body_to_ned(roll, pitch, yaw)
    for i in range(3):
        assert r[i] == pytest.approx(list(expected[i]), abs=1e-9)


def test_non_unit_quaternion_is_rejected():
    with pytest.raises(ValueError, match="not unit length"):
        quaternion_to_euler((0.0, 0.0, 0.0, 0.0))
    with pytest.raises(ValueError):
        quaternion_to_euler((1.01, 0.0, 0.0, 0.0))


@pytest.mark.parametrize("autopilot", [PX4, AP])
@pytest.mark.parametrize("mode", [FlightMode.STANDBY, FlightMode.HOLD, FlightMode.OFFBOARD, FlightMode.LAND])
def test_modes_round_trip_through_custom_mode(autopilot, mode):
    assert mode_from_custom(autopilot, mode_to_custom(autopilot, mode)) is mode
    _, p2, p3 = set_mode_params(autopilot, mode)
    assert custom_from_set_mode_params(autopilot, p2, p3) == mode_to_custom(autopilot, mode)


def test_px4_custom_mode_layout():
    # px4_custom_mode.h: main mode in bits 16-23, sub mode in bits 24-31; OFFBOARD = 6, AUTO.LAND = 4/6.
    assert mode_to_custom(PX4, FlightMode.OFFBOARD) == 6 << 16
    assert mode_to_custom(PX4, FlightMode.LAND) == (4 << 16) | (6 << 24)
    assert mode_to_custom(AP, FlightMode.OFFBOARD) == 20  # GUIDED_NOGPS


def test_ardupilot_climb_rate_mapping():
    # mavlink-conventions.md 1.3: 0.5 holds, 1.0 = WPNAV_SPEED_UP, 0.0 = WPNAV_SPEED_DN.
    assert climb_rate_to_ardupilot_thrust(0.0, 2.5, 1.5) == 0.5
    assert climb_rate_to_ardupilot_thrust(-2.5, 2.5, 1.5) == 1.0
    assert climb_rate_to_ardupilot_thrust(1.5, 2.5, 1.5) == 0.0
    assert climb_rate_to_ardupilot_thrust(-10.0, 2.5, 1.5) == 1.0  # saturates
    for vd in (-2.0, -0.3, 0.0, 0.4, 1.2):
        assert ardupilot_thrust_to_climb_rate(climb_rate_to_ardupilot_thrust(vd, 2.5, 1.5), 2.5, 1.5) == pytest.approx(vd)


def test_frd_to_heading_frame_undoes_tilt():
    # Flying level north at 1 m/s with the nose pitched 10 deg up: the body axes see the velocity tilted.
    pitch = math.radians(10.0)
    body = rotation_body_to_ned(0.0, pitch, 0.0).T @ [1.0, 0.0, 0.0]
    assert body[2] > 0.1  # part of it shows up on body z
    assert frd_to_heading_frame(body, 0.0, pitch) == pytest.approx((1.0, 0.0, 0.0), abs=1e-12)
    roll = math.radians(-15.0)
    body = rotation_body_to_ned(roll, pitch, 0.7).T @ [0.0, 0.0, 0.0]
    assert frd_to_heading_frame(body, roll, pitch) == pytest.approx((0.0, 0.0, 0.0))


@given(angles, angles, st.floats(-3.1, 3.1), st.floats(-3, 3), st.floats(-3, 3))
def test_frd_to_heading_frame_is_world_velocity_rotated_by_yaw(roll, pitch, yaw, vn, ve):
    body = rotation_body_to_ned(roll, pitch, yaw).T @ [vn, ve, 0.0]
    forward, right, down = frd_to_heading_frame(body, roll, pitch)
    assert forward == pytest.approx(math.cos(yaw) * vn + math.sin(yaw) * ve, abs=1e-9)
    assert right == pytest.approx(-math.sin(yaw) * vn + math.cos(yaw) * ve, abs=1e-9)
    assert down == pytest.approx(0.0, abs=1e-9)
