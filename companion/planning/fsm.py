"""The high-level state machine (paper section 4.3; original-code-notes section 1.4). Pure.

States: STRAIGHT (reference = the vehicle's projection on the segment, feed-forward = v_plan along
it), TURN (reference = closest point on the arc, feed-forward = V_turn tangent), HOVER (hold a point),
plus the POSITION and SPEED modes. Frame: world NED, metres.

Checkpoints are counted with unwrapped integers (``target_k``): waypoint = k mod N on a periodic
route, so laps never confuse "reached" flags. ``true_next_k`` is the next waypoint the vehicle must
physically come within ``checkpoint_clearance_m`` of; a stall turn continues only once its waypoint
was really reached, otherwise the vehicle hovers onto it first. A nearly straight waypoint (no arc, no
slowing: TurnKind.STRAIGHT) is passed through whether it was reached or not (the original hovered onto
it too; on a dense route that meant flying back to most of them).

Safety zones (too far cross-track, behind the segment start, off the arc) fall back to HOVER.
A non-periodic route ends in HOVER on its last waypoint, with ``finished`` set.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from companion.geometry import Vec3, as_vec3, norm, unit
from companion.messages import ControlMode, FsmState
from companion.planning.trajectory import TrajectoryPlan, TurnKind, planned_speed_m_s, turn_geometry


@dataclass(frozen=True, slots=True, kw_only=True)
class SafetyZones:
    """Thresholds of the safety zones; build from a profile's ``planner`` section with :meth:`from_profile`."""

    straight_cross_track_m: float = 1.0
    straight_behind_start_m: float = 1.0
    turn_radius_error_m: float = 1.0
    turn_altitude_error_m: float = 1.0
    turn_angle_back_rad: float = math.radians(5.0)

    @classmethod
    def from_profile(cls, profile) -> "SafetyZones":
        p = profile.planner
        return cls(straight_cross_track_m=p.straight_safety_cross_track_m,
                   straight_behind_start_m=p.straight_safety_behind_start_m,
                   turn_radius_error_m=p.turn_safety_radius_error_m,
                   turn_altitude_error_m=p.turn_safety_altitude_error_m,
                   turn_angle_back_rad=p.turn_safety_angle_back_rad)


@dataclass(frozen=True, slots=True)
class FsmMemory:
    """State carried between cycles."""

    state: FsmState
    target_k: int = 0
    true_next_k: int = 0
    hold_point_ned_m: Vec3 = (0.0, 0.0, 0.0)
    speed_command_ned_m_s: Vec3 = (0.0, 0.0, 0.0)
    finished: bool = False


@dataclass(frozen=True, slots=True)
class FsmOutput:
    """References for this cycle (before tilt feed-forward), plus what happened."""

    mode: ControlMode
    state: FsmState
    position_ned_m: Vec3
    velocity_ff_ned_m_s: Vec3
    planned_speed_m_s: float
    target_waypoint: int | None
    event: str | None = None


_ZERO: Vec3 = (0.0, 0.0, 0.0)


def start_trajectory(plan: TrajectoryPlan, position_ned_m: Vec3) -> FsmMemory:
    """Enter trajectory mode (original: ``activateTrajectoryControl``/``initSM``).

    The first segment is waypoint 0 -> 1. If the vehicle is not within the checkpoint clearance of
    waypoint 0 it first hovers onto it. A one-waypoint route hovers on it; an empty one holds position.
    """
    n = len(plan)
    if n == 0:
        return FsmMemory(FsmState.POSITION, hold_point_ned_m=tuple(position_ned_m))
    first = plan.waypoints[0].position_ned_m
    if n == 1:
        return FsmMemory(FsmState.HOVER, target_k=0, true_next_k=0, hold_point_ned_m=first)
    near = _distance(position_ned_m, first) <= plan.config.checkpoint_clearance_m
    if near:
        return FsmMemory(FsmState.STRAIGHT, target_k=1, true_next_k=1)
    return FsmMemory(FsmState.HOVER, target_k=1, true_next_k=0, hold_point_ned_m=first)


def carry_over(old: TrajectoryPlan, memory: FsmMemory, new: TrajectoryPlan) -> FsmMemory:
    """The same progress on ``new``, a re-plan of the route ``old`` was planned from (new settings, same route
    points): each checkpoint counter moves to the waypoint planned from the same route point (or the next one
    kept, if merging now drops it), on the same lap. A turn whose waypoint is no longer an arc is left as
    STRAIGHT (the straight's own checks then move on or hover). POSITION and SPEED modes do not use the plan."""
    if memory.state in (FsmState.POSITION, FsmState.SPEED) or len(old) == 0 or len(new) == 0:
        return memory
    sources = new.waypoints.columns["source_index"]

    def moved(k: int) -> int:
        if not old.periodic and k >= len(old):
            return len(new) + (k - len(old))  # past the end of an open route
        lap, index = divmod(k, len(old)) if old.periodic else (0, old.index(k))
        j = int(np.searchsorted(sources, old.waypoints[index].source_index))
        if j == len(new):  # merged into the closing waypoint
            return (lap + 1) * len(new) if new.periodic else len(new) - 1
        return lap * len(new) + j

    carried = replace(memory, target_k=moved(memory.target_k), true_next_k=moved(memory.true_next_k))
    if carried.state is FsmState.TURN:
        turn_old, turn_new = old.at(memory.target_k - 1), new.at(carried.target_k - 1)
        if turn_new.kind is not TurnKind.ARC or turn_new.source_index != turn_old.source_index:
            carried = replace(carried, state=FsmState.STRAIGHT)
    return carried


