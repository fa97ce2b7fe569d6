"""The Table 1 polygons flown through the AR.Drone 2.0 protocol (issue 15): `companion demo --vehicle ardrone2`
starts the simulated AR.Drone as its own process (AT commands and navdata over UDP loopback, its bottom camera as
PaVE-framed H.264 over TCP) and the companion flies it with the AR.Drone driver, on the drone's own odometry or
on the optical flow of its video, in lockstep (the channel counts datagrams and frames)."""

from __future__ import annotations

import csv
import json
import os

import pytest

from companion.report import PAPER_TABLE1
from tests.conftest import companion_run

ENV = dict(os.environ, PYTHONUNBUFFERED="1")


# the hexagon above the ultrasound's range on the drone's odometry, the square on its camera's flow (the video
# decoded from H.264); the other combinations and three laps of each are in benchmarks/table1.py --vehicle ardrone2
# (docs/results.md)
@pytest.mark.parametrize("mission, odometry", [("square", "flow"), ("hexagon", "vehicle")])
def test_each_polygon_is_flown_through_the_ardrone_protocol(mission, odometry, tmp_path):
    proc = companion_run("demo", "--vehicle", "ardrone2", "--profile", "ardrone2", "--mission", mission,
                         "--odometry", odometry, "--scenario", "wind-moderate", "--laps", "1", "--log-dir",
                         str(tmp_path), "--no-plots", capture_output=True, text=True, timeout=300, env=ENV)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0 and "flight COMPLETED" in out, out
    summary = json.loads((tmp_path / "summary.json").read_text())
    paper = PAPER_TABLE1[mission]
    # as the MAVLink flights (test_sitl_flights.py): within the paper's Table 1 errors on ground truth, d_mean
    # 1.5x for one lap; the speed limit within 5 %; drift well under 3 % (the drone's odometry noise only)
    assert summary["truth"]["d_mean_m"] <= 1.5 * paper["d_mean_m"], out
    assert summary["truth"]["d_max_m"] <= paper["d_max_m"], out
    assert summary["truth"]["v_along_xy_max_m_s"] <= 2.0 * 1.05, out   # v_at_max: along-track, horizontal
    assert summary["drift_pct"] < 3.0, out
    events = (tmp_path / "events.log").read_text()
    assert "AR.Drone configured" in events and "drone mode landing -> idle" in events
    stats = json.loads((tmp_path / "sitl_stats.json").read_text())
    # every command the driver sent was well formed and in sequence, as the real drone requires
    assert stats["vehicle"] == "ardrone2" and stats["commands_run"] > 1000
    assert stats["malformed_commands"] == 0 and stats["out_of_sequence_commands"] == 0
    with open(tmp_path / "truth.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert rows[-1]["landed"] == "1" and rows[-1]["mode"] == "landed"
    if mission == "hexagon":   # 5.5-8.5 m: above the ultrasound's 6 m, on the drone's pressure altitude
        assert max(-float(r["down_m"]) for r in rows) > 7.5
    if odometry == "flow":
        # every frame the drone sent was decoded and processed (none dropped in lockstep, none undecodable) and
        # its flow fused: the flight flew on it
        assert stats["frames_sent"] > 1000 and stats["frames_dropped"] == 0, stats
        assert "odometry flow" in events and "0 rejected" in events, events
        with open(tmp_path / "flow.csv", newline="") as f:
            flow = list(csv.DictReader(f))
        assert len(flow) >= 0.95 * stats["frames_sent"], (len(flow), stats)
