"""The planned path and speed along a whole route, as if flown exactly ("ideal flight"). Pure.

Used by ``companion plan`` to print and plot the plan, and by benchmarks as the reference path. The
speed on each straight is :func:`planned_speed_m_s` evaluated with the vehicle flying at the planned
speed itself; arcs are flown at V_turn. Periodic routes give one lap from waypoint 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.planning.trajectory import TrajectoryPlan, TurnKind, braked_for_m


@dataclass(frozen=True, slots=True)
class SpeedProfile:
    distance_m: np.ndarray        # along the path, from the start
    speed_m_s: np.ndarray         # planned speed at each sample
    position_ned_m: np.ndarray    # (k, 3) path samples
    phase: tuple[str, ...]        # "straight" or "turn" per sample
    duration_s: float             # time to fly it at the planned speed
    limit_m_s: np.ndarray         # the plan's own speed limit at each sample (no acceleration limit in it): the
                                  # segment's along-track limit, V_turn on an arc and at a waypoint without one


def _plan_arrays(plan: TrajectoryPlan):
    """The plan's per-waypoint numbers as arrays (index = waypoint index)."""
    c = plan.waypoints.columns
    radius = np.nan_to_num(c["turn_radius_m"], nan=0.0)
    return (c["position_ned_m"], c["direction_in"], c["turn_normal"], c["segment_length_m"], c["straight_end_m"],
            c["turn_start_m"], (c["entry_speed_m_s"], c["exit_speed_m_s"]), radius, math.pi - c["inner_angle_rad"],
            plan.waypoints.kind_is(TurnKind.ARC))


def _straight_speeds(plan: TrajectoryPlan, k: np.ndarray, s: np.ndarray, arrays) -> np.ndarray:
    """Planned speed at distance ``s`` along the straight towards unwrapped checkpoint ``k`` (per sample), as the
    vehicle flying exactly at it would be planned by :func:`planned_speed_m_s`: each pass's speed limit is
    evaluated at the speed it gives (the fixed point of the braking-lag margin, solved in closed form)."""
    cfg = plan.config
    n = len(plan)
    _, _, _, length, _, turn_start, (entry_speed, exit_speed), _, _, _ = arrays
    a, t_rv = cfg.a_xy_max_m_s2, cfg.braking_lag_s
    idx = (k % n) if plan.periodic else np.clip(k, 0, n - 1)
    v = plan.waypoints.columns["segment_speed_m_s"][idx].copy()
    braked_for = braked_for_m(plan.waypoints.columns)
    lag = np.where(plan.waypoints.kind_is(TurnKind.STALL), cfg.stall_lag_s, t_rv)   # per waypoint, as planned_speed_m_s
    # Forward pass: braking towards turn k + j, with the response-time margin: v = -a t + sqrt((a t)^2 + vt^2 + 2 a m)
    # solves v = sqrt(vt^2 + 2 a (m - t v)); below m = t vt the turn speed itself.
    distance = length[idx] - s
    for j in range(cfg.lookahead_waypoints):
        kk = k + j
        valid = np.ones(len(k), bool) if plan.periodic else kk <= n - 1
        w = (kk % n) if plan.periodic else np.clip(kk, 0, n - 1)
        if j:
            distance = distance + length[w]
        margin = distance - braked_for[w]
        vt, t_w = entry_speed[w], lag[w]
        root = -a * t_w + np.sqrt((a * t_w) ** 2 + vt * vt + 2.0 * a * np.maximum(margin, 0.0))
        bound = np.where(margin < t_w * vt, vt, root)
        v = np.where(valid, np.minimum(v, bound), v)
    # Backward pass: accelerating away from turn k - 1 - j (without the planner's acceleration lead: it is there so
    # that the vehicle, lagging the plan by it, flies this; trajectory.acceleration_lead_s).
    distance = s.copy()
    for j in range(cfg.lookahead_waypoints):
        kk = k - 1 - j
        valid = np.ones(len(k), bool) if plan.periodic else kk >= 0
        w = (kk % n) if plan.periodic else np.clip(kk, 0, n - 1)
        if j:
            nxt = (kk + 1) % n if plan.periodic else np.clip(kk + 1, 0, n - 1)
            distance = distance + length[nxt]
        margin = distance - turn_start[w]
        vt = exit_speed[w]
        bound = np.where(margin < 0.0, vt, np.sqrt(vt * vt + 2.0 * a * np.maximum(margin, 0.0)))
        v = np.where(valid, np.minimum(v, bound), v)
    return v


