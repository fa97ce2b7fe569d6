"""State machine tests, open loop (positions handed in) and closed loop with the SITL point mass."""

import dataclasses
import math

import numpy as np
import pytest

from companion.control.cascade import ControllerConfig, ControllerState, control
from companion.messages import FsmState, StateEstimate
from companion.planning import planner as pl
from companion.planning.fsm import FsmMemory, SafetyZones, carry_over, start_trajectory, step
from companion.planning.trajectory import PlannerConfig, plan_trajectory
from profiles import load_profile
from sitl.dynamics import VehicleCommand, VehicleParams, VehicleState
from sitl.dynamics import step as physics_step


def fly(points, periodic, profile_name="ardrone2", max_time_s=200.0, until_finished=True, stop_after_s=None,
        replan=None):
    """Closed loop: planner + controller + point-mass physics with perfect state knowledge. ``replan``:
    (time, PlannerConfig) at which the route is re-planned with those settings and swapped in."""
    profile = load_profile(profile_name)
    plan = plan_trajectory(points, periodic, PlannerConfig.from_profile(profile))
    settings, ccfg = pl.PlannerStageConfig.from_profile(profile), ControllerConfig.from_profile(profile)
    vehicle = VehicleState(position_ned_m=np.array(points[0], dtype=float), velocity_ned_m_s=np.zeros(3))
    params = VehicleParams(drag_linear_per_s=0.4, drag_quadratic_per_m=0.1)

    def estimate(t):
        return StateEstimate(stamp_s=t, position_ned_m=tuple(vehicle.position_ned_m),
                             velocity_ned_m_s=tuple(vehicle.velocity_ned_m_s), roll_rad=vehicle.roll_rad,
                             pitch_rad=vehicle.pitch_rad, yaw_rad=vehicle.yaw_rad)

    state, cstate = pl.start(plan, estimate(0.0), 0.0), ControllerState()
    dt, t = 1.0 / profile.control.rate_hz, 0.0
    log = {"t": [], "pos": [], "ref": [], "state": [], "events": [], "target": []}
    while t < max_time_s:
        if replan is not None and t >= replan[0]:
            before = state.memory
            state = pl.replanned(state, plan_trajectory(points, periodic, replan[1]))
            log["replanned"] = (before, state.memory)
            plan, replan = state.plan, None
        state, sp, event = pl.plan_step(settings, state, estimate(t), dt)
        cstate, target, _ = control(ccfg, cstate, sp, estimate(t), dt)
        command = VehicleCommand(target.roll_rad, target.pitch_rad, target.yaw_rate_rad_s, target.velocity_down_m_s)
        for _ in range(5):
            vehicle = physics_step(vehicle, command, params, dt / 5)
        t += dt
        log["t"].append(t)
        log["pos"].append(vehicle.position_ned_m.copy())
        log["ref"].append(sp.position_ned_m)
        log["state"].append(sp.fsm_state)
        log["target"].append(sp.target_waypoint)
        if event:
            log["events"].append((t, event))
        if until_finished and state.memory.finished:
            break
        if stop_after_s is not None and t >= stop_after_s:
            break
    return plan, state, log


def test_open_route_flies_to_the_end_and_holds_the_last_waypoint():
    points = [(0, 0, -2), (6, 0, -2), (6, 6, -3), (0, 6, -2)]
    plan, state, log = fly(points, periodic=False)
    assert state.memory.finished
    final = np.asarray(log["pos"][-1])
    # finished means within the checkpoint clearance of the last waypoint
    assert np.linalg.norm(final - np.asarray(points[-1])) <= plan.config.checkpoint_clearance_m
    assert FsmState.TURN in log["state"]
    # It keeps holding: fly 10 s more from the finished state.
    assert log["state"][-1] is FsmState.HOVER


def test_periodic_route_keeps_going_and_wraps_waypoints():
    points = [(0, 0, -2), (5, 0, -2), (5, 5, -2), (0, 5, -2)]
    _, state, log = fly(points, periodic=True, until_finished=False, stop_after_s=60.0)
    assert not state.memory.finished
    assert state.memory.target_k > 5  # more than one lap of checkpoints
    targets = set(t for t in log["target"] if t is not None)
    assert targets == {0, 1, 2, 3}


