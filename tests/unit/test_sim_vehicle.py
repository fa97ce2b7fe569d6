"""The SITL's physics (sitl/dynamics.py) and its simulated autopilot (sitl/autopilot.py), pure logic."""

import math
from dataclasses import replace

import numpy as np
import pytest

from companion.units import GRAVITY_M_S2
from drivers.mavlink.conventions import (IGNORE_PITCH_RATE, IGNORE_ROLL_RATE, FlightMode, climb_rate_to_ardupilot_thrust,
                                         euler_to_quaternion)
from profiles import load_profile
from profiles.schema import AutopilotKind
from sitl.autopilot import Refused, SimAutopilot
from sitl.dynamics import VehicleCommand, VehicleParams, VehicleState, step

PARAMS = VehicleParams()
DT = 0.0025


def fly(state, command, seconds, params=PARAMS, wind=None):
    for _ in range(int(round(seconds / DT))):
        state = step(state, command, params, DT, wind)
    return state


def airborne(z=-5.0, **kw):
    return VehicleState(position_ned_m=np.array([0.0, 0.0, z]), velocity_ned_m_s=np.zeros(3),
                        thrust_norm=PARAMS.hover_thrust_norm, **kw)


def test_hover_thrust_holds_altitude():
    s = fly(airborne(), VehicleCommand(0.0, 0.0, 0.0, thrust_norm=PARAMS.hover_thrust_norm), 5.0)
    assert s.position_ned_m == pytest.approx([0.0, 0.0, -5.0], abs=1e-9)


def test_more_thrust_climbs_with_the_expected_acceleration():
    thrust = 0.6
    command = VehicleCommand(0.0, 0.0, 0.0, thrust_norm=thrust)
    s1 = fly(airborne(), command, 0.5)   # the motors' lag (thrust_tau 0.05 s) has settled
    s2 = fly(s1, command, 0.5)
    v = -0.5 * (s1.velocity_ned_m_s[2] + s2.velocity_ned_m_s[2])
    # Eq. 1 vertically: a = g (T / T_hover - 1) - (k1 + k2 |v|) v
    expected = GRAVITY_M_S2 * (thrust / PARAMS.hover_thrust_norm - 1.0) - (PARAMS.drag_linear_per_s + PARAMS.drag_quadratic_per_m * v) * v
    assert (s1.velocity_ned_m_s[2] - s2.velocity_ned_m_s[2]) / 0.5 == pytest.approx(expected, rel=0.01)


def test_ground_contact_and_landed_state():
    s = fly(airborne(z=-1.0), VehicleCommand(0.0, 0.0, 0.0, thrust_norm=0.0), 3.0)
    assert s.position_ned_m[2] == 0.0 and s.landed
    assert np.all(s.velocity_ned_m_s == 0.0)
    s = fly(s, VehicleCommand(0.0, 0.0, 0.0, thrust_norm=0.7), 1.0)
    assert not s.landed and s.position_ned_m[2] < -0.5


def test_climb_rate_loop_reaches_the_commanded_vertical_speed():
    s = fly(airborne(), VehicleCommand(0.0, 0.0, 0.0, velocity_down_m_s=-1.0), 3.0)
    assert s.velocity_ned_m_s[2] == pytest.approx(-1.0, abs=0.02)


def test_terminal_speed_matches_the_friction_model():
    # Steady state of Eq. 2 at constant altitude: g tan(theta) = k1 v + k2 v^2
    tilt = math.radians(10.0)
    s = fly(airborne(), VehicleCommand(0.0, -tilt, 0.0, velocity_down_m_s=0.0), 40.0)
    k1, k2, a = PARAMS.drag_quadratic_per_m, PARAMS.drag_linear_per_s, GRAVITY_M_S2 * math.tan(tilt)
    v = (-k2 + math.sqrt(k2 * k2 + 4 * k1 * a)) / (2 * k1)
    assert s.velocity_ned_m_s[0] == pytest.approx(v, rel=0.01)
    assert abs(s.velocity_ned_m_s[1]) < 1e-6


def test_wind_carries_a_level_vehicle_along():
    wind = np.array([1.5, -1.0, 0.0])
    s = fly(airborne(), VehicleCommand(0.0, 0.0, 0.0, velocity_down_m_s=0.0), 60.0, wind=wind)
    assert s.velocity_ned_m_s[:2] == pytest.approx(wind[:2], abs=0.01)


def test_attitude_follows_with_first_order_lag():
    s = fly(airborne(), VehicleCommand(math.radians(10), 0.0, 0.0, thrust_norm=0.5), PARAMS.attitude_tau_s)
    assert s.roll_rad == pytest.approx(math.radians(10) * (1 - math.exp(-1)), rel=0.02)


