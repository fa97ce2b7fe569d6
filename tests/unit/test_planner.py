import math

import numpy as np
import pytest

from companion.planning.trajectory import (PlannerConfig, TurnKind, plan_trajectory, planned_speed_m_s,
                                           segment_speed_limit_m_s, turn_radius_m)


def config(**kw):
    base = dict(r_conf_m=0.25, checkpoint_clearance_m=0.35, turn_radius_min_m=turn_radius_m(math.radians(75), 0.25),
                turn_radius_max_m=turn_radius_m(math.radians(171), 0.25), v_at_max_m_s=2.0, v_at_z_max_m_s=0.75,
                v_stall_turn_m_s=0.25, a_xy_max_m_s2=0.5, a_turn_max_m_s2=0.5, braking_lag_s=1.2)
    base.update(kw)
    return PlannerConfig(**base)


def corner(angle_deg: float, length: float = 5.0):
    """Three waypoints whose middle one has the given inner angle."""
    a = math.radians(180.0 - angle_deg)
    return [(0.0, 0.0, -1.0), (length, 0.0, -1.0), (length + length * math.cos(a), length * math.sin(a), -1.0)]


# Worked examples of original-code-notes section 1.2 (amax = 0.5).
@pytest.mark.parametrize("r_conf, alpha_deg, radius, speed", [(0.25, 90, 0.3018, 0.388), (0.5, 90, 0.6036, 0.5493),
                                                              (0.5, 120, 1.616, 0.899)])
def test_turn_radius_and_speed_match_the_notes(r_conf, alpha_deg, radius, speed):
    plan = plan_trajectory(corner(alpha_deg), False, config(r_conf_m=r_conf))
    wp = plan.waypoints[1]
    assert wp.kind is TurnKind.ARC
    assert wp.inner_angle_rad == pytest.approx(math.radians(alpha_deg))
    assert wp.turn_radius_m == pytest.approx(radius, abs=5e-4)
    assert wp.turn_speed_m_s == pytest.approx(speed, abs=5e-4)


def test_arc_passes_r_conf_over_two_from_the_waypoint():
    plan = plan_trajectory(corner(100.0), False, config())
    wp = plan.waypoints[1]
    alpha = wp.inner_angle_rad
    # centre lies on the bisector at R + d from the waypoint: closest arc point at distance d.
    centre_distance = wp.turn_start_m / math.cos(alpha / 2.0)
    assert centre_distance - wp.turn_radius_m == pytest.approx(0.125)
    assert wp.straight_end_m == pytest.approx(5.0 - wp.turn_start_m)


def test_sharp_turn_is_a_stall_turn_and_shallow_turn_has_no_arc():
    stall = plan_trajectory(corner(60.0), False, config()).waypoints[1]
    assert stall.kind is TurnKind.STALL and stall.turn_radius_m is None
    assert stall.turn_speed_m_s == 0.25 and stall.straight_end_m == pytest.approx(5.0 - 0.25)
    straight = plan_trajectory(corner(175.0), False, config()).waypoints[1]
    assert straight.kind is TurnKind.STRAIGHT and straight.turn_radius_m is None
    assert straight.turn_speed_m_s == pytest.approx(2.0)


def test_a_turn_max_limits_turn_speed_separately():
    slow = plan_trajectory(corner(150.0), False, config(a_turn_max_m_s2=0.1)).waypoints[1]
    assert slow.turn_speed_m_s == pytest.approx(math.sqrt(slow.turn_radius_m * 0.1))


def test_waypoints_closer_than_r_conf_are_merged_keeping_start_and_end():
    points = [(0, 0, -1), (0.1, 0, -1), (4, 0, -1), (4, 4, -1), (4, 4.1, -1)]
    plan = plan_trajectory(points, False, config())
    assert [wp.source_index for wp in plan.waypoints] == [0, 2, 4]
    assert plan.removed_indices == (1, 3)
    periodic = plan_trajectory([(0, 0, -1), (4, 0, -1), (4, 4, -1), (0.05, 0.0, -1)], True, config())
    assert [wp.source_index for wp in periodic.waypoints] == [0, 1, 2]


def test_segment_speed_limit_in_3d():
    assert segment_speed_limit_m_s((1.0, 0.0, 0.0), 2.0, 0.75) == 2.0
    assert segment_speed_limit_m_s((0.0, 0.0, 1.0), 2.0, 0.75) == 0.75
    u = np.array([3.0, 0.0, 1.0]) / math.sqrt(10.0)
    limit = segment_speed_limit_m_s(u, 2.0, 0.75)
    assert limit == pytest.approx(min(2.0 / u[0], 0.75 / u[2]))


