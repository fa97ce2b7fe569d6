import math

import numpy as np
import pytest

from companion.control.cascade import ControllerConfig, ControllerState, control, decouple_yaw, linearise_friction
from companion.messages import ControlMode, FsmState, Setpoint, StateEstimate
from companion.units import GRAVITY_M_S2
from profiles import load_profile


def world_accel_from_attitude(pitch: float, roll: float, yaw: float) -> tuple[float, float]:
    """Paper Eq. 2 (small angles): x'' = (-theta cos psi - phi sin psi) g, y'' = (-theta sin psi + phi cos psi) g."""
    return ((-pitch * math.cos(yaw) - roll * math.sin(yaw)) * GRAVITY_M_S2,
            (-pitch * math.sin(yaw) + roll * math.cos(yaw)) * GRAVITY_M_S2)


@pytest.mark.parametrize("yaw_deg", [0, 45, 90, 180, -90, -135, 30])
@pytest.mark.parametrize("demand", [(0.1, 0.0), (0.0, 0.1), (-0.05, 0.08)])
def test_eq3_yaw_decoupling_produces_the_demanded_world_acceleration(yaw_deg, demand):
    # Given a world tilt demand (accelerate north/east), at any heading the body attitude from Eq. 3
    # must accelerate the vehicle in that world direction (Eq. 2).
    yaw = math.radians(yaw_deg)
    pitch, roll = decouple_yaw(demand[0], demand[1], yaw)
    ax, ay = world_accel_from_attitude(pitch, roll, yaw)
    assert (ax, ay) == pytest.approx((demand[0] * GRAVITY_M_S2, demand[1] * GRAVITY_M_S2), abs=1e-12)


def test_eq3_facing_east_north_demand_is_a_left_roll():
    pitch, roll = decouple_yaw(0.1, 0.0, math.pi / 2)
    assert pitch == pytest.approx(0.0, abs=1e-12)
    assert roll == pytest.approx(-0.1)


def test_friction_linearisation_inverts_the_identified_curve():
    curve = (2.625, 15.487)
    for demand in (0.0, 0.01, 0.03, -0.05):
        tilt = linearise_friction(demand, curve)
        # steady-state speed of the identified curve at that tilt == linear model at the origin slope
        assert curve[0] * math.sin(curve[1] * tilt) == pytest.approx(curve[0] * curve[1] * demand)
    assert linearise_friction(0.3, None) == 0.3
    assert abs(linearise_friction(10.0, curve)) == pytest.approx(math.pi / 2 / curve[1])


def _estimate(**kw):
    base = dict(stamp_s=0.0, position_ned_m=(0.0, 0.0, -2.0), velocity_ned_m_s=(0.0, 0.0, 0.0),
                roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0)
    base.update(kw)
    return StateEstimate(**base)


def _setpoint(mode=ControlMode.TRAJECTORY, **kw):
    base = dict(stamp_s=0.0, mode=mode, fsm_state=FsmState.STRAIGHT, position_ned_m=(0.0, 0.0, -2.0),
                velocity_ff_ned_m_s=(0.0, 0.0, 0.0), yaw_rad=0.0)
    base.update(kw)
    return Setpoint(**base)


def test_trajectory_mode_splits_cross_and_along_track_saturations():
    profile = load_profile("ardrone2")
    cfg = ControllerConfig.from_profile(profile)
    # Given a 10 m cross-track error and a 5 m/s along-track feed-forward,
    sp = _setpoint(position_ned_m=(0.0, 10.0, -2.0), velocity_ff_ned_m_s=(5.0, 0.0, 0.0))
    # (the vehicle already at v_at_max along the path: the speed reference model starts from its speed)
    _, _, debug = control(cfg, ControllerState(), sp, _estimate(velocity_ned_m_s=(2.0, 0.0, 0.0)), 1 / 30)
    vx, vy, _ = debug.velocity_reference_ned_m_s
    # then the feed-forward is cut to v_at_max and the position loop to v_ct_max.
    assert vx == pytest.approx(cfg.v_at_max_m_s)
    assert vy == pytest.approx(cfg.v_ct_max_m_s)
    # In POSITION mode the position loop may use the whole v_xy_max.
    _, _, debug = control(cfg, ControllerState(), _setpoint(ControlMode.POSITION, position_ned_m=(0.0, 100.0, -2.0)),
                          _estimate(), 1 / 30)
    assert math.hypot(*debug.velocity_reference_ned_m_s[:2]) == pytest.approx(cfg.v_xy_max_m_s)