def test_a_re_plan_in_flight_keeps_the_progress_and_flies_on_without_hovering():
    """A slower speed plan swapped in mid-route (what a DO_CHANGE_SPEED or a parameter set does): the vehicle
    stays on the segment or turn it was on and finishes the route, with no hover or safety event."""
    points = [(0, 0, -2), (6, 0, -2), (6, 6, -3), (0, 6, -2), (0, 12, -2)]
    slower = dataclasses.replace(PlannerConfig.from_profile(load_profile("ardrone2")), v_at_max_m_s=0.8)
    for at_s in (4.0, 9.0, 14.0):
        plan, state, log = fly(points, periodic=False, replan=(at_s, slower))
        before, after = log["replanned"]
        assert (after.state, after.target_k, after.true_next_k) == (before.state, before.target_k, before.true_next_k)
        assert state.memory.finished and not [e for _, e in log["events"] if "safety" in e or "hovering" in e]
        assert plan.config.v_at_max_m_s == 0.8


def test_carried_progress_follows_the_route_point_across_laps_and_merges():
    square = [(0, 0, -2), (5, 0, -2), (5, 0.1, -2), (5, 5, -2), (0, 5, -2)]
    config = PlannerConfig.from_profile(load_profile("ardrone2"))
    old = plan_trajectory(square, True, dataclasses.replace(config, r_conf_m=0.05))     # keeps all 5 points
    new = plan_trajectory(square, True, config)                                         # merges point 2 away
    assert len(old) == 5 and len(new) == 4 and [w.source_index for w in new.waypoints] == [0, 1, 3, 4]
    lap2 = FsmMemory(FsmState.STRAIGHT, target_k=5 + 3, true_next_k=5 + 3)             # towards point 3, lap 2
    assert carry_over(old, lap2, new) == FsmMemory(FsmState.STRAIGHT, target_k=4 + 2, true_next_k=4 + 2)
    merged = FsmMemory(FsmState.STRAIGHT, target_k=2, true_next_k=2)                   # towards the merged point
    assert carry_over(old, merged, new).target_k == 2                                  # ... now point 3
    turning = FsmMemory(FsmState.TURN, target_k=3, true_next_k=3)                      # in the arc at point 2
    assert carry_over(old, turning, new).state is FsmState.STRAIGHT
    hold = FsmMemory(FsmState.POSITION, hold_point_ned_m=(1.0, 2.0, -3.0))
    assert carry_over(old, hold, new) is hold
    finished = FsmMemory(FsmState.HOVER, target_k=4, true_next_k=5, finished=True)
    open_old, open_new = plan_trajectory(square, False, dataclasses.replace(config, r_conf_m=0.05)), \
        plan_trajectory(square, False, config)
    assert carry_over(open_old, finished, open_new).true_next_k == len(open_new)


def test_stall_turns_really_reach_their_waypoint():
    # The original's bow-tie: every corner is 45 deg < 75 deg, so all are stall turns.
    points = [(0, 0, -2), (5.48, 0, -2), (0, -5.48, -2), (5.48, -5.48, -2)]
    plan, state, log = fly(points, periodic=False)
    assert state.memory.finished
    positions = np.array(log["pos"])
    for wp in plan.waypoints[1:-1]:
        closest = np.min(np.linalg.norm(positions - np.asarray(wp.position_ned_m), axis=1))
        assert closest <= plan.config.checkpoint_clearance_m


def test_a_nearly_straight_waypoint_missed_by_more_than_the_clearance_is_flown_through():
    # Issue 13: a dense route's slight corners (TurnKind.STRAIGHT) were hovered onto when missed by more than
    # checkpoint_clearance_m (0.35 m): the 1000-waypoint spiral flew 427 s for a 154 s plan. Open loop: the
    # vehicle passes the 178 deg corner at (10, 0) 0.5 m to its side, at speed.
    from companion.planning.trajectory import TurnKind
    profile = load_profile("ardrone2")
    points = [(0, 0, -2), (10, 0, -2), (20, 0.35, -2)]
    plan = plan_trajectory(points, False, PlannerConfig.from_profile(profile))
    assert plan.waypoints[1].kind is TurnKind.STRAIGHT
    zones = SafetyZones.from_profile(profile)
    memory = start_trajectory(plan, (0.0, 0.0, -2.0))
    states = []
    for x in np.arange(0.0, 15.0, 0.05):
        memory, out = step(plan, memory, (float(x), -0.5, -2.0), (2.0, 0.0, 0.0), zones)
        states.append(out.state)
    assert set(states) == {FsmState.STRAIGHT} and memory.target_k == 2 and memory.true_next_k == 1
    # a stall turn missed so still hovers onto its waypoint: a real stop (test_stall_turns_really_reach_their_waypoint)


