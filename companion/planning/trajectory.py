"""Trajectory planning and the speed planner (paper sections 4.3-4.4; original-code-notes section 1).

Frame: world NED, metres. A route is a list of 3-D waypoints, periodic or not.

For every waypoint i with incoming direction r_in and outgoing direction r_out, the inner angle is
alpha = pi - acos(r_in . r_out) (pi = collinear, 0 = U-turn) and the turn radius is the circle tangent to
both segments whose closest point lies R_conf/2 from the waypoint::

    R = (R_conf/2) sin(alpha/2) / (1 - sin(alpha/2))

Sharp turns (R below the radius at ``turn_alpha_min``) are stall turns flown at ``v_stall_turn``
through the waypoint; nearly straight ones (R above the radius at ``turn_alpha_max``) get no arc.
Arcs are flown at V_turn = min(sqrt(R a_turn_max), segment speed limits).

The planned speed on a straight is the minimum over a forward pass (braking towards the next turns,
with the ``t_rv_max`` response-time margin) and a backward pass (accelerating away from the previous
turns), each a uniform-acceleration profile sqrt(V_turn^2 + 2 a_xy_max d).

Non-periodic routes: the original code planned every route as periodic and relied on the position
loop to stop at the end. Here the first and last waypoints of a non-periodic route are planned as
stop points (speed ``v_stall_turn``, no arc) and neither pass looks past the ends, so the vehicle
decelerates onto the last waypoint and holds it.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from companion.geometry import Vec3, as_vec3

# Forward-pass early exit: stop looking ahead once the margin exceeds this many braking distances
# (the original code's heuristic, exit = 10 v^2 / (2 a)).
_LOOKAHEAD_EXIT_FACTOR = 10.0


class TurnKind(enum.Enum):
    """How the vehicle passes a waypoint."""

    ARC = "arc"            # circular arc at V_turn, tangent to both segments
    STALL = "stall"        # sharp turn: slow to v_stall_turn and really reach the waypoint
    STRAIGHT = "straight"  # nearly collinear: no arc, keep speed
    END = "end"            # first or last waypoint of a non-periodic route: stop point
    SINGLE = "single"      # a one-waypoint route: hover there


class PlanStatus(enum.Enum):
    """Result of planning, in the manner of ruckig's Result."""

    OK = "ok"
    EMPTY = "empty"


@dataclass(frozen=True, slots=True, kw_only=True)
class PlannerConfig:
    """Parameters of the planner, in SI units. Build from a profile with :meth:`from_profile`."""

    r_conf_m: float
    checkpoint_clearance_m: float
    turn_radius_min_m: float
    turn_radius_max_m: float
    v_at_max_m_s: float
    v_at_z_max_m_s: float
    v_stall_turn_m_s: float
    a_xy_max_m_s2: float
    a_turn_max_m_s2: float
    t_rv_max_s: float
    lookahead_waypoints: int = 5

    @classmethod
    def from_profile(cls, profile) -> "PlannerConfig":  # profile: profiles.schema.Profile
        env, planner = profile.envelope, profile.planner
        return cls(
            r_conf_m=env.r_conf_m,
            checkpoint_clearance_m=planner.checkpoint_clearance_m,
            turn_radius_min_m=turn_radius_m(planner.turn_alpha_min_rad, env.r_conf_m),
            turn_radius_max_m=turn_radius_m(planner.turn_alpha_max_rad, env.r_conf_m),
            v_at_max_m_s=env.v_at_max_m_s,
            v_at_z_max_m_s=env.v_at_z_max_m_s,
            v_stall_turn_m_s=env.v_stall_turn_m_s,
            a_xy_max_m_s2=env.a_xy_max_m_s2,
            a_turn_max_m_s2=env.a_turn_m_s2,
            t_rv_max_s=env.t_rv_max_s,
            lookahead_waypoints=planner.lookahead_waypoints,
        )


@dataclass(frozen=True, slots=True, kw_only=True)
class PlannedWaypoint:
    """A waypoint with everything the state machine and the speed planner need.

    ``segment_length_m`` and ``direction_in`` describe the segment that ends here; ``straight_end_m``
    is the along-track distance on that segment where STRAIGHT ends (turn entry); ``turn_start_m`` the
    distance from the waypoint to the arc's tangent points (0 without an arc).
    """

    position_ned_m: Vec3
    source_index: int
    segment_length_m: float
    straight_end_m: float
    direction_in: Vec3
    direction_out: Vec3
    inner_angle_rad: float
    kind: TurnKind
    turn_radius_m: float | None
    turn_speed_m_s: float
    turn_normal: Vec3
    turn_start_m: float

    @property
    def turn_angle_rad(self) -> float:
        """Heading change through the turn, pi - alpha."""
        return math.pi - self.inner_angle_rad