def position_mode(point_ned_m: Vec3) -> FsmMemory:
    """POSITION mode: hold ``point_ned_m`` with the full v_xy_max available to the position loop."""
    return FsmMemory(FsmState.POSITION, hold_point_ned_m=tuple(point_ned_m))


def speed_mode(velocity_ned_m_s: Vec3, altitude_hold_down_m: float) -> FsmMemory:
    """SPEED mode: track a horizontal velocity, hold the given altitude (NED down)."""
    return FsmMemory(FsmState.SPEED, hold_point_ned_m=(0.0, 0.0, altitude_hold_down_m),
                     speed_command_ned_m_s=(velocity_ned_m_s[0], velocity_ned_m_s[1], 0.0))


TRUE_CHECKPOINT_WINDOW = 16   # waypoints behind the target checked for "reached" each cycle (a dense route passes
                              # many straight-through ones unreached: the scan must not grow with them)


def _distance(a, b) -> float:
    return norm([float(x) - float(y) for x, y in zip(a, b)])


def _update_true_checkpoint(plan: TrajectoryPlan, memory: FsmMemory, position: np.ndarray) -> FsmMemory:
    """Advance ``true_next_k`` past every waypoint up to the current target that the vehicle is within clearance of."""
    clearance = plan.config.checkpoint_clearance_m
    reached = memory.true_next_k
    for k in range(max(memory.true_next_k, memory.target_k - TRUE_CHECKPOINT_WINDOW), memory.target_k + 1):
        if _distance(position, plan.at(k).position_ned_m) <= clearance:
            reached = k + 1
    if not plan.periodic:
        reached = min(reached, len(plan))
    if reached != memory.true_next_k:
        return replace(memory, true_next_k=reached)
    return memory


def _chain_tangent(plan: TrajectoryPlan, target_k: int, along_m: float) -> np.ndarray:
    """The direction of the feed-forward on the straight towards checkpoint ``target_k`` at ``along_m`` from its start.

    The segment's own direction, except at an end that is a nearly straight waypoint (TurnKind.STRAIGHT, no arc):
    there the tangent is the bisector of its two segments, and between the ends it turns evenly with the distance.
    A chain of them (a dense route's curve) is then flown as the smooth curve it stands for: the feed-forward turns
    continuously, and its derivative, the tilt feed-forward, is the curve's centripetal acceleration v^2 / R. With
    the segment's direction the feed-forward turned in steps at each waypoint; the filtered steps, clipped to the
    tilt feed-forward's acceleration limit, gave 0.55 of the 0.70 m/s^2 a dense spiral's 2 m centre needs, and the
    speed loop, making up the rest, carried the vehicle 0.1-0.15 m inside the curve (issue 13)."""
    target, start = plan.at(target_k), plan.at(target_k - 1)
    r = np.asarray(target.direction_in)
    if start.kind is not TurnKind.STRAIGHT and target.kind is not TurnKind.STRAIGHT:
        return r
    at_start = unit(np.asarray(start.direction_in) + r) if start.kind is TurnKind.STRAIGHT else r
    at_end = unit(r + np.asarray(target.direction_out)) if target.kind is TurnKind.STRAIGHT else r
    w = min(max(along_m / target.segment_length_m, 0.0), 1.0) if target.segment_length_m > 0.0 else 1.0
    return unit((1.0 - w) * at_start + w * at_end)


def _hover(memory: FsmMemory, point: Vec3, event: str | None = None) -> tuple[FsmMemory, str | None]:
    return replace(memory, state=FsmState.HOVER, hold_point_ned_m=tuple(float(c) for c in point)), event


