"""Trajectory planning and the speed planner (paper sections 4.3-4.4; original-code-notes section 1).

Frame: world NED, metres. A route is a list of 3-D waypoints, periodic or not.

For every waypoint i with incoming direction r_in and outgoing direction r_out, the inner angle is
alpha = pi - acos(r_in . r_out) (pi = collinear, 0 = U-turn) and the turn radius is the circle tangent to
both segments whose closest point lies R_conf/2 from the waypoint::

    R = (R_conf/2) sin(alpha/2) / (1 - sin(alpha/2))

Sharp turns (R below the radius at ``turn_alpha_min``) are stall turns flown at ``v_stall_turn``
through the waypoint; nearly straight ones (R above the radius at ``turn_alpha_max``) get no arc and are
passed at most at sqrt(R_c a_turn_max), R_c the circle through them and their neighbours (a dense route's curve);
the state machine moves onto the next segment at such a waypoint itself, and a chain of them is flown as one smooth
curve (the feed-forward turns along it: fsm._chain_tangent).
Arcs are flown at V_turn = min(sqrt(R a_turn_max), segment speed limits).

The planned speed on a straight is the minimum over a forward pass (braking towards the next turns,
with the speed loop's lag as a margin: :func:`braking_lag_s`) and a backward pass (accelerating away from the previous
turns, optionally taken ahead of the vehicle by the speed reference's lag: :func:`acceleration_lead_s`), each a
uniform-acceleration profile sqrt(V_turn^2 + 2 a_xy_max d).

Non-periodic routes: the original code planned every route as periodic and relied on the position
loop to stop at the end. Here the first and last waypoints of a non-periodic route are planned as
stop points (speed ``v_stall_turn``, no arc) and neither pass looks past the ends, so the vehicle
decelerates onto the last waypoint and holds it.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Generator, Sequence

import numpy as np

from companion.geometry import Vec3, as_vec3, norm
from companion.slices import finish

# Forward-pass early exit: stop looking ahead once the margin exceeds this many braking distances
# (the original code's heuristic, exit = 10 v^2 / (2 a)).
_LOOKAHEAD_EXIT_FACTOR = 10.0


class TurnKind(enum.Enum):
    """How the vehicle passes a waypoint."""

    ARC = "arc"            # circular arc at V_turn, tangent to both segments
    STALL = "stall"        # sharp turn: slow to v_stall_turn and really reach the waypoint
    STRAIGHT = "straight"  # nearly collinear: no arc, flown through at the speed its neighbours' circle allows
    END = "end"            # first or last waypoint of a non-periodic route: stop point
    SINGLE = "single"      # a one-waypoint route: hover there


class PlanStatus(enum.Enum):
    """Result of planning, in the manner of ruckig's Result."""

    OK = "ok"
    EMPTY = "empty"


def braking_lag_s(t_rv_max_s: float, margin) -> float:
    """The time the speed planner's forward pass brakes early, at the current speed, for the speed loop's lag
    (``margin``: profiles.schema.BrakingMargin).

    The paper (section 4.4) adds t_rv_max v, the distance flown during the speed loop's response time, to every
    braking distance: what a step of the reference needs. But the planner never asks for a step: it plans a
    uniform deceleration, and a first-order loop follows a ramp with a constant lag of its time constant, which
    for a 95 % response time t_rv_max is t_rv_max / 3 (this project's filters define a response time so:
    original-code-notes section 4). Braking t_rv_max v early counts the loop's response three times over; on
    the Table 1 polygons it made the plan 1.18-1.30 times the time-optimal lap (docs/results.md). With no margin
    (``none``) the controller answers for the lag: its speed reference follows a deceleration at once (the
    reference model shapes accelerations only) and the tilt feed-forward leads it."""
    from profiles.schema import BrakingMargin
    return {BrakingMargin.NONE: 0.0, BrakingMargin.LAG: t_rv_max_s / 3.0}.get(margin, t_rv_max_s)


