import textwrap

import pytest

from companion.config import ConfigError
from companion.mission.mission_file import YawMode, load_mission, shipped_missions


def write(tmp_path, text):
    path = tmp_path / "m.yaml"
    path.write_text(textwrap.dedent(text))
    return path


def test_shipped_missions_load():
    assert {"square", "hexagon", "octagon", "pretest01-square"} <= set(shipped_missions())
    square = load_mission("square")
    assert square.periodic and square.laps == 3 and len(square.waypoints_ned_m) == 4


def test_enu_frame_is_converted_to_ned(tmp_path):
    mission = load_mission(write(tmp_path, """
        mission_version: 1
        frame: local_enu
        waypoints:
          - [1.0, 2.0, 3.0]
        """))
    assert mission.waypoints_ned_m == ((2.0, 1.0, -3.0),)


def test_laps_unroll_into_an_open_route_ending_at_the_start(tmp_path):
    mission = load_mission(write(tmp_path, """
        mission_version: 1
        periodic: true
        laps: 2
        yaw: {mode: fixed, yaw_deg: 90}
        waypoints: [[0, 0, -1], [4, 0, -1], [4, 4, -1]]
        """))
    points, periodic = mission.route()
    assert not periodic and len(points) == 7 and points[-1] == points[0]
    assert mission.yaw_mode is YawMode.FIXED and mission.yaw_rad == pytest.approx(1.5707963)


@pytest.mark.parametrize("body, message", [
    ("waypoints: [[0, 0, 1]]", r"m.yaml:3: waypoints\[0\]: altitude must be above the ground"),
    ("waypoints: [[0, 0]]", r"waypoints\[0\]: expected 3 items, got 2"),
    ("waypoints: [[0, x, -1]]", r"waypoints\[0\]\[1\]: expected a number, got 'x'"),
    ("laps: 2\nwaypoints: [[0, 0, -1]]", "laps: only a periodic route has laps"),
    ("yaw: {mode: fixed}\nwaypoints: [[0, 0, -1]]", "yaw.yaw_deg: required when mode is fixed"),
    ("frame: global\nwaypoints: [[0, 0, -1]]", "frame: expected one of local_ned, local_enu"),
    ("waypoints: []", "waypoints: at least one waypoint is needed"),
])
def test_bad_missions_name_what_and_where(tmp_path, body, message):
    with pytest.raises(ConfigError, match=message):
        load_mission(write(tmp_path, "mission_version: 1\nname: t\n" + body + "\n"))