@dataclass(frozen=True, slots=True)
class TrajectoryPlan:
    """A planned route: waypoints (after merging those closer than R_conf) and the planner settings."""

    waypoints: tuple[PlannedWaypoint, ...]
    periodic: bool
    config: PlannerConfig
    removed_indices: tuple[int, ...] = ()
    status: PlanStatus = PlanStatus.OK

    def __len__(self) -> int:
        return len(self.waypoints)

    def index(self, k: int) -> int:
        """Waypoint index of the unwrapped checkpoint counter k (wraps if periodic, clamps otherwise)."""
        n = len(self.waypoints)
        if self.periodic:
            return k % n
        return min(max(k, 0), n - 1)

    def at(self, k: int) -> PlannedWaypoint:
        return self.waypoints[self.index(k)]


def turn_radius_m(inner_angle_rad: float, r_conf_m: float) -> float:
    """Turn radius passing R_conf/2 from the waypoint: (R_conf/2) sin(a/2) / (1 - sin(a/2)); inf if collinear."""
    half_sine = math.sin(inner_angle_rad / 2.0)
    if half_sine >= 1.0 - 1e-12:
        return math.inf
    return (r_conf_m / 2.0) * half_sine / (1.0 - half_sine)


def segment_speed_limit_m_s(direction: np.ndarray | Sequence[float], v_xy_m_s: float, v_z_m_s: float) -> float:
    """Largest speed along ``direction`` whose horizontal part is <= v_xy and vertical part <= v_z."""
    horizontal = math.hypot(direction[0], direction[1])
    vertical = abs(direction[2])
    limit = math.inf
    if horizontal > 1e-12:
        limit = v_xy_m_s / horizontal
    if vertical > 1e-12:
        limit = min(limit, v_z_m_s / vertical)
    return limit


def _merge_close_waypoints(points: list[np.ndarray], indices: list[int], periodic: bool,
                           r_conf_m: float) -> tuple[list[np.ndarray], list[int], list[int]]:
    """Delete waypoints closer than R_conf to their predecessor; waypoint 0 is always kept.

    One pass (linear in the number of waypoints): a waypoint too close to the last one kept is dropped; an
    open route keeps its destination, dropping the kept waypoints before it instead; a periodic route drops
    its last waypoints while they are too close to waypoint 0 (the closing segment)."""
    if len(points) < 2:
        return points, indices, []
    kept_points, kept_indices, removed = [points[0]], [indices[0]], []

    def too_close(a, b) -> bool:
        return math.dist(a, b) < r_conf_m

    last = len(points) - 1
    for j in range(1, len(points)):
        p = points[j]
        if not periodic and j == last:
            while len(kept_points) >= 2 and too_close(p, kept_points[-1]):
                kept_points.pop()
                removed.append(kept_indices.pop())
            if too_close(p, kept_points[-1]):
                removed.append(indices[j])      # only waypoint 0 is left and the destination is on it
                continue
        elif too_close(p, kept_points[-1]):
            removed.append(indices[j])
            continue
        kept_points.append(p)
        kept_indices.append(indices[j])
    if periodic:
        while len(kept_points) >= 2 and too_close(kept_points[0], kept_points[-1]):
            kept_points.pop()
            removed.append(kept_indices.pop())
    return kept_points, kept_indices, removed


