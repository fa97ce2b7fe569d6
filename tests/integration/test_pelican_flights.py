"""The AscTec Pelican end to end (issue 16): ``companion demo --vehicle pelican`` flies the Table 1 square through
the Pelican driver's serial code, over a pseudo-terminal to the simulated AscTec AutoPilot, on the camera's
flow, in lockstep; with 10 s of line noise (12 bytes before every frame) on the way. The faults of the serial
link (the pilot's switch, the cable pulled and plugged back) are rows of the fault matrix (sitl/faults.yaml,
tests/integration/test_faults.py)."""

import csv
import json
import os
import subprocess

import pytest
import yaml

from tests.conftest import REPO, companion_popen

pytestmark = pytest.mark.slow


def test_the_pelican_flies_the_square_through_its_serial_protocol_on_camera_flow(tmp_path):
    scenario = yaml.safe_load((REPO / "sitl" / "scenarios" / "calm.yaml").read_text())
    scenario["faults"] = [{"kind": "serial_garbage", "start_s": 20, "duration_s": 10, "value": 12}]
    (tmp_path / "noisy-line.yaml").write_text(yaml.safe_dump({**scenario, "name": "calm, a noisy line"}))
    log_dir = tmp_path / "flight"
    proc = companion_popen("demo", "--vehicle", "pelican", "--profile", "pelican", "--mission", "square",
                           "--scenario", str(tmp_path / "noisy-line.yaml"), "--laps", "1", "--no-plots",
                           "--log-dir", str(log_dir), env=dict(os.environ, PYTHONUNBUFFERED="1"),
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, out
    assert "flight COMPLETED" in out
    summary = json.loads((log_dir / "summary.json").read_text())
    meta = json.loads((log_dir / "meta.json").read_text())
    assert meta["odometry"] == "flow" and meta["connection"] == f"pelican:{log_dir / 'pelican.tty'}:57600"
    # Against ground truth, one lap (docs/results.md: 0.20 / 0.68 m on this flight, 0.37 m/s along the route for the
    # profile's v_at_max 0.375): within twice the measured d_mean and 1.5x its d_max
    assert summary["truth"]["d_mean_m"] <= 0.40, out
    assert summary["truth"]["d_max_m"] <= 1.0, out
    assert summary["drift_pct"] < 3.0, out   # the flow's drift: under 1 % measured
    stats = json.loads((log_dir / "sitl_stats.json").read_text())
    assert stats["vehicle"] == "pelican" and stats["rejected_commands"] == 0
    assert stats["polls"] > 2000 and stats["commands"] > 2000     # 33 Hz of each over 100 s and more
    assert stats["garbage_bytes"] > 10_000                         # 10 s of noise did reach the line ...
    events = (log_dir / "events.log").read_text()
    assert "serial line: 12 bytes outside any frame" in events     # ... and was skipped, the frames kept
    with open(log_dir / "truth.csv", newline="") as f:
        end = list(csv.DictReader(f))[-1]
    assert end["landed"] == "1" and end["armed"] == "0"            # down, motors stopped with the stick gesture
    assert not (log_dir / "pelican.tty").exists()                  # the pty's link went with the simulator
