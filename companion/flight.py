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

from companion.clock import RealClock, SimClock
from companion.logs import FlightLog
from companion.mission.limits import check_mission_limits
from drivers import connection_kind

log = logging.getLogger("companion.flight")


def default_log_dir(mission_name: str) -> Path:
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path("flights") / f"{stamp}-{mission_name}"


_handed_out: set[int] = set()


def _ephemeral_range() -> tuple[int, int]:
    """The kernel's range for ``bind(port 0)`` and outgoing connections (Linux default 32768-60999)."""
    try:
        low, high = Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()
        return int(low), int(high)
    except (OSError, ValueError):
        return 32768, 60999


def _port_is_free(port: int) -> bool:
    for kind in (socket.SOCK_DGRAM, socket.SOCK_STREAM):
        with socket.socket(socket.AF_INET, kind) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                return False
    return True


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A loopback port free right now for UDP and TCP alike (``kind`` is kept for the callers' clarity).

    It is drawn at random from the registered ports below the kernel's ephemeral range, never from
    ``bind(port 0)``: the kernel hands a port it has just released to the next ``bind(0)`` anywhere on the
    machine, so two flights started side by side (a test suite on several workers, two demos) were given the
    same port and one failed with "Address already in use". A random draw from ~20 000 ports, checked free and
    never handed out twice by this process, leaves only a one-in-20 000 race between two processes."""
    import random
    low, _ = _ephemeral_range()
    first, last = 10000, max(low - 1, 10001)
    draw = random.SystemRandom()   # a port is not a simulation input: no seed, nothing to reproduce
    for _ in range(200):
        port = draw.randint(first, last)
        if port not in _handed_out and _port_is_free(port):
            _handed_out.add(port)
            return port
    with socket.socket(socket.AF_INET, kind) as s:   # a machine with almost every port taken: the kernel's pick
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def with_stop_response(profile, on_stop: str | None):
    """``profile`` with ``integrity.on_stop_requested`` set from ``--on-stop`` (None: as the profile says)."""
    if on_stop is None:
        return profile
    from profiles.schema import EndResponse
    response = EndResponse.HOLD if on_stop == "hover" else EndResponse(on_stop)
    return dataclasses.replace(profile, integrity=dataclasses.replace(profile.integrity, on_stop_requested=response))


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


def held_state(app) -> dict:
    """What the companion holds that a ground station can change: the mission in force (a digest of its YAML) and
    every MAVLink parameter's value (outcome.json ``held``: at the start and at the end of the flight)."""
    import hashlib

    from companion.mission.mission_file import mission_yaml
    from companion.params import param_values
    mission = app.mission
    digest = hashlib.sha256(mission_yaml(mission).encode()).hexdigest()[:16] if mission is not None else None
    return {"mission": digest, "params": param_values(app.pending_profile or app.profile)}


def run_companion(profile, mission, connection: str, log_dir: Path, speedup: float = 1.0, on_stop: str | None = None,
                  meta_extra: dict | None = None, odometry: str | None = None, camera: str | None = None, *,
                  gcs: list[str] | None = None, state_dir: Path | None = None, wait_for_start: bool = False,
                  then: str = "land", local_int_scale: float = 1e4, gcs_timeout_s: float | None = 60.0,
                  arm_timeout_s: float = 90.0, lockstep: str | None = None, record_frames: bool = False,
                  gcs_signing=None):
    """Fly ``mission`` against the autopilot at ``connection``; returns the FlightOutcome.

    ``gcs_signing`` (drivers.mavlink.signing.SigningConfig): the ``gcs`` links require MAVLink 2 signing with its
    key and sign what they send; what each dropped is logged at the end and kept in meta.json ``gcs_links``.

    ``on_stop``: "land" or "hold" (also "hover", its former name) overrides the profile's
    ``integrity.on_stop_requested``: what the flight does when it is stopped on request (SIGINT, SIGTERM).

    ``record_frames``: flying on the camera, every frame the flow processes goes to LOGDIR/frames
    (companion.flow.frames.FrameRecorder), for ``companion flow LOGDIR``.

    ``lockstep`` (``tcp:HOST:PORT``, a SITL started with ``--lockstep tcpin:HOST:PORT``): the companion's
    clock is the SITL's simulated time, stepped as companion/lockstep.py describes; ``speedup`` is unused.

    With ``state_dir``, the parameters stored there are applied over the profile, the stored mission is
    flown when ``mission`` is None, and uploads and parameter sets are persisted there. ``gcs``: extra
    MAVLink links where ground stations reach component 191 (it also answers on the autopilot link)."""
    from companion.app import Companion
    from companion.flow.frames import open_frame_source
    from companion.lockstep import HeldFrames, LockstepClient
    from companion.gcs import GroundStationLink
    from companion.params import with_params
    from companion.store import StateStore
    from drivers.mavlink.driver import MavlinkDriver
    from drivers.mavlink.link import MavlinkLink, TlogWriter, parse_connection

    odometry = odometry or profile.estimation.odometry_source.value
    profile = with_stop_response(profile, on_stop)
    if record_frames and odometry != "flow":
        from companion.config import ConfigError, Problem
        raise ConfigError("--record-frames", [Problem("", f"records the camera's frames: it needs --odometry flow "
                                                          f"(this flight's odometry is {odometry!r})")])
    kind = connection_kind(connection)   # a bad connection string fails before anything starts
    ardrone, pelican = kind == "ardrone", kind == "pelican"
    for link in gcs or []:
        parse_connection(link)
    store = StateStore(state_dir) if state_dir is not None else None
    stored_params = {}
    if store is not None:
        stored_params = store.load_params()
        profile, rejected = with_params(profile, stored_params)
        for name, why in rejected.items():
            log.warning("stored parameter %s not applied: %s", name, why)
            stored_params.pop(name)
        if stored_params:
            log.warning("parameters set over MAVLink earlier, from %s, apply over profile %s: %s", store.params_path,
                        profile.name, ", ".join(f"{k} = {v:g}" for k, v in sorted(stored_params.items())))
        if mission is None:
            mission = store.load_mission()
            if mission is not None:
                log.info("flying the stored mission %s (%d waypoints)", store.mission_path, len(mission.waypoints_ned_m))
    if mission is None and not wait_for_start:
        from companion.config import ConfigError, Problem
        raise ConfigError("--mission", [Problem("", "no mission given and none stored; pass --mission, or "
                                                    "--wait-for-start to wait for an upload and MISSION_START")])
    if mission is not None:
        check_mission_limits(profile, mission, mission.name or "mission", odometry)
    route, periodic = mission.route() if mission is not None else ([], False)
    meta = {"command": sys.argv, "profile": profile.name, "mission": mission.name if mission else None,
            "laps": mission.laps if mission else None,
            "connection": connection, "speedup": speedup, "started": _dt.datetime.now().isoformat(timespec="seconds"),
            "profile_data": _profile_data(profile), "route_ned_m": [list(p) for p in route],
            "route_periodic": periodic, "yaw_mode": mission.yaw_mode.value if mission else "hold",
            "odometry": odometry, "camera": camera, "gcs": gcs or [], "lockstep": lockstep,
            "state_dir": str(state_dir) if state_dir is not None else None, "stored_params": stored_params}
    meta.update(meta_extra or {})
    flight_log = FlightLog(log_dir, meta)

    async def main():
        clock = SimClock() if lockstep else RealClock(speedup)
        if ardrone:
            from drivers.ardrone.driver import ArdroneDriver, limits_from_profile
            driver = ArdroneDriver(connection, clock, limits_from_profile(profile))
        elif pelican:
            from drivers.pelican.driver import PelicanDriver
            driver = PelicanDriver(connection, clock, profile)
        else:
            driver = MavlinkDriver(connection, clock, tlog_path=flight_log.tlog_path, arm_timeout_s=arm_timeout_s,
                                   attitude_hz=100.0 if odometry == "flow" else 50.0)
        source = open_frame_source(camera, clock, profile.camera.rate_hz) if camera else None
        client = None
        if lockstep:
            source = HeldFrames(source) if source is not None else None
            sent = ((lambda: driver.sent_datagrams) if ardrone else (lambda: driver.sent_items) if pelican
                    else (lambda: driver.link.sent))
            held_link = driver.hold() if ardrone or pelican else driver.link.hold()
            client = LockstepClient(lockstep, clock, held_link, sent, None, source)
        links = [MavlinkLink(c, 1, 191, TlogWriter(Path(log_dir) / f"gcs{i}.tlog"), signing=gcs_signing)
                 for i, c in enumerate(gcs or [])]
        for link in links:
            if link.signing is None and link.endpoint.host not in ("127.0.0.1", "localhost", "::1"):
                log.warning("ground-station link %s is not signed: anyone who can reach it can upload missions, set "
                            "parameters and command the vehicle ('companion keygen' sets up signing; "
                            "docs/security.md)", link.connection)
            elif link.signing is not None:
                allowed = gcs_signing.allowed_systems
                log.info("ground-station link %s requires MAVLink 2 signing%s", link.connection,
                         f" from systems {sorted(allowed)}" if allowed else "")
        try:
            await driver.open()   # listening before the SITL's first step (in lockstep nothing may be lost)
            for link in links:
                await link.open()
            app = Companion(profile, driver, clock, mission, flight_log, odometry, source,
                            wait_for_start=wait_for_start, then=then, lockstep=client)
            app.store = store
            app.gcs_timeout_s = gcs_timeout_s
            if record_frames and app.estimator.flow_node is not None:
                from companion.flow.frames import FrameRecorder
                app.estimator.flow_node.recorder = FrameRecorder(Path(log_dir) / "frames")
            vehicle_link = None if ardrone or pelican else driver.link   # ground stations also reach us via MAVLink
            ground = GroundStationLink(app, 1, links, vehicle_link, int_scale=local_int_scale)
            if vehicle_link is not None:
                driver.on_foreign_message = lambda msg: ground.feed(msg, driver.link)
            held["start"] = held_state(app)
            try:
                return await app.run()
            finally:
                held["end"] = held_state(app)
        finally:
            driver.close()
            for link in links:
                link.close()
            if links:
                summary = {}
                for link in links:
                    summary[link.connection] = ({"signing": True, **link.signing.summary()} if link.signing is not None
                                                else {"signing": False})
                    if link.signing is not None:
                        log.info("ground-station link %s: %s", link.connection, link.signing.describe())
                flight_log.update_meta(gcs_links=summary)

    held: dict = {}
    outcome = asyncio.run(main())
    (Path(log_dir) / "outcome.json").write_text(json.dumps(
        {"completed": outcome.completed, "phase": outcome.phase.value, "message": outcome.message,
         "trajectory_s": outcome.duration_s, "held": held}, indent=2))
    return outcome


def _profile_data(profile) -> dict:
    from companion.config.schema import to_mapping
    return to_mapping(profile)


def run_sitl(profile, scenario, connections: list[str], speedup: float | None, truth_path: Path | None,
             duration_s: float | None = None, camera: str | None = None, lockstep: str | None = None) -> float:
    """Run the simulator until SIGINT/SIGTERM (or ``duration_s`` of simulated time, or the lockstep companion
    leaving); returns the achieved speedup. ``speedup``: paced, default 1; in lockstep the most it may go."""
    from sitl.server import Sitl

    if connections and connections[0].startswith("pelican:"):   # pelican: alone is a pty with no link to it
        return _run_pelican_sitl(profile, scenario, connections[0], speedup, truth_path, duration_s, camera, lockstep)
    if connections and connection_kind(connections[0]) == "ardrone":
        return _run_ardrone_sitl(profile, scenario, connections[0], speedup, truth_path, duration_s, lockstep, camera)
    sitl = Sitl(profile, scenario, connections, speedup, truth_path, camera_connection=camera,
                lockstep_connection=lockstep)
    wall = _run_until_signal(lambda: sitl.run(duration_s))
    log.info("SITL stopped after %.1f s simulated in %.1f s (%.2fx real time)", sitl.t_s, wall, sitl.achieved_speedup)
    if truth_path is not None:
        Path(truth_path).with_name("sitl_stats.json").write_text(json.dumps(
            {"simulated_s": sitl.t_s, "wall_s": wall, "requested_speedup": speedup,
             "achieved_speedup": sitl.achieved_speedup, "setpoints_received": sitl.setpoints_received,
             "rejected_setpoints": sitl.autopilot.rejected_setpoints, "frames_sent": sitl.frames_sent,
             "frames_dropped": sitl.frames_dropped, "malformed_sent": sitl.malformed_sent}, indent=2))
    return sitl.achieved_speedup


def _run_until_signal(simulation) -> float:
    """Run ``simulation()`` (a coroutine function) until it ends or SIGINT/SIGTERM; the wall seconds it took."""
    async def main():
        task = asyncio.get_running_loop().create_task(simulation())
        for sig in (signal.SIGINT, signal.SIGTERM):
            asyncio.get_running_loop().add_signal_handler(sig, task.cancel)
        try:
            await task
        except asyncio.CancelledError:
            pass

    wall0 = time.monotonic()
    asyncio.run(main())
    return time.monotonic() - wall0


def _fly_simulator(simulator, lockstep: str | None, duration_s: float | None, started=None) -> tuple[float, float]:
    """A simulated vehicle of its own protocol (sitl/ardrone.py, sitl/pelican.py: ``start``, ``run``, ``run_lockstep``,
    ``close``, ``t_s``) flown until it ends or SIGINT/SIGTERM, in lockstep or paced; ``started()`` once it is up.
    Returns the wall seconds and the real-time factor."""
    async def flight():
        await simulator.start()
        if started is not None:
            started()
        try:
            await (simulator.run_lockstep(lockstep, duration_s) if lockstep else simulator.run(duration_s))
        finally:
            simulator.close()

    wall = _run_until_signal(flight)
    return wall, (simulator.t_s / wall if wall > 0 else 0.0)


def _run_ardrone_sitl(profile, scenario, connection: str, speedup: float | None, truth_path: Path | None,
                      duration_s: float | None, lockstep: str | None = None, camera: str | None = None) -> float:
    """The simulated AR.Drone 2.0 (sitl/ardrone.py) on the ports ``ardrone:HOST:AT_PORT:NAVDATA_PORT`` names,
    paced at ``speedup`` or in lockstep, in the scenario's wind, odometry errors, Wi-Fi cuts and seed; ``camera``
    (``tcpin:HOST:PORT``): its video port (PaVE, H.264), as TCP 5555 on the drone."""
    from drivers.ardrone.driver import parse_ardrone_connection
    from sitl.ardrone import SimulatedArdrone

    host, at_port, navdata_port = parse_ardrone_connection(connection)
    drone = SimulatedArdrone(profile, host, at_port, navdata_port, speedup=speedup or 1.0, truth_path=truth_path,
                             scenario=scenario, camera=camera)

    wall, achieved = _fly_simulator(drone, lockstep, duration_s)
    log.info("simulated AR.Drone stopped after %.1f s simulated in %.1f s (%.2fx real time); %d commands run, "
             "%d malformed, %d out of sequence", drone.t_s, wall, achieved, drone.commands_run, drone.problems,
             drone.gate.ignored)
    if truth_path is not None:
        Path(truth_path).with_name("sitl_stats.json").write_text(json.dumps(
            {"simulated_s": drone.t_s, "wall_s": wall, "requested_speedup": speedup, "achieved_speedup": achieved,
             "vehicle": "ardrone2", "commands_run": drone.commands_run, "malformed_commands": drone.problems,
             "out_of_sequence_commands": drone.gate.ignored, "datagrams_lost": drone.datagrams_lost,
             "frames_sent": drone.camera.frames_sent if drone.camera is not None else 0,
             "frames_dropped": drone.camera.frames_dropped if drone.camera is not None else 0}, indent=2))
    return achieved


def _run_pelican_sitl(profile, scenario, connection: str, speedup: float | None, truth_path: Path | None,
                      duration_s: float | None, camera: str | None, lockstep: str | None) -> float:
    """The simulated AscTec AutoPilot (sitl/pelican.py) on a new pseudo-terminal, ``pelican:[LINK]``: LINK (a path)
    becomes a symbolic link to it; the pty's path is printed either way. Paced at ``speedup`` or in lockstep."""
    from sitl.pelican import SimulatedPelican

    rest = connection[len("pelican:"):]
    head, _, baud = rest.rpartition(":")
    link = head if head and baud.isdigit() else rest   # the baud rate, if given, is the companion's to set
    pelican = SimulatedPelican(profile, scenario, link or None, camera, truth_path, speedup or 1.0,
                               lockstep=lockstep is not None)

    def started():
        to_fly = (f"; fly it with  companion run --profile {profile.name} --connect pelican:{link or pelican.path}:57600"
                  f" --camera {camera.replace('tcpin:', 'tcp:')} --lockstep {lockstep.replace('tcpin:', 'tcp:')}"
                  if camera and lockstep else
                  " (the companion flies it on this camera only in lockstep: give --camera and --lockstep; paced, it "
                  "is for tools that speak the AscTec protocol)")
        log.info("simulated AscTec AutoPilot on %s%s%s", pelican.path, f" (linked from {link})" if link else "", to_fly)

    wall, achieved = _fly_simulator(pelican, lockstep, duration_s, started)
    log.info("simulated Pelican stopped after %.1f s simulated in %.1f s (%.2fx real time); %d polls, %d commands, "
             "%d rejected", pelican.t_s, wall, achieved, pelican.reader.polls, pelican.reader.commands,
             pelican.reader.rejected)
    if truth_path is not None:
        Path(truth_path).with_name("sitl_stats.json").write_text(json.dumps(
            {"simulated_s": pelican.t_s, "wall_s": wall, "requested_speedup": speedup, "achieved_speedup": achieved,
             "vehicle": "pelican", "polls": pelican.reader.polls, "commands": pelican.reader.commands,
             "rejected_commands": pelican.reader.rejected, "skipped_bytes": pelican.reader.skipped,
             "items_lost": pelican.lost_items, "garbage_bytes": pelican.garbage_bytes,
             "switched_off_s": pelican.switched_off_s, "commands_while_switch_off": pelican.commands_while_off,
             "frames_sent": pelican.camera.frames_sent if pelican.camera else 0,
             "rangefinder_readings": pelican.range_readings}, indent=2))
    return achieved


def start_sitl_process(profile_name: str, scenario: str, connection: str, speedup: float | None, truth_path: Path,
                       stderr_path: Path, autopilot: str | None = None, camera: str | None = None,
                       lockstep: str | None = None) -> subprocess.Popen:
    """The SITL as its own process (``python -m companion.cli sitl``), as a user would start it."""
    cmd = [sys.executable, "-m", "companion.cli", "sitl", "--profile", profile_name, "--scenario", scenario,
           "--connect", connection, "--truth", str(truth_path)]
    if speedup is not None:
        cmd += ["--speedup", f"{speedup:g}"]
    if autopilot:
        cmd += ["--autopilot", autopilot]
    if camera:
        cmd += ["--camera", camera]
    if lockstep:
        cmd += ["--lockstep", lockstep]
    env = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONHASHSEED="0")
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=open(stderr_path, "w"), env=env)