def plan_trajectory(waypoints_ned_m: Sequence[Sequence[float]], periodic: bool, config: PlannerConfig) -> TrajectoryPlan:
    """Plan turns and turn speeds for a route (original: ``planify_trajectory``).

    Parameters
    ----------
    waypoints_ned_m : sequence of (north, east, down) in metres
    periodic : whether the route closes (last waypoint -> first) and repeats
    config : planner parameters
    """
    points = [np.asarray(p, dtype=float) for p in waypoints_ned_m]
    for i, point in enumerate(points):
        if point.shape != (3,) or not np.all(np.isfinite(point)):
            raise ValueError(f"waypoint {i} must be three finite numbers, got {waypoints_ned_m[i]!r}")
    if not points:
        return TrajectoryPlan((), periodic, config, (), PlanStatus.EMPTY)
    points, indices, removed = _merge_close_waypoints(points, list(range(len(points))), periodic, config.r_conf_m)
    n = len(points)
    zero = (0.0, 0.0, 0.0)
    if n == 1:
        single = PlannedWaypoint(position_ned_m=as_vec3(points[0]), source_index=indices[0], segment_length_m=0.0,
                                 straight_end_m=0.0, direction_in=zero, direction_out=zero, inner_angle_rad=math.pi,
                                 kind=TurnKind.SINGLE, turn_radius_m=None, turn_speed_m_s=0.0, turn_normal=zero,
                                 turn_start_m=0.0)
        return TrajectoryPlan((single,), periodic, config, tuple(removed))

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
            cosine = float(np.clip(np.dot(r_in, r_out), -1.0, 1.0))
            alpha = math.pi - math.acos(cosine)
            cross = np.cross(r_in, r_out)
            cross_norm = float(np.linalg.norm(cross))
            normal = cross / cross_norm if cross_norm > 1e-12 else np.zeros(3)
            radius = turn_radius_m(alpha, config.r_conf_m)
            if radius < config.turn_radius_min_m:
                kind, turn_radius, speed = TurnKind.STALL, None, config.v_stall_turn_m_s
                straight_end, turn_start = length_in - config.r_conf_m, 0.0
            elif radius > config.turn_radius_max_m or cross_norm <= 1e-12:
                kind, turn_radius, speed = TurnKind.STRAIGHT, None, min(v_in, v_out)
                straight_end, turn_start = length_in - config.r_conf_m, 0.0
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
            turn_normal=as_vec3(normal), turn_start_m=turn_start))
    return TrajectoryPlan(tuple(planned), periodic, config, tuple(removed))


@dataclass(frozen=True, slots=True)
class TurnGeometry:
    """The arc of an ARC waypoint: where it starts, its centre and the unit normal of its plane."""

    start_ned_m: np.ndarray
    centre_ned_m: np.ndarray
    normal: np.ndarray


def turn_geometry(plan: TrajectoryPlan, turn_k: int) -> TurnGeometry:
    """Arc of the ARC waypoint at checkpoint counter ``turn_k`` (the state machine and the speed profile share it)."""
    wp = plan.at(turn_k)
    r_in = np.asarray(wp.direction_in)
    normal = np.asarray(wp.turn_normal)
    start = np.asarray(plan.at(turn_k - 1).position_ned_m) + wp.straight_end_m * r_in
    return TurnGeometry(start, start + wp.turn_radius_m * np.cross(normal, r_in), normal)


def planned_speed_m_s(plan: TrajectoryPlan, target_k: int, point_ned_m: Sequence[float], speed_m_s: float) -> float:
    """Planned along-track speed on the straight towards checkpoint ``target_k`` (original: ``obtainPlannedSpeed``).

    Parameters
    ----------
    plan : the planned route
    target_k : unwrapped checkpoint counter of the segment's end waypoint
    point_ned_m : the vehicle's projection onto the current segment (not the vehicle position)
    speed_m_s : the vehicle's current speed (norm of the estimated velocity)
    """
    cfg = plan.config
    n = len(plan)
    target = plan.at(target_k)
    point = np.asarray(point_ned_m, dtype=float)
    speed = abs(speed_m_s)
    accel = cfg.a_xy_max_m_s2
    v_plan = segment_speed_limit_m_s(target.direction_in, cfg.v_at_max_m_s, cfg.v_at_z_max_m_s)
    exit_margin_m = _LOOKAHEAD_EXIT_FACTOR * speed * speed / (2.0 * accel)

    def profile(turn_speed: float, margin_m: float) -> float:
        if margin_m < 0.0:
            return turn_speed
        return math.sqrt(turn_speed * turn_speed + 2.0 * accel * margin_m)

    # Forward pass: brake in time for the coming turns, with the response-time margin.
    distance = 0.0
    for step in range(cfg.lookahead_waypoints):
        k = target_k + step
        if not plan.periodic and k > n - 1:
            break
        wp = plan.at(k)
        if step == 0:
            distance = float(np.linalg.norm(np.asarray(wp.position_ned_m) - point))
        else:
            distance += wp.segment_length_m
        margin = distance - wp.turn_start_m - cfg.t_rv_max_s * speed
        v_plan = min(v_plan, profile(wp.turn_speed_m_s, margin))
        if margin > exit_margin_m:
            break

    # Backward pass: accelerate away from the previous turns no faster than a_xy_max allows.
    distance = 0.0
    for step in range(cfg.lookahead_waypoints):
        k = target_k - 1 - step
        if not plan.periodic and k < 0:
            break
        wp = plan.at(k)
        if step == 0:
            distance = float(np.linalg.norm(np.asarray(wp.position_ned_m) - point))
        else:
            distance += plan.at(k + 1).segment_length_m
        margin = distance - wp.turn_start_m
        v_plan = min(v_plan, profile(wp.turn_speed_m_s, margin))
        if margin > exit_margin_m:
            break
    return v_plan
