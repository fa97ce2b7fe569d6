"""The mission file format (YAML), documented in docs/missions.md.

Local frame only (there is no GPS): metres from the odometry origin (the take-off point).
``frame: local_ned`` gives waypoints as [north, east, down] (down is negative above the ground),
``frame: local_enu`` as [east, north, up]. Everything inside the program is NED.

A periodic route with ``laps: N`` is flown N times and ends back on its first waypoint; a
periodic route without ``laps`` repeats until stopped.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from pathlib import Path

from companion.config import from_mapping, load_yaml_file
from companion.config.yamlio import resolve_named_file, shipped_names
from companion.config.schema import spec
from companion.geometry import Vec3

MISSION_VERSION = 1
MISSION_DIR = Path(__file__).resolve().parent.parent / "missions"


class MissionFrame(enum.Enum):
    LOCAL_NED = "local_ned"
    LOCAL_ENU = "local_enu"


class YawMode(enum.Enum):
    HOLD = "hold"    # keep the heading the vehicle had when the mission started
    FIXED = "fixed"  # turn to yaw_deg and keep it


@dataclass(frozen=True, slots=True, kw_only=True)
class YawSpec:
    mode: YawMode = spec(YawMode.HOLD, doc="hold: keep the start heading; fixed: fly with heading yaw_deg")
    yaw_rad: float | None = spec(None, unit="deg", minimum=-360.0, maximum=360.0,
                                 doc="heading for mode fixed, clockwise from north")

    def problems(self) -> list[tuple[str, str]]:
        if self.mode is YawMode.FIXED and self.yaw_rad is None:
            return [("yaw_deg", "required when mode is fixed")]
        return []


@dataclass(frozen=True, slots=True, kw_only=True)
class MissionFile:
    mission_version: int = spec(minimum=1, maximum=MISSION_VERSION, doc="format version")
    name: str = spec("", doc="free text")
    frame: MissionFrame = spec(MissionFrame.LOCAL_NED, doc="local_ned [n, e, d] or local_enu [e, n, u]")
    periodic: bool = spec(False, doc="the route closes (last -> first) and repeats")
    laps: int | None = spec(None, minimum=1, maximum=10000, doc="laps of a periodic route; null = until stopped")
    yaw: YawSpec = spec(YawSpec(), doc="heading during the mission")
    waypoints: tuple[tuple[float, float, float], ...] = spec(doc="list of [x, y, z] in the frame's axes, metres")

    def problems(self) -> list[tuple[str, str]]:
        out = []
        if not self.waypoints:
            out.append(("waypoints", "at least one waypoint is needed"))
        if self.laps is not None and not self.periodic:
            out.append(("laps", "only a periodic route has laps"))
        for i, point in enumerate(self.waypoints):
            up = point[2] if self.frame is MissionFrame.LOCAL_ENU else -point[2]
            if up <= 0.0:
                axis = "up" if self.frame is MissionFrame.LOCAL_ENU else "down"
                out.append((f"waypoints[{i}]", f"altitude must be above the ground ({axis} = {point[2]:g} m)"))
        return out


@dataclass(frozen=True, slots=True)
class Mission:
    """A validated mission in the internal NED frame."""

    name: str
    waypoints_ned_m: tuple[Vec3, ...]
    periodic: bool
    laps: int | None
    yaw_mode: YawMode
    yaw_rad: float | None

    def route(self) -> tuple[list[Vec3], bool]:
        """Waypoints and periodicity to plan: a periodic route with laps is unrolled into a finite one."""
        points = list(self.waypoints_ned_m)
        if self.periodic and self.laps is not None and len(points) > 1:
            return points * self.laps + [points[0]], False
        return points, self.periodic


def to_ned(point: tuple[float, float, float], frame: MissionFrame) -> Vec3:
    if frame is MissionFrame.LOCAL_ENU:
        return (float(point[1]), float(point[0]), -float(point[2]))
    return (float(point[0]), float(point[1]), float(point[2]))


def mission_from_data(data, source: str, lines=None) -> Mission:
    spec_ = from_mapping(MissionFile, data, source, lines)
    return Mission(spec_.name, tuple(to_ned(p, spec_.frame) for p in spec_.waypoints), spec_.periodic, spec_.laps,
                   spec_.yaw.mode, spec_.yaw.yaw_rad)


def shipped_missions() -> list[str]:
    return shipped_names(MISSION_DIR)


def resolve_mission_path(name_or_path: str | Path) -> Path:
    return resolve_named_file(name_or_path, MISSION_DIR, "mission file")


def load_mission(name_or_path: str | Path) -> Mission:
    """Load and validate a mission: the project's YAML, a QGroundControl ``.plan``, a QGC WPL 110
    ``.waypoints`` file (companion.mission.formats), or a shipped mission by name."""
    path = resolve_mission_path(name_or_path)
    if path.suffix.lower() in (".plan", ".waypoints", ".txt") and path.is_file():
        from companion.mission import formats
        if path.suffix.lower() == ".plan":
            return formats.read_plan(path)
        return formats.read_wpl(path)
    data, lines = load_yaml_file(path)
    return mission_from_data(data, str(path), lines)


def mission_to_data(mission: Mission) -> dict:
    """The project's YAML form of ``mission`` (local_ned): ``mission_from_data`` reads it back unchanged."""
    from companion.units import rad_to_deg
    data = {"mission_version": MISSION_VERSION, "name": mission.name, "frame": MissionFrame.LOCAL_NED.value,
            "periodic": mission.periodic, "laps": mission.laps,
            "yaw": {"mode": mission.yaw_mode.value,
                    "yaw_deg": None if mission.yaw_rad is None else rad_to_deg(mission.yaw_rad)},
            "waypoints": [list(p) for p in mission.waypoints_ned_m]}
    return data


def mission_yaml(mission: Mission) -> str:
    """The project's YAML text of ``mission`` (what ``load_mission`` reads back unchanged)."""
    import yaml
    return yaml.safe_dump(mission_to_data(mission), sort_keys=False)


def write_mission(mission: Mission, path: str | Path) -> None:
    """Write ``mission`` as the file's extension says: .plan (QGroundControl), .waypoints/.txt (QGC WPL 110),
    else the project's YAML."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in (".plan", ".waypoints", ".txt"):
        from companion.mission import formats
        (formats.write_plan if suffix == ".plan" else formats.write_wpl)(mission, path)
        return
    path.write_text(mission_yaml(mission))
