"""The array planner against the waypoint-by-waypoint one it replaced, and the speed profile against the in-flight
speed planner (property tests, hypothesis)."""

import dataclasses
import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from companion.geometry import as_vec3
from companion.planning import speed_profile as sp
from companion.planning.trajectory import (PlannedWaypoint, PlannerConfig, TurnKind, _merge_close_waypoints,
                                           plan_trajectory, plan_trajectory_steps, planned_speed_m_s,
                                           segment_speed_limit_m_s, turn_radius_m)
from profiles import load_profile

CONFIGS = [PlannerConfig.from_profile(load_profile(name)) for name in ("ardrone2", "ardrone1", "sitl-quad")]
coordinate = st.floats(-12.0, 12.0, allow_nan=False)
waypoint = st.tuples(coordinate, coordinate, st.floats(-6.0, -0.5, allow_nan=False))
SETTINGS = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _plan_one_by_one(waypoints, periodic, config):
    """The planner as it was before it worked on arrays (commit 2219026), kept as the reference."""
    points = [np.asarray(p, dtype=float) for p in waypoints]
    points, indices, removed = _merge_close_waypoints(points, list(range(len(points))), periodic, config.r_conf_m)
    n = len(points)
    half_conf = config.r_conf_m / 2.0
    planned: list[PlannedWaypoint] = []
    for i in range(n):
        has_in = periodic or i > 0
        has_out = periodic or i < n - 1
        p1 = points[i]
        if has_in:
            delta_in = p1 - points[i - 1]
            length_in = float(np.linalg.norm(delta_in))
            r_in = delta_in / length_in
        else:
            length_in, r_in = 0.0, np.zeros(3)
        if has_out:
            delta_out = points[(i + 1) % n] - p1
            r_out = delta_out / float(np.linalg.norm(delta_out))
        else:
            r_out = np.zeros(3)
        v_in = segment_speed_limit_m_s(r_in, config.v_at_max_m_s, config.v_at_z_max_m_s) if has_in else math.inf
        v_out = segment_speed_limit_m_s(r_out, config.v_at_max_m_s, config.v_at_z_max_m_s) if has_out else math.inf

        if has_in and has_out:
            cross = np.cross(r_in, r_out)
            cross_norm = float(np.linalg.norm(cross))
            alpha = math.atan2(cross_norm, -float(np.dot(r_in, r_out)))   # pi - acos(r_in . r_out), well conditioned
            normal = cross / cross_norm if cross_norm > 1e-12 else np.zeros(3)
            radius = turn_radius_m(alpha, config.r_conf_m)
            if radius < config.turn_radius_min_m:
                kind, turn_radius, speed = TurnKind.STALL, None, config.v_stall_turn_m_s
                straight_end, turn_start = length_in - config.r_conf_m, 0.0
            elif radius > config.turn_radius_max_m or cross_norm <= 1e-12:
                # through it at the speed the circle through it and its neighbours allows (since 63ae42c's successor)
                chord = float(np.linalg.norm(points[(i + 1) % n] - points[i - 1]))
                circle = chord / (2.0 * math.sin(alpha)) if math.sin(alpha) > 1e-9 else math.inf
                kind, turn_radius = TurnKind.STRAIGHT, None
                speed = min(v_in, v_out, math.sqrt(circle * config.a_turn_max_m_s2))
                straight_end, turn_start = length_in, 0.0   # onto the next segment at the waypoint itself
            else:
                kind, turn_radius = TurnKind.ARC, radius
                speed = min(math.sqrt(radius * config.a_turn_max_m_s2), v_in, v_out)
                turn_start = (radius + half_conf) * math.cos(alpha / 2.0)
                straight_end = length_in - turn_start
        else:
            alpha, normal = math.pi, np.zeros(3)
            kind, turn_radius, speed = TurnKind.END, None, config.v_stall_turn_m_s
            straight_end = max(length_in - config.r_conf_m, 0.0) if has_in else 0.0
            turn_start = 0.0
        planned.append(PlannedWaypoint(
            position_ned_m=as_vec3(p1), source_index=indices[i], segment_length_m=length_in,
            straight_end_m=straight_end, direction_in=as_vec3(r_in), direction_out=as_vec3(r_out),
            inner_angle_rad=alpha, kind=kind, turn_radius_m=turn_radius, turn_speed_m_s=speed,
            turn_normal=as_vec3(normal), turn_start_m=turn_start, entry_speed_m_s=speed, exit_speed_m_s=speed,
            segment_speed_m_s=v_in))
    return planned


