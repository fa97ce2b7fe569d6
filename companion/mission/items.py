"""Missions as MAVLink mission items, and back: the one conversion behind the waypoint files
(``formats.py``) and the mission server (``server.py``).

Local frames only, as there is no GPS: MAV_FRAME_LOCAL_NED (1), MAV_FRAME_LOCAL_ENU (4) and
MAV_FRAME_LOCAL_OFFSET_NED (7, offsets from the odometry origin, the same thing here). Commands:

- MAV_CMD_NAV_WAYPOINT (16): a waypoint at x, y, z (metres); param1-4 are ignored (yaw stays in hold);
- MAV_CMD_DO_JUMP (177) as the last item, jumping to item 0: the route is periodic; param2 is the
  repeat count (-1 = until stopped), so ``laps = repeat + 1``. This is how a periodic YAML mission
  with ``laps`` travels over MAVLink and in .waypoints/.plan files.

Values here are unscaled metres. On the wire (``item_message``, ``item_from_message``, used by the
server and the client alike) MISSION_ITEM_INT carries local-frame x and y as metres * ``int_scale``
(1e4 by the spec); items in other frames, and float MISSION_ITEMs, carry them as they are.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.mission.mission_file import Mission, MissionFrame, mission_from_data

FRAME_LOCAL_NED, FRAME_LOCAL_ENU, FRAME_LOCAL_OFFSET_NED, FRAME_MISSION = 1, 4, 7, 2
LOCAL_FRAMES = (FRAME_LOCAL_NED, FRAME_LOCAL_ENU, FRAME_LOCAL_OFFSET_NED)
GLOBAL_FRAMES = (0, 3, 5, 6, 10, 11)
NAV_WAYPOINT, DO_JUMP = 16, 177

# MAV_MISSION_RESULT codes an item problem maps to (MISSION_ACK.type)
RESULT_UNSUPPORTED_FRAME, RESULT_UNSUPPORTED, RESULT_INVALID = 2, 3, 5
RESULT_PARAM1, RESULT_PARAM2, RESULT_X, RESULT_Y, RESULT_Z, RESULT_SEQUENCE = 6, 7, 10, 11, 12, 13


@dataclass(frozen=True, slots=True)
class MissionItem:
    seq: int
    frame: int
    command: int
    params: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    current: int = 0
    autocontinue: int = 1


@dataclass(frozen=True, slots=True)
class ItemProblem:
    seq: int
    result: int      # MAV_MISSION_RESULT
    message: str


SPEC_INT_SCALE = 1e4


def item_message(item: MissionItem, target: tuple[int, int], as_int: bool, int_scale: float = SPEC_INT_SCALE):
    """``item`` as MISSION_ITEM_INT (local x, y scaled) or as float MISSION_ITEM, addressed to ``target``."""
    from drivers.mavlink.conventions import mavlink   # here: the mission checks (and `companion plan`) need no pymavlink
    args = (*target, item.seq, item.frame, item.command, item.current, item.autocontinue, *item.params)
    if as_int:
        scale = int_scale if item.frame in LOCAL_FRAMES else 1.0
        return mavlink.MAVLink_mission_item_int_message(*args, int(round(item.x * scale)), int(round(item.y * scale)),
                                                        item.z, mavlink.MAV_MISSION_TYPE_MISSION)
    return mavlink.MAVLink_mission_item_message(*args, item.x, item.y, item.z, mavlink.MAV_MISSION_TYPE_MISSION)


def item_from_message(msg, int_scale: float = SPEC_INT_SCALE) -> MissionItem:
    """A received MISSION_ITEM_INT or MISSION_ITEM as a MissionItem in metres."""
    x, y = float(msg.x), float(msg.y)
    if msg.get_type() == "MISSION_ITEM_INT" and msg.frame in LOCAL_FRAMES:
        x, y = x / int_scale, y / int_scale
    return MissionItem(msg.seq, msg.frame, msg.command, (msg.param1, msg.param2, msg.param3, msg.param4), x, y,
                       float(msg.z), msg.current, msg.autocontinue)


def item_problem(item: MissionItem, count: int) -> ItemProblem | None:
    """What is wrong with one item of a ``count``-item mission, or None."""
    seq = item.seq
    if item.command == DO_JUMP:
        if seq != count - 1 or seq == 0:
            return ItemProblem(seq, RESULT_UNSUPPORTED, "DO_JUMP is only supported as the last item (a periodic route)")
        if item.params[0] != 0:
            return ItemProblem(seq, RESULT_PARAM1, f"DO_JUMP must jump to item 0, not {item.params[0]:g}")
        repeat = item.params[1]
        if not math.isfinite(repeat) or (repeat != -1 and not (0 <= repeat <= 9999 and repeat == int(repeat))):
            return ItemProblem(seq, RESULT_PARAM2, f"DO_JUMP repeat count {repeat:g} must be -1 or 0..9999")
        return None
    if item.frame in GLOBAL_FRAMES:
        return ItemProblem(seq, RESULT_UNSUPPORTED_FRAME, f"global frame {item.frame} needs GPS; use a local frame "
                                                          "(1 LOCAL_NED, 4 LOCAL_ENU, 7 LOCAL_OFFSET_NED)")
    if item.frame not in LOCAL_FRAMES:
        return ItemProblem(seq, RESULT_UNSUPPORTED_FRAME, f"unsupported frame {item.frame}")
    if item.command != NAV_WAYPOINT:
        return ItemProblem(seq, RESULT_UNSUPPORTED, f"unsupported command {item.command} "
                                                    "(16 NAV_WAYPOINT, and 177 DO_JUMP as the last item)")
    for value, result, axis in ((item.x, RESULT_X, "x"), (item.y, RESULT_Y, "y"), (item.z, RESULT_Z, "z")):
        if not (isinstance(value, (int, float)) and math.isfinite(value)):
            return ItemProblem(seq, result, f"{axis} = {value} is not a finite number")
    return None


def to_ned(frame: int, x: float, y: float, z: float) -> list[float]:
    return [y, x, -z] if frame == FRAME_LOCAL_ENU else [x, y, z]


def mission_from_items(items: list[MissionItem], source: str, name: str, lines: dict | None = None) -> Mission:
    """Validate the items (every item_problem is raised by the caller first) and build the Mission.
    Raises ConfigError (companion.config) for mission-level problems (e.g. a waypoint below the ground)."""
    points = []
    periodic, laps = False, None
    for item in items:
        if item.command == DO_JUMP:
            periodic = True
            laps = None if item.params[1] == -1 else int(item.params[1]) + 1
        else:
            points.append(to_ned(item.frame, item.x, item.y, item.z))
    data = {"mission_version": 1, "name": name, "frame": MissionFrame.LOCAL_NED.value, "waypoints": points,
            "periodic": periodic, "laps": laps}
    return mission_from_data(data, source, lines or {})


def mission_to_items(mission: Mission) -> list[MissionItem]:
    """One lap of waypoints in MAV_FRAME_LOCAL_NED; a periodic mission ends with DO_JUMP to item 0."""
    items = [MissionItem(i, FRAME_LOCAL_NED, NAV_WAYPOINT, (0.0, 0.0, 0.0, 0.0), n, e, d, current=int(i == 0))
             for i, (n, e, d) in enumerate(mission.waypoints_ned_m)]
    if mission.periodic:
        repeat = -1.0 if mission.laps is None else float(mission.laps - 1)
        items.append(MissionItem(len(items), FRAME_MISSION, DO_JUMP, (0.0, repeat, 0.0, 0.0)))
    return items


def waypoint_seqs(mission: Mission) -> list[int]:
    """For each point of ``mission.route()``, the mission item (seq) it comes from."""
    n = len(mission.waypoints_ned_m)
    route, _ = mission.route()
    return [i % n for i in range(len(route))]
