"""Standard waypoint files: QGC WPL 110 (``.waypoints``, MAVProxy / Mission Planner / pymavlink's mavwp)
and QGroundControl ``.plan`` JSON, read into and written from the same Mission as the project's YAML.

Local frames only, as there is no GPS: MAV_FRAME_LOCAL_NED (1), MAV_FRAME_LOCAL_ENU (4) and
MAV_FRAME_LOCAL_OFFSET_NED (7, offsets from the odometry origin, the same thing here); items are
MAV_CMD_NAV_WAYPOINT (16). A global frame, another command, a NaN, or a QGC ComplexItem is rejected
with the file's line (WPL) or JSON path (.plan). Values in these files are unscaled metres (the
1e4 scaling only exists in MISSION_ITEM_INT on the wire). Files hold one lap: they are open routes.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from companion.config import ConfigError, Problem
from companion.mission.mission_file import Mission, MissionFrame, mission_from_data

WPL_HEADER = "QGC WPL 110"
FRAME_LOCAL_NED, FRAME_LOCAL_ENU, FRAME_LOCAL_OFFSET_NED = 1, 4, 7
LOCAL_FRAMES = {FRAME_LOCAL_NED: "local_ned", FRAME_LOCAL_ENU: "local_enu", FRAME_LOCAL_OFFSET_NED: "local_ned"}
GLOBAL_FRAMES = {0, 3, 5, 6, 10, 11}
NAV_WAYPOINT = 16


def _item_problem(frame: int, command: int, xyz) -> str | None:
    if frame in GLOBAL_FRAMES:
        return f"global frame {frame} needs GPS; use a local frame (1 LOCAL_NED, 4 LOCAL_ENU, 7 LOCAL_OFFSET_NED)"
    if frame not in LOCAL_FRAMES:
        return f"unsupported frame {frame}"
    if command != NAV_WAYPOINT:
        return f"unsupported command {command} (only 16, NAV_WAYPOINT)"
    if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in xyz):
        return f"position {list(xyz)} is not finite"
    return None


def _to_ned(frame: int, x: float, y: float, z: float) -> list[float]:
    return [y, x, -z] if frame == FRAME_LOCAL_ENU else [x, y, z]


def _mission(points, source: str, name: str, lines: dict) -> Mission:
    data = {"mission_version": 1, "name": name, "frame": MissionFrame.LOCAL_NED.value, "waypoints": points}
    return mission_from_data(data, source, lines)


def read_wpl(path: Path) -> Mission:
    """A QGC WPL 110 file: header line, then INDEX CURRENT FRAME COMMAND P1-P4 X Y Z AUTOCONTINUE (tabs)."""
    text = Path(path).read_text(errors="replace").splitlines()
    source = str(path)
    if not text or text[0].strip() != WPL_HEADER:
        raise ConfigError(source, [Problem("", f"first line must be '{WPL_HEADER}'", 1)])
    problems, points, lines = [], [], {}
    for line_no, line in enumerate(text[1:], start=2):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        fields = line.split()
        if len(fields) != 12:
            problems.append(Problem("", f"expected 12 fields, got {len(fields)}", line_no))
            continue
        try:
            frame, command = int(fields[2]), int(fields[3])
            x, y, z = (float(v) for v in fields[8:11])
        except ValueError as exc:
            problems.append(Problem("", f"not a number: {exc}", line_no))
            continue
        why = _item_problem(frame, command, (x, y, z))
        if why:
            problems.append(Problem(f"item {fields[0]}", why, line_no))
            continue
        lines[f"waypoints[{len(points)}]"] = line_no
        points.append(_to_ned(frame, x, y, z))
    if problems:
        raise ConfigError(source, problems)
    if not points:
        raise ConfigError(source, [Problem("", "no waypoints", len(text))])
    return _mission(points, source, Path(path).stem, lines)


def write_wpl(mission: Mission, path: Path) -> None:
    """One lap of ``mission`` as QGC WPL 110 in MAV_FRAME_LOCAL_NED (metres, NED)."""
    rows = [WPL_HEADER]
    for i, (n, e, d) in enumerate(mission.waypoints_ned_m):
        rows.append("\t".join([str(i), "1" if i == 0 else "0", str(FRAME_LOCAL_NED), str(NAV_WAYPOINT),
                               "0", "0", "0", "0", f"{n:.6f}", f"{e:.6f}", f"{d:.6f}", "1"]))
    Path(path).write_text("\n".join(rows) + "\n")


def read_plan(path: Path) -> Mission:
    """A QGroundControl .plan file's mission items (SimpleItem, local frames)."""
    source = str(path)
    try:
        data = json.loads(Path(path).read_text())
    except json.JSONDecodeError as exc:
        raise ConfigError(source, [Problem("", f"not JSON: {exc.msg}", exc.lineno)]) from None
    if not isinstance(data, dict) or data.get("fileType") != "Plan":
        raise ConfigError(source, [Problem("fileType", "not a QGroundControl plan (fileType must be 'Plan')")])
    items = data.get("mission", {}).get("items") if isinstance(data.get("mission"), dict) else None
    if not isinstance(items, list):
        raise ConfigError(source, [Problem("mission.items", "missing or not a list")])
    problems, points = [], []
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
        xyz = [v if v is not None else math.nan for v in params[4:7]]
        why = _item_problem(item.get("frame"), item.get("command"), xyz)
        if why:
            problems.append(Problem(where, why))
            continue
        points.append(_to_ned(item["frame"], *xyz))
    if problems:
        raise ConfigError(source, problems)
    if not points:
        raise ConfigError(source, [Problem("mission.items", "no waypoints")])
    return _mission(points, source, Path(path).stem, {})


def write_plan(mission: Mission, path: Path) -> None:
    """One lap of ``mission`` as a QGroundControl .plan (SimpleItems, MAV_FRAME_LOCAL_NED, metres)."""
    items = [{"type": "SimpleItem", "autoContinue": True, "command": NAV_WAYPOINT, "frame": FRAME_LOCAL_NED,
              "doJumpId": i + 1, "params": [0, 0, 0, None, n, e, d]}
             for i, (n, e, d) in enumerate(mission.waypoints_ned_m)]
    plan = {"fileType": "Plan", "version": 1, "groundStation": "companion",
            "mission": {"version": 2, "firmwareType": 0, "vehicleType": 2, "cruiseSpeed": 2, "hoverSpeed": 1,
                        "plannedHomePosition": [0, 0, 0], "items": items},
            "geoFence": {"version": 2, "circles": [], "polygons": []}, "rallyPoints": {"version": 2, "points": []}}
    Path(path).write_text(json.dumps(plan, indent=2) + "\n")
