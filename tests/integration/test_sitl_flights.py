"""The SITL and the companion as separate processes over MAVLink on UDP loopback, as users run them.

``companion demo`` flights run in lockstep (its default: deterministic, as fast as both processes go, a few
seconds each), but for the one-waypoint flight (``--no-lockstep``: demo's real-time path); the flights of a
separate ``companion sitl`` and ``companion run`` that are about the wall clock are paced at --speedup 3, as a
user runs them beside other MAVLink tools, so real-time pacing stays tested too.
"""

from __future__ import annotations

import asyncio
import csv
import json
import math
import os
import signal
import socket
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from companion.report import PAPER_TABLE1
from tests.conftest import REPO, companion_popen, companion_run

pytestmark = pytest.mark.slow
SPEEDUP = "3"  # paced flights: a loaded 2-core CI machine keeps 3x with margin (docs/results.md: 10x at best, idle)


def cli(*args, **kw) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return companion_popen(*args, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **kw)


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
        text = f.read()
    # only whole rows: the flight writes the file as this reads it, and the last line may be half written
    # (a suite run once read a last line of two fields)
    rows = text[:text.rfind("\n") + 1].splitlines()[1:]
    fields = rows[-1].split(",") if rows else []
    return fields[2] if len(fields) > 2 else ""


@pytest.mark.parametrize("mission", ["square", "hexagon", "octagon"])
def test_demo_flies_each_polygon_to_completion_and_landing(mission, tmp_path):
    # The Table 1 setting (ardrone2 profile, moderate wind), one lap each to keep CI short.
    # the plots are drawn (and checked) once; --no-plots saves ~2 s a flight
    proc = cli("demo", "--mission", mission, "--profile", "ardrone2", "--scenario", "wind-moderate", "--laps", "1",
               "--log-dir", str(tmp_path), *([] if mission == "square" else ["--no-plots"]))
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
    # issue 13: the speed limits kept on ground truth, within 5 % of v_at_max (ardrone2: 2.0 m/s, along-track and
    # horizontal; 3 laps measure 1.97-2.04 m/s: docs/results.md) and of v_at_z_max (0.75 m/s)
    assert summary["truth"]["v_along_xy_max_m_s"] <= 2.0 * 1.05, out
    assert summary["truth"]["v_z_max_m_s"] <= 0.75 * 1.05, out
    # issue 13: the time-optimal bound (the part of the path flown, from and to the speeds flown) is below the flight
    assert summary["min_time_s"] < summary["duration_s"], out
    # The estimate drifts by the odometry's 1 % scale error and noise only: well under 3 % of the distance.
    assert summary["drift_pct"] < 3.0, out
    # ... the error since take-off over the distance since take-off: the climb and the approach are flown too
    assert summary["drift_distance_m"] > summary["distance_flown_m"] + 1.0, out   # take-off to 1 m at least
    assert summary["drift_pct"] == pytest.approx(100.0 * summary["drift_m"] / summary["drift_distance_m"])
    end = last_truth_row(tmp_path / "truth.csv")
    assert end["landed"] == "1" and end["armed"] == "0"
    # issue 13: the estimator's wind within 0.5 m/s of the scenario's mean (wind-moderate: 1.41 m/s north and
    # east); one lap in benchmarks/wind.py: 0.23-0.31 m/s off
    wind = summary["wind"]
    assert math.dist(wind["end_ne_m_s"], (1.41, 1.41)) <= 0.5, out
    assert "wind estimate at the end" in out
    for name in ("trajectory_3d.png", "top_view.png", "time_series.png", "wind.png", "timing.png", "integrity.png")[
            :6 if mission == "square" else 0] + ("flight.tlog", "events.log"):
        assert (tmp_path / name).stat().st_size > 0, name
    assert mission == "square" or not list(tmp_path.glob("*.png"))   # --no-plots: the report, no figures
    # the loop's timing from flight.csv: every cycle's lateness and duration, the cycles a measurement triggered
    assert "control cycle lateness" in out and "capture to command" in out
    timing = summary["timing"]
    assert timing["lateness_ms"]["n"] == summary["samples"] and 0 < timing["capture_to_command_ms"]["n"] <= summary["samples"]
    # A real flight has no ground truth: the report then gives the estimate's columns only.
    (tmp_path / "truth.csv").rename(tmp_path / "truth.csv.hidden")
    report = cli("report", str(tmp_path), "--no-plots")
    text, _ = report.communicate(timeout=60)
    assert report.returncode == 0, text
    assert "vs estimate" in text and "vs ground truth" not in text