def stall_braking_lag_s(t_rv_max_s: float, margin) -> float:
    """How long early the forward pass brakes for a stall turn: the speed loop's lag (t_rv_max / 3) whatever the
    profile's ``braking_margin``. Arriving late at an arc the vehicle flies it a little fast; at a stall turn the state
    machine turns R_conf short of the waypoint and the vehicle must be at v_stall_turn by then (``ardrone2`` with no
    margin turned at 0.64 m/s, and passed its stall turns at 0.42-0.58 m/s against v_stall_turn 0.25)."""
    from profiles.schema import BrakingMargin
    return max(braking_lag_s(t_rv_max_s, margin), braking_lag_s(t_rv_max_s, BrakingMargin.LAG))


def acceleration_lead_s(reference_tr_s: float | None, lead) -> float:
    """How far ahead, in time at the current speed, the speed planner's backward pass takes the planned speed
    (``lead``: profiles.schema.AccelerationLead; ``reference_tr_s``: control.speed_reference_tr_s).

    The speed reference model (companion/control/cascade.py) puts the speed loop's reference behind a planned
    acceleration on purpose, so that the loop's integral does not wind up and carry the vehicle past v_at_max;
    a first-order model with the 95 % response time tr follows a ramp tr / 3 behind (exp(-3) = 5 %). But the
    planned speed is a function of position: a vehicle that lags a planned acceleration is where the plan asks
    for less, its tilt feed-forward (the plan's rate of change as flown) is smaller, and it falls further behind;
    on the Table 1 square (``ardrone2``, tr 0.9 s) the lap lost 6.7 s of its 86 s accelerating away from its
    corners. Taken tr / 3 x v ahead, the plan makes up for the model's own lag. The ideal flight
    (speed_profile) is the plan without the lead: it is what the lagging vehicle flies."""
    from profiles.schema import AccelerationLead
    return reference_tr_s / 3.0 if lead is AccelerationLead.REFERENCE and reference_tr_s is not None else 0.0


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
    braking_lag_s: float       # the forward pass brakes this long early at the current speed (see from_profile)
    stall_braking_lag_s: float = 0.0   # ... and at least this long for a stall turn (:func:`stall_braking_lag_s`)
    accel_lead_s: float = 0.0  # the backward pass plans this far ahead at the current speed (acceleration_lead_s)
    lookahead_waypoints: int = 5

    @property
    def stall_lag_s(self) -> float:
        """The forward pass's braking lag before a stall turn: never less than before any other turn."""
        return max(self.stall_braking_lag_s, self.braking_lag_s)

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
            braking_lag_s=braking_lag_s(env.t_rv_max_s, planner.braking_margin),
            stall_braking_lag_s=stall_braking_lag_s(env.t_rv_max_s, planner.braking_margin),
            accel_lead_s=acceleration_lead_s(profile.control.speed_reference_tr_s, planner.acceleration_lead),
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
    # the whole route's limits (:func:`_whole_route_speeds`): at most V_turn, lower where what follows cannot be
    # braked for (entry) or what came before cannot be accelerated from (exit) over the polyline between
    entry_speed_m_s: float
    exit_speed_m_s: float
    # the along-track limit on the segment that ends here (:func:`_segment_speeds`)
    segment_speed_m_s: float

    @property
    def arc_speed_m_s(self) -> float:
        """The speed its arc is flown at: V_turn, or less where the route around it asks (entry, exit)."""
        return min(self.entry_speed_m_s, self.exit_speed_m_s)

    @property
    def braked_for_m(self) -> float:
        """How far before the waypoint its turn speed is to be reached: the arc's start, or for a stall turn the end
        of the straight, R_conf short, where the state machine turns onto the next leg (the original braked for the
        waypoint itself, and its t_rv_max margin had the vehicle slow by then; without that margin it turned there
        at sqrt(v_stall^2 + 2 a R_conf), 0.42-0.58 m/s against v_stall_turn 0.25)."""
        return self.segment_length_m - self.straight_end_m if self.kind is TurnKind.STALL else self.turn_start_m

    @property
    def turn_angle_rad(self) -> float:
        """Heading change through the turn, pi - alpha."""
        return math.pi - self.inner_angle_rad


_KINDS = tuple(TurnKind)
_VECTORS = ("position_ned_m", "direction_in", "direction_out", "turn_normal")
_SCALARS = ("segment_length_m", "straight_end_m", "inner_angle_rad", "turn_radius_m", "turn_speed_m_s", "turn_start_m",
            "entry_speed_m_s", "exit_speed_m_s", "segment_speed_m_s")


