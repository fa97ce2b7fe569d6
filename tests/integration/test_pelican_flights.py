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


def test_a_rangefinder_the_profile_names_gives_the_pelicans_height(tmp_path):
    """Issue 16: the height from the rangefinder the profile names (drivers/rangefinder.py, MaxBotix serial), else
    the AutoPilot's: the simulated one on a pty of its own beside the AutoPilot's, read by the companion itself. On
    the ground it reads its minimum (no height: the AutoPilot's stands in), in the air the height."""
    profile = yaml.safe_load((REPO / "profiles" / "pelican.yaml").read_text())
    profile.update(name="pelican-rangefinder", rangefinder={"device": "/dev/ttyUSB1"})   # demo links the simulated one
    (tmp_path / "pelican-rangefinder.yaml").write_text(yaml.safe_dump(profile))
    (tmp_path / "hover.yaml").write_text(yaml.safe_dump({"mission_version": 1, "name": "hover", "frame": "local_ned",
                                                         "periodic": False, "waypoints": [[0.0, 0.0, -2.0]]}))
    log_dir = tmp_path / "flight"
    proc = companion_popen("demo", "--vehicle", "pelican", "--profile", str(tmp_path / "pelican-rangefinder.yaml"),
                           "--mission", str(tmp_path / "hover.yaml"), "--scenario", "calm", "--no-plots",
                           "--log-dir", str(log_dir), env=dict(os.environ, PYTHONUNBUFFERED="1"),
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0 and "flight COMPLETED" in out, out
    events = (log_dir / "events.log").read_text()
    assert f"altitude: the rangefinder on {log_dir / 'rangefinder.tty'} within its range" in events
    stats = json.loads((log_dir / "sitl_stats.json").read_text())
    assert stats["rangefinder_readings"] > 100              # 10 Hz over the flight (14 s)
    with open(log_dir / "flight.csv", newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["phase"] in ("trajectory", "holding")]
    with open(log_dir / "truth.csv", newline="") as f:
        truth = list(csv.DictReader(f))
    times = [float(r["t_s"]) for r in truth]
    import bisect
    errors = []
    for r in rows:
        t = truth[max(bisect.bisect(times, float(r["vehicle_t_s"])) - 1, 0)]
        errors.append(abs(float(r["down_m"]) - float(t["down_m"])))
    # the estimate's height against the truth at 2 m: within 0.1 m (measured 0.02 m RMS, 0.08 m at most, on the
    # square, where the AutoPilot's pressure height gave 0.04 / 0.12 m: docs/results.md)
    assert rows and max(errors) < 0.1, max(errors)
    assert not (log_dir / "rangefinder.tty").exists()        # its link went with the simulator
