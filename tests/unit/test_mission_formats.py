"""QGC WPL 110 and QGroundControl .plan files (companion/mission/formats.py)."""

import json

import numpy as np
import pytest
from pymavlink import mavwp

from companion.config import ConfigError
from companion.mission.formats import read_plan, read_wpl, write_plan, write_wpl
from companion.mission.mission_file import load_mission


def test_round_trips_through_both_formats(tmp_path):
    square = load_mission("square")
    write_wpl(square, tmp_path / "square.waypoints")
    write_plan(square, tmp_path / "square.plan")
    for path in (tmp_path / "square.waypoints", tmp_path / "square.plan"):
        back = load_mission(path)
        assert np.allclose(back.waypoints_ned_m, square.waypoints_ned_m, atol=1e-6)  # files keep 6 decimals
        assert (back.periodic, back.laps) == (True, 3)  # a trailing DO_JUMP to item 0, repeat 2


def test_pymavlinks_mavwp_reads_what_we_write_and_we_read_what_it_writes(tmp_path):
    square = load_mission("square")
    write_wpl(square, tmp_path / "ours.waypoints")
    loader = mavwp.MAVWPLoader()
    assert loader.load(str(tmp_path / "ours.waypoints")) == len(square.waypoints_ned_m) + 1  # + DO_JUMP
    first, jump = loader.wp(1), loader.wp(4)
    assert (first.frame, first.command) == (1, 16)
    assert (jump.command, jump.param1, jump.param2) == (177, 0, 2)  # to item 0, repeated twice: 3 laps
    assert (first.x, first.y, first.z) == pytest.approx(square.waypoints_ned_m[1])
    loader.save(str(tmp_path / "theirs.waypoints"))
    assert np.allclose(read_wpl(tmp_path / "theirs.waypoints").waypoints_ned_m, square.waypoints_ned_m, atol=1e-6)


def test_local_enu_items_become_ned(tmp_path):
    path = tmp_path / "enu.waypoints"
    path.write_text("QGC WPL 110\n0\t1\t4\t16\t0\t0\t0\t0\t1.0\t2.0\t3.0\t1\n1\t0\t4\t16\t0\t0\t0\t0\t5\t0\t2\t1\n")
    assert read_wpl(path).waypoints_ned_m == ((2.0, 1.0, -3.0), (0.0, 5.0, -2.0))


def test_wpl_errors_name_the_line(tmp_path):
    path = tmp_path / "bad.waypoints"
    path.write_text("QGC WPL 110\n"
                    "0\t1\t0\t16\t0\t0\t0\t0\t-35.36\t149.16\t584\t1\n"   # global: no GPS
                    "1\t0\t1\t21\t0\t0\t0\t0\t1\t1\t-2\t1\n"              # NAV_LAND
                    "2\t0\t1\t16\t0\t0\t0\t0\tnan\t1\t-2\t1\n"            # NaN
                    "3\t0\t1\t16\t0\t0\n")                                # short line
    with pytest.raises(ConfigError) as error:
        read_wpl(path)
    text = str(error.value)
    assert f"{path}:2: item 0: global frame 0 needs GPS" in text
    assert f"{path}:3: item 1: unsupported command 21" in text
    assert f"{path}:4: item 2: x = nan is not a finite number" in text
    assert f"{path}:5: expected 12 fields, got 6" in text
    path.write_text("QGC WPL 110\n0\t1\t1\t16\t0\t0\t0\t0\t1\t1\t2\t1\n")  # below the ground (down +2)
    with pytest.raises(ConfigError, match=r"bad.waypoints:2: waypoints\[0\]: altitude must be above the ground"):
        read_wpl(path)
    path.write_text("QGC WPL 100\n")
    with pytest.raises(ConfigError, match="first line must be 'QGC WPL 110'"):
        read_wpl(path)


def test_plan_errors_name_the_json_path(tmp_path):
    path = tmp_path / "bad.plan"
    items = [{"type": "SimpleItem", "command": 16, "frame": 3, "params": [0, 0, 0, None, 47.4, 8.5, 10]},
             {"type": "ComplexItem", "complexItemType": "survey"},
             {"type": "SimpleItem", "command": 16, "frame": 1, "params": [0, 0, 0]}]
    path.write_text(json.dumps({"fileType": "Plan", "version": 1, "mission": {"items": items}}))
    with pytest.raises(ConfigError) as error:
        read_plan(path)
    text = str(error.value)
    assert "mission.items[0]: global frame 3 needs GPS" in text
    assert "mission.items[1]: ComplexItem survey is not supported" in text
    assert "mission.items[2].params: must be a list of 7 numbers" in text
    path.write_text("{not json")
    with pytest.raises(ConfigError, match=r"bad.plan:1: not JSON"):
        read_plan(path)


def test_a_jump_anywhere_but_the_end_is_rejected(tmp_path):
    path = tmp_path / "jump.waypoints"
    path.write_text("QGC WPL 110\n0\t1\t1\t16\t0\t0\t0\t0\t0\t0\t-2\t1\n1\t0\t2\t177\t0\t-1\t0\t0\t0\t0\t0\t1\n"
                    "2\t0\t1\t16\t0\t0\t0\t0\t1\t0\t-2\t1\n")
    with pytest.raises(ConfigError, match=r"jump.waypoints:3: item 1: DO_JUMP is only supported as the last item"):
        read_wpl(path)