def step(plan: TrajectoryPlan, memory: FsmMemory, position_ned_m: Vec3, velocity_ned_m_s: Vec3,
         zones: SafetyZones = SafetyZones()) -> tuple[FsmMemory, FsmOutput]:
    """One cycle of the state machine: transitions first, then the references of the resulting state."""
    position = np.asarray(position_ned_m, dtype=float)
    speed = norm(velocity_ned_m_s)
    event: str | None = None
    if memory.state in (FsmState.STRAIGHT, FsmState.TURN, FsmState.HOVER) and len(plan) > 0:
        memory = _update_true_checkpoint(plan, memory, position)

    for _ in range(4):  # at most a few transitions per cycle; each branch either outputs or changes state
        state = memory.state
        if state is FsmState.POSITION:
            return memory, FsmOutput(ControlMode.POSITION, state, memory.hold_point_ned_m, _ZERO, 0.0, None, event)
        if state is FsmState.SPEED:
            ref = (float(position[0]), float(position[1]), memory.hold_point_ned_m[2])
            return memory, FsmOutput(ControlMode.SPEED, state, ref, memory.speed_command_ned_m_s, 0.0, None, event)

        n = len(plan)
        if state is FsmState.HOVER:
            hold = memory.hold_point_ned_m
            if _distance(position, hold) <= plan.config.checkpoint_clearance_m:
                if not plan.periodic and memory.true_next_k >= n:
                    memory = replace(memory, finished=True)
                elif n > 1 and not memory.finished:
                    memory = replace(memory, state=FsmState.STRAIGHT)
                    continue
            return memory, FsmOutput(ControlMode.TRAJECTORY, state, hold, _ZERO, 0.0, plan.index(memory.target_k), event)

        if state is FsmState.STRAIGHT:
            target = plan.at(memory.target_k)
            p0 = np.asarray(plan.at(memory.target_k - 1).position_ned_m)
            r = np.asarray(target.direction_in)
            along = float(np.dot(position - p0, r))
            foot = p0 + along * r
            cross = norm(position - foot)
            if cross > zones.straight_cross_track_m:
                memory, event = _hover(memory, as_vec3(foot), f"safety: cross-track error {cross:.2f} m")
                continue
            if along < -zones.straight_behind_start_m:
                memory, event = _hover(memory, as_vec3(p0), f"safety: {-along:.2f} m behind the segment start")
                continue
            if along > target.straight_end_m:
                index = plan.index(memory.target_k)
                if not plan.periodic and index == n - 1:
                    memory, event = _hover(memory, target.position_ned_m, "route end: holding the last waypoint")
                    continue
                previous_k = memory.target_k
                memory = replace(memory, target_k=memory.target_k + 1)
                if target.kind is TurnKind.ARC:
                    memory = replace(memory, state=FsmState.TURN)
                    continue
                if memory.true_next_k > previous_k or target.kind is TurnKind.STRAIGHT:
                    # stays STRAIGHT on the next segment: the waypoint was reached, or it is one the route passes
                    # straight through at speed (a dense route's slight corner: missed by more than the clearance
                    # at 2 m/s, it once sent the vehicle back to hover onto each one, 427 s for a 154 s plan)
                    continue
                memory, event = _hover(memory, target.position_ned_m,
                                       f"waypoint {index} not reached yet: hovering onto it")
                continue
            v_plan = planned_speed_m_s(plan, memory.target_k, foot, speed)
            tangent = _chain_tangent(plan, memory.target_k, along)
            return memory, FsmOutput(ControlMode.TRAJECTORY, state, as_vec3(foot), as_vec3(v_plan * tangent), v_plan,
                                     plan.index(memory.target_k), event)

        if state is FsmState.TURN:
            turn_k = memory.target_k - 1
            wp = plan.at(turn_k)
            arc = turn_geometry(plan, turn_k)
            start, centre, normal = arc.start_ned_m, arc.centre_ned_m, arc.normal
            rel = position - centre
            out_of_plane = float(np.dot(rel, normal))
            in_plane = rel - out_of_plane * normal
            radius = norm(in_plane)
            start_vec = start - centre
            radial = in_plane / radius if radius > 1e-9 else unit(start_vec)
            swept = math.atan2(float(np.dot(np.cross(start_vec, radial), normal)), float(np.dot(start_vec, radial)))
            if swept < -zones.turn_angle_back_rad:
                memory, event = _hover(memory, wp.position_ned_m, "safety: behind the turn start")
                continue
            if abs(radius - wp.turn_radius_m) > zones.turn_radius_error_m:
                memory, event = _hover(memory, wp.position_ned_m, f"safety: {abs(radius - wp.turn_radius_m):.2f} m off the arc")
                continue
            if abs(out_of_plane) > zones.turn_altitude_error_m:
                memory, event = _hover(memory, wp.position_ned_m, f"safety: {abs(out_of_plane):.2f} m off the turn plane")
                continue
            if swept > wp.turn_angle_rad:
                memory = replace(memory, state=FsmState.STRAIGHT)
                continue
            reference = centre + wp.turn_radius_m * radial
            tangent = unit(np.cross(normal, radial))
            arc_speed = wp.arc_speed_m_s
            return memory, FsmOutput(ControlMode.TRAJECTORY, state, as_vec3(reference),
                                     as_vec3(arc_speed * tangent), arc_speed, plan.index(memory.target_k), event)
    # Transitions did not settle (not expected): the safe answer is to hover where the vehicle is.
    memory, event = _hover(memory, as_vec3(position), "state machine did not settle: hovering in place")
    return memory, FsmOutput(ControlMode.TRAJECTORY, FsmState.HOVER, memory.hold_point_ned_m, _ZERO, 0.0,
                             plan.index(memory.target_k) if len(plan) else None, event)
