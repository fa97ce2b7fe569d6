"""The planned path and speed along a whole route, as if flown exactly ("ideal flight"). Pure.

Used by ``companion plan`` to print and plot the plan, and by benchmarks as the reference path. The
speed on each straight is :func:`planned_speed_m_s` evaluated with the vehicle flying at the planned
speed itself; arcs are flown at V_turn. Periodic routes give one lap from waypoint 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.planning.trajectory import TrajectoryPlan, TurnKind, planned_speed_m_s, turn_geometry


@dataclass(frozen=True, slots=True)
class SpeedProfile:
    distance_m: np.ndarray        # along the path, from the start
    speed_m_s: np.ndarray         # planned speed at each sample
    position_ned_m: np.ndarray    # (k, 3) path samples
    phase: tuple[str, ...]        # "straight" or "turn" per sample
    duration_s: float             # time to fly it at the planned speed


def _rotate(vector: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues rotation of ``vector`` about the unit ``axis``."""
    c, s = math.cos(angle), math.sin(angle)
    return vector * c + np.cross(axis, vector) * s + axis * float(np.dot(axis, vector)) * (1.0 - c)


def speed_profile(plan: TrajectoryPlan, step_m: float = 0.05) -> SpeedProfile:
    """Sample the planned path every ``step_m`` metres with its planned speed."""
    n = len(plan)
    if n < 2:
        point = np.array([plan.waypoints[0].position_ned_m]) if n else np.zeros((0, 3))
        return SpeedProfile(np.zeros(len(point)), np.zeros(len(point)), point, ("straight",) * len(point), 0.0)
    positions: list[np.ndarray] = []
    speeds: list[float] = []
    phases: list[str] = []
    speed = plan.waypoints[0].turn_speed_m_s
    last_k = n if plan.periodic else n - 1
    for k in range(1, last_k + 1):
        wp, prev = plan.at(k), plan.at(k - 1)
        p0 = np.asarray(prev.position_ned_m)
        r = np.asarray(wp.direction_in)
        # An open route's end waypoints are END points, never arcs, so no end-of-route check is needed.
        start = prev.turn_start_m if prev.kind is TurnKind.ARC else 0.0
        stop = wp.straight_end_m if wp.kind is TurnKind.ARC else wp.segment_length_m
        for s in np.arange(start, stop, step_m):
            point = p0 + s * r
            speed = planned_speed_m_s(plan, k, point, speed)
            positions.append(point)
            speeds.append(speed)
            phases.append("straight")
        if wp.kind is TurnKind.ARC:
            arc = turn_geometry(plan, k)
            normal, centre = arc.normal, arc.centre_ned_m
            radius_vec = arc.start_ned_m - centre
            sweep = wp.turn_angle_rad
            count = max(2, int(math.ceil(wp.turn_radius_m * sweep / step_m)))
            for angle in np.linspace(0.0, sweep, count, endpoint=False):
                positions.append(centre + _rotate(radius_vec, normal, angle))
                speeds.append(wp.turn_speed_m_s)
                phases.append("turn")
            speed = wp.turn_speed_m_s
    if not plan.periodic:
        positions.append(np.asarray(plan.waypoints[-1].position_ned_m))
        speeds.append(0.0)
        phases.append("straight")
    path = np.array(positions)
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    distance = np.concatenate([[0.0], np.cumsum(steps)])
    v = np.array(speeds)
    mean_speed = np.maximum(0.5 * (v[:-1] + v[1:]), 1e-3)
    return SpeedProfile(distance, v, path, tuple(phases), float(np.sum(steps / mean_speed)))


def time_optimal_duration_s(profile: SpeedProfile, v_max_m_s: float, a_along_m_s2: float, a_lateral_m_s2: float,
                            start_m_s: float = 0.0, end_m_s: float = 0.0) -> float:
    """Minimum time to fly the same path under the same limits: |v| <= v_max, |dv/dt| <= a_along and
    v^2 kappa <= a_lateral (curvature kappa from the path samples), from ``start_m_s`` to ``end_m_s``.

    The classic forward/backward pass over the speed limit curve; a lower bound for any speed planner
    on this path (it ignores the response time of the speed loop that ``t_rv_max`` allows for).
    """
    path = profile.position_ned_m
    if len(path) < 3:
        return 0.0
    ds = np.linalg.norm(np.diff(path, axis=0), axis=1)
    a, b, c = path[:-2], path[1:-1], path[2:]
    ab, bc, ca = (np.linalg.norm(b - a, axis=1), np.linalg.norm(c - b, axis=1), np.linalg.norm(a - c, axis=1))
    area2 = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    kappa = np.concatenate([[0.0], 2.0 * area2 / np.maximum(ab * bc * ca, 1e-12), [0.0]])  # Menger curvature
    v = np.minimum(v_max_m_s, np.sqrt(a_lateral_m_s2 / np.maximum(kappa, 1e-9)))
    v[0], v[-1] = min(v[0], start_m_s), min(v[-1], end_m_s)
    for i in range(1, len(v)):
        v[i] = min(v[i], math.sqrt(v[i - 1] ** 2 + 2.0 * a_along_m_s2 * ds[i - 1]))
    for i in range(len(v) - 2, -1, -1):
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2.0 * a_along_m_s2 * ds[i]))
    mean = np.maximum(0.5 * (v[:-1] + v[1:]), 1e-6)
    return float(np.sum(ds / mean))