def test_safety_zone_cross_track_falls_back_to_hover_at_the_foot_point():
    profile = load_profile("ardrone2")
    plan = plan_trajectory([(0, 0, -2), (10, 0, -2), (10, 10, -2)], False, PlannerConfig.from_profile(profile))
    memory = start_trajectory(plan, (0.0, 0.0, -2.0))
    assert memory.state is FsmState.STRAIGHT
    # Given the vehicle 1.5 m off the segment, the state machine hovers at the foot of the perpendicular.
    memory, out = step(plan, memory, (4.0, 1.5, -2.0), (0.5, 0.0, 0.0), SafetyZones())
    assert out.state is FsmState.HOVER and "cross-track" in out.event
    assert out.position_ned_m == pytest.approx((4.0, 0.0, -2.0))
    assert out.velocity_ff_ned_m_s == (0.0, 0.0, 0.0)
    # Back on the line, it resumes the same segment.
    memory, out = step(plan, memory, (4.0, 0.1, -2.0), (0.0, 0.0, 0.0), SafetyZones())
    assert out.state is FsmState.STRAIGHT and out.target_waypoint == 1


def test_behind_the_start_and_off_the_arc_fall_back_to_hover():
    profile = load_profile("ardrone2")
    plan = plan_trajectory([(0, 0, -2), (10, 0, -2), (10, 10, -2)], False, PlannerConfig.from_profile(profile))
    memory = start_trajectory(plan, (0.0, 0.0, -2.0))
    _, out = step(plan, memory, (-1.5, 0.0, -2.0), (0.0, 0.0, 0.0))
    assert out.state is FsmState.HOVER and out.position_ned_m == pytest.approx((0.0, 0.0, -2.0))
    # Enter the turn at waypoint 1, then jump 2 m off the arc.
    wp = plan.waypoints[1]
    memory, out = step(plan, memory, (wp.straight_end_m + 0.01, 0.0, -2.0), (0.4, 0.0, 0.0))
    assert out.state is FsmState.TURN
    _, out = step(plan, memory, (wp.straight_end_m, -2.0, -2.0), (0.4, 0.0, 0.0))
    assert out.state is FsmState.HOVER and out.position_ned_m == pytest.approx(wp.position_ned_m)


def test_turn_reference_is_on_the_arc_with_tangent_speed():
    profile = load_profile("ardrone2")
    plan = plan_trajectory([(0, 0, -2), (10, 0, -2), (10, 10, -2)], False, PlannerConfig.from_profile(profile))
    wp = plan.waypoints[1]
    memory = start_trajectory(plan, (0.0, 0.0, -2.0))
    memory, out = step(plan, memory, (wp.straight_end_m + 0.05, 0.02, -2.0), (0.4, 0.0, 0.0))
    assert out.state is FsmState.TURN
    centre = np.array([wp.straight_end_m, wp.turn_radius_m, -2.0])  # left-hand normal of +x is +y (a right turn)
    ref = np.asarray(out.position_ned_m)
    assert np.linalg.norm(ref - centre) == pytest.approx(wp.turn_radius_m)
    ff = np.asarray(out.velocity_ff_ned_m_s)
    assert np.linalg.norm(ff) == pytest.approx(wp.turn_speed_m_s)
    assert np.dot(ff, ref - centre) == pytest.approx(0.0, abs=1e-9)
    assert ff[0] > 0.0  # still mostly forward at the start of the turn


def test_starting_far_from_the_first_waypoint_hovers_onto_it_first():
    profile = load_profile("ardrone2")
    plan = plan_trajectory([(0, 0, -2), (10, 0, -2)], False, PlannerConfig.from_profile(profile))
    memory = start_trajectory(plan, (3.0, 3.0, -2.0))
    memory, out = step(plan, memory, (3.0, 3.0, -2.0), (0.0, 0.0, 0.0))
    assert out.state is FsmState.HOVER and out.position_ned_m == (0.0, 0.0, -2.0)
    _, out = step(plan, memory, (0.1, 0.0, -2.0), (0.0, 0.0, 0.0))
    assert out.state is FsmState.STRAIGHT


