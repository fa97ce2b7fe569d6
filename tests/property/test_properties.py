"""Property tests (hypothesis) over random routes, vehicle states and setpoints."""

import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from companion.control.cascade import ControllerConfig, ControllerState, control
from companion.messages import ControlMode, FsmState, Setpoint, StateEstimate
from companion.planning.fsm import start_trajectory, step
from companion.planning.trajectory import (PlannerConfig, TurnKind, plan_trajectory, planned_speed_m_s,
                                           segment_speed_limit_m_s, turn_radius_m)
from profiles import load_profile

PROFILE = load_profile("ardrone2")
CONFIG = PlannerConfig.from_profile(PROFILE)
coordinate = st.floats(-30.0, 30.0, allow_nan=False)
altitude = st.floats(-8.0, -0.5, allow_nan=False)
waypoint = st.tuples(coordinate, coordinate, altitude)
routes = st.lists(waypoint, min_size=2, max_size=8)
SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@SETTINGS
@given(routes, st.booleans(), st.floats(0.0, 1.0), st.floats(0.0, 4.0), st.integers(0, 20))
def test_planned_speed_is_finite_non_negative_and_within_the_segment_limit(points, periodic, fraction, speed, k):
    plan = plan_trajectory(points, periodic, CONFIG)
    if len(plan) < 2:
        return
    n = len(plan)
    target_k = k % n if not periodic else k
    if not periodic:
        target_k = max(1, min(target_k, n - 1))
    wp, prev = plan.at(target_k), plan.at(target_k - 1)
    point = np.asarray(prev.position_ned_m) + fraction * wp.segment_length_m * np.asarray(wp.direction_in)
    v = planned_speed_m_s(plan, target_k, point, speed)
    assert math.isfinite(v) and v >= 0.0
    assert v <= segment_speed_limit_m_s(wp.direction_in, CONFIG.v_at_max_m_s, CONFIG.v_at_z_max_m_s) + 1e-9


@SETTINGS
@given(routes, st.booleans(), st.floats(0.0, 4.0), st.integers(1, 20))
def test_planned_speed_at_a_turn_entry_is_at_most_the_turn_speed(points, periodic, speed, k):
    plan = plan_trajectory(points, periodic, CONFIG)
    n = len(plan)
    if n < 2:
        return
    target_k = k if periodic else max(1, min(k, n - 1))
    wp, prev = plan.at(target_k), plan.at(target_k - 1)
    # ARC: the turn starts at straight_end; STALL/END: the vehicle must be at v_turn at the waypoint.
    entry = wp.straight_end_m if wp.kind is TurnKind.ARC else wp.segment_length_m
    point = np.asarray(prev.position_ned_m) + entry * np.asarray(wp.direction_in)
    assert planned_speed_m_s(plan, target_k, point, speed) <= wp.turn_speed_m_s + 1e-9


@SETTINGS
@given(routes, st.booleans())
def test_turn_speeds_respect_the_centripetal_limit(points, periodic):
    plan = plan_trajectory(points, periodic, CONFIG)
    for wp in plan.waypoints:
        if wp.kind is TurnKind.SINGLE:  # a one-waypoint route is a hover, it has no speed
            continue
        assert math.isfinite(wp.turn_speed_m_s) and wp.turn_speed_m_s > 0.0
        if wp.kind is TurnKind.ARC:
            assert wp.turn_speed_m_s ** 2 / wp.turn_radius_m <= CONFIG.a_turn_max_m_s2 + 1e-9
            assert CONFIG.turn_radius_min_m <= wp.turn_radius_m <= CONFIG.turn_radius_max_m
    # consecutive planned waypoints are never closer than R_conf
    for i in range(1, len(plan)):
        assert plan.waypoints[i].segment_length_m >= CONFIG.r_conf_m


@SETTINGS
@given(st.floats(1.0, 40.0), st.floats(0.05, 2.0), st.floats(0.0, 2 * math.pi))
def test_a_90_degree_turn_has_the_formula_radius(side, r_conf, heading):
    c, s = math.cos(heading), math.sin(heading)
    points = [(0.0, 0.0, -1.0), (side * c, side * s, -1.0), (side * c - side * s, side * s + side * c, -1.0)]
    cfg = PlannerConfig.from_profile(PROFILE)
    cfg = PlannerConfig(**{**{f: getattr(cfg, f) for f in cfg.__dataclass_fields__}, "r_conf_m": r_conf,
                           "turn_radius_min_m": turn_radius_m(math.radians(75), r_conf),
                           "turn_radius_max_m": turn_radius_m(math.radians(171), r_conf)})
    if side < 1.001 * r_conf:  # shorter segments are merged away (rounding at side == r_conf)
        return
    wp = plan_trajectory(points, False, cfg).waypoints[1]
    half = math.sin(math.pi / 4)
    assert wp.kind is TurnKind.ARC
    assert math.isclose(wp.turn_radius_m, (r_conf / 2) * half / (1 - half), rel_tol=1e-9)


