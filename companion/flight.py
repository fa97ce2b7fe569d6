"""What ``companion run``, ``companion sitl`` and ``companion demo`` do, apart from argument parsing."""

from __future__ import annotations

import asyncio
import dataclasses
import datetime as _dt
import json
import logging
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from companion.clock import RealClock
from companion.logs import FlightLog

log = logging.getLogger("companion.flight")


def default_log_dir(mission_name: str) -> Path:
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path("flights") / f"{stamp}-{mission_name}"


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def load_flight_inputs(profile_name: str, mission_name: str, laps: int | None):
    from companion.mission.mission_file import load_mission
    from profiles import load_profile

    profile = load_profile(profile_name)
    mission = load_mission(mission_name)
    if laps is not None:
        if not mission.periodic:
            from companion.config import ConfigError, Problem
            raise ConfigError(str(mission_name), [Problem("laps", "--laps needs a periodic mission")])
        mission = dataclasses.replace(mission, laps=laps)
    return profile, mission


def flow_altitude_band_m(profile) -> tuple[float, float]:
    """Heights where the optical flow works: [flow.min_height_m, flow.max_height_m], the top also capped by
    the estimator's highest valid altitude (where the rangefinder or barometer still give a height)."""
    flow = profile.flow
    return flow.min_height_m, min(flow.max_height_m, profile.estimation.altitude_max_m)


def check_flow_altitude_band(profile, mission, source: str) -> None:
    """Flying on optical flow, every waypoint must lie in the flow's altitude band; else a ConfigError
    naming the waypoints (the mission is rejected before anything flies)."""
    from companion.config import ConfigError, Problem

    low, high = flow_altitude_band_m(profile)
    problems = [Problem(f"waypoints[{i % len(mission.waypoints_ned_m)}]",
                        f"altitude {-p[2]:g} m is outside the optical flow's band {low:g}-{high:g} m "
                        f"(profile {profile.name}: flow.min_height_m, flow.max_height_m, estimation.altitude_max_m)")
                for i, p in enumerate(mission.waypoints_ned_m) if not low <= -p[2] <= high]
    if problems:
        raise ConfigError(source, problems)


def run_companion(profile, mission, connection: str, log_dir: Path, speedup: float = 1.0, on_stop: str = "land",
                  meta_extra: dict | None = None, odometry: str = "vehicle", camera: str | None = None):
    """Fly ``mission`` against the autopilot at ``connection``; returns the FlightOutcome."""
    from companion.app import Companion
    from companion.flow.frames import open_frame_source
    from drivers.mavlink.driver import MavlinkDriver
    from drivers.mavlink.link import parse_connection

    parse_connection(connection)  # a bad connection string fails before anything starts
    if odometry == "flow":
        check_flow_altitude_band(profile, mission, mission.name or "mission")
    route, periodic = mission.route()
    meta = {"command": sys.argv, "profile": profile.name, "mission": mission.name, "laps": mission.laps,
            "connection": connection, "speedup": speedup, "started": _dt.datetime.now().isoformat(timespec="seconds"),
            "profile_data": _profile_data(profile), "route_ned_m": [list(p) for p in route],
            "route_periodic": periodic, "yaw_mode": mission.yaw_mode.value, "odometry": odometry,
            "camera": camera}
    meta.update(meta_extra or {})
    flight_log = FlightLog(log_dir, meta)

    async def main():
        clock = RealClock(speedup)
        driver = MavlinkDriver(connection, clock, tlog_path=flight_log.tlog_path)
        source = open_frame_source(camera, clock, profile.camera.rate_hz) if camera else None
        try:
            return await Companion(profile, driver, clock, mission, flight_log, on_stop, odometry, source).run()
        finally:
            driver.close()

    outcome = asyncio.run(main())
    (Path(log_dir) / "outcome.json").write_text(json.dumps(
        {"completed": outcome.completed, "phase": outcome.phase.value, "message": outcome.message,
         "trajectory_s": outcome.duration_s}, indent=2))
    return outcome