def _from_and_to_rest(v: np.ndarray, steps: np.ndarray, a: float) -> np.ndarray:
    """An open route's ideal flight starts and ends at rest: the planner plans its end waypoints at v_stall_turn
    (the position loop holds the last one), but the vehicle leaves the first from rest and stops on the last, at
    most at ``a``. Only the samples within a stopping distance of each end change (a few), so the loops stop
    there; without this the profile jumped from v_stall_turn to 0 in its last step and was faster than the
    time-optimal flight on the same limits (a property test found a 0.26 m leg)."""
    v = v.copy()
    v[0] = v[-1] = 0.0
    for i in range(1, len(v)):
        reach = math.sqrt(v[i - 1] ** 2 + 2.0 * a * steps[i - 1])
        if v[i] <= reach:
            break
        v[i] = reach
    for i in range(len(v) - 2, -1, -1):
        reach = math.sqrt(v[i + 1] ** 2 + 2.0 * a * steps[i])
        if v[i] <= reach:
            break
        v[i] = reach
    return v


def speed_profile(plan: TrajectoryPlan, step_m: float = 0.05) -> SpeedProfile:
    """Sample the planned path every ``step_m`` metres with its planned speed, computed per segment in closed form
    (straights: :func:`_straight_speeds`; arcs: V_turn), so a long route costs array operations, not a call of the
    in-flight speed planner per sample."""
    n = len(plan)
    if n < 2:
        point = np.array([plan.waypoints[0].position_ned_m]) if n else np.zeros((0, 3))
        return SpeedProfile(np.zeros(len(point)), np.zeros(len(point)), point, ("straight",) * len(point), 0.0,
                            np.zeros(len(point)))
    arrays = _plan_arrays(plan)
    position, direction_in, normal, length, straight_end, turn_start, (entry_speed, exit_speed), radius, sweep, arc = arrays
    turn_speed = plan.waypoints.columns["turn_speed_m_s"]     # V_turn: the limit the time-optimal bound keeps
    arc_speed = np.minimum(entry_speed, exit_speed)           # what the plan flies an arc at
    last_k = n if plan.periodic else n - 1
    ks = np.arange(1, last_k + 1)
    wi, pi_ = ks % n, (ks - 1) % n
    # Straights: from the previous arc's exit (or the waypoint) to this one's entry (or the waypoint). An open
    # route's end waypoints are END points, never arcs, so no end-of-route check is needed.
    start = np.where(arc[pi_], turn_start[pi_], 0.0)
    stop = np.where(arc[wi], straight_end[wi], length[wi])
    count = np.maximum(np.ceil((stop - start) / step_m - 1e-12), 0).astype(int)
    seg = np.repeat(np.arange(len(ks)), count)
    s = start[seg] + step_m * (np.arange(len(seg)) - np.repeat(np.cumsum(count) - count, count))
    straight_pos = position[pi_][seg] + s[:, None] * direction_in[wi][seg]
    straight_v = _straight_speeds(plan, ks[seg], s, arrays)
    cfg = plan.config
    straight_limit = plan.waypoints.columns["segment_speed_m_s"][wi][seg]
    # a waypoint passed without an arc (a stall turn, a nearly straight one): its V_turn where its straight starts
    at_vertex = (s <= start[seg] + 1e-9) & ~arc[pi_][seg]
    straight_limit = np.where(at_vertex, np.minimum(straight_limit, turn_speed[pi_][seg]), straight_limit)
    # Arcs: the circle through the turn's tangent points, sampled by angle.
    arcs = np.flatnonzero(arc[wi])
    aw = wi[arcs]
    arc_count = np.maximum(2, np.ceil(radius[aw] * sweep[aw] / step_m)).astype(int)
    arc_id = np.repeat(np.arange(len(arcs)), arc_count)
    fraction = (np.arange(len(arc_id)) - np.repeat(np.cumsum(arc_count) - arc_count, arc_count)) / arc_count[arc_id]
    angle = fraction * sweep[aw][arc_id]
    arc_start = position[pi_[arcs]] + straight_end[aw][:, None] * direction_in[aw]
    centre = arc_start + radius[aw][:, None] * np.cross(normal[aw], direction_in[aw])
    radial = (arc_start - centre)[arc_id]
    axis = normal[aw][arc_id]
    c, si = np.cos(angle)[:, None], np.sin(angle)[:, None]
    arc_pos = (centre[arc_id] + radial * c + np.cross(axis, radial) * si
               + axis * np.sum(axis * radial, axis=1, keepdims=True) * (1.0 - c))
    arc_v = arc_speed[aw][arc_id]
    arc_limit = turn_speed[aw][arc_id]
    # Path order: straight towards k, then the arc at k.
    order = np.argsort(np.concatenate([2 * seg, 2 * arcs[arc_id] + 1]), kind="stable")
    path = np.concatenate([straight_pos, arc_pos])[order]
    v = np.concatenate([straight_v, arc_v])[order]
    limit = np.concatenate([straight_limit, arc_limit])[order]
    is_turn = np.concatenate([np.zeros(len(seg), bool), np.ones(len(arc_id), bool)])[order]
    if not plan.periodic:
        path = np.vstack([path, position[-1]])
        v = np.append(v, 0.0)
        limit = np.append(limit, 0.0)
        is_turn = np.append(is_turn, False)
    phases = tuple(np.where(is_turn, "turn", "straight").tolist())
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    distance = np.concatenate([[0.0], np.cumsum(steps)])
    if not plan.periodic:
        v = _from_and_to_rest(v, steps, cfg.a_xy_max_m_s2)
    mean_speed = np.maximum(0.5 * (v[:-1] + v[1:]), 1e-3)
    return SpeedProfile(distance, v, path, phases, float(np.sum(steps / mean_speed)), limit)


