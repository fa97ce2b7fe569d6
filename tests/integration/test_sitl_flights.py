"""The SITL and the companion as separate processes over MAVLink on UDP loopback, as users run them.

Flights run at --speedup 3 (the SITL and the companion both sped up); each takes 15-35 s of wall time.
"""

from __future__ import annotations

import asyncio
import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion.report import PAPER_TABLE1

pytestmark = pytest.mark.slow
SPEEDUP = "3"  # not 5: a loaded 2-core CI machine keeps 3x with margin (docs/results.md: 10x at best, idle)


def cli(*args, **kw) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", "companion.cli", *args], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, **kw)


def last_truth_row(path: Path) -> dict:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return rows[-1]


def wait_for(condition, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def flight_phase(log_dir: Path) -> str:
    path = log_dir / "flight.csv"
    if not path.exists():
        return ""
    with open(path) as f:
        lines = f.read().splitlines()
    return lines[-1].split(",")[2] if len(lines) > 1 else ""


@pytest.mark.parametrize("mission", ["square", "hexagon", "octagon"])
def test_demo_flies_each_polygon_to_completion_and_landing(mission, tmp_path):
    # The Table 1 setting (ardrone2 profile, moderate wind), one lap each to keep CI short.
    proc = cli("demo", "--mission", mission, "--profile", "ardrone2", "--scenario", "wind-moderate", "--laps", "1",
               "--speedup", SPEEDUP, "--log-dir", str(tmp_path))
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, out
    assert "flight COMPLETED" in out and "vs ground truth" in out
    summary = json.loads((tmp_path / "summary.json").read_text())
    paper = PAPER_TABLE1[mission]
    assert summary["completed"]
    # Against ground truth, within the paper's Table 1 errors (its 3 laps, against its estimate): d_max at most
    # the paper's; d_mean at most 1.5x, as one lap weighs the start and the final stop three times more than
    # three laps do. benchmarks/table1.py holds the 3-lap flights to the paper's own d_mean.
    assert summary["truth"]["d_mean_m"] <= 1.5 * paper["d_mean_m"], out
    assert summary["truth"]["d_max_m"] <= paper["d_max_m"], out
    # The estimate drifts by the odometry's 1 % scale error and noise only: well under 3 % of the distance.
    assert summary["drift_pct"] < 3.0, out
    end = last_truth_row(tmp_path / "truth.csv")
    assert end["landed"] == "1" and end["armed"] == "0"
    for name in ("trajectory_3d.png", "top_view.png", "time_series.png", "flight.tlog", "events.log"):
        assert (tmp_path / name).stat().st_size > 0, name
    # A real flight has no ground truth: the report then gives the estimate's columns only.
    (tmp_path / "truth.csv").rename(tmp_path / "truth.csv.hidden")
    report = cli("report", str(tmp_path), "--no-plots")
    text, _ = report.communicate(timeout=60)
    assert report.returncode == 0, text
    assert "vs estimate" in text and "vs ground truth" not in text


def test_heavier_than_profiled_vehicle_still_flies_the_mission(tmp_path):
    # 25 % payload: the profile's hover thrust (0.5) is wrong by 25 %; the thrust stage's integrator finds it.
    proc = cli("demo", "--scenario", "payload", "--laps", "1", "--speedup", SPEEDUP, "--log-dir", str(tmp_path))
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, out
    summary = json.loads((tmp_path / "summary.json").read_text())
    # never farther from the path than the state machine's 1 m safety zone (profile straight_safety_cross_track_m)
    assert summary["truth"]["d_max_m"] < 1.0, out


def test_flight_on_camera_optical_flow_only(tmp_path):
    # The SITL renders the down-facing camera and streams it over TCP; the companion ignores the vehicle's
    # ODOMETRY and fuses its own optical flow. Issue 4's target: drift <= 3 % of the distance travelled.
    proc = cli("demo", "--odometry", "flow", "--laps", "1", "--speedup", SPEEDUP, "--log-dir", str(tmp_path))
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, out
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["drift_pct"] <= 3.0, out
    assert summary["truth"]["d_max_m"] <= PAPER_TABLE1["square"]["d_max_m"], out
    with open(tmp_path / "flow.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) > 500 and all(int(r["inliers"]) >= 0 for r in rows)
    assert "frames in" in (tmp_path / "events.log").read_text()


def test_textureless_patch_slows_recovers_and_stays_in_the_corridor(tmp_path):
    proc = cli("demo", "--mission", "corridor", "--scenario", "textureless-patch", "--odometry", "flow",
               "--speedup", SPEEDUP, "--log-dir", str(tmp_path))
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, out  # completed and landed
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["truth"]["d_max_m"] < 2.0, out  # issue 4: never leaves a 2 m corridor
    with open(tmp_path / "flight.csv") as f:
        rows = [r for r in csv.DictReader(f) if r["phase"] == "trajectory"]
    over_patch = [r for r in rows if 8.0 <= float(r["north_m"]) <= 10.0]   # the patch spans 7.5-10.5 m north
    beyond = [r for r in rows if 12.0 <= float(r["north_m"]) <= 16.0]
    low_quality_speed = 0.3  # profile flow.low_quality_speed_m_s
    assert min(float(r["speed_limit_m_s"]) for r in over_patch) <= low_quality_speed   # it slowed down there
    assert min(float(r["flow_quality_norm"]) for r in over_patch) < 0.2
    assert min(float(r["flow_quality_norm"]) for r in beyond) > 0.5                     # and recovered after


def start_sitl(tmp_path: Path, port: int, *extra: str) -> subprocess.Popen:
    return cli("sitl", "--connect", f"udpout:127.0.0.1:{port}", "--speedup", SPEEDUP,
               "--truth", str(tmp_path / "truth.csv"), *extra)


def start_run_in_trajectory(log_dir: Path, port: int) -> subprocess.Popen:
    """``companion run`` on the square, returned once it is flying the trajectory."""
    run = cli("run", "--profile", "sitl-quad", "--connect", f"mavlink:udpin:127.0.0.1:{port}",
              "--mission", "square", "--speedup", SPEEDUP, "--log-dir", str(log_dir))
    wait_for(lambda: flight_phase(log_dir) == "trajectory", 60, "trajectory mode")
    return run


def stop(proc: subprocess.Popen) -> str:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=30)
    return out


def test_sigint_mid_flight_lands_the_vehicle(tmp_path, free_port):
    sitl = start_sitl(tmp_path, free_port)
    log_dir = tmp_path / "flight"
    try:
        run = start_run_in_trajectory(log_dir, free_port)
        time.sleep(1.0)
        run.send_signal(signal.SIGINT)
        out, _ = run.communicate(timeout=60)
        outcome = json.loads((log_dir / "outcome.json").read_text())
        assert not outcome["completed"] and outcome["phase"] == "landed", out
        assert "SIGINT: ending the flight (landing)" in out
        end = last_truth_row(tmp_path / "truth.csv")
        assert end["landed"] == "1" and end["armed"] == "0"
    finally:
        stop(sitl)


def test_companion_crash_triggers_the_autopilot_failsafe(tmp_path, free_port):
    sitl = start_sitl(tmp_path, free_port)
    log_dir = tmp_path / "flight"
    try:
        run = start_run_in_trajectory(log_dir, free_port)
        run.kill()  # no clean-up at all: the setpoint stream just stops
        run.communicate(timeout=10)
        wait_for(lambda: last_truth_row(tmp_path / "truth.csv")["mode"] == "hold", 10, "failsafe hold")
        wait_for(lambda: last_truth_row(tmp_path / "truth.csv")["armed"] == "0", 60, "failsafe landing")
        assert last_truth_row(tmp_path / "truth.csv")["landed"] == "1"
    finally:
        out = stop(sitl)
    assert "Failsafe: no offboard setpoint for 1 s, holding" in out
    assert "Failsafe: landing" in out


def test_lost_link_ends_the_mission_with_a_clear_error(tmp_path, free_port):
    sitl = start_sitl(tmp_path, free_port)
    log_dir = tmp_path / "flight"
    run = start_run_in_trajectory(log_dir, free_port)
    sitl.kill()  # the vehicle's link goes silent mid-flight
    sitl.communicate(timeout=10)
    out, _ = run.communicate(timeout=60)
    assert run.returncode == 1, out
    assert "flight aborted: telemetry lost for more than 1 s" in out
    assert "its own failsafe takes over" in out  # the land command could not be delivered
    outcome = json.loads((log_dir / "outcome.json").read_text())
    assert not outcome["completed"] and outcome["phase"] in ("aborted", "landing")


def test_mavsdk_discovers_the_sitl_and_reads_its_telemetry(tmp_path, free_port):
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    sitl = start_sitl(tmp_path, free_port)

    async def read():
        async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as mavsdk:
            await mavsdk.add_any_connection(f"udpin://127.0.0.1:{free_port}")
            system = await mavsdk.first_autopilot(timeout_s=15.0)
            assert system is not None, "MAVSDK found no autopilot"
            telemetry = TelemetryAsync(system)

            async def first(generator):
                async for item in generator:
                    return item

            attitude = await asyncio.wait_for(first(telemetry.subscribe_attitude_euler()), 10)
            battery = await asyncio.wait_for(first(telemetry.subscribe_battery()), 10)
            armed = await asyncio.wait_for(first(telemetry.subscribe_armed()), 10)
            landed = await asyncio.wait_for(first(telemetry.subscribe_landed_state()), 10)
            return await system.has_autopilot(), attitude, battery, armed, landed

    try:
        has_autopilot, attitude, battery, armed, landed = asyncio.run(read())
    finally:
        stop(sitl)
    assert has_autopilot
    assert abs(attitude.roll_deg) < 1.0 and abs(attitude.pitch_deg) < 1.0
    assert battery.remaining_percent == pytest.approx(100.0) and battery.voltage_v == pytest.approx(16.8, abs=0.01)
    assert armed is False
    assert landed.name == "ON_GROUND"