class WaypointTable(Sequence[PlannedWaypoint]):
    """A plan's waypoints as columns of arrays (``columns``: each :class:`PlannedWaypoint` field, ``kind`` as the
    index into TurnKind, ``turn_radius_m`` NaN for None), read as a sequence of PlannedWaypoint built on access.

    A long route is a few arrays rather than tens of thousands of objects: planning it is array operations,
    and the garbage collector has nothing to walk (building 10,000 waypoint objects in flight triggered
    20 ms full collections, which stalled control cycles)."""

    __slots__ = ("columns", "_recent")

    def __init__(self, columns: dict[str, np.ndarray]) -> None:
        self.columns = columns
        self._recent: dict[int, PlannedWaypoint] = {}   # the few waypoints each cycle reads, built once

    @classmethod
    def of(cls, waypoints: Sequence[PlannedWaypoint]) -> "WaypointTable":
        n = len(waypoints)
        columns = {name: np.array([getattr(w, name) for w in waypoints], dtype=float).reshape(n, 3) for name in _VECTORS}
        columns |= {name: np.array([getattr(w, name) for w in waypoints], dtype=float) for name in _SCALARS
                    if name != "turn_radius_m"}
        columns["turn_radius_m"] = np.array([np.nan if w.turn_radius_m is None else w.turn_radius_m for w in waypoints],
                                            dtype=float)
        columns["source_index"] = np.array([w.source_index for w in waypoints], dtype=np.int64)
        columns["kind"] = np.array([_KINDS.index(w.kind) for w in waypoints], dtype=np.int8)
        return cls(columns)

    def __len__(self) -> int:
        return len(self.columns["source_index"])

    def kind_is(self, kind: TurnKind) -> np.ndarray:
        """Per waypoint: whether it is passed as ``kind``."""
        return self.columns["kind"] == _KINDS.index(kind)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"waypoint {i} of {n}")
        i = int(i) % n
        cached = self._recent.get(i)
        if cached is None:
            if len(self._recent) >= 64:
                self._recent.clear()
            c = self.columns
            radius = float(c["turn_radius_m"][i])
            cached = self._recent[i] = PlannedWaypoint(
                position_ned_m=tuple(c["position_ned_m"][i].tolist()), source_index=int(c["source_index"][i]),
                segment_length_m=float(c["segment_length_m"][i]), straight_end_m=float(c["straight_end_m"][i]),
                direction_in=tuple(c["direction_in"][i].tolist()), direction_out=tuple(c["direction_out"][i].tolist()),
                inner_angle_rad=float(c["inner_angle_rad"][i]), kind=_KINDS[int(c["kind"][i])],
                turn_radius_m=None if math.isnan(radius) else radius, turn_speed_m_s=float(c["turn_speed_m_s"][i]),
                turn_normal=tuple(c["turn_normal"][i].tolist()), turn_start_m=float(c["turn_start_m"][i]),
                entry_speed_m_s=float(c["entry_speed_m_s"][i]), exit_speed_m_s=float(c["exit_speed_m_s"][i]),
                segment_speed_m_s=float(c["segment_speed_m_s"][i]))
        return cached

    def __eq__(self, other) -> bool:
        if not isinstance(other, WaypointTable):
            return NotImplemented
        return self.columns.keys() == other.columns.keys() and all(
            np.array_equal(v, other.columns[k], equal_nan=True) for k, v in self.columns.items())

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return f"WaypointTable({len(self)} waypoints)"


@dataclass(frozen=True, slots=True, eq=True)
class TrajectoryPlan:
    """A planned route: waypoints (after merging those closer than R_conf) and the planner settings."""

    waypoints: WaypointTable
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


def _merge_steps(points: Sequence, indices: Sequence[int], periodic: bool, r_conf_m: float,
                 slice_points: int = 2048) -> Generator[None, None, tuple[list, list[int], list[int]]]:
    """:func:`_merge_close_waypoints`, yielding every ``slice_points`` points (see :func:`plan_trajectory_steps`)."""
    if len(points) < 2:
        return points, indices, []
    kept_points, kept_indices, removed = [points[0]], [indices[0]], []

    def too_close(a, b) -> bool:
        return math.dist(a, b) < r_conf_m

    last = len(points) - 1
    for j in range(1, len(points)):
        if j % slice_points == 0:
            yield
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


