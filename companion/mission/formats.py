"""Standard waypoint files: QGC WPL 110 (``.waypoints``, MAVProxy / Mission Planner / pymavlink's mavwp)
and QGroundControl ``.plan`` JSON, read into and written from the same Mission as the project's YAML.

Local frames only, as there is no GPS: MAV_FRAME_LOCAL_NED (1), MAV_FRAME_LOCAL_ENU (4) and
MAV_FRAME_LOCAL_OFFSET_NED (7, offsets from the odometry origin, the same thing here); items are
MAV_CMD_NAV_WAYPOINT (16), and a periodic route ends with MAV_CMD_DO_JUMP (177) to item 0 (see
``items.py``, shared with the mission server). A global frame, another command, a NaN, or a QGC
ComplexItem is rejected with the file's line (WPL) or JSON path (.plan). Values in these files are
unscaled metres (the 1e4 scaling only exists in MISSION_ITEM_INT on the wire).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from companion.config import ConfigError, Problem
from companion.config.yamlio import read_text_file
from companion.mission.items import DO_JUMP, MissionItem, item_problem, mission_from_items, mission_to_items
from companion.mission.mission_file import Mission

WPL_HEADER = "QGC WPL 110"


def _check(items: list[MissionItem], where) -> list[Problem]:
    problems = []
    for item in items:
        why = item_problem(item, len(items))
        if why:
            key, line = where(item.seq)
            problems.append(Problem(key, why.message, line))
    return problems


def read_wpl(path: Path) -> Mission:
    """A QGC WPL 110 file: header line, then INDEX CURRENT FRAME COMMAND P1-P4 X Y Z AUTOCONTINUE (tabs)."""
    text = read_text_file(path, errors="replace").splitlines()   # a comment in another encoding is no error
    source = str(path)
    if not text or text[0].strip() != WPL_HEADER:
        raise ConfigError(source, [Problem("", f"first line must be '{WPL_HEADER}'", 1)])
    problems, items, item_lines = [], [], {}
    for line_no, line in enumerate(text[1:], start=2):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        fields = line.split()
        if len(fields) != 12:
            problems.append(Problem("", f"expected 12 fields, got {len(fields)}", line_no))
            continue
        try:
            current, frame, command = int(fields[1]), int(fields[2]), int(fields[3])
            p1, p2, p3, p4, x, y, z = (float(v) for v in fields[4:11])
        except ValueError as exc:
            problems.append(Problem("", f"not a number: {exc}", line_no))
            continue
        item_lines[len(items)] = (f"item {fields[0]}", line_no)
        items.append(MissionItem(len(items), frame, command, (p1, p2, p3, p4), x, y, z, current))
    problems += _check(items, lambda seq: item_lines[seq])
    if problems:
        raise ConfigError(source, problems)
    if not items:
        raise ConfigError(source, [Problem("", "no waypoints", len(text))])
    lines = {f"waypoints[{k}]": item_lines[i][1] for k, i in
             enumerate(i for i, item in enumerate(items) if item.command != DO_JUMP)}
    return mission_from_items(items, source, Path(path).stem, lines)


def write_wpl(mission: Mission, path: Path) -> None:
    """One lap of ``mission`` as QGC WPL 110 in MAV_FRAME_LOCAL_NED (metres, NED)."""
    rows = [WPL_HEADER]
    for item in mission_to_items(mission):
        rows.append("\t".join([str(item.seq), str(item.current), str(item.frame), str(item.command)]
                              + [f"{v:g}" for v in item.params] + [f"{item.x:.6f}", f"{item.y:.6f}", f"{item.z:.6f}",
                                                                   str(item.autocontinue)]))
    Path(path).write_text("\n".join(rows) + "\n")


def read_plan(path: Path) -> Mission:
    """A QGroundControl .plan file's mission items (SimpleItem, local frames)."""
    source = str(path)
    try:
        data = json.loads(read_text_file(path))
    except json.JSONDecodeError as exc:
        raise ConfigError(source, [Problem("", f"not JSON: {exc.msg}", exc.lineno)]) from None
    except RecursionError:
        raise ConfigError(source, [Problem("", "not JSON this reader takes: nested too deeply")]) from None
    if not isinstance(data, dict) or data.get("fileType") != "Plan":
        raise ConfigError(source, [Problem("fileType", "not a QGroundControl plan (fileType must be 'Plan')")])
    items = data.get("mission", {}).get("items") if isinstance(data.get("mission"), dict) else None
    if not isinstance(items, list):
        raise ConfigError(source, [Problem("mission.items", "missing or not a list")])
    problems, parsed = [], []
    for i, item in enumerate(items):
        where = f"mission.items[{i}]"
        if not isinstance(item, dict):
            problems.append(Problem(where, "not an object"))
            continue
        if item.get("type") != "SimpleItem":
            problems.append(Problem(where, f"{item.get('type')} {item.get('complexItemType', '')}".strip()
                                    + " is not supported: expand it into SimpleItems in the ground station"))
            continue
        params = item.get("params")
        if not isinstance(params, list) or len(params) != 7:
            problems.append(Problem(f"{where}.params", "must be a list of 7 numbers"))
            continue
        values = [v if isinstance(v, (int, float)) else math.nan for v in params]
        frame, command = item.get("frame"), item.get("command")
        if not isinstance(frame, int) or not isinstance(command, int):
            problems.append(Problem(where, "frame and command must be integers"))
            continue
        if command == DO_JUMP:  # QGC writes the jump target as a doJumpId (1-based), i.e. item 0 is 1
            values[0] = values[0] - 1
        parsed.append(MissionItem(len(parsed), frame, command, tuple(values[:4]), *values[4:7]))
    problems += _check(parsed, lambda seq: (f"mission.items[{seq}]", None))
    if problems:
        raise ConfigError(source, problems)
    if not parsed:
        raise ConfigError(source, [Problem("mission.items", "no waypoints")])
    return mission_from_items(parsed, source, Path(path).stem)


def write_plan(mission: Mission, path: Path) -> None:
    """One lap of ``mission`` as a QGroundControl .plan (SimpleItems, MAV_FRAME_LOCAL_NED, metres)."""
    items = []
    for item in mission_to_items(mission):
        p1 = item.params[0] + 1 if item.command == DO_JUMP else item.params[0]  # doJumpId of the target
        x, y, z = (None, None, None) if item.command == DO_JUMP else (item.x, item.y, item.z)
        items.append({"type": "SimpleItem", "autoContinue": True, "command": item.command, "frame": item.frame,
                      "doJumpId": item.seq + 1, "params": [p1, *item.params[1:3], None, x, y, z]})
    plan = {"fileType": "Plan", "version": 1, "groundStation": "companion",
            "mission": {"version": 2, "firmwareType": 0, "vehicleType": 2, "cruiseSpeed": 2, "hoverSpeed": 1,
                        "plannedHomePosition": [0, 0, 0], "items": items},
            "geoFence": {"version": 2, "circles": [], "polygons": []}, "rallyPoints": {"version": 2, "points": []}}
    Path(path).write_text(json.dumps(plan, indent=2) + "\n")
