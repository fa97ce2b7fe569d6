"""The SITL's physics (sitl/dynamics.py) and its simulated autopilot (sitl/autopilot.py), pure logic."""

import math

import numpy as np
import pytest

from companion.units import GRAVITY_M_S2
from drivers.mavlink.conventions import (IGNORE_PITCH_RATE, IGNORE_ROLL_RATE, FlightMode, climb_rate_to_ardupilot_thrust,
                                         euler_to_quaternion, mavlink)
from profiles import load_profile
from profiles.schema import AutopilotKind
from sitl.autopilot import WARM_BOOT_S, Refused, SimAutopilot
from sitl.personalities import PositionSource, personality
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


# ---- simulated autopilot (personalities from tests/data/*/README.md) -----------------------------------

def autopilot(kind: AutopilotKind, position=PositionSource.GPS, boot_offset_s=WARM_BOOT_S, **params) -> SimAutopilot:
    return SimAutopilot(personality(kind), load_profile("sitl-quad").sim, position, boot_offset_s, params)


def on_ground():
    return VehicleState(position_ned_m=np.zeros(3), velocity_ned_m_s=np.zeros(3), landed=True)


def level_q():
    return euler_to_quaternion(0.0, 0.0, 0.0)


def test_px4_refuses_offboard_without_streamed_setpoints_then_accepts():
    ap, truth = autopilot(AutopilotKind.PX4), airborne()
    ap.armed = True
    with pytest.raises(Refused) as refused:
        ap.set_mode(FlightMode.OFFBOARD, truth, 10.0)
    assert refused.value.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert ap.set_attitude_target(IGNORE_ROLL_RATE | IGNORE_PITCH_RATE, level_q(), 0.0, 0.5, 10.0)  # in any mode
    ap.set_mode(FlightMode.OFFBOARD, truth, 10.1)
    assert ap.mode is FlightMode.OFFBOARD
    assert ap.command(truth, 10.2).thrust_norm == 0.5   # raw thrust


def test_px4_offboard_loss_runs_com_obl_rc_act_after_com_of_loss_t():
    for action, mode in ((0, FlightMode.POSITION), (4, FlightMode.LAND), (5, FlightMode.HOLD)):
        ap, truth = autopilot(AutopilotKind.PX4, COM_OBL_RC_ACT=action), airborne()
        ap.armed = True
        ap.set_attitude_target(0, level_q(), 0.0, 0.5, 0.0)
        ap.set_mode(FlightMode.OFFBOARD, truth, 0.0)
        ap.command(truth, 1.1)
        assert ap.mode is FlightMode.OFFBOARD              # 1.0 s + 0.118 s (recorded) not yet passed
        ap.command(truth, 1.13)
        assert ap.mode is mode and ap.failsafe
        assert [e[0] for e in ap.events] == ["commander_failsafe_enter_generic"]


def test_ardupilot_setpoint_timeout_levels_and_holds_the_climb_rate_in_the_same_mode():
    ap, truth = autopilot(AutopilotKind.ARDUPILOT), airborne()
    ap.armed, ap.mode = True, FlightMode.OFFBOARD
    thrust = climb_rate_to_ardupilot_thrust(-0.3, 2.5, 1.5)
    assert ap.set_attitude_target(0, euler_to_quaternion(0.1, -0.1, 0.0), 0.0, thrust, 0.0)
    assert ap.command(truth, 2.9).velocity_down_m_s == pytest.approx(-0.3)  # GUID_TIMEOUT 3 s
    command = ap.command(truth, 3.1)
    assert (command.roll_rad, command.pitch_rad, command.velocity_down_m_s) == (0.0, 0.0, 0.0)
    assert ap.mode is FlightMode.OFFBOARD and not ap.failsafe and not ap.texts   # silent, no mode change


def test_ardupilot_ignores_setpoints_outside_guided_and_maps_thrust_to_climb_rate():
    ap, truth = autopilot(AutopilotKind.ARDUPILOT), airborne()
    ap.armed = True
    assert not ap.set_attitude_target(0, level_q(), 0.0, 0.5, 0.0)  # STABILIZE: ignored
    ap.set_mode(FlightMode.OFFBOARD, truth, 0.0)
    thrust = climb_rate_to_ardupilot_thrust(-1.0, 2.5, 1.5)   # WPNAV_SPEED_UP/DN firmware defaults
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


def test_ardupilot_cold_boot_arming_refusals_follow_the_recording():
    ap = autopilot(AutopilotKind.ARDUPILOT, boot_offset_s=0.0)
    for boot_s, text in ((1.0, "Arm: System not initialised"), (3.0, "Arm: Accels inconsistent"),
                         (10.0, "Arm: Accels inconsistent"), (20.0, "Arm: Gyros inconsistent")):
        with pytest.raises(Refused, match=text) as refused:
            ap.arm(True, on_ground(), boot_s)
        assert refused.value.result == mavlink.MAV_RESULT_FAILED
    ap.texts.clear()
    ap.arm(True, on_ground(), 23.3)
    assert ap.armed and ap.texts == [(mavlink.MAV_SEVERITY_INFO, "Arming motors")]