def _merge_close_waypoints(points: list, indices: list[int], periodic: bool,
                           r_conf_m: float) -> tuple[list, list[int], list[int]]:
    """Delete waypoints closer than R_conf to their predecessor; waypoint 0 is always kept.

    One pass (linear in the number of waypoints): a waypoint too close to the last one kept is dropped; an
    open route keeps its destination, dropping the kept waypoints before it instead; a periodic route drops
    its last waypoints while they are too close to waypoint 0 (the closing segment)."""
    return finish(_merge_steps(points, indices, periodic, r_conf_m))


def segment_speed_limits_m_s(directions: np.ndarray, v_xy_m_s: float, v_z_m_s: float) -> np.ndarray:
    """:func:`segment_speed_limit_m_s` of each row of ``directions``."""
    horizontal = np.hypot(directions[:, 0], directions[:, 1])
    vertical = np.abs(directions[:, 2])
    with np.errstate(divide="ignore"):
        limit = np.where(horizontal > 1e-12, v_xy_m_s / np.where(horizontal > 1e-12, horizontal, 1.0), np.inf)
        return np.where(vertical > 1e-12, np.minimum(limit, v_z_m_s / np.where(vertical > 1e-12, vertical, 1.0)),
                        limit)


def _plan_slice(points: np.ndarray, indices: np.ndarray, lo: int, hi: int, periodic: bool, config: PlannerConfig,
                columns: dict[str, np.ndarray]) -> None:
    """Plan waypoints ``lo:hi`` of the merged route ``points`` (n >= 2) into ``columns`` (a WaypointTable's);
    each waypoint depends on its two neighbours only."""
    n = len(points)
    i = np.arange(lo, hi)
    p1 = points[lo:hi]
    has_in = np.full(len(i), True) if periodic else i > 0
    has_out = np.full(len(i), True) if periodic else i < n - 1
    delta_in = p1 - points[(i - 1) % n]
    delta_out = points[(i + 1) % n] - p1
    length_in = np.where(has_in, np.linalg.norm(delta_in, axis=1), 0.0)
    length_out = np.linalg.norm(delta_out, axis=1)
    r_in = np.where(has_in[:, None], delta_in / np.where(length_in > 0.0, length_in, 1.0)[:, None], 0.0)
    r_out = np.where(has_out[:, None], delta_out / np.where(length_out > 0.0, length_out, 1.0)[:, None], 0.0)
    v_in = np.where(has_in, segment_speed_limits_m_s(r_in, config.v_at_max_m_s, config.v_at_z_max_m_s), np.inf)
    v_out = np.where(has_out, segment_speed_limits_m_s(r_out, config.v_at_max_m_s, config.v_at_z_max_m_s), np.inf)

    interior = has_in & has_out
    cross = np.cross(r_in, r_out)
    cross_norm = np.linalg.norm(cross, axis=1)
    # pi - acos(r_in . r_out), as the angle between -r_in and r_out: atan2 keeps full precision near a reversal
    # and a straight line, where acos loses half the digits (1.5e-8 rad from one ulp of the cosine)
    alpha = np.where(interior, np.arctan2(cross_norm, -np.sum(r_in * r_out, axis=1)), math.pi)
    normal = np.where((interior & (cross_norm > 1e-12))[:, None],
                      cross / np.where(cross_norm > 1e-12, cross_norm, 1.0)[:, None], 0.0)
    half_sine = np.sin(alpha / 2.0)
    with np.errstate(divide="ignore"):
        radius = np.where(half_sine >= 1.0 - 1e-12, np.inf,
                          (config.r_conf_m / 2.0) * half_sine / np.where(half_sine < 1.0, 1.0 - half_sine, 1.0))
    stall = interior & (radius < config.turn_radius_min_m)
    straight = interior & ~stall & ((radius > config.turn_radius_max_m) | (cross_norm <= 1e-12))
    arc = interior & ~stall & ~straight
    turn_start = np.where(arc, (np.where(arc, radius, 0.0) + config.r_conf_m / 2.0) * np.cos(alpha / 2.0), 0.0)
    # where the state machine turns onto the next segment: an arc's start; a stall turn R_conf short of its waypoint
    # (the paper's checkpoint); a nearly straight waypoint at itself: R_conf short, on a dense route's 0.3 m legs the
    # vehicle was always on the segment ahead, whose direction pulled it inside the curve (issue 13)
    straight_end = np.where(arc, length_in - turn_start,
                            np.where(straight, length_in, np.where(interior, length_in - config.r_conf_m,
                                     np.where(has_in, np.maximum(length_in - config.r_conf_m, 0.0), 0.0))))
    # A nearly straight waypoint has no arc, but a chain of them (a dense route) is a curve: the circle through
    # it and its neighbours (|previous - next| / (2 sin inner angle)) bounds its speed as an arc's radius does.
    chord = np.linalg.norm(points[(i + 1) % n] - points[(i - 1) % n], axis=1)
    sine = np.sin(alpha)
    with np.errstate(divide="ignore", invalid="ignore"):
        through = np.where(sine > 1e-9, chord / (2.0 * np.where(sine > 1e-9, sine, 1.0)), np.inf)
    circle = np.where(arc, radius, np.where(straight, through, 0.0))
    circle_speed = np.minimum(np.sqrt(circle * config.a_turn_max_m_s2), np.minimum(v_in, v_out))
    speed = np.where(arc | straight, circle_speed, config.v_stall_turn_m_s)
    kinds = np.where(arc, _KINDS.index(TurnKind.ARC), np.where(straight, _KINDS.index(TurnKind.STRAIGHT), np.where(
        stall, _KINDS.index(TurnKind.STALL), _KINDS.index(TurnKind.END))))
    rows = slice(lo, hi)
    for name, value in (("position_ned_m", p1), ("direction_in", r_in), ("direction_out", r_out),
                        ("turn_normal", normal), ("segment_length_m", length_in), ("straight_end_m", straight_end),
                        ("inner_angle_rad", alpha), ("turn_radius_m", np.where(arc, radius, np.nan)),
                        ("turn_speed_m_s", speed), ("turn_start_m", turn_start), ("kind", kinds),
                        ("source_index", indices[lo:hi])):
        columns[name][rows] = value