def test_open_route_ends_are_stop_points_and_speed_brakes_onto_the_end():
    plan = plan_trajectory([(0, 0, -1), (10, 0, -1)], False, config())
    first, last = plan.waypoints
    assert first.kind is TurnKind.END and last.kind is TurnKind.END
    near_end = planned_speed_m_s(plan, 1, (9.9, 0.0, -1.0), 0.2)
    assert near_end == pytest.approx(0.25)
    middle = planned_speed_m_s(plan, 1, (5.0, 0.0, -1.0), 1.0)
    assert 0.25 < middle <= 2.0


def test_single_and_empty_routes():
    assert plan_trajectory([(1, 2, -3)], False, config()).waypoints[0].kind is TurnKind.SINGLE
    assert len(plan_trajectory([], False, config())) == 0
    with pytest.raises(ValueError, match="waypoint 1"):
        plan_trajectory([(0, 0, -1), (1, float("nan"), -1)], False, config())


def test_the_braking_margin_is_the_speed_loops_lag_unless_the_papers_is_asked_for():
    from companion.planning.trajectory import braking_lag_s
    from profiles import load_profile
    from profiles.schema import BrakingMargin

    # a first-order loop with a 95 % response time t_rv follows a ramp t_rv / 3 behind (exp(-3) = 5 %)
    assert braking_lag_s(1.2, BrakingMargin.LAG) == pytest.approx(0.4)
    assert braking_lag_s(1.2, BrakingMargin.RESPONSE_TIME) == 1.2
    assert braking_lag_s(1.2, BrakingMargin.NONE) == 0.0
    assert PlannerConfig.from_profile(load_profile("sitl-quad")).braking_lag_s == pytest.approx(0.4)
    # ardrone2's speed reference follows a deceleration at once (control.speed_reference_tr_s): no margin
    assert PlannerConfig.from_profile(load_profile("ardrone2")).braking_lag_s == 0.0
    # the margin moves the start of braking, by the lag flown at speed: 2 m/s x (1.2 - 0.4) s = 1.6 m
    route = [(0.0, 0.0, -1.0), (30.0, 0.0, -1.0)]
    late, early = (plan_trajectory(route, False, config(braking_lag_s=lag)) for lag in (0.4, 1.2))
    v_end = 0.25   # the stop point's v_stall_turn
    brake_from_m = 30.0 - (2.0 ** 2 - v_end ** 2) / (2 * 0.5)   # the braking distance at a_xy_max 0.5
    for lag, plan in ((0.4, late), (1.2, early)):
        at = brake_from_m - 2.0 * lag
        assert planned_speed_m_s(plan, 1, (at - 0.05, 0.0, -1.0), 2.0) == pytest.approx(2.0)
        assert planned_speed_m_s(plan, 1, (at + 0.05, 0.0, -1.0), 2.0) < 2.0


def test_the_acceleration_lead_takes_the_planned_acceleration_ahead_of_the_vehicle_by_the_references_lag():
    from companion.planning.speed_profile import speed_profile
    from companion.planning.trajectory import acceleration_lead_s
    from profiles import load_profile
    from profiles.schema import AccelerationLead

    # a first-order reference model with a 95 % response time tr follows a ramp tr / 3 behind
    assert acceleration_lead_s(0.9, AccelerationLead.REFERENCE) == pytest.approx(0.3)
    assert acceleration_lead_s(0.9, AccelerationLead.NONE) == 0.0
    assert PlannerConfig.from_profile(load_profile("ardrone2")).accel_lead_s == pytest.approx(0.3)   # tr 0.9 s
    assert PlannerConfig.from_profile(load_profile("sitl-quad")).accel_lead_s == 0.0
    # leaving a stop point (v_stall_turn 0.25 m/s) on a 30 m leg at a_xy_max 0.5: 3 m out at 1 m/s, the plan is
    # taken 0.4 s x 1 m/s = 0.4 m further on; braking for the end is not moved
    route = [(0.0, 0.0, -1.0), (30.0, 0.0, -1.0)]
    paper, led = (plan_trajectory(route, False, config(braking_lag_s=0.0, accel_lead_s=lead)) for lead in (0.0, 0.4))
    assert planned_speed_m_s(paper, 1, (3.0, 0.0, -1.0), 1.0) == pytest.approx(math.sqrt(0.25 ** 2 + 2 * 0.5 * 3.0))
    assert planned_speed_m_s(led, 1, (3.0, 0.0, -1.0), 1.0) == pytest.approx(math.sqrt(0.25 ** 2 + 2 * 0.5 * 3.4))
    assert planned_speed_m_s(led, 1, (3.0, 0.0, -1.0), 0.0) == pytest.approx(math.sqrt(0.25 ** 2 + 2 * 0.5 * 3.0))
    assert planned_speed_m_s(led, 1, (27.0, 0.0, -1.0), 1.5) == planned_speed_m_s(paper, 1, (27.0, 0.0, -1.0), 1.5)
    # the ideal flight is the plan without the lead: what the vehicle that lags it by the lead flies
    assert speed_profile(led).duration_s == speed_profile(paper).duration_s