def stop_process(proc: subprocess.Popen, timeout_s: float = 10.0, exits_by_itself_s: float = 0.0) -> None:
    """Stop the SITL: give it ``exits_by_itself_s`` to end on its own (in lockstep it does when the companion
    leaves, and a SIGTERM during its last writes would lose sitl_stats.json), then SIGTERM, then kill."""
    if exits_by_itself_s > 0.0:
        try:
            proc.wait(exits_by_itself_s)
        except subprocess.TimeoutExpired:
            pass
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def demo(profile_name: str, mission_name: str, scenario: str, speedup: float | None, log_dir: Path | None,
         laps: int | None, autopilot: str | None = None, odometry: str | None = None, *, gcs: list[str] | None = None,
         then: str = "land", wait_for_start: bool = False, state_dir: Path | None = None,
         local_int_scale: float = 1e4, gcs_timeout_s: float | None = 60.0, arm_timeout_s: float = 90.0,
         lockstep: bool = True, record_frames: bool = False, vehicle: str = "mavlink", gcs_signing=None):
    """Start the SITL as a second process, fly the mission over MAVLink/UDP loopback, land, report.
    ``lockstep`` (the default): the two step together as fast as they can, or at most at ``speedup``, the
    same flight for the same seed whatever the machine's load; else both run paced at ``speedup`` (default 5).
    The state directory (uploads, parameters) defaults to LOGDIR/state, so a demo never changes the
    user's stored mission.

    ``vehicle="ardrone2"``: the SITL is the simulated AR.Drone 2.0 (sitl/ardrone.py) and the companion flies it
    through the AR.Drone driver over its own protocol (in lockstep too: the channel counts datagrams).
    ``vehicle="pelican"``: the simulated AscTec AutoPilot (sitl/pelican.py) on a pseudo-terminal linked from
    LOGDIR/pelican.tty, flown through the Pelican driver's serial code on the camera's flow, in lockstep."""
    profile, mission = load_flight_inputs(profile_name, mission_name, laps)
    ardrone, pelican = vehicle == "ardrone2", vehicle == "pelican"
    if pelican:
        from companion.config import ConfigError, Problem
        if odometry not in (None, "flow"):
            raise ConfigError("--odometry", [Problem("", "the Pelican measures no velocity of its own: it flies on the "
                                                         "camera's flow (--odometry flow)")])
        if not lockstep:
            raise ConfigError("--no-lockstep", [Problem("", "the simulated Pelican's camera frames carry simulated "
                                                            "time, which only the lockstep shares with the companion; "
                                                            "fly it in lockstep (the default)")])
        odometry = "flow"
    if ardrone:
        odometry = odometry if odometry == "flow" else "vehicle"   # its own body velocity, or its camera's flow
    if not lockstep and speedup is None:
        speedup = 5.0
    odometry = odometry or profile.estimation.odometry_source.value
    check_mission_limits(profile, mission, str(mission_name), odometry)
    log_dir = log_dir or default_log_dir(mission.name or Path(mission_name).stem)
    log_dir.mkdir(parents=True, exist_ok=True)
    port = free_port()
    camera_port = free_port(socket.SOCK_STREAM) if odometry == "flow" else None
    lockstep_port = free_port(socket.SOCK_STREAM) if lockstep else None
    served = companion_side = None
    if ardrone:
        served = companion_side = f"ardrone:127.0.0.1:{port}:{free_port()}"
    if pelican:
        served = f"pelican:{log_dir / 'pelican.tty'}"
        companion_side = f"{served}:57600"
        if profile.rangefinder is not None:   # the simulated one is linked beside the AutoPilot's pty
            profile = dataclasses.replace(profile, rangefinder=dataclasses.replace(
                profile.rangefinder, device=str(log_dir / "rangefinder.tty")))
    proc = start_sitl_process(profile_name, scenario, served or f"udpout:127.0.0.1:{port}", speedup,
                              log_dir / "truth.csv",
                              log_dir / "sitl.log", autopilot,
                              f"tcpin:127.0.0.1:{camera_port}" if camera_port else None,
                              f"tcpin:127.0.0.1:{lockstep_port}" if lockstep_port else None)
    wall0 = time.monotonic()
    try:
        outcome = run_companion(profile, mission, companion_side or f"udpin:127.0.0.1:{port}", log_dir,
                                speedup or 1.0, meta_extra={"scenario": scenario, "simulated": True,
                                                            "sitl_autopilot": autopilot, "sitl_vehicle": vehicle},
                                lockstep=f"tcp:127.0.0.1:{lockstep_port}" if lockstep_port else None,
                                odometry=odometry,
                                camera=(None if not camera_port else f"ardrone:127.0.0.1:{camera_port}" if ardrone
                                        else f"tcp:127.0.0.1:{camera_port}"),
                                gcs=gcs, state_dir=state_dir or log_dir / "state", wait_for_start=wait_for_start,
                                then=then, local_int_scale=local_int_scale, gcs_timeout_s=gcs_timeout_s,
                                arm_timeout_s=arm_timeout_s, record_frames=record_frames, gcs_signing=gcs_signing)
    finally:
        stop_process(proc, exits_by_itself_s=5.0 if lockstep else 0.0)
    return outcome, log_dir, time.monotonic() - wall0