def test_the_speed_reference_model_follows_the_planned_speed_as_the_vehicle_can_in_the_paths_direction():
    # control.speed_reference_tr_s (ardrone2 0.9 s): the planned along-track speed steps 0.5 -> 0.7 m/s north (a
    # step the filter follows at under a_xy_max: 0.2 x 3 / 0.9 = 0.67 m/s^2 at most)
    cfg = ControllerConfig.from_profile(load_profile("ardrone2"))
    dt, state, refs = 1 / 30, ControllerState(), []
    for k in range(60):   # 2 s at 30 Hz, the vehicle flying at 0.5 m/s
        sp = _setpoint(velocity_ff_ned_m_s=(0.5 if k == 0 else 0.7, 0.0, 0.0))
        state, _, debug = control(cfg, state, sp, _estimate(velocity_ned_m_s=(0.5, 0.0, 0.0)), dt)
        refs.append(debug.velocity_reference_ned_m_s[0])
    assert refs[0] == pytest.approx(0.5)                    # the first cycle starts the model at the vehicle's speed
    assert all(b >= a for a, b in zip(refs, refs[1:])) and max(refs) <= 0.7
    k95 = round(cfg.speed_reference_tr_s / dt)              # 95 % of the step after its response time
    assert refs[k95] == pytest.approx(0.5 + 0.95 * 0.2, abs=0.01)
    # a larger step (0.7 -> 2.0 m/s: the plan's cap lifted) is followed at a_xy_max, not at the filter's initial
    # 4.3 m/s^2: the reference never asks for more acceleration than the envelope's
    for k in range(90):
        state, _, debug = control(cfg, state, _setpoint(velocity_ff_ned_m_s=(2.0, 0.0, 0.0)), _estimate(), dt)
        refs.append(debug.velocity_reference_ned_m_s[0])
    steps = np.diff(refs[59:])
    assert np.all(steps <= cfg.a_xy_max_m_s2 * dt + 1e-12) and steps[:30].min() == pytest.approx(cfg.a_xy_max_m_s2 * dt)
    assert refs[-1] == pytest.approx(2.0, abs=0.05)
    # the path turns east: the reference turns with it at once, only its magnitude is filtered
    state, _, debug = control(cfg, state, _setpoint(velocity_ff_ned_m_s=(0.0, 2.0, 0.0)), _estimate(), dt)
    vx, vy, _ = debug.velocity_reference_ned_m_s
    assert vx == pytest.approx(0.0, abs=1e-12) and vy == pytest.approx(refs[-1], abs=0.01)
    # without the model (sitl-quad), the planned speed itself
    plain = ControllerConfig.from_profile(load_profile("sitl-quad"))
    assert plain.speed_reference_tr_s is None
    state, _, _ = control(plain, ControllerState(), _setpoint(velocity_ff_ned_m_s=(0.5, 0.0, 0.0)), _estimate(), dt)
    _, _, debug = control(plain, state, _setpoint(velocity_ff_ned_m_s=(2.0, 0.0, 0.0)), _estimate(), dt)
    assert debug.velocity_reference_ned_m_s[0] == pytest.approx(2.0)


def test_the_speed_reference_model_starts_a_route_from_the_vehicles_speed_along_the_path_not_from_the_plan():
    # Trajectory mode starts 0.2-0.4 m into the first leg, where the plan already asks 0.5-0.7 m/s: started at the
    # plan, the model stepped the reference from rest, and in 6 m/s of wind the vehicle left waypoint 0 at
    # 1.2-1.3 m/s^2 against a_xy_max 0.7 (issue 13's zigzag flew faster than its time-optimal bound).
    cfg = ControllerConfig.from_profile(load_profile("ardrone2"))
    dt, planned = 1 / 30, (0.7, 0.0, 0.0)
    for velocity, first in (((0.0, 0.0, 0.0), 0.0), ((-0.2, 0.3, 0.0), 0.0), ((0.4, 0.1, 0.0), 0.4),
                            ((1.5, 0.0, 0.0), 0.7)):
        state, _, _ = control(cfg, ControllerState(), _setpoint(velocity_ff_ned_m_s=planned),
                              _estimate(velocity_ned_m_s=velocity), dt)
        # the model's first output: the along-track speed, within [0, the plan]; then one step towards the plan, at
        # most a_xy_max's
        keep = math.exp(-3.0 * dt / cfg.speed_reference_tr_s)
        step = min((1.0 - keep) * (0.7 - first), cfg.a_xy_max_m_s2 * dt)
        assert state.speed_reference.output == pytest.approx(first + step)