@SETTINGS
@given(st.lists(waypoint, min_size=2, max_size=20), st.booleans(), st.sampled_from(CONFIGS))
def test_the_array_planner_plans_every_waypoint_as_the_one_by_one_planner_did(points, periodic, config):
    plan = plan_trajectory(points, periodic, config)
    if len(plan) < 2:
        return
    reference = _plan_one_by_one(points, periodic, config)
    assert len(plan) == len(reference)
    for got, want in zip(plan.waypoints, reference):
        assert (got.kind, got.source_index) == (want.kind, want.source_index)
        assert (got.turn_radius_m is None) == (want.turn_radius_m is None)
        for name in ("position_ned_m", "direction_in", "direction_out", "turn_normal"):
            assert np.allclose(getattr(got, name), getattr(want, name), rtol=0.0, atol=1e-12), name
        for name in ("segment_length_m", "straight_end_m", "inner_angle_rad", "turn_speed_m_s", "turn_start_m"):
            # a few ulps: numpy's vectorised acos/sin/cos against libm's
            assert math.isclose(getattr(got, name), getattr(want, name), rel_tol=1e-9, abs_tol=1e-12), name
        if want.turn_radius_m is not None:
            assert math.isclose(got.turn_radius_m, want.turn_radius_m, rel_tol=1e-9)


@SETTINGS
@given(st.lists(waypoint, min_size=0, max_size=40), st.booleans(), st.integers(1, 8))
def test_planning_in_slices_gives_the_same_plan(points, periodic, slice_waypoints):
    steps = plan_trajectory_steps(points, periodic, CONFIGS[0], slice_waypoints=slice_waypoints)
    slices = 0
    while True:
        try:
            next(steps)
            slices += 1
        except StopIteration as done:
            sliced = done.value
            break
    assert sliced == plan_trajectory(points, periodic, CONFIGS[0])
    if len(points) > 8 * slice_waypoints:
        assert slices >= 2


@SETTINGS
@given(st.lists(waypoint, min_size=2, max_size=10), st.booleans(), st.sampled_from(CONFIGS),
       st.integers(1, 30), st.floats(0.0, 1.0))
def test_the_profile_speed_is_what_the_flight_planner_gives_a_vehicle_flying_at_it(points, periodic, config, k,
                                                                                   fraction):
    """The profile is the ideal flight: at its own speed, the in-flight planner (planned_speed_m_s) plans the
    same speed again (a fixed point; the t_rv_max margin depends on the speed), less the acceleration lead, which
    is there so that a vehicle lagging the plan by it flies the profile; with the lead it plans no less."""
    plan = plan_trajectory(points, periodic, config)
    unled = plan_trajectory(points, periodic, dataclasses.replace(config, accel_lead_s=0.0))
    n = len(plan)
    if n < 2:
        return
    k = k % n if not periodic else k
    k = max(k, 1)
    wp = plan.at(k)
    s = fraction * wp.segment_length_m
    v = float(sp._straight_speeds(plan, np.array([k]), np.array([s]), sp._plan_arrays(plan))[0])
    point = np.asarray(plan.at(k - 1).position_ned_m) + s * np.asarray(wp.direction_in)
    assert math.isclose(planned_speed_m_s(unled, k, point, v), v, rel_tol=1e-9, abs_tol=1e-9)
    assert planned_speed_m_s(plan, k, point, v) >= v * (1 - 1e-12)


def test_the_profile_samples_the_path_every_step_and_ends_at_rest():
    plan = plan_trajectory([(0, 0, -2), (6, 0, -2), (6, 6, -2), (0, 6, -3)], False, CONFIGS[0])
    prof = sp.speed_profile(plan, 0.05)
    steps = np.diff(prof.distance_m)
    assert np.all(steps > 0) and np.all(steps <= 0.05 + 1e-9)
    assert prof.speed_m_s[-1] == 0.0 and np.allclose(prof.position_ned_m[-1], (0, 6, -3))
    assert "turn" in prof.phase and prof.duration_s > prof.distance_m[-1] / CONFIGS[0].v_at_max_m_s


@SETTINGS
@given(st.lists(waypoint, min_size=2, max_size=12), st.booleans(), st.sampled_from(CONFIGS))
def test_the_time_optimal_bound_is_never_longer_than_the_plan_and_the_plan_keeps_its_limits(points, periodic, config):
    """Issue 13: the bound is the fastest flight under the plan's own limits (so no speed plan on the same limits is
    faster, the plan's own included), and the plan never asks for more than those limits."""
    plan = plan_trajectory(points, periodic, config)
    prof = sp.speed_profile(plan, 0.05)
    if len(prof.distance_m) < 2:
        return
    assert np.all(prof.speed_m_s <= prof.limit_m_s + 1e-9)
    bound = sp.time_optimal_duration_s(prof, config.a_xy_max_m_s2, prof.speed_m_s[0], prof.speed_m_s[-1])
    assert bound <= prof.duration_s * (1 + 1e-9)