state_vec = st.tuples(st.floats(-50, 50), st.floats(-50, 50), st.floats(-20, 0))
vel_vec = st.tuples(st.floats(-10, 10), st.floats(-10, 10), st.floats(-5, 5))


@SETTINGS
@given(st.sampled_from(["ardrone1", "ardrone2", "pelican", "sitl-quad"]), st.sampled_from(list(ControlMode)),
       state_vec, vel_vec, state_vec, vel_vec, st.floats(-10, 10), st.floats(-10, 10),
       st.lists(st.floats(0.001, 0.2), min_size=1, max_size=6))
def test_controller_outputs_never_exceed_the_profile_saturations(name, mode, pos, vel, ref, ff, yaw, yaw_ref, dts):
    profile = load_profile(name)
    cfg = ControllerConfig.from_profile(profile)
    state = ControllerState()
    for i, dt in enumerate(dts):
        est = StateEstimate(stamp_s=i * dt, position_ned_m=pos, velocity_ned_m_s=vel, roll_rad=0.1, pitch_rad=-0.1,
                            yaw_rad=yaw)
        sp = Setpoint(stamp_s=i * dt, mode=mode, fsm_state=FsmState.STRAIGHT, position_ned_m=ref,
                      velocity_ff_ned_m_s=ff, yaw_rad=yaw_ref, tilt_ff_pitch_rad=0.2, tilt_ff_roll_rad=-0.2)
        state, target, debug = control(cfg, state, sp, est, dt)
        eps = 1e-9
        assert abs(target.roll_rad) <= cfg.max_tilt_rad + eps
        assert abs(target.pitch_rad) <= cfg.max_tilt_rad + eps
        assert abs(target.yaw_rate_rad_s) <= cfg.yaw_rate_max_rad_s + eps
        assert abs(target.velocity_down_m_s) <= cfg.v_z_max_m_s + eps
        assert math.hypot(*debug.velocity_reference_ned_m_s[:2]) <= cfg.v_xy_max_m_s + eps
        if cfg.thrust is not None:
            assert cfg.thrust.thrust_min_norm - eps <= target.thrust_norm <= cfg.thrust.thrust_max_norm + eps
        else:
            assert target.thrust_norm is None


@SETTINGS
@given(routes, st.booleans(), st.lists(state_vec, min_size=1, max_size=15))
def test_state_machine_always_outputs_finite_references(points, periodic, positions):
    plan = plan_trajectory(points, periodic, CONFIG)
    memory = start_trajectory(plan, positions[0])
    for p in positions:
        memory, out = step(plan, memory, p, (0.5, 0.0, 0.0))
        assert all(math.isfinite(c) for c in out.position_ned_m + out.velocity_ff_ned_m_s)
        assert math.isfinite(out.planned_speed_m_s) and out.planned_speed_m_s >= 0.0


def _merge_by_repeated_scans(points, periodic, r_conf):
    """The merge rule as first written (quadratic): delete the first waypoint closer than R_conf to its
    predecessor and scan again; an open route keeps its destination, a periodic one waypoint 0."""
    points, indices, removed = [np.asarray(p, dtype=float) for p in points], list(range(len(points))), []
    while len(points) >= 2:
        n = len(points)
        short = next((s % n for s in range(1, n + 1 if periodic else n)
                      if float(np.linalg.norm(points[s % n] - points[s - 1])) < r_conf), None)
        if short is None:
            break
        if short == 0:
            short = n - 1
        elif not periodic and short == n - 1 and n > 2:
            short = n - 2
        removed.append(indices[short])
        del points[short], indices[short]
    return indices, removed


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-2, -1)), min_size=1, max_size=25),
       st.booleans())
def test_the_linear_merge_keeps_and_drops_exactly_what_repeated_scans_do(points, periodic):
    from companion.planning.trajectory import _merge_close_waypoints
    arrays = [np.asarray(p, dtype=float) for p in points]
    _, kept, removed = _merge_close_waypoints(arrays, list(range(len(points))), periodic, CONFIG.r_conf_m)
    assert (kept, removed) == _merge_by_repeated_scans(points, periodic, CONFIG.r_conf_m)