def test_a_one_waypoint_mission_flies_lands_and_reports_what_it_was(tmp_path):
    # issue 13: it flew, landed and printed "flight COMPLETED", then "no report: attempt to get argmin of an empty
    # sequence" and exited 1; `companion report` on its log exited 2 with numpy's error
    mission = tmp_path / "one.yaml"
    mission.write_text("mission_version: 1\nname: one\nframe: local_ned\nperiodic: false\nyaw: {mode: hold}\n"
                       "waypoints:\n  - [1.0, 0.0, -2.0]\n")
    # paced on the wall clock (--no-lockstep), so demo's real-time path stays tested: the shortest flight there is
    proc = cli("demo", "--mission", str(mission), "--no-lockstep", "--speedup", SPEEDUP, "--log-dir", str(tmp_path / "log"))
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 0, out
    assert "flight COMPLETED" in out and "a route with no leg to fly (one waypoint)" in out, out
    summary = json.loads((tmp_path / "log" / "summary.json").read_text())
    assert summary["truth"]["d_max_m"] < 0.5, out   # the hover at the waypoint (planner.checkpoint_clearance_m)
    report = cli("report", str(tmp_path / "log"), "--no-plots")
    text, _ = report.communicate(timeout=60)
    assert report.returncode == 0 and "no leg to fly" in text, text


def test_an_out_and_back_is_measured_leg_by_leg_and_keeps_its_speed_limit(tmp_path):
    # issue 13: the report took each sample's direction from the globally nearest path point, so the return leg
    # over the outbound one counted as negative speed (a 40 m corridor: v_mean 0.00)
    proc = cli("demo", "--mission", str(REPO / "tests" / "data" / "routes" / "out-and-back.yaml"),
               "--log-dir", str(tmp_path), "--no-plots")
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 0, out
    summary = json.loads((tmp_path / "summary.json").read_text())
    truth = summary["truth"]
    # 40 m of path in the time in trajectory mode: the mean along-track speed, within 3 % (the vehicle stops
    # 0.1-0.2 m short of the reversal and of the end, 1 % of the path, and starts up to 0.1 m off waypoint 0)
    assert truth["v_mean_m_s"] == pytest.approx(40.0 / summary["duration_s"], rel=0.03), out
    assert truth["d_max_m"] < 0.5, out    # a straight line in calm air: tight tracking (measured 0.21 m)
    # issue 13's bound on ground truth: never over the profile's v_at_max (sitl-quad: 2.0 m/s) by more than 5 %
    assert truth["v_along_xy_max_m_s"] <= 2.0 * 1.05, out
    assert summary["min_time_s"] < summary["duration_s"], out   # the time-optimal bound is one
    # the hold after the route is on its last waypoint (0, 0), not where the vehicle came within the 0.35 m
    # clearance of it: it lands 0.06 m from it (0.27 m when it held where it was); calm air, the autopilot's land
    end = last_truth_row(tmp_path / "truth.csv")
    assert math.hypot(float(end["north_m"]), float(end["east_m"])) < 0.2, end


def test_the_ardrone2_out_and_back_keeps_its_speed_limit_in_gusts(tmp_path):
    # issue 13: on a 20 m leg at the cap, a 0.5 m/s gust carried the vehicle to 2.22 m/s on truth (v_at_max 2.0)
    # with the original's speed-loop gains (0.4 deg of tilt per 0.1 m/s); the profile's 3x: 2.05 m/s
    proc = cli("demo", "--mission", str(REPO / "tests" / "data" / "routes" / "out-and-back.yaml"), "--profile",
               "ardrone2", "--scenario", "wind-moderate", "--log-dir", str(tmp_path), "--no-plots")
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 0, out
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["completed"], out
    assert summary["truth"]["v_along_xy_max_m_s"] <= 2.0 * 1.05, out   # issue 13's 5 %
    assert summary["min_time_s"] < summary["duration_s"], out
    assert summary["truth"]["d_max_m"] < 0.5, out    # a straight line and back: measured 0.18 m (0.28 before)