def test_envelope_speed_limit_caps_the_speed_reference():
    cfg = ControllerConfig.from_profile(load_profile("ardrone2"))
    sp = _setpoint(ControlMode.SPEED, velocity_ff_ned_m_s=(2.0, 1.0, 0.0), speed_limit_m_s=0.8)
    _, _, debug = control(cfg, ControllerState(), sp, _estimate(), 1 / 30)
    assert math.hypot(*debug.velocity_reference_ned_m_s[:2]) == pytest.approx(0.8)


def test_yaw_error_is_wrapped_and_altitude_sign_is_ned():
    cfg = ControllerConfig.from_profile(load_profile("ardrone2"))
    # Reference 179 deg, heading -179 deg: the short way is -2 deg (turn left, negative rate).
    sp = _setpoint(ControlMode.POSITION, yaw_rad=math.radians(179.0), position_ned_m=(0.0, 0.0, -3.0))
    _, target, _ = control(cfg, ControllerState(), sp, _estimate(yaw_rad=math.radians(-179.0)), 1 / 30)
    assert target.yaw_rate_rad_s < 0.0
    # The reference is 1 m higher (more negative down): command a climb, i.e. negative down speed.
    assert target.velocity_down_m_s < 0.0


def test_thrust_stage_hover_and_tilt_compensation():
    cfg = ControllerConfig.from_profile(load_profile("sitl-quad"))
    _, level, _ = control(cfg, ControllerState(), _setpoint(ControlMode.POSITION), _estimate(), 0.02)
    assert level.thrust_norm == pytest.approx(cfg.thrust.hover_thrust_norm, abs=1e-9)
    # A large position error tilts the vehicle; thrust grows by 1 / (cos roll cos pitch).
    _, tilted, _ = control(cfg, ControllerState(), _setpoint(ControlMode.SPEED, velocity_ff_ned_m_s=(3.0, 0.0, 0.0)),
                           _estimate(velocity_ned_m_s=(-3.0, 0.0, 0.0)), 0.02)
    expected = cfg.thrust.hover_thrust_norm / (math.cos(tilted.roll_rad) * math.cos(tilted.pitch_rad))
    assert tilted.thrust_norm == pytest.approx(expected, rel=1e-6)
    assert tilted.pitch_rad < 0.0  # nose down to accelerate north
    assert load_profile("ardrone2").control.thrust is None


def test_a_reduced_envelope_caps_the_vertical_speed_both_ways():
    cfg = ControllerConfig.from_profile(load_profile("sitl-quad"))
    for target_down_m, sign in ((-12.0, -1.0), (8.0, 1.0)):   # 10 m above, 10 m below the vehicle at 2 m
        free = control(cfg, ControllerState(), _setpoint(ControlMode.POSITION, position_ned_m=(0.0, 0.0, target_down_m)),
                       _estimate(), 1 / 50)[1]
        capped = control(cfg, ControllerState(), _setpoint(ControlMode.POSITION, position_ned_m=(0.0, 0.0, target_down_m),
                                                           climb_limit_m_s=0.3), _estimate(), 1 / 50)[1]
        assert abs(free.velocity_down_m_s) > 0.3
        assert capped.velocity_down_m_s == pytest.approx(sign * 0.3)