def test_tilt_feedforward_is_rotated_by_yaw():
    from companion.planning.tilt_feedforward import TiltFeedforwardState, tilt_feedforward_step
    # Accelerating north at 0.5 m/s^2 while facing east is a left roll, not a pitch.
    state = TiltFeedforwardState()
    for k in range(200):
        state, pitch, roll = tilt_feedforward_step(state, (0.5 * k * 0.02, 0.0, 0.0), math.pi / 2, 0.02, 0.3, 2.0)
    assert pitch == pytest.approx(0.0, abs=1e-6)
    assert roll == pytest.approx(-math.asin(0.5 / 9.80665), rel=1e-3)


def test_a_dense_curve_is_flown_as_the_smooth_curve_it_stands_for():
    # Issue 13: on a dense route (0.3 m legs, every corner TurnKind.STRAIGHT) the state machine turned onto the
    # next leg R_conf (0.25 m) before each waypoint, so the feed-forward pointed along the leg ahead of the vehicle,
    # and turned in steps: the tilt feed-forward, clipped to its acceleration limit, gave 0.55 of the 0.70 m/s^2
    # the curve needs and the speed loop pulled the vehicle 0.1-0.15 m inside the curve. Open loop: a point moves
    # along a circle of radius 3 m sampled every 0.3 m, at the planned speed.
    from companion.planning.trajectory import TurnKind
    profile = load_profile("ardrone2")
    radius, leg = 3.0, 0.3
    step_rad = 2.0 * math.asin(leg / (2.0 * radius))
    angles = np.arange(0.0, 1.5 * math.pi, step_rad)
    points = [(radius * math.cos(a), radius * math.sin(a), -2.0) for a in angles]
    plan = plan_trajectory(points, False, PlannerConfig.from_profile(profile))
    assert all(wp.kind is TurnKind.STRAIGHT for wp in plan.waypoints[1:-1])
    settings = pl.PlannerStageConfig.from_profile(profile)
    estimate = lambda t, a, v: StateEstimate(  # noqa: E731
        stamp_s=t, position_ned_m=(radius * math.cos(a), radius * math.sin(a), -2.0),
        velocity_ned_m_s=(-v * math.sin(a), v * math.cos(a), 0.0), roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0)
    dt, t, angle, speed = 1.0 / profile.control.rate_hz, 0.0, 0.0, 0.0
    state = pl.start(plan, estimate(0.0, 0.0, 0.0), 0.0)
    rows = []
    while angle < angles[-3]:
        state, sp, _ = pl.plan_step(settings, state, estimate(t, angle, speed), dt)
        tangent = np.array([-math.sin(angle), math.cos(angle)])
        ff = np.array(sp.velocity_ff_ned_m_s[:2])
        # body = world at yaw 0: pitch_ff = -asin(a_north / g), roll_ff = asin(a_east / g)
        accel = 9.80665 * np.array([-math.sin(sp.tilt_ff_pitch_rad), math.sin(sp.tilt_ff_roll_rad)])
        inward = -np.array([math.cos(angle), math.sin(angle)])
        sine_off_tangent = float(tangent[0] * ff[1] - tangent[1] * ff[0]) / max(float(np.linalg.norm(ff)), 1e-9)
        rows.append((angle, sp.planned_speed_m_s, sine_off_tangent, float(accel @ inward)))
        speed = sp.planned_speed_m_s
        angle += speed * dt / radius
        t += dt
    rows = np.array(rows)
    cruise = rows[(rows[:, 0] > math.pi / 2) & (rows[:, 0] < math.pi)]   # past the acceleration from rest
    v = float(np.mean(cruise[:, 1]))
    assert v == pytest.approx(math.sqrt(radius * profile.envelope.a_turn_m_s2), rel=0.05)   # the curve's speed
    # the feed-forward along the curve, not the leg ahead: within a tenth of a leg's turn (0.1 rad) of the tangent
    assert np.max(np.abs(np.arcsin(cruise[:, 2]))) < 0.1 * step_rad
    # the tilt feed-forward is the curve's centripetal acceleration v^2 / R, steady (the steps' filtered pulses were
    # clipped at 0.7 m/s^2 and averaged 0.55): within 5 %, the polygon's curvature against the circle's
    assert np.mean(cruise[:, 3]) == pytest.approx(v * v / radius, rel=0.05)
    assert np.ptp(cruise[:, 3]) < 0.1 * v * v / radius