def test_a_dense_route_brakes_for_a_stall_turn_further_than_the_look_ahead():
    """0.1 m legs, then a right-angle stall turn: five waypoints ahead are 0.5 m, far less than the 3.9 m it takes
    to brake from 2.0 to 0.25 m/s at 0.5 m/s^2; the whole route's limits (entry speeds) brake in time."""
    line = [(0.1 * i, 0.0, -1.0) for i in range(101)]                   # 10 m north in 0.1 m legs
    route = line + [(10.0, 5.0, -1.0)]                                    # then 5 m east: a stall turn at (10, 0)
    plan = plan_trajectory(route, False, config(r_conf_m=0.05, braking_lag_s=0.0))
    stall = plan.waypoints[100]
    assert stall.kind is TurnKind.STALL and len(plan) == 102
    for i in (60, 80, 95):   # 4, 2 and 0.5 m before the turn
        distance = 10.0 - 0.1 * i
        v = planned_speed_m_s(plan, i + 1, (0.1 * i, 0.0, -1.0), 2.0)
        reachable = math.sqrt(0.25 ** 2 + 2 * 0.5 * distance)   # braking at a_xy_max onto v_stall_turn
        assert v <= reachable + 1e-9, (i, v, reachable)
    # with the paper's five waypoints of look-ahead alone the speed 2 m before was still 2.0 m/s
    assert planned_speed_m_s(plan, 81, (8.0, 0.0, -1.0), 2.0) < 1.5


def test_a_stall_turn_is_braked_for_where_the_state_machine_turns_with_the_speed_loops_lag():
    """The state machine turns onto the next leg R_conf short of a stall turn (straight_end_m): the plan is at
    v_stall_turn there, braking the speed loop's lag (t_rv_max / 3) early whatever the profile's margin; ardrone2
    (no margin) turned at sqrt(v_stall^2 + 2 a R_conf) = 0.64 m/s and passed its stall turns at 0.42-0.58 m/s."""
    from companion.planning.trajectory import stall_braking_lag_s
    from profiles import load_profile
    from profiles.schema import BrakingMargin

    assert stall_braking_lag_s(1.2, BrakingMargin.NONE) == pytest.approx(0.4)
    assert stall_braking_lag_s(1.2, BrakingMargin.RESPONSE_TIME) == 1.2   # the paper's margin, larger, is kept
    assert PlannerConfig.from_profile(load_profile("ardrone2")).stall_braking_lag_s == pytest.approx(0.4)
    plan = plan_trajectory(corner(45.0), False, config(braking_lag_s=0.0, stall_braking_lag_s=0.4))
    stall = plan.waypoints[1]
    assert stall.kind is TurnKind.STALL and stall.braked_for_m == pytest.approx(0.25)   # R_conf
    turn_at = stall.straight_end_m                                                      # 4.75 m along the 5 m leg
    assert planned_speed_m_s(plan, 1, (turn_at, 0.0, -1.0), 0.25) == pytest.approx(0.25)
    for d, v in ((0.5, 0.25), (1.0, 0.6), (2.0, 1.0)):   # metres before the turn, flying at v
        expected = math.sqrt(0.25 ** 2 + 2 * 0.5 * max(d - 0.4 * v, 0.0))
        assert planned_speed_m_s(plan, 1, (turn_at - d, 0.0, -1.0), v) == pytest.approx(expected)
    # an arc is still braked for at its start with the profile's own margin (none here)
    arc = plan_trajectory(corner(120.0), False, config(braking_lag_s=0.0, stall_braking_lag_s=0.4))
    wp = arc.waypoints[1]
    at = wp.straight_end_m - 1.0
    assert planned_speed_m_s(arc, 1, (at, 0.0, -1.0), 1.0) == pytest.approx(
        min(2.0, math.sqrt(wp.entry_speed_m_s ** 2 + 2 * 0.5 * 1.0)))