def time_optimal_duration_s(profile: SpeedProfile, a_along_m_s2: float, start_m_s: float = 0.0,
                            end_m_s: float = 0.0, from_m: float = 0.0, to_m: float = math.inf) -> float:
    """Minimum time to fly the same path under the same limits: the plan's own speed limit at each sample
    (``limit_m_s``: the segment's along-track limit from v_at_max and v_at_z_max, V_turn = sqrt(R a_turn_max) on
    each arc and at a nearly straight waypoint (R the circle through it and its neighbours), v_stall_turn at a
    stall turn, 0 at an open route's end) and |dv/dt| <= a_along, from ``start_m_s`` to ``end_m_s``, over the
    samples from ``from_m`` to ``to_m`` along the path (the part a flight flew: only samples inside it count, so
    the bound stays below it).

    The classic forward/backward pass over that speed limit curve: a lower bound for any speed plan that keeps
    the same limits on this path (it has none of the braking margin the speed loop's lag adds, so
    :func:`speed_profile`'s duration is never shorter). The curvature of the samples is not used: at a waypoint without
    an arc the sampled path has a kink of near-infinite curvature, and a bound that slowed for those kinks (a
    dense route has hundreds) was longer than the flight it should bound (issue 13).
    """
    inside = (profile.distance_m >= from_m - 1e-9) & (profile.distance_m <= to_m + 1e-9)
    path = profile.position_ned_m[inside]
    if len(path) < 2:
        return 0.0
    ds = np.linalg.norm(np.diff(path, axis=0), axis=1)
    v = np.array(profile.limit_m_s[inside], dtype=float)
    if inside[-1] and v[-1] == 0.0:
        # an open route's stop on its last waypoint: the part measured ends there at ``end_m_s`` (a flight's
        # trajectory mode ends within the checkpoint clearance, still moving, and the hold after it stops the
        # vehicle; asked to stop too, the bound was longer than such a flight: issue 13's short legs)
        v[-1] = v[-2]
    v[0], v[-1] = min(v[0], start_m_s), min(v[-1], end_m_s)
    for i in range(1, len(v)):
        v[i] = min(v[i], math.sqrt(v[i - 1] ** 2 + 2.0 * a_along_m_s2 * ds[i - 1]))
    for i in range(len(v) - 2, -1, -1):
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2.0 * a_along_m_s2 * ds[i]))
    mean = np.maximum(0.5 * (v[:-1] + v[1:]), 1e-6)
    return float(np.sum(ds / mean))
