"""Persistence (companion/store.py): atomic replacement, and a power loss between write and rename."""

import subprocess
import sys
import textwrap

from companion.mission.mission_file import load_mission
from companion.store import StateStore


def test_mission_and_params_survive_a_restart(tmp_path):
    store = StateStore(tmp_path)
    square = load_mission("square")
    store.save_mission(square)
    store.save_params({"V_AT_MAX": 0.8})
    again = StateStore(tmp_path)
    assert again.load_mission() == square and again.load_params() == {"V_AT_MAX": 0.8}
    again.save_mission(None)
    assert StateStore(tmp_path).load_mission() is None


def test_a_power_loss_between_write_and_rename_leaves_the_previous_mission(tmp_path):
    store = StateStore(tmp_path)
    square = load_mission("square")
    store.save_mission(square)
    # A real process dies by SIGKILL after the new file is written and fsync'ed, before the rename.
    script = textwrap.dedent(f"""
        import os, signal
        from companion.mission.mission_file import load_mission
        from companion.store import StateStore
        store = StateStore({str(tmp_path)!r})
        os.replace = lambda *a, **k: os.kill(os.getpid(), signal.SIGKILL)
        store.save_mission(load_mission("hexagon"))
    """)
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert result.returncode == -9, result.stderr
    leftovers = list(tmp_path.glob(".tmp-*"))
    assert len(leftovers) == 1 and "hexagon" in leftovers[0].read_text()  # the new mission was fully written...
    restarted = StateStore(tmp_path)                                      # ...but never replaced the old one
    assert restarted.load_mission() == square
    assert not list(tmp_path.glob(".tmp-*"))  # the leftover is removed at start


def test_a_corrupt_stored_mission_is_reported_not_fatal(tmp_path, caplog):
    (tmp_path / "mission.yaml").write_text("mission_version: 1\nwaypoints: [[0, 0, 5]]\n")  # below the ground
    assert StateStore(tmp_path).load_mission() is None
    assert "stored mission not loaded" in caplog.text and "altitude must be above the ground" in caplog.text
    assert (tmp_path / "mission.yaml").exists()  # left for the user to look at