def test_just_after_a_stall_turn_the_next_leg_starts_from_its_turn_speed():
    """Turned R_conf short of the stall waypoint, the vehicle's foot on the next leg can be behind its start: the
    turn is not behind it yet, so the plan is the stall turn's speed there (the distance to the waypoint counted
    as ahead had the plan accelerate before the vertex)."""
    plan = plan_trajectory(corner(30.0), False, config(braking_lag_s=0.0))
    stall, after = plan.waypoints[1], plan.waypoints[2]
    assert stall.kind is TurnKind.STALL
    r = np.asarray(after.direction_in)
    vertex = np.asarray(stall.position_ned_m)
    behind, ahead = vertex - 0.2 * r, vertex + 0.2 * r
    assert planned_speed_m_s(plan, 2, tuple(behind), 0.3) == pytest.approx(0.25)
    assert planned_speed_m_s(plan, 2, tuple(ahead), 0.3) == pytest.approx(math.sqrt(0.25 ** 2 + 2 * 0.5 * 0.2))


def test_the_bound_of_a_flight_measured_to_an_open_routes_end_ends_at_the_speed_flown_there():
    """Trajectory mode ends within the checkpoint clearance of the last waypoint, still moving; the hold after
    it stops the vehicle. The bound over that part ends at the speed flown there, not at the route's stop (asked
    to stop, it was longer than such a flight: issue 13's short legs, 17.0 s against 16.6 s flown)."""
    from companion.planning.speed_profile import speed_profile, time_optimal_duration_s

    plan = plan_trajectory([(0.0, 0.0, -1.0), (10.0, 0.0, -1.0)], False, config(braking_lag_s=0.0))
    prof = speed_profile(plan)
    stopped = time_optimal_duration_s(prof, 0.5, 0.0, 0.0)
    moving = time_optimal_duration_s(prof, 0.5, 0.0, 1.0)
    # 10 m from rest at 0.5 m/s^2: up to 2 m/s (4 m), then either down to 0 (4 m, 2 m flat) or to 1 m/s (3 m, 3 m)
    assert stopped == pytest.approx(4.0 + 1.0 + 4.0, rel=0.02)   # 0.05 m samples
    assert moving == pytest.approx(4.0 + 1.5 + 2.0, rel=0.02)


def test_between_two_nearly_straight_waypoints_a_dense_curve_is_flown_no_faster_than_their_circles_allow():
    from companion.planning.speed_profile import speed_profile

    # A quarter circle of radius 3 m drawn by waypoints 0.3 m apart (each 174 deg: no arc, nearly straight), led
    # into by a 10 m straight: on the curve, V_turn = sqrt(3 a_turn_max) = 1.22 m/s at every vertex, and between
    # them too. Limited at the vertices only, the plan accelerated between them, and the acceleration lead (which
    # reads it ahead) had the vehicle pass the vertices above their limit (issue 13's dense spiral).
    radius, cfg = 3.0, config(braking_lag_s=0.0, accel_lead_s=0.4)
    angles = np.arange(0.0, math.pi / 2, 0.3 / radius)
    curve = [(10.0 + radius * math.sin(a), radius - radius * math.cos(a), -1.0) for a in angles]
    plan = plan_trajectory([(0.0, 0.0, -1.0)] + curve, False, cfg)
    v_turn = math.sqrt(radius * cfg.a_turn_max_m_s2)
    inner = range(2, len(plan) - 1)
    assert all(plan.waypoints[k].kind is TurnKind.STRAIGHT for k in inner)
    for k in range(3, len(plan)):   # the faster of its ends' circle speeds (the last: its one nearly straight end)
        wp, before = plan.waypoints[k], plan.waypoints[k - 1]
        ends = [w.turn_speed_m_s for w in (before, wp) if w.kind is TurnKind.STRAIGHT]
        assert wp.segment_speed_m_s == pytest.approx(max(ends))
        assert wp.segment_speed_m_s == pytest.approx(v_turn, rel=0.01)
        # mid-segment, with the lead, at any speed the vehicle may have
        middle = 0.5 * (np.array(before.position_ned_m) + np.array(wp.position_ned_m))
        for speed in (0.5, 1.2, 2.0):
            assert planned_speed_m_s(plan, k, middle, speed) <= wp.segment_speed_m_s + 1e-9
    # the 10 m straight into the curve: its end's circle (through the start, 10 m back) allows more than v_at_max
    assert plan.waypoints[1].segment_speed_m_s == pytest.approx(cfg.v_at_max_m_s)
    # companion plan's profile and the bound's limit keep the same limit along the curve
    profile = speed_profile(plan)
    on_curve = (profile.distance_m > plan.waypoints[1].segment_length_m + 2 * 0.3)
    assert np.all(profile.limit_m_s[on_curve] <= v_turn * 1.01)
    assert np.all(profile.speed_m_s <= profile.limit_m_s + 1e-9)