def plan_trajectory_steps(waypoints_ned_m: Sequence[Sequence[float]], periodic: bool, config: PlannerConfig,
                          slice_waypoints: int = 32) -> Generator[None, None, TrajectoryPlan]:
    """:func:`plan_trajectory` in slices: a generator that yields after each slice of about ``slice_waypoints``
    waypoints and returns the plan (``StopIteration.value``). A flight re-plans a long route this way between
    control cycles (``Clock.run_steps``) rather than stalling one; :func:`companion.slices.finish` drives it in one go."""
    chunks: list[np.ndarray] = []
    for lo in range(0, len(waypoints_ned_m), 4 * slice_waypoints):
        if lo:
            yield
        chunk = waypoints_ned_m[lo:lo + 4 * slice_waypoints]
        try:
            array = np.asarray(chunk, dtype=float)
            valid = array.shape == (len(chunk), 3) and bool(np.all(np.isfinite(array)))
        except (ValueError, TypeError):
            valid = False
        if not valid:
            for i, point in enumerate(chunk, start=lo):
                try:
                    ok = np.shape(point) == (3,) and bool(np.all(np.isfinite(np.asarray(point, dtype=float))))
                except (ValueError, TypeError):
                    ok = False
                if not ok:
                    raise ValueError(f"waypoint {i} must be three finite numbers, got {point!r}")
        chunks.append(array)
    if not chunks:
        return TrajectoryPlan(WaypointTable.of([]), periodic, config, (), PlanStatus.EMPTY)
    points = np.concatenate(chunks)
    gaps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    closing = periodic and len(points) > 1 and math.dist(points[0], points[-1]) < config.r_conf_m
    removed: list[int] = []
    indices = np.arange(len(points))
    if np.any(gaps < config.r_conf_m) or closing:  # only then the one-pass merge, point by point
        _, kept, removed = yield from _merge_steps(points, range(len(points)), periodic, config.r_conf_m,
                                                   slice_points=4 * slice_waypoints)
        indices = np.asarray(kept, dtype=np.int64)
        points = points[indices]
    n = len(points)
    if n == 1:
        zero = (0.0, 0.0, 0.0)
        single = PlannedWaypoint(position_ned_m=as_vec3(points[0]), source_index=int(indices[0]), segment_length_m=0.0,
                                 straight_end_m=0.0, direction_in=zero, direction_out=zero, inner_angle_rad=math.pi,
                                 kind=TurnKind.SINGLE, turn_radius_m=None, turn_speed_m_s=0.0, turn_normal=zero,
                                 turn_start_m=0.0, entry_speed_m_s=0.0, exit_speed_m_s=0.0, segment_speed_m_s=0.0)
        return TrajectoryPlan(WaypointTable.of([single]), periodic, config, tuple(int(i) for i in removed))
    columns = {name: np.empty((n, 3)) for name in _VECTORS} | {name: np.empty(n) for name in _SCALARS}
    columns |= {"source_index": np.empty(n, dtype=np.int64), "kind": np.empty(n, dtype=np.int8)}
    for lo in range(0, n, slice_waypoints):
        yield
        _plan_slice(points, indices, lo, min(lo + slice_waypoints, n), periodic, config, columns)
    yield
    columns["entry_speed_m_s"], columns["exit_speed_m_s"] = _whole_route_speeds(columns, periodic, config)
    columns["segment_speed_m_s"] = _segment_speeds(columns, periodic, config)
    return TrajectoryPlan(WaypointTable(columns), periodic, config, tuple(int(i) for i in removed))