@SETTINGS
@given(st.lists(waypoint, min_size=2, max_size=12), st.booleans(), st.sampled_from(CONFIGS),
       st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_the_bound_of_a_part_of_the_path_is_below_the_plans_time_over_that_part(points, periodic, config, a, b):
    """The report bounds the part of the path a flight flew in trajectory mode, from the speeds it had at its ends
    (issue 13: from rest to rest over the whole path it was longer than a flight that ends before it stops). The
    plan's own flight over that part, from and to its own speeds there, is never faster."""
    prof = sp.speed_profile(plan_trajectory(points, periodic, config), 0.05)
    if len(prof.distance_m) < 2:
        return
    i, j = sorted((int(a * (len(prof.distance_m) - 1)), int(b * (len(prof.distance_m) - 1))))
    if j - i < 1:
        return
    v, d = prof.speed_m_s, prof.distance_m
    plan_time = float(np.sum(np.diff(d[i:j + 1]) / np.maximum(0.5 * (v[i:j] + v[i + 1:j + 1]), 1e-3)))
    bound = sp.time_optimal_duration_s(prof, config.a_xy_max_m_s2, v[i], v[j], d[i], d[j])
    assert bound <= plan_time * (1 + 1e-9)
    assert bound <= sp.time_optimal_duration_s(prof, config.a_xy_max_m_s2, v[0], v[-1]) * (1 + 1e-9)


def test_a_dense_route_is_bounded_below_its_plan_not_above_it():
    # 1000 waypoints 0.3 m apart on a spiral (issue 13's dense route): corners too slight for an arc, flown at speed
    # by the plan. The bound took the path samples' curvature at those corners and came out 2.6 times the plan
    # (403.9 s against 153.8 s); it now keeps the plan's limits, and the path is the polyline's length.
    theta, points = 0.0, []
    while len(points) < 1000:
        radius = 2.0 + 0.25 * theta
        points.append((radius * math.cos(theta), radius * math.sin(theta), -3.0))
        theta += 0.3 / math.hypot(radius, 0.25)
    polyline = float(np.sum(np.linalg.norm(np.diff(np.array(points), axis=0), axis=1)))
    plan = plan_trajectory(points, False, CONFIGS[0])
    prof = sp.speed_profile(plan, 0.05)
    assert prof.distance_m[-1] <= 1.05 * polyline          # issue 13: never longer than 1.05x the polyline
    bound = sp.time_optimal_duration_s(prof, CONFIGS[0].a_xy_max_m_s2)
    assert polyline / CONFIGS[0].v_at_max_m_s < bound <= prof.duration_s


@SETTINGS
@given(st.lists(waypoint, min_size=2, max_size=16), st.booleans(), st.sampled_from(CONFIGS))
def test_the_whole_route_limits_are_the_chains_of_every_turn_ahead_and_behind(points, periodic, config):
    """entry / exit speeds (the vectorised running minimum) against the definition, one chain at a time: the
    entry speed of k is the lowest of sqrt(V_j^2 + 2 a d) over every later turn j (d: the straights between
    the turns from k to j, each from one turn's end to where the next one's speed is to be reached, its
    ``braked_for_m``, and at least 0: an arc is flown at one speed), the exit speed of k the lowest over every
    earlier turn; a periodic route's chains go round (two laps bound them)."""
    plan = plan_trajectory(points, periodic, config)
    n = len(plan)
    if n < 2:
        return
    w, a = plan.waypoints, config.a_xy_max_m_s2
    v = [w[i].turn_speed_m_s for i in range(n)]
    length = [w[i].segment_length_m for i in range(n)]
    start = [w[i].turn_start_m for i in range(n)]
    braked = [w[i].braked_for_m for i in range(n)]
    for k in range(n):
        entry, gap = v[k], 0.0
        for j in range(k + 1, k + (2 * n if periodic else n - k)):
            jj, prev = j % n, (j - 1) % n
            gap += max(length[jj] - braked[jj] - start[prev], 0.0)
            entry = min(entry, math.sqrt(v[jj] ** 2 + 2 * a * gap))
        exit_, gap = v[k], 0.0
        for j in range(k - 1, k - (2 * n if periodic else k + 1), -1):
            jj, nxt = j % n, (j + 1) % n
            gap += max(length[nxt] - braked[nxt] - start[jj], 0.0)
            exit_ = min(exit_, math.sqrt(v[jj] ** 2 + 2 * a * gap))
        assert math.isclose(w[k].entry_speed_m_s, entry, rel_tol=1e-9, abs_tol=1e-9), k
        assert math.isclose(w[k].exit_speed_m_s, exit_, rel_tol=1e-9, abs_tol=1e-9), k
        assert w[k].arc_speed_m_s <= w[k].turn_speed_m_s