def _profile_data(profile) -> dict:
    from companion.config.schema import to_mapping
    return to_mapping(profile)


def run_sitl(profile, scenario, connections: list[str], speedup: float, truth_path: Path | None,
             duration_s: float | None = None, camera: str | None = None) -> float:
    """Run the simulator until SIGINT/SIGTERM (or ``duration_s`` of simulated time); returns the achieved speedup."""
    from sitl.server import Sitl

    sitl = Sitl(profile, scenario, connections, speedup, truth_path, camera_connection=camera)

    async def main():
        task = asyncio.get_running_loop().create_task(sitl.run(duration_s))
        for sig in (signal.SIGINT, signal.SIGTERM):
            asyncio.get_running_loop().add_signal_handler(sig, task.cancel)
        try:
            await task
        except asyncio.CancelledError:
            pass

    wall0 = time.monotonic()
    asyncio.run(main())
    wall = time.monotonic() - wall0
    log.info("SITL stopped after %.1f s simulated in %.1f s (%.2fx real time)", sitl.t_s, wall, sitl.achieved_speedup)
    if truth_path is not None:
        Path(truth_path).with_name("sitl_stats.json").write_text(json.dumps(
            {"simulated_s": sitl.t_s, "wall_s": wall, "requested_speedup": speedup,
             "achieved_speedup": sitl.achieved_speedup, "setpoints_received": sitl.setpoints_received,
             "rejected_setpoints": sitl.autopilot.rejected_setpoints, "frames_sent": sitl.frames_sent,
             "frames_dropped": sitl.frames_dropped}, indent=2))
    return sitl.achieved_speedup


def start_sitl_process(profile_name: str, scenario: str, connection: str, speedup: float, truth_path: Path,
                       stderr_path: Path, autopilot: str | None = None, camera: str | None = None) -> subprocess.Popen:
    """The SITL as its own process (``python -m companion.cli sitl``), as a user would start it."""
    cmd = [sys.executable, "-m", "companion.cli", "sitl", "--profile", profile_name, "--scenario", scenario,
           "--connect", connection, "--speedup", f"{speedup:g}", "--truth", str(truth_path)]
    if autopilot:
        cmd += ["--autopilot", autopilot]
    if camera:
        cmd += ["--camera", camera]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=open(stderr_path, "w"), env=env)


def stop_process(proc: subprocess.Popen, timeout_s: float = 10.0) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def demo(profile_name: str, mission_name: str, scenario: str, speedup: float, log_dir: Path | None,
         laps: int | None, autopilot: str | None = None, odometry: str = "vehicle"):
    """Start the SITL as a second process, fly the mission over MAVLink/UDP loopback, land, report."""
    profile, mission = load_flight_inputs(profile_name, mission_name, laps)
    if odometry == "flow":
        check_flow_altitude_band(profile, mission, str(mission_name))
    log_dir = log_dir or default_log_dir(mission.name or Path(mission_name).stem)
    log_dir.mkdir(parents=True, exist_ok=True)
    port = free_udp_port()
    camera_port = free_udp_port() if odometry == "flow" else None
    proc = start_sitl_process(profile_name, scenario, f"udpout:127.0.0.1:{port}", speedup, log_dir / "truth.csv",
                              log_dir / "sitl.log", autopilot,
                              f"tcpin:127.0.0.1:{camera_port}" if camera_port else None)
    wall0 = time.monotonic()
    try:
        outcome = run_companion(profile, mission, f"udpin:127.0.0.1:{port}", log_dir, speedup,
                                meta_extra={"scenario": scenario, "simulated": True, "sitl_autopilot": autopilot},
                                odometry=odometry, camera=f"tcp:127.0.0.1:{camera_port}" if camera_port else None)
    finally:
        stop_process(proc)
    return outcome, log_dir, time.monotonic() - wall0