def braked_for_m(columns: dict[str, np.ndarray]) -> np.ndarray:
    """:attr:`PlannedWaypoint.braked_for_m` of every waypoint of a plan's columns (``WaypointTable.columns``)."""
    return np.where(columns["kind"] == _KINDS.index(TurnKind.STALL), columns["segment_length_m"]
                    - columns["straight_end_m"], columns["turn_start_m"])


def _segment_speeds(columns: dict[str, np.ndarray], periodic: bool, config: PlannerConfig) -> np.ndarray:
    """The along-track speed limit on each segment (the one into waypoint k): v_at_max and v_at_z_max along its
    direction, and where an end of it is a nearly straight waypoint (a chain of them is a curve: a dense route)
    also the circle speed sqrt(R a_turn_max) of that end, the faster of the two where both are. The polyline
    there stands for the curve through its waypoints: limited at its vertices only, the plan (and the
    acceleration lead, which reads it ahead) sped up between them, and a dense spiral's centre (R 2 m) was flown
    at 1.5-1.6 m/s against 1.2-1.3, 1.1 m/s^2 of lateral acceleration against a_turn_max 0.7, faster than the
    time-optimal flight on those limits (issue 13). Where neither end is nearly straight (an arc, a stall turn,
    an open route's end) the turn has its own speed and the leg none but the segment's."""
    limit = segment_speed_limits_m_s(columns["direction_in"], config.v_at_max_m_s, config.v_at_z_max_m_s)
    straight = columns["kind"] == _KINDS.index(TurnKind.STRAIGHT)
    circle = np.where(straight, columns["turn_speed_m_s"], -np.inf)
    before = np.roll(circle, 1)
    if not periodic:
        before[0] = -np.inf                   # an open route's first waypoint has no segment in
    cap = np.maximum(circle, before)
    return np.where(cap > -np.inf, np.minimum(limit, cap), limit)