def test_heavier_than_profiled_vehicle_still_flies_the_mission(tmp_path):
    # 25 % payload: the profile's hover thrust (0.5) is wrong by 25 %; the thrust stage's integrator finds it
    proc = cli("demo", "--scenario", "payload", "--laps", "1", "--log-dir", str(tmp_path), "--no-plots")
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, out
    summary = json.loads((tmp_path / "summary.json").read_text())
    # never farther from the path than the state machine's 1 m safety zone (profile straight_safety_cross_track_m)
    assert summary["truth"]["d_max_m"] < 1.0, out


def test_flight_on_camera_optical_flow_only(tmp_path):
    # The SITL renders the down-facing camera and streams it over TCP; the companion ignores the vehicle's
    # ODOMETRY and fuses its own optical flow. Issue 4's target: drift <= 3 % of the distance travelled.
    proc = cli("demo", "--odometry", "flow", "--laps", "1", "--log-dir", str(tmp_path), "--no-plots")
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, out
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["drift_pct"] <= 3.0, out
    assert summary["truth"]["d_max_m"] <= PAPER_TABLE1["square"]["d_max_m"], out
    with open(tmp_path / "flow.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) > 500 and all(int(r["inliers"]) >= 0 for r in rows)
    assert "frames in" in (tmp_path / "events.log").read_text()


@pytest.fixture(scope="module")
def corridor_flow_flights(tmp_path_factory):
    """``companion demo`` on the camera's flow along the corridor over the textureless patch, twice with the same
    seed: the flights of the three tests below. The second records its frames (--record-frames), which must not
    change the flight."""
    logs = []
    for k in (1, 2):
        log = tmp_path_factory.mktemp(f"corridor{k}")
        proc = cli("demo", "--mission", "corridor", "--scenario", "textureless-patch", "--odometry", "flow",
                   "--log-dir", str(log), "--no-plots", *(["--record-frames"] if k == 2 else []))
        out, _ = proc.communicate(timeout=300)
        logs.append((log, proc.returncode, out))
    return logs


def test_lockstep_flights_with_the_same_seed_are_identical(corridor_flow_flights):
    # The camera, the flow worker thread and OpenCV all take part: in lockstep none of their timing can change
    # the flight, so two runs give the same ground-truth trajectory sample for sample (issue 11: below 1 mm).
    truths = []
    for log, returncode, out in corridor_flow_flights:
        assert returncode == 0, out
        with open(log / "truth.csv", newline="") as f:
            truths.append([(float(r["t_s"]), float(r["north_m"]), float(r["east_m"]), float(r["down_m"]))
                           for r in csv.DictReader(f)])
    first, second = truths
    assert len(first) == len(second) > 1000
    worst = max(max(abs(a - b) for a, b in zip(p, q)) for p, q in zip(first, second))
    assert worst < 1e-3, f"runs differ by up to {worst:.4f} m"


def test_companion_flow_reproduces_the_flights_samples_from_its_recorded_frames(corridor_flow_flights):
    # Issue 14: `companion flow` on a recorded SITL sequence reproduces the in-flight flow samples of that flight
    # (the same estimator on the same frames with the same attitude, gyro and heights, read back from flow.csv).
    log, returncode, out = corridor_flow_flights[1]
    assert returncode == 0, out
    frames = list((log / "frames").glob("*.png"))
    proc = companion_run("flow", str(log), "--no-plot", capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    stats = json.loads((log / "flow_replay.json").read_text())
    with open(log / "flow.csv") as f:
        flown = list(csv.DictReader(f))
    assert stats["frames"] == len(frames) > 500 and stats["samples"] == len(flown)
    assert stats["flight"]["compared"] == len(flown)
    assert stats["flight"]["max_difference_m_s"] <= 1e-4, proc.stdout   # flow.csv holds velocities to 1e-4 m/s
    # against ground truth, the samples the flight trusted (quality >= flow.low_quality_norm) stay within the
    # envelope's accuracy on average (issue 4: RMS <= 0.05 m/s at cruise; this includes the manoeuvres)
    assert stats["error_trusted"]["p50_m_s"] <= 0.05, proc.stdout


def test_textureless_patch_slows_recovers_and_stays_in_the_corridor(corridor_flow_flights):
    tmp_path, returncode, out = corridor_flow_flights[0]
    assert returncode == 0, out  # completed and landed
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
    # The poor flow over the patch, read near still, is not fused: the estimate follows the truth on the EKF's
    # prediction (within 0.08 m/s measured; 0.2 allowed. Fused with its noise widened, it fell 1.45 m/s below the
    # truth), so the envelope's limit brakes the vehicle itself (1.84 -> 1.39 m/s on truth within the patch; fused:
    # 1.73 at the least).
    with open(tmp_path / "truth.csv", newline="") as f:
        truth = list(csv.DictReader(f))
    stamps = [float(r["t_s"]) for r in truth]
    true_at = lambda key, t: float(np.interp(t, stamps, [float(r[key]) for r in truth]))  # noqa: E731
    error = [math.hypot(float(r["vn_m_s"]) - true_at("vn_m_s", float(r["vehicle_t_s"])),
                        float(r["ve_m_s"]) - true_at("ve_m_s", float(r["vehicle_t_s"]))) for r in over_patch]
    assert max(error) < 0.2, out
    speeds = [math.hypot(true_at("vn_m_s", float(r["vehicle_t_s"])), true_at("ve_m_s", float(r["vehicle_t_s"])))
              for r in over_patch]
    assert min(speeds) < speeds[0] - 0.3, out


# Flights of `companion run` against `companion sitl` step in lockstep at most this fast, unless a test is about
# the wall clock (a stopped process, a killed SITL): then they are paced at SPEEDUP. In lockstep a loaded machine
# only slows them down; after a companion leaves mid-air the SITL runs on paced at this speedup.
LOCKSTEP_SPEEDUP = "8"


def lockstep_args(port: int | None) -> tuple[list[str], list[str]]:
    """The SITL's and the companion's arguments to step in lockstep on TCP ``port`` (none when None)."""
    if port is None:
        return [], []
    return ["--lockstep", f"tcpin:127.0.0.1:{port}"], ["--lockstep", f"tcp:127.0.0.1:{port}"]


def start_sitl(tmp_path: Path, port: int, *extra: str, lockstep: int | None = None) -> subprocess.Popen:
    return cli("sitl", "--connect", f"udpout:127.0.0.1:{port}", "--speedup", LOCKSTEP_SPEEDUP if lockstep else SPEEDUP,
               "--truth", str(tmp_path / "truth.csv"), *lockstep_args(lockstep)[0], *extra)


def start_run_in_trajectory(log_dir: Path, port: int, *extra: str, lockstep: int | None = None) -> subprocess.Popen:
    """``companion run`` on the square, returned once it is flying the trajectory."""
    run = cli("run", "--profile", "sitl-quad", "--connect", f"mavlink:udpin:127.0.0.1:{port}",
              "--mission", "square", "--speedup", SPEEDUP, "--log-dir", str(log_dir), "--no-plots",
              *lockstep_args(lockstep)[1],
              *extra)
    wait_for(lambda: flight_phase(log_dir) == "trajectory", 60, "trajectory mode")
    return run


@pytest.fixture
def tcp_port() -> int:
    from companion.flight import free_port
    return free_port(socket.SOCK_STREAM)


def stop(proc: subprocess.Popen) -> str:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=30)
    return out


def test_sigint_mid_flight_lands_the_vehicle(tmp_path, free_port, tcp_port):
    sitl = start_sitl(tmp_path, free_port, lockstep=tcp_port)
    log_dir = tmp_path / "flight"
    try:
        run = start_run_in_trajectory(log_dir, free_port, lockstep=tcp_port)
        time.sleep(0.3)
        run.send_signal(signal.SIGINT)
        out, _ = run.communicate(timeout=60)
        outcome = json.loads((log_dir / "outcome.json").read_text())
        assert not outcome["completed"] and outcome["phase"] == "landed", out
        assert "SIGINT: ending the flight (landing)" in out
        end = last_truth_row(tmp_path / "truth.csv")
        assert end["landed"] == "1" and end["armed"] == "0"
    finally:
        stop(sitl)



def test_sigint_with_on_stop_hold_hands_the_vehicle_over_to_the_autopilots_hold(tmp_path, free_port, tcp_port):
    """The policy answers a stop request like any other event: with --on-stop hold (integrity.on_stop_requested)
    the vehicle goes into PX4's own hold (AUTO.LOITER) in the air and the companion commands it no more."""
    sitl = start_sitl(tmp_path, free_port, lockstep=tcp_port)
    log_dir = tmp_path / "flight"
    try:
        run = start_run_in_trajectory(log_dir, free_port, "--on-stop", "hold", lockstep=tcp_port)
        time.sleep(0.3)
        run.send_signal(signal.SIGINT)
        out, _ = run.communicate(timeout=60)
        outcome = json.loads((log_dir / "outcome.json").read_text())
        assert not outcome["completed"] and outcome["phase"] == "handed_over", out
        assert "SIGINT: ending the flight (handing over to the autopilot's hold)" in out, out
        assert "autopilot mode hold" in out, out     # PX4's AUTO.LOITER, as the driver reads it back
        time.sleep(0.5)                              # the SITL flies on, paced, under the autopilot's hold
        end = last_truth_row(tmp_path / "truth.csv")
        assert end["landed"] == "0" and end["armed"] == "1", end
    finally:
        stop(sitl)

def test_ctrl_c_during_a_commanded_landing_waits_for_touchdown(tmp_path, free_port, tcp_port):
    """A ground station's land, then Ctrl-C while landing: the companion keeps waiting for touchdown and only
    then rests the autopilot. (The Ctrl-C once cut the wait short: the flight was marked landed and the
    autopilot put back in its ground mode in the air.)"""
    from companion.flight import free_port as another_port
    sitl = start_sitl(tmp_path, free_port, lockstep=tcp_port)
    log_dir, gcs_port = tmp_path / "flight", another_port()
    try:
        run = start_run_in_trajectory(log_dir, free_port, "--gcs", f"udpin:127.0.0.1:{gcs_port}", "--state-dir",
                                      str(tmp_path / "state"), lockstep=tcp_port)
        land = cli("command", "land", "--connect", f"udpout:127.0.0.1:{gcs_port}")
        assert land.wait(30) == 0, land.communicate()[0]
        wait_for(lambda: flight_phase(log_dir) == "landing", 20, "the landing")
        run.send_signal(signal.SIGINT)
        out, _ = run.communicate(timeout=60)
        assert "already landing: waiting for touchdown" in out, out
        outcome = json.loads((log_dir / "outcome.json").read_text())
        assert outcome["phase"] == "landed" and not outcome["completed"], out
        with open(tmp_path / "truth.csv", newline="") as f:
            rows = list(csv.DictReader(f))
        airborne = [r["mode"] for r in rows if r["landed"] == "0" and r["armed"] == "1"]
        after_land = airborne[next(i for i, m in enumerate(airborne) if m == "land"):]
        assert set(after_land) == {"land"}, set(after_land)   # never out of LAND before touchdown
        assert rows[-1]["landed"] == "1" and rows[-1]["armed"] == "0"
    finally:
        stop(sitl)


def test_a_stopped_companion_lands_the_vehicle_when_it_runs_again(tmp_path, free_port):
    """Issue 12: SIGSTOP for 1 s of wall time mid-route (3 s of this paced clock). PX4 falls back to Position mode
    on its own meanwhile; when the companion runs again, its next control cycle is seconds late
    (control.max_lateness_s 0.25 s), so it says why and lands the vehicle (once it hovered for ever)."""
    sitl = start_sitl(tmp_path, free_port)
    log_dir = tmp_path / "flight"
    try:
        run = start_run_in_trajectory(log_dir, free_port)
        run.send_signal(signal.SIGSTOP)
        time.sleep(1.0)
        run.send_signal(signal.SIGCONT)
        out, _ = run.communicate(timeout=60)
        assert "the loop was stopped or starved of CPU" in out and "telemetry lost" not in out, out
        outcome = json.loads((log_dir / "outcome.json").read_text())
        assert not outcome["completed"] and outcome["phase"] == "aborted" and "starved of CPU" in outcome["message"], out
        assert "phase landing -> landed" in out
        end = last_truth_row(tmp_path / "truth.csv")
        assert end["landed"] == "1" and end["armed"] == "0"
    finally:
        stop(sitl)


def test_companion_crash_meets_px4s_own_failsafe_position_mode_by_default(tmp_path, free_port, tcp_port):
    # PX4's default COM_OBL_RC_ACT 0: 1.118 s after the last setpoint it falls back to Position mode (recorded)
    # and holds there; it does not land by itself. In lockstep the SITL runs on, paced, once the companion is gone.
    sitl = start_sitl(tmp_path, free_port, lockstep=tcp_port)
    log_dir = tmp_path / "flight"
    try:
        run = start_run_in_trajectory(log_dir, free_port, lockstep=tcp_port)
        run.kill()  # no clean-up at all: the setpoint stream just stops
        run.communicate(timeout=10)
        wait_for(lambda: last_truth_row(tmp_path / "truth.csv")["mode"] == "position", 10, "Position mode")
        held = last_truth_row(tmp_path / "truth.csv")
        time.sleep(5.0 / float(LOCKSTEP_SPEEDUP))
        now = last_truth_row(tmp_path / "truth.csv")
        assert now["mode"] == "position" and now["armed"] == "1" and now["landed"] == "0"
        moved = math.dist([float(held["north_m"]), float(held["east_m"])], [float(now["north_m"]), float(now["east_m"])])
        assert moved < 1.0   # it holds its position (it braked from trajectory speed first)
        # The companion restarted (as its service would be) finds the vehicle in the air and never takes it over:
        # no mode change, no arming, no command; the autopilot keeps it (issue 12).
        again = cli("run", "--profile", "sitl-quad", "--connect", f"mavlink:udpin:127.0.0.1:{free_port}",
                    "--mission", "square", "--speedup", LOCKSTEP_SPEEDUP, "--log-dir", str(tmp_path / "again"),
                    "--no-plots")
        out_again, _ = again.communicate(timeout=60)
        assert again.returncode == 1, out_again
        assert "refusing to take off: the autopilot says the vehicle is in the air" in out_again, out_again
        after = last_truth_row(tmp_path / "truth.csv")
        assert after["mode"] == "position" and after["armed"] == "1" and after["landed"] == "0"
    finally:
        out = stop(sitl)
    assert "failsafe position (COM_OBL_RC_ACT 0)" in out
    assert "event Failsafe activated, triggering fallback_posctrl" in out
    assert "the companion left" in out and "with the vehicle in the air: running on" in out


def test_companion_crash_with_com_obl_rc_act_land_lands_the_vehicle(tmp_path, free_port, tcp_port):
    # the setting docs/drivers.md recommends without GPS: COM_OBL_RC_ACT 4 (Land)
    profile = tmp_path / "quad-land.yaml"
    text = (REPO / "profiles" / "sitl-quad.yaml").read_text()
    profile.write_text(text.replace("sim:\n", "sim:\n  autopilot_params:\n    - {name: COM_OBL_RC_ACT, value: 4}\n"))
    sitl = start_sitl(tmp_path, free_port, "--profile", str(profile), lockstep=tcp_port)
    log_dir = tmp_path / "flight"
    try:
        run = start_run_in_trajectory(log_dir, free_port, lockstep=tcp_port)
        run.kill()
        run.communicate(timeout=10)
        wait_for(lambda: last_truth_row(tmp_path / "truth.csv")["mode"] == "land", 10, "the failsafe landing")
        out, _ = sitl.communicate(timeout=60)   # landed and disarmed, the SITL ends by itself
    finally:
        if sitl.poll() is None:
            stop(sitl)
    assert sitl.returncode == 0
    end = last_truth_row(tmp_path / "truth.csv")
    assert end["armed"] == "0" and end["landed"] == "1"
    assert "failsafe land (COM_OBL_RC_ACT 4)" in out


def test_lost_link_ends_the_mission_with_a_clear_error(tmp_path, free_port):
    sitl = start_sitl(tmp_path, free_port)
    log_dir = tmp_path / "flight"
    run = start_run_in_trajectory(log_dir, free_port)
    sitl.kill()  # the vehicle's link goes silent mid-flight
    sitl.communicate(timeout=10)
    out, _ = run.communicate(timeout=60)
    assert run.returncode == 1, out
    assert "flight aborted: telemetry lost: nothing from the autopilot" in out, out
    assert "land not confirmed" in out   # asked again (a link cut for 10 s comes back: sitl/faults.yaml) ...
    assert "its own failsafe takes over" in out  # ... but this one never does: the land could not be delivered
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


def test_mavsdk_action_arms_takes_off_and_lands_the_sitl(tmp_path, free_port):
    # A real client's commands, NaN parameters included (MAVSDK's arm sends param2 = NaN, its take-off a NaN
    # altitude that PX4 reads as MIS_TAKEOFF_ALT): every one must be answered as PX4 answers it.
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    sitl = start_sitl(tmp_path, free_port)

    async def until(generator, condition, timeout_s):
        async def watch():
            async for item in generator:
                if condition(item):
                    return item
        return await asyncio.wait_for(watch(), timeout_s)

    async def fly():
        async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as mavsdk:
            await mavsdk.add_any_connection(f"udpin://127.0.0.1:{free_port}")
            system = await mavsdk.first_autopilot(timeout_s=15.0)
            assert system is not None, "MAVSDK found no autopilot"
            action, telemetry = ActionAsync(system), TelemetryAsync(system)
            await action.arm()
            await until(telemetry.subscribe_armed(), lambda armed: armed, 10)
            await action.takeoff()
            await until(telemetry.subscribe_in_air(), lambda in_air: in_air, 20)
            await asyncio.sleep(3.0 / float(SPEEDUP))
            airborne_height = -float(last_truth_row(tmp_path / "truth.csv")["down_m"])
            await action.land()
            await until(telemetry.subscribe_landed_state(), lambda state: state.name == "ON_GROUND", 60)
            await until(telemetry.subscribe_armed(), lambda armed: not armed, 30)
            return airborne_height

    try:
        height = asyncio.run(fly())
    finally:
        out = stop(sitl)
    assert height > 1.0   # climbing to MIS_TAKEOFF_ALT (2.5 m), as PX4 takes a NaN take-off altitude
    end = last_truth_row(tmp_path / "truth.csv")
    assert end["landed"] == "1" and end["armed"] == "0"
    assert "Using minimum takeoff altitude: 2.50 m" in out


@pytest.mark.parametrize("scenario, says", [
    ("no-position", ["refusing to take off: no horizontal velocity: never measured",
                     "ODOMETRY at 30 Hz: DENIED (No ap_message for mavlink id (331))",
                     "no LOCAL_POSITION_NED received"]),
    ("no-altitude", ["refusing to take off: no altitude: never measured", "no DISTANCE_SENSOR received",
                     "HIGHRES_IMU: no pressure altitude in it"]),
])
def test_the_companion_refuses_to_take_off_blind(tmp_path, scenario, says):
    # ArduCopter with nothing that gives the quantity: the companion names what it asked for and what the
    # autopilot answered, and never arms (an estimate with no altitude once climbed to 62.5 m)
    proc = cli("demo", "--autopilot", "ardupilot", "--scenario", scenario, "--log-dir", str(tmp_path))
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 1, out
    for text in says:
        assert text in out, out
    with open(tmp_path / "truth.csv", newline="") as f:
        assert all(row["armed"] == "0" for row in csv.DictReader(f))
    meta = json.loads((tmp_path / "meta.json").read_text())
    assert "ODOMETRY at 30 Hz: DENIED (No ap_message for mavlink id (331))" in meta["refused_streams"]