# ---- simulated autopilot -------------------------------------------------------------------------

def autopilot(kind: AutopilotKind, **sim_changes) -> SimAutopilot:
    sim = replace(load_profile("sitl-quad").sim, autopilot=kind, **sim_changes)
    return SimAutopilot(sim)


def level_q():
    return euler_to_quaternion(0.0, 0.0, 0.0)


def test_px4_refuses_offboard_without_streamed_setpoints_then_accepts():
    ap, truth = autopilot(AutopilotKind.PX4), airborne()
    ap.armed = True
    with pytest.raises(Refused, match="OFFBOARD refused"):
        ap.set_mode(FlightMode.OFFBOARD, truth, 10.0)
    assert ap.set_attitude_target(IGNORE_ROLL_RATE | IGNORE_PITCH_RATE, level_q(), 0.0, 0.5, 10.0)
    ap.set_mode(FlightMode.OFFBOARD, truth, 10.1)
    assert ap.mode is FlightMode.OFFBOARD
    assert ap.command(truth, 10.2).thrust_norm == 0.5


def test_offboard_loss_holds_then_lands_then_disarms():
    ap, truth = autopilot(AutopilotKind.PX4, offboard_timeout_s=1.0, failsafe_land_after_s=5.0), airborne()
    ap.armed = True
    ap.set_attitude_target(0, level_q(), 0.0, 0.5, 0.0)
    ap.set_mode(FlightMode.OFFBOARD, truth, 0.0)
    ap.command(truth, 0.9)
    assert ap.mode is FlightMode.OFFBOARD          # still fresh
    ap.command(truth, 1.05)
    assert ap.mode is FlightMode.HOLD and ap.failsafe
    ap.command(truth, 5.9)
    assert ap.mode is FlightMode.HOLD
    ap.command(truth, 6.1)
    assert ap.mode is FlightMode.LAND
    ap.command(replace(truth, landed=True), 20.0)
    assert not ap.armed


def test_ardupilot_ignores_setpoints_outside_guided_and_maps_thrust_to_climb_rate():
    ap, truth = autopilot(AutopilotKind.ARDUPILOT), airborne()
    ap.armed = True
    assert not ap.set_attitude_target(0, level_q(), 0.0, 0.5, 0.0)  # STANDBY: ignored
    ap.set_mode(FlightMode.OFFBOARD, truth, 0.0)
    thrust = climb_rate_to_ardupilot_thrust(-1.0, ap.sim.climb_speed_up_m_s, ap.sim.climb_speed_down_m_s)
    assert ap.set_attitude_target(0, level_q(), 0.0, thrust, 0.1)
    command = ap.command(truth, 0.2)
    assert command.thrust_norm is None and command.velocity_down_m_s == pytest.approx(-1.0)


def test_invalid_setpoints_are_ignored_and_counted():
    ap = autopilot(AutopilotKind.ARDUPILOT)
    ap.set_mode(FlightMode.OFFBOARD, airborne(), 0.0)
    assert not ap.set_attitude_target(IGNORE_ROLL_RATE, level_q(), 0.0, 0.5, 0.1)   # mixed rate mask
    assert not ap.set_attitude_target(0, (0.5, 0.0, 0.0, 0.0), 0.0, 0.5, 0.1)        # not unit length
    assert not ap.set_attitude_target(0, level_q(), 0.0, float("nan"), 0.1)
    assert ap.rejected_setpoints == 3 and ap.setpoint is None


def test_arming_rules():
    ap = autopilot(AutopilotKind.PX4)
    with pytest.raises(Refused, match="not on the ground"):
        ap.arm(True, airborne())
    with pytest.raises(Refused, match="not armed"):
        ap.takeoff(2.0, airborne(z=0.0, landed=True))
    ap.arm(True, VehicleState(position_ned_m=np.zeros(3), velocity_ned_m_s=np.zeros(3), landed=True))
    with pytest.raises(Refused, match="out of"):
        ap.takeoff(500.0, airborne(z=0.0, landed=True))
    with pytest.raises(Refused, match="in the air"):
        ap.arm(False, airborne())


def test_payload_raises_the_true_hover_thrust():
    sim = load_profile("sitl-quad").sim
    heavy = VehicleParams.from_sim(sim, payload_kg=0.25 * sim.mass_kg)
    assert heavy.hover_thrust_norm == pytest.approx(1.25 * sim.hover_thrust_norm)
    s = fly(airborne(), VehicleCommand(0.0, 0.0, 0.0, thrust_norm=sim.hover_thrust_norm), 1.0, params=heavy)
    assert s.velocity_ned_m_s[2] > 1.0  # the nominal hover thrust no longer holds it: it sinks