def _whole_route_speeds(columns: dict[str, np.ndarray], periodic: bool, config: PlannerConfig
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Each waypoint's turn speed limited by the whole route, as a forward-backward pass over it (issue 13).

    The paper's speed planner looks ``lookahead_waypoints`` ahead and behind; on a dense route (0.3 m legs) five
    waypoints are 1.5 m, less than the braking distance, and a slow turn further on was braked for too late.
    Here, where the planner's passes take V_turn of a waypoint they take:

    - entry: the fastest speed at its turn's start from which every later turn can still be braked for at
      a_xy_max, E_k^2 = min(V_k^2, E_{k+1}^2 + 2 a d_k);
    - exit: the fastest speed at its turn's end reachable from every earlier turn's end accelerating at
      a_xy_max, A_k^2 = min(V_k^2, A_{k-1}^2 + 2 a d_{k-1});

    with d_k the straight between turn k's end and turn k+1's start: an arc is flown at one speed, so neither
    braking nor accelerating happens on it (counting the arc in d_k, the property test found an arc flown at
    2.0 m/s into a 2.1 m leg before a stall turn, faster than the time-optimal flight on the same limits).

    Each is a running minimum over the route (one vectorised pass; a periodic route over two laps, which bound
    every longer chain). Where the legs are long enough, as on the Table 1 polygons, both equal V_turn and the
    plan is the paper's."""
    speed, length, start = columns["turn_speed_m_s"], columns["segment_length_m"], columns["turn_start_m"]
    n, a = len(speed), config.a_xy_max_m_s2
    laps = 2 if periodic else 1
    v2 = np.tile(speed * speed, laps)
    along = np.cumsum(np.tile(length, laps))           # distance along the polyline to each waypoint
    if not periodic:
        along = along - length[0]                      # an open route's first waypoint has no segment in
    ts = np.tile(start, laps)
    entry_at = along - np.tile(braked_for_m(columns), laps)   # where each turn's speed is to be reached
    exit_at = along + ts                               # where each turn ends
    gap = np.concatenate([[0.0], np.cumsum(np.maximum(entry_at[1:] - exit_at[:-1], 0.0))])   # straights so far
    entry2 = np.minimum.accumulate((v2 + 2 * a * gap)[::-1])[::-1] - 2 * a * gap
    exit2 = np.minimum.accumulate(v2 - 2 * a * gap) + 2 * a * gap
    # V_turn itself where no chain binds (the running minimum's round-off would move it by an ulp)
    own = speed * speed * (1.0 - 1e-12)
    entry = np.where(entry2[:n] >= own, speed, np.sqrt(np.maximum(entry2[:n], 0.0)))
    exit_ = np.where(exit2[-n:] >= own, speed, np.sqrt(np.maximum(exit2[-n:], 0.0)))
    return np.minimum(entry, speed), np.minimum(exit_, speed)


def merged_text(plan: TrajectoryPlan, names: Sequence | None = None, shown: int = 20) -> str | None:
    """What the plan merged, in words for `companion plan` and the flight log (None: nothing): the waypoints
    closer than R_conf to their neighbour, by ``names`` (e.g. mission items) or index, the first ``shown``."""
    removed = plan.removed_indices
    if not removed:
        return None
    label = [names[i] if names is not None and i < len(names) and names[i] is not None else i for i in removed]
    listed = ", ".join(map(str, label[:shown])) + (f" and {len(label) - shown} more" if len(label) > shown else "")
    return (f"merged {len(removed)} waypoint{'s' if len(removed) > 1 else ''} closer than R_conf "
            f"({plan.config.r_conf_m:g} m) to their neighbours: {listed}")


def plan_trajectory(waypoints_ned_m: Sequence[Sequence[float]], periodic: bool, config: PlannerConfig) -> TrajectoryPlan:
    """Plan turns and turn speeds for a route (original: ``planify_trajectory``).

    Parameters
    ----------
    waypoints_ned_m : sequence of (north, east, down) in metres
    periodic : whether the route closes (last waypoint -> first) and repeats
    config : planner parameters
    """
    return finish(plan_trajectory_steps(waypoints_ned_m, periodic, config))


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
    v_plan = target.segment_speed_m_s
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
            distance = norm(np.asarray(wp.position_ned_m) - point)
        else:
            distance += wp.segment_length_m
        lag_s = cfg.stall_lag_s if wp.kind is TurnKind.STALL else cfg.braking_lag_s
        margin = distance - wp.braked_for_m - lag_s * speed
        v_plan = min(v_plan, profile(wp.entry_speed_m_s, margin))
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
            offset = point - np.asarray(wp.position_ned_m)
            # short of the segment's start (just after a stall turn, the state machine turned R_conf before it):
            # the turn is not behind the vehicle yet
            distance = norm(offset) if float(np.dot(offset, target.direction_in)) > 0.0 else 0.0
        else:
            distance += plan.at(k + 1).segment_length_m
        margin = distance - wp.turn_start_m + cfg.accel_lead_s * speed
        v_plan = min(v_plan, profile(wp.exit_speed_m_s, margin))
        if margin > exit_margin_m:
            break
    return v_plan
