"""Whether a mission fits a profile: the geofence and, flying on optical flow, the flow's altitude band.

One check for every way a mission arrives (a file on the command line, an upload over MAVLink),
so a mission is rejected before anything flies, naming the waypoint and the profile key.
"""

from __future__ import annotations

import math

from companion.mission.items import RESULT_X, RESULT_Z, ItemProblem
from companion.mission.mission_file import Mission


def flow_altitude_band_m(profile) -> tuple[float, float]:
    """Heights where the optical flow works: [flow.min_height_m, flow.max_height_m], the top also capped by
    the estimator's highest valid altitude (where the rangefinder or barometer still give a height)."""
    flow = profile.flow
    return flow.min_height_m, min(flow.max_height_m, profile.estimation.altitude_max_m)


def point_problem(profile, point_ned_m, odometry: str) -> tuple[int, str] | None:
    """Why ``point_ned_m`` is not a place the vehicle may be sent, as (MAV_MISSION_RESULT, reason), or None."""
    fence = profile.geofence
    north, east, down = point_ned_m
    distance = math.hypot(north, east)
    if distance > fence.radius_m:
        return RESULT_X, (f"{distance:.1f} m from the origin is outside the geofence (geofence.radius_m = {fence.radius_m:g} "
                f"in profile {profile.name})")
    if -down > fence.max_altitude_m:
        return RESULT_Z, (f"altitude {-down:g} m is above the geofence (geofence.max_altitude_m = {fence.max_altitude_m:g} "
                f"in profile {profile.name})")
    if odometry == "flow":
        low, high = flow_altitude_band_m(profile)
        if not low <= -down <= high:
            return RESULT_Z, (f"altitude {-down:g} m is outside the optical flow's band {low:g}-{high:g} m "
                    f"(profile {profile.name}: flow.min_height_m, flow.max_height_m, estimation.altitude_max_m)")
    if -down < fence.min_altitude_m:
        return RESULT_Z, (f"altitude {-down:g} m is below the geofence floor (geofence.min_altitude_m = "
                          f"{fence.min_altitude_m:g} in profile {profile.name}; z is down, negative above the ground)")
    return None


def mission_problems(profile, mission: Mission, odometry: str) -> list[ItemProblem]:
    """One ItemProblem (waypoint index = item seq) for every waypoint outside the profile's limits."""
    out = []
    for i, point in enumerate(mission.waypoints_ned_m):
        why = point_problem(profile, point, odometry)
        if why:
            out.append(ItemProblem(i, *why))
    return out


def check_mission_limits(profile, mission, source: str, odometry: str = "vehicle") -> None:
    """Every waypoint inside the geofence (and, on optical flow, the flow's altitude band); else a
    ConfigError naming the waypoints (the mission is rejected before anything flies, or is planned)."""
    from companion.config import ConfigError, Problem

    problems = [Problem(f"waypoints[{p.seq}]", p.message) for p in mission_problems(profile, mission, odometry)]
    if problems:
        raise ConfigError(source, problems)