def test_ardupilot_guided_needs_a_position_and_land_is_not_armable():
    ap = autopilot(AutopilotKind.ARDUPILOT, position=PositionSource.GPS, boot_offset_s=0.0)
    with pytest.raises(Refused, match="Mode change to GUIDED failed: requires position"):
        ap.set_mode(FlightMode.HOLD, on_ground(), 30.0)        # GPS in use from 41.5 s after boot
    ap.set_mode(FlightMode.HOLD, on_ground(), 42.0)
    ap.set_mode(FlightMode.LAND, on_ground(), 43.0)
    with pytest.raises(Refused, match="Arm: LAND mode not armable"):
        ap.arm(True, on_ground(), 44.0)


def test_ardupilot_barometer_is_amsl_once_it_has_an_origin():
    gps = autopilot(AutopilotKind.ARDUPILOT, position=PositionSource.GPS, boot_offset_s=0.0)
    assert gps.baro_offset_m(10.0) == 0.0 and gps.baro_offset_m(20.0) == pytest.approx(584.09)
    flow = autopilot(AutopilotKind.ARDUPILOT, position=PositionSource.FLOW, boot_offset_s=0.0)
    assert flow.baro_offset_m(100.0) == 0.0 and autopilot(AutopilotKind.PX4).baro_offset_m(0.0) == pytest.approx(32.42)


def test_arming_rules():
    ap = autopilot(AutopilotKind.PX4)
    with pytest.raises(Refused, match="not on the ground"):
        ap.arm(True, airborne(), 0.0)
    with pytest.raises(Refused, match="not armed"):
        ap.takeoff(2.0, on_ground(), 0.0)
    ap.arm(True, on_ground(), 0.0)
    with pytest.raises(Refused, match="out of"):
        ap.takeoff(500.0, on_ground(), 0.0)
    with pytest.raises(Refused, match="in the air"):
        ap.arm(False, airborne(), 0.0)


def test_armed_idle_on_the_ground_disarms_after_the_personalitys_delay():
    ap = autopilot(AutopilotKind.ARDUPILOT)
    ap.mode = FlightMode.HOLD
    ap.arm(True, on_ground(), 0.0)
    ap.command(on_ground(), 9.9)
    assert ap.armed
    ap.command(on_ground(), 10.1)   # DISARM_DELAY 10 s (recorded: armed 23.20 s, disarmed 33.15 s)
    assert not ap.armed


def test_payload_raises_the_true_hover_thrust():
    sim = load_profile("sitl-quad").sim
    heavy = VehicleParams.from_sim(sim, payload_kg=0.25 * sim.mass_kg)
    assert heavy.hover_thrust_norm == pytest.approx(1.25 * sim.hover_thrust_norm)
    s = fly(airborne(), VehicleCommand(0.0, 0.0, 0.0, thrust_norm=sim.hover_thrust_norm), 1.0, params=heavy)
    assert s.velocity_ned_m_s[2] > 1.0  # the nominal hover thrust no longer holds it: it sinks


def test_reported_attitude_error_is_slow_smooth_and_of_the_scenarios_size():
    from sitl.scenario import ImuSettings
    from sitl.server import AttitudeError

    imu = ImuSettings(attitude_error_rad=math.radians(0.85), attitude_error_tau_s=5.0,
                      attitude_noise_rad=math.radians(0.02))
    model = AttitudeError(imu, np.random.default_rng(3))
    dt, reported = 0.033, []   # one camera frame interval
    for _ in range(60_000):    # 2000 s: 400 correlation times
        model.step(dt)
        reported.append(model.reported(0.1, -0.2, 3.1))
    r = np.array(reported) - [0.1, -0.2, 3.1]
    r[:, 2] = np.remainder(r[:, 2] + np.pi, 2 * np.pi) - np.pi
    # the smoothed error decorrelates over about 2 tau: 200 independent samples give its std to about +-7 %
    # (1 / sqrt(200)); 15 % allowed
    assert np.allclose(r.std(axis=0), math.radians(0.85), rtol=0.15)
    # smooth: from one frame to the next the change is the white noise's (sqrt(2) x 0.02 deg) and the slow
    # error's own (a few mdeg), not a random walk's (0.85 deg x sqrt(2 x 0.033 s / 5 s) = 0.1 deg)
    assert np.diff(r[:, :2], axis=0).std() < math.radians(0.04)


def test_without_attitude_errors_the_truth_is_reported():
    from sitl.scenario import ImuSettings
    from sitl.server import AttitudeError

    model = AttitudeError(ImuSettings(), np.random.default_rng(0))
    model.step(0.01)
    assert model.reported(0.1, -0.2, 3.5) == (0.1, -0.2, math.remainder(3.5, 2 * math.pi))