def test_the_speed_loop_keeps_its_integrals_while_its_tilt_demand_is_saturated_in_the_errors_direction():
    # A vehicle that cannot make its speed (into 6 m/s of wind the tilt is at max_tilt for seconds): the per-axis
    # anti-windup alone let each integral grow to max_tilt, sqrt(2) x max_tilt together, and when the route
    # turned downwind they carried the vehicle to 2.2-2.4 m/s against v_at_max 2.0 (issue 13).
    cfg = ControllerConfig.from_profile(load_profile("ardrone2"))
    dt, state = 1 / 30, ControllerState()
    speed = _setpoint(ControlMode.SPEED, velocity_ff_ned_m_s=(1.5, 1.5, 0.0))
    blown = _estimate(velocity_ned_m_s=(-2.5, -2.5, 0.0))   # blown back at 2.5 m/s per axis
    for _ in range(90):   # 3 s against a 1.5 m/s per axis reference: kp e alone is past max_tilt on each axis
        state, target, debug = control(cfg, state, speed, blown, dt)
        assert math.hypot(*debug.tilt_demand_world_rad) == pytest.approx(cfg.max_tilt_rad)
    assert state.vx.integral == 0.0 and state.vy.integral == 0.0
    # once the demand is back inside (the derivative's kick of the reversal gone: five cycles), errors are integrated
    back = _setpoint(ControlMode.SPEED, velocity_ff_ned_m_s=(0.0, 0.0, 0.0))
    for _ in range(10):
        state, _, debug = control(cfg, state, back, _estimate(velocity_ned_m_s=(0.5, 0.5, 0.0)), dt)
    assert math.hypot(*debug.tilt_demand_world_rad) < cfg.max_tilt_rad
    assert -10 * 0.5 * dt <= state.vx.integral <= -4 * 0.5 * dt and state.vy.integral == state.vx.integral
    # unsaturated, the PID integrates as before
    small = _setpoint(ControlMode.SPEED, velocity_ff_ned_m_s=(0.1, 0.0, 0.0))
    state, _, debug = control(cfg, ControllerState(), small, _estimate(), dt)
    assert math.hypot(*debug.tilt_demand_world_rad) < cfg.max_tilt_rad and state.vx.integral == pytest.approx(0.1 * dt)


def test_an_overspeed_is_taken_off_the_along_track_reference_and_an_underspeed_is_not():
    from companion.control.cascade import overspeed_guarded
    ff = np.array([1.2, 1.6])                       # 2.0 m/s along a direction (0.6, 0.8)
    # below v_at_max, and across the path, nothing changes
    assert np.array_equal(overspeed_guarded(ff, (1.14, 1.52, 0.0), 2.0, 1.0), ff)    # 1.9 m/s along
    assert np.array_equal(overspeed_guarded(ff, (1.6, -1.2, 0.0), 2.0, 1.0), ff)     # 2.0 m/s across it
    # 0.1 m/s over v_at_max along the path: the reference drops by gain x 0.1, in the path's direction
    guarded = overspeed_guarded(ff, (1.26, 1.68, 0.0), 2.0, 1.0)                      # 2.1 m/s along
    assert np.hypot(*guarded) == pytest.approx(1.9) and guarded / np.hypot(*guarded) == pytest.approx([0.6, 0.8])
    assert np.hypot(*overspeed_guarded(ff, (1.26, 1.68, 0.0), 2.0, 2.5)) == pytest.approx(1.75)
    # never reversed, and off at gain 0
    assert np.hypot(*overspeed_guarded(ff, (3.0, 4.0, 0.0), 2.0, 1.0)) == 0.0
    assert np.array_equal(overspeed_guarded(ff, (3.0, 4.0, 0.0), 2.0, 0.0), ff)
    # in the cascade: the vehicle 0.2 m/s over v_at_max on the path sees its reference at 1.8 m/s (ardrone2: gain 1)
    cfg = ControllerConfig.from_profile(load_profile("ardrone2"))
    assert cfg.overspeed_gain == 1.0
    state = ControllerState()
    for _ in range(60):   # the speed reference model settled on the plan
        state, _, debug = control(cfg, state, _setpoint(velocity_ff_ned_m_s=(2.0, 0.0, 0.0)),
                                  _estimate(velocity_ned_m_s=(2.2, 0.0, 0.0)), 1 / 30)
    assert debug.velocity_reference_ned_m_s[0] == pytest.approx(1.8)
