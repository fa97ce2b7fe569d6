"""Ground stations against the companion: `companion run --wait-for-start` with the SITL behind it, both as
processes, and clients no one here wrote (MAVProxy, pymavlink's mavwp) or ours (`companion mission/param`),
all over UDP loopback. The vehicle stays on the ground: missions and parameters are handled before flight."""

from __future__ import annotations

import asyncio
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil, mavwp

from companion.flight import free_port
from companion.logs import last_phase
from companion.mission.formats import write_wpl
from companion.mission.mission_file import load_mission
from companion.params import PARAMS
from tests.conftest import companion_popen, companion_run

pytestmark = pytest.mark.slow
ENV = dict(os.environ, PYTHONUNBUFFERED="1")


def cli_run(*args, timeout=60) -> subprocess.CompletedProcess:
    return companion_run(*args, capture_output=True, text=True, timeout=timeout, env=ENV)


# Ground-station flights step in lockstep with the SITL, at most this fast: a ground station works in wall time,
# and at this pace its commands (a CLI process takes ~1 s to start) still come within a few simulated seconds;
# in lockstep a loaded machine only slows the flight down (paced flights keep 3x: test_sitl_flights.SPEEDUP).
LOCKSTEP_SPEEDUP = "8"


class Companion:
    """A SITL and ``companion run ARGS`` against it, as processes, with a ground-station link (``self.gcs``).
    ``speedup`` runs both faster than real time (paced on the wall clock, or with ``lockstep`` the most the
    lockstep may go: one run of the companion, as the SITL ends when it leaves); ``ready`` is the phase to wait
    for at each start."""

    def __init__(self, root: Path, *run_args: str, speedup: str = "1", ready: str = "waiting", lockstep: bool = False,
                 sitl_args: tuple[str, ...] = (), env: dict | None = None):
        self.root, self.run_args, self.speedup, self.ready = root, run_args, speedup, ready
        self.env = dict(ENV, **(env or {}))   # the companion's environment
        self.state = root / "state"
        self.port, self.gcs_port = free_port(), free_port()
        self.lockstep = f"127.0.0.1:{free_port(socket.SOCK_STREAM)}" if lockstep else None
        self.gcs = f"udpout:127.0.0.1:{self.gcs_port}"
        self.log_dir = root / "flight"
        self.log_dir.mkdir(exist_ok=True)
        extra = ["--lockstep", f"tcpin:{self.lockstep}"] if self.lockstep else []
        self.sitl = companion_popen("sitl", "--connect", f"udpout:127.0.0.1:{self.port}", "--speedup", speedup,
                                    "--truth", str(self.log_dir / "truth.csv"), *extra, *sitl_args, env=ENV,
                                    stdout=subprocess.DEVNULL, stderr=open(root / "sitl.log", "w"))
        self.proc = None
        self.start()

    def start(self) -> None:
        (self.log_dir / "events.log").unlink(missing_ok=True)
        self.proc = companion_popen("run", "--connect", f"mavlink:udpin:127.0.0.1:{self.port}", "--gcs",
                                    f"udpin:127.0.0.1:{self.gcs_port}", "--state-dir", str(self.state), "--speedup",
                                    self.speedup, "--log-dir", str(self.log_dir), "--no-plots", *self.run_args,
                                    *(["--lockstep", f"tcp:{self.lockstep}"] if self.lockstep else []), env=self.env,
                                    stdout=open(self.root / "companion.out", "w"), stderr=subprocess.STDOUT)
        if self.ready:
            self.wait_phase(self.ready, 30)

    def phase(self) -> str:
        return last_phase(self.log_dir)

    def wait_phase(self, phase: str, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while self.phase() != phase:
            assert self.proc.poll() is None and time.monotonic() < deadline, (phase, self.phase(), self.events())
            time.sleep(0.1)

    def events(self) -> str:
        path = self.log_dir / "events.log"
        return path.read_text() if path.exists() else ""

    def finish(self) -> str:
        """The companion's output once it has exited (after a landing); a file, as a pipe nobody reads would
        fill up and block the companion's logging."""
        self.proc.wait(120)
        return (self.root / "companion.out").read_text()

    def stop(self) -> None:
        self.proc.send_signal(signal.SIGTERM)
        self.proc.wait(20)

    def close(self) -> None:
        for proc in (self.proc, self.sitl):
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(20)
                except subprocess.TimeoutExpired:
                    proc.kill()


@pytest.fixture(scope="module")
def companion(tmp_path_factory):
    c = Companion(tmp_path_factory.mktemp("ground"), "--wait-for-start")
    yield c
    c.close()


def download(c: Companion, path: Path):
    result = cli_run("mission", "download", str(path), "--connect", c.gcs)
    assert result.returncode == 0, result.stderr
    return load_mission(path)


def test_cli_upload_download_clear_and_an_invalid_upload(companion, tmp_path):
    up = cli_run("mission", "upload", "hexagon", "--connect", companion.gcs)
    assert up.returncode == 0, up.stderr
    assert "upload: item 7/7" in up.stderr and "uploaded hexagon: 6 waypoints" in up.stdout  # 6 + DO_JUMP
    back = download(companion, tmp_path / "back.plan")
    hexagon = load_mission("hexagon")
    assert np.allclose(back.waypoints_ned_m, hexagon.waypoints_ned_m, atol=1e-4)  # 1e4 integer scaling: 0.1 mm
    assert (back.periodic, back.laps) == (hexagon.periodic, hexagon.laps)
    assert load_mission(companion.state / "mission.yaml").waypoints_ned_m == back.waypoints_ned_m  # persisted

    far = tmp_path / "far.waypoints"  # valid as a file, outside the companion's geofence (sitl-quad: 50 m)
    far.write_text("QGC WPL 110\n0\t1\t1\t16\t0\t0\t0\t0\t0\t0\t-2\t1\n1\t0\t1\t16\t0\t0\t0\t0\t80\t0\t-2\t1\n")
    bad = cli_run("mission", "upload", str(far), "--connect", companion.gcs)
    assert bad.returncode == 1
    assert "upload rejected: MAV_MISSION_INVALID_PARAM5_X" in bad.stderr
    assert "item 1: 80.0 m from the origin is outside the geofence (geofence.radius_m = 50" in bad.stderr
    assert download(companion, tmp_path / "still.yaml").waypoints_ned_m == back.waypoints_ned_m  # nothing changed

    assert cli_run("mission", "clear", "--connect", companion.gcs).returncode == 0
    empty = cli_run("mission", "download", "--connect", companion.gcs)
    assert empty.returncode == 0 and "no mission on the companion" in empty.stdout
    assert not (companion.state / "mission.yaml").exists()


def test_a_ground_station_on_the_autopilot_link_is_answered_too(companion):
    # As behind mavlink-router or an autopilot that forwards: the GCS's packets arrive on the link the
    # companion shares with the autopilot (here: the companion's udpin port, which the SITL also sends to).
    via_autopilot = f"udpout:127.0.0.1:{companion.port}"
    listed = cli_run("param", "get", "R_CONF", "--connect", via_autopilot)
    assert listed.returncode == 0 and "R_CONF = " in listed.stdout, listed.stderr
    # Broadcast (target component 0) on the shared link is left to the autopilot: nothing answers here.
    conn = mavutil.mavlink_connection(via_autopilot, source_system=250, source_component=190)
    try:
        conn.mav.param_request_read_send(1, 0, b"R_CONF", -1)
        reply = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=1.5)
        assert reply is None or reply.get_srcComponent() != 191
    finally:
        conn.close()


def test_cli_params_are_validated_by_the_profile_rules(companion):
    listed = cli_run("param", "list", "--connect", companion.gcs)
    assert listed.returncode == 0 and "V_AT_MAX" in listed.stdout and "R_CONF" in listed.stdout
    bad = cli_run("param", "set", "V_AT_MAX", "40", "--connect", companion.gcs)
    assert bad.returncode == 1 and "rejected, still 2" in bad.stderr and "must be <= 20" in bad.stderr
    rule = cli_run("param", "set", "V_AT_MAX", "2.5", "--connect", companion.gcs)  # 2.5 + 0.75 > v_xy_max 2.75
    assert rule.returncode == 1 and "exceeds v_xy_max_m_s" in rule.stderr
    ok = cli_run("param", "set", "v_at_max", "1.25", "--connect", companion.gcs)
    assert ok.returncode == 0 and "V_AT_MAX = 1.25" in ok.stdout
    got = cli_run("param", "get", "V_AT_MAX", "--connect", companion.gcs)
    assert "V_AT_MAX = 1.25" in got.stdout
    assert "V_AT_MAX: 1.25" in (companion.state / "params.yaml").read_text()
    unknown = cli_run("param", "get", "NOPE", "--connect", companion.gcs)
    assert unknown.returncode == 2 and "unknown parameter" in unknown.stderr


def _mavlink_gcs(c: Companion):
    conn = mavutil.mavlink_connection(c.gcs, source_system=250, source_component=190)
    conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    assert conn.wait_heartbeat(timeout=5) is not None
    return conn


def _requests(conn, timeout=3.0):
    return conn.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], blocking=True,
                           timeout=timeout)


def test_pymavlink_mavwp_uploads_and_downloads(companion, tmp_path):
    # mavwp reads a QGC WPL file into float MISSION_ITEMs; the upload answers each request, converting to
    # MISSION_ITEM_INT with the frame-aware 1e4 scaling for local frames (mavlink-conventions.md 2.4).
    octagon = load_mission("octagon")
    write_wpl(octagon, tmp_path / "octagon.waypoints")
    loader = mavwp.MAVWPLoader(target_system=1, target_component=191)
    count = loader.load(str(tmp_path / "octagon.waypoints"))
    conn = _mavlink_gcs(companion)
    try:
        conn.mav.mission_count_send(1, 191, count, 0)
        while True:
            msg = _requests(conn)
            assert msg is not None, "no request from the companion"
            if msg.get_type() == "MISSION_ACK":
                assert msg.type == mavutil.mavlink.MAV_MISSION_ACCEPTED
                break
            wp = loader.wp(msg.seq)
            scale = 1e4 if wp.frame in (1, 4, 7) else 1.0
            conn.mav.mission_item_int_send(1, 191, wp.seq, wp.frame, wp.command, wp.current, wp.autocontinue,
                                           wp.param1, wp.param2, wp.param3, wp.param4, int(round(wp.x * scale)),
                                           int(round(wp.y * scale)), wp.z, 0)
        # Download with float requests, as mavwp's MISSION_ITEMs, and save with mavwp.
        conn.mav.mission_request_list_send(1, 191, 0)
        total = conn.recv_match(type="MISSION_COUNT", blocking=True, timeout=3).count
        back = mavwp.MAVWPLoader()
        for seq in range(total):
            conn.mav.mission_request_send(1, 191, seq, 0)
            back.add(conn.recv_match(type="MISSION_ITEM", blocking=True, timeout=3))
        conn.mav.mission_ack_send(1, 191, 0, 0)
    finally:
        conn.close()
    back.save(str(tmp_path / "back.waypoints"))
    again = load_mission(tmp_path / "back.waypoints")
    assert total == count == len(octagon.waypoints_ned_m) + 1
    assert np.allclose(again.waypoints_ned_m, octagon.waypoints_ned_m, atol=1e-4)
    assert (again.periodic, again.laps) == (True, octagon.laps)


def test_a_dropped_item_is_retried_and_a_vanished_client_changes_nothing(companion, tmp_path):
    points = [(0, 0, -2), (3, 0, -2), (3, 3, -2), (0, 3, -2)]
    conn = _mavlink_gcs(companion)
    try:
        conn.mav.mission_count_send(1, 191, len(points), 0)
        dropped, asked = False, []
        while True:
            msg = _requests(conn)
            assert msg is not None
            if msg.get_type() == "MISSION_ACK":
                assert msg.type == mavutil.mavlink.MAV_MISSION_ACCEPTED
                break
            asked.append(msg.seq)
            if msg.seq == 2 and not dropped:
                dropped = True  # this item is "lost": the companion must ask again
                continue
            conn.mav.mission_item_int_send(1, 191, msg.seq, 1, 16, 0, 1, 0, 0, 0, 0, points[msg.seq][0] * 10000,
                                           points[msg.seq][1] * 10000, points[msg.seq][2], 0)
        assert asked == [0, 1, 2, 2, 3]
        kept = download(companion, tmp_path / "kept.yaml")
        assert kept.waypoints_ned_m == tuple(tuple(float(v) for v in p) for p in points)

        conn.mav.mission_count_send(1, 191, 5, 0)  # a new upload, then the client goes silent after two items
        for _ in range(2):
            msg = _requests(conn)
            conn.mav.mission_item_int_send(1, 191, msg.seq, 1, 16, 0, 1, 0, 0, 0, 0, 90000, 0, -3, 0)
        deadline = time.monotonic() + 8
        while "timed out at item 2 of 5" not in companion.events():
            assert time.monotonic() < deadline, companion.events()
            time.sleep(0.2)
    finally:
        conn.close()
    assert download(companion, tmp_path / "after.yaml").waypoints_ned_m == kept.waypoints_ned_m
    assert load_mission(companion.state / "mission.yaml").waypoints_ned_m == kept.waypoints_ned_m


def test_mission_and_params_persist_across_a_restart(companion, tmp_path):
    assert cli_run("mission", "upload", "square", "--connect", companion.gcs).returncode == 0
    assert cli_run("param", "set", "R_CONF", "0.4", "--connect", companion.gcs).returncode == 0
    companion.stop()
    companion.start()
    assert "flying the stored mission" in companion.events() or "mission: 4 waypoints" in companion.events()
    assert download(companion, tmp_path / "again.yaml").waypoints_ned_m == load_mission("square").waypoints_ned_m
    assert "R_CONF = 0.4" in cli_run("param", "get", "R_CONF", "--connect", companion.gcs).stdout


def mavproxy(c: Companion, commands: list[tuple[str, str | None]], cwd: Path, timeout_s: float = 30.0,
             extra: tuple[str, ...] = ()) -> str:
    """Drive MAVProxy (from PyPI) through its command prompt on stdin, as a user types: after each command,
    wait for the line it should print (None: a second's pause, for commands that print nothing). ``extra``:
    more of its command-line options (e.g. --cmd for commands it runs at start)."""
    import threading

    proc = subprocess.Popen([sys.executable, "-m", "MAVProxy.mavproxy", "--master", c.gcs, "--target-system", "1",
                             "--target-component", "191", "--source-system", "250", "--nodtr",
                             "--state-basedir", str(cwd), *extra], cwd=cwd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=ENV)
    output: list[str] = []
    reader = threading.Thread(target=lambda: output.extend(iter(proc.stdout.readline, "")), daemon=True)
    reader.start()
    try:
        for line, expect in [("", "Detected vehicle 1:191")] + commands:
            seen = len("".join(output))
            if line:
                proc.stdin.write(line + "\n")
                proc.stdin.flush()
            if expect is None:
                time.sleep(1.0)
                continue
            deadline = time.monotonic() + timeout_s
            while expect not in "".join(output)[seen if line else 0:]:
                assert time.monotonic() < deadline, f"MAVProxy never printed {expect!r} after {line!r}:\n" + "".join(output)
                time.sleep(0.1)
        proc.stdin.write("exit\n")
        proc.stdin.close()  # MAVProxy's input thread ends at EOF
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
    reader.join(5)
    return "".join(output)


@pytest.fixture(scope="module")
def legacy_companion(tmp_path_factory):
    c = Companion(tmp_path_factory.mktemp("legacy"), "--wait-for-start", "--local-int-scale", "1e7")
    yield c
    c.close()


def test_mavproxy_wp_load_and_list_with_its_1e7_local_scaling(legacy_companion, tmp_path):
    # MAVProxy sends local x, y * 1e7 in MISSION_ITEM_INT (mavlink-conventions.md 2.2); the companion started
    # with --local-int-scale 1e7 reads them as metres, and scales its downloads the same way.
    square = load_mission("square")
    write_wpl(square, tmp_path / "square.waypoints")
    out = mavproxy(legacy_companion, [(f"wp load {tmp_path / 'square.waypoints'}", "Got MISSION_ACK"),
                                      ("wp list", "Saved 5 waypoints"),
                                      (f"wp save {tmp_path / 'back.waypoints'}", "Saved 5 waypoints")], tmp_path)
    assert "Got MISSION_ACK: TYPE_MISSION: ACCEPTED" in out, out
    assert "Requesting 5 waypoints" in out, out
    assert np.allclose(load_mission(tmp_path / "back.waypoints").waypoints_ned_m, square.waypoints_ned_m, atol=1e-6)
    stored = load_mission(legacy_companion.state / "mission.yaml")
    assert np.allclose(stored.waypoints_ned_m, square.waypoints_ned_m, atol=1e-6)


def test_mavproxy_float_items_and_params_with_the_spec_scaling(companion, tmp_path):
    # With 'set wp_use_mission_int 0' MAVProxy sends float MISSION_ITEMs (unscaled metres): no scaling quirk.
    hexagon = load_mission("hexagon")
    write_wpl(hexagon, tmp_path / "hexagon.waypoints")
    out = mavproxy(companion, [("set wp_use_mission_int 0", None),
                               (f"wp load {tmp_path / 'hexagon.waypoints'}", "Got MISSION_ACK"),
                               ("wp list", "Saved 7 waypoints"),
                               (f"wp save {tmp_path / 'back.waypoints'}", "Saved 7 waypoints"),
                               ("param fetch", f"Received {len(PARAMS)} parameters"), ("param set V_STALL_TURN 0.3", None),
                               ("param set V_STALL_TURN 50", "V_STALL_TURN 50 rejected")], tmp_path)
    assert "Got MISSION_ACK: TYPE_MISSION: ACCEPTED" in out, out
    assert np.allclose(load_mission(tmp_path / "back.waypoints").waypoints_ned_m, hexagon.waypoints_ned_m, atol=1e-5)
    assert "V_STALL_TURN 50 rejected" in out, out  # our STATUSTEXT, shown by MAVProxy
    got = cli_run("param", "get", "V_STALL_TURN", "--connect", companion.gcs)
    assert "V_STALL_TURN = 0.3" in got.stdout, got.stderr + companion.events()


def test_mavproxy_default_scaling_is_rejected_with_a_hint(companion, tmp_path):
    write_wpl(load_mission("square"), tmp_path / "square.waypoints")
    before = download(companion, tmp_path / "before.yaml")
    out = mavproxy(companion, [(f"wp load {tmp_path / 'square.waypoints'}", "Got MISSION_ACK")], tmp_path)
    assert "Got MISSION_ACK: TYPE_MISSION: INVALID_PARAM5_X" in out, out
    assert "--local-int-scale 1e7" in companion.events()
    assert download(companion, tmp_path / "after.yaml").waypoints_ned_m == before.waypoints_ned_m


async def pause_after(gcs: str, log_dir: Path, trajectory_s: float, proc) -> None:
    """DO_PAUSE_CONTINUE(pause) from a ground station, once the flight has been ``trajectory_s`` simulated
    seconds in trajectory mode."""
    from companion.mission.client import GroundClient
    from drivers.mavlink.conventions import mavlink
    async with GroundClient(gcs) as client:
        deadline = time.monotonic() + 60
        while phase_duration_s(log_dir, "trajectory") < trajectory_s:
            assert time.monotonic() < deadline and proc.poll() is None, f"{trajectory_s} s of the route"
            await asyncio.sleep(0.02)
        await client.command(mavlink.MAV_CMD_DO_PAUSE_CONTINUE, 0.0)


def test_a_new_mission_and_speed_parameters_uploaded_while_hovering_are_flown(tmp_path):
    """The paper's "one setup for fast trajectory following, another for slow precise flight": fly the square
    once and hover; upload a new route and a lower V_AT_MAX; start it, pause and continue on the way, then
    return to the take-off point and land. Everything over the ground-station link, in lockstep."""
    from companion.report import analyse

    flight = Companion(tmp_path, "--mission", "square", "--laps", "1", "--then", "hover", speedup=LOCKSTEP_SPEEDUP,
                       ready="", lockstep=True)
    gcs, log_dir, wait_phase = flight.gcs, flight.log_dir, flight.wait_phase
    slow = tmp_path / "slow.yaml"
    slow.write_text("mission_version: 1\nname: slow\nwaypoints:\n  - [0, 0, -2]\n  - [8, 0, -2]\n  - [8, 6, -3]\n"
                    "  - [0, 6, -2]\n")

    try:
        wait_phase("holding", 90)  # the square is flown; hovering, waiting for commands
        assert cli_run("command", "goto", "2", "1", "-2.5", "--connect", gcs).returncode == 0
        wait_phase("position", 10)
        far = cli_run("command", "goto", "80", "0", "-2", "--connect", gcs)
        assert far.returncode == 1 and "outside the geofence" in far.stderr, far.stderr
        underground = cli_run("command", "goto", "2", "1", "5", "--connect", gcs)   # z is down: 5 m below the ground
        assert underground.returncode == 1 and "below the geofence floor" in underground.stderr, underground.stderr
        for args in (("mission", "upload", str(slow)), ("param", "set", "V_AT_MAX", "0.8"),
                     ("param", "set", "A_XY_MAX", "0.6"), ("command", "start")):
            result = cli_run(*args, "--connect", gcs)
            assert result.returncode == 0, (args, result.stderr)
        wait_phase("trajectory", 30)
        # 5 s into the ~35 s route (on its first, 8 m leg: the vehicle brakes to a stop on the line, 0.53 m at
        # 0.8 m/s and 0.6 m/s2, well before the first turn), then 6 s paused. Simulated time from flight.csv
        # (phase_duration_s), not wall time, which a loaded machine's slower lockstep would turn into another point
        # of the route; and the pause from a ground station connected beforehand: a CLI process takes 0.5-2 s to
        # start and to hear a heartbeat, 4-16 s of this lockstep, and a pause that late fell in a turn, where the
        # vehicle braking on its tangent stopped 0.54 m off the line (CI)
        asyncio.run(pause_after(gcs, log_dir, 5.0, flight.proc))
        wait_phase("paused", 10)
        deadline = time.monotonic() + 60
        while phase_duration_s(log_dir, "paused") < 6.0:
            assert time.monotonic() < deadline and flight.proc.poll() is None, "6 s paused"
            time.sleep(0.05)
        assert cli_run("command", "continue", "--connect", gcs).returncode == 0
        wait_phase("trajectory", 10)
        wait_phase("holding", 90)
        assert cli_run("command", "rtl", "--connect", gcs).returncode == 0
        out = flight.finish()
    finally:
        flight.close()
    assert flight.proc.returncode == 0 and "flight COMPLETED" in out, out
    events = (log_dir / "events.log").read_text()
    assert "phase paused -> to_start" in events or "phase paused -> trajectory" in events, events
    assert "phase holding -> returning" in events and "phase returning -> landing" in events
    first, second = analyse(log_dir, run=0)[0], analyse(log_dir, run=1)[0]
    assert first.mission == "square" and second.mission == "uploaded"
    # the report says what the ground-station link was: no key in this flight's state directory, so unsigned
    assert list(first.ground_links.values()) == [{"signing": False}], first.ground_links
    assert ": NOT signed (docs/security.md)" in out, out
    # The new V_AT_MAX caps the along-track speed: measured 1.87 m/s on the square (V_AT_MAX 2.0), 0.80 m/s on
    # the new route (0.8; benchmarks/ground_station.py); 0.25 m/s of margin for what the cross-track loop may add.
    assert first.truth.v_max_m_s > 1.5, first
    assert second.truth.v_max_m_s < 0.8 + 0.25, second
    # a slow open route in calm air: the tracking stays tight; the largest distance is at the start, which is
    # reached within planner.checkpoint_clearance_m (0.35 m; measured 0.32-0.36 m)
    assert second.truth.d_max_m < 0.5, second
    with open(log_dir / "truth.csv") as f:
        end = f.read().splitlines()[-1].split(",")
    header = (log_dir / "truth.csv").read_text().splitlines()[0].split(",")
    row = dict(zip(header, end))
    # RTL lands at the take-off point, on odometry: the estimate drifts by well under 1 % of the ~70 m flown
    assert np.hypot(float(row["north_m"]), float(row["east_m"])) < 0.7, row
    assert row["landed"] == "1"


def phase_duration_s(log_dir: Path, phase: str) -> float:
    """Simulated seconds of the latest stretch of ``phase`` in flight.csv (flushed every second of flight):
    0 until the flight is in it; its length so far while it lasts."""
    path = log_dir / "flight.csv"
    if not path.exists():
        return 0.0
    start = end = None
    previous = None
    for line in path.read_text().splitlines()[1:]:
        row = line.split(",")
        try:
            t_s = float(row[0])
        except ValueError:   # the line being written
            continue
        current = row[2] if len(row) > 2 else None
        if current == phase:
            if previous != phase:
                start = t_s
            end = t_s
        previous = current
    return end - start if start is not None else 0.0


def test_position_and_speed_targets_and_a_speed_change_in_flight(tmp_path):
    """SET_POSITION_TARGET_LOCAL_NED in position mode and in speed mode (which stops when the targets stop),
    then MAV_CMD_DO_CHANGE_SPEED capping the next route; MISSION_ITEM_REACHED and MISSION_CURRENT on the way."""
    from companion.report import analyse

    short = tmp_path / "short.yaml"
    short.write_text("mission_version: 1\nname: short\nwaypoints:\n  - [0, 0, -2]\n  - [5, 0, -2]\n  - [5, 5, -2]\n")
    # in lockstep at most 5x: the velocity targets below come every 0.05 s of wall time, 0.25 s simulated, well
    # inside the 1 s after which speed mode stops
    speedup = 5.0
    flight = Companion(tmp_path, "--mission", str(short), "--wait-for-start", "--then", "hover", speedup=f"{speedup:g}",
                       lockstep=True)
    proc, log_dir, gcs_port = flight.proc, flight.log_dir, flight.gcs_port
    conn = None

    def wait_for(condition, timeout_s, what):
        deadline = time.monotonic() + timeout_s
        while not condition():
            assert proc.poll() is None and time.monotonic() < deadline, (what, last_phase(log_dir))
            time.sleep(0.1)

    def command(cmd, *params):
        p = list(params) + [0.0] * (7 - len(params))
        conn.mav.command_long_send(1, 191, cmd, 0, *p)
        ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)
        assert ack is not None and ack.command == cmd
        return ack.result

    def statustext(prefix):
        """The next STATUSTEXT starting with ``prefix`` (MAVLink 2 chunks joined), skipping others."""
        texts, deadline = {}, time.monotonic() + 5
        while time.monotonic() < deadline:
            m = conn.recv_match(type="STATUSTEXT", blocking=True, timeout=1)
            if m is None:
                continue
            texts[m.id] = texts.get(m.id, "") + m.text if m.id else m.text
            joined = texts[m.id]
            if joined.startswith(prefix) and (m.id == 0 or len(m.text) < 50):
                return joined
        raise AssertionError(f"no STATUSTEXT starting with {prefix!r}: {texts}")

    def position(n, e, d, frame=mavutil.mavlink.MAV_FRAME_LOCAL_NED):
        conn.mav.set_position_target_local_ned_send(0, 1, 191, frame, 0b110111111000, n, e, d, 0, 0, 0, 0, 0, 0, 0, 0)

    def velocity(vn, ve):
        conn.mav.set_position_target_local_ned_send(0, 1, 191, mavutil.mavlink.MAV_FRAME_LOCAL_NED, 0b110111000111,
                                                    0, 0, 0, vn, ve, 0, 0, 0, 0, 0, 0)

    try:
        conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{gcs_port}", source_system=250, source_component=190)
        deadline = time.monotonic() + 15   # our heartbeat until the companion, once listening, answers with its own
        while True:
            conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            if conn.wait_heartbeat(timeout=0.5) is not None:
                break
            assert proc.poll() is None and time.monotonic() < deadline, "no heartbeat from the companion"
        wait_for(lambda: last_phase(log_dir) == "waiting", 10, "waiting on the ground")
        assert command(mavutil.mavlink.MAV_CMD_NAV_LAND) == mavutil.mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        assert command(mavutil.mavlink.MAV_CMD_MISSION_START) == mavutil.mavlink.MAV_RESULT_ACCEPTED
        wait_for(lambda: last_phase(log_dir) == "holding", 90, "the end of the first run")
        reached = []
        while (msg := conn.recv_match(type="MISSION_ITEM_REACHED", blocking=False)) is not None:
            reached.append(msg.seq)
        assert reached == [0, 1, 2], reached
        current = conn.recv_match(type="MISSION_CURRENT", blocking=True, timeout=3)
        assert current.total == 3 and current.mission_state == mavutil.mavlink.MISSION_STATE_COMPLETE
        conn.mav.mission_set_current_send(1, 191, 1)           # the next start begins at item 1
        current = conn.recv_match(type="MISSION_CURRENT", blocking=True, timeout=3)
        assert current.seq == 1, current
        conn.mav.mission_set_current_send(1, 191, 7)           # not an item: refused, says why
        assert "is not a waypoint" in statustext("item 7")

        position(2.0, -1.0, -2.5)                             # position mode
        wait_for(lambda: last_phase(log_dir) == "position", 5, "position mode")
        # 8 s of flight in position mode (simulated time, from flight.csv: a loaded machine slows the lockstep
        # below its 5x cap, so wall-clock sleeps would give it less time)
        wait_for(lambda: phase_duration_s(log_dir, "position") >= 8.0, 60, "8 s in position mode")
        position(80.0, 0.0, -2.0)                             # outside the geofence: refused, it stays
        text = statustext("position target rejected")
        assert text.startswith("position target rejected: 80.0 m from the origin is outside the geofence"), text
        t_end = time.monotonic() + 60                          # speed mode: 0.5 m/s east for 9 s of flight
        while phase_duration_s(log_dir, "speed") < 9.0:
            assert time.monotonic() < t_end and proc.poll() is None, ("9 s in speed mode", last_phase(log_dir))
            velocity(0.0, 0.5)
            time.sleep(0.05)
        assert last_phase(log_dir) == "speed"
        wait_for(lambda: last_phase(log_dir) == "holding", 10, "hover after the velocity targets stopped")
        assert command(mavutil.mavlink.MAV_CMD_DO_PAUSE_CONTINUE, 1) == mavutil.mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        assert command(mavutil.mavlink.MAV_CMD_DO_CHANGE_SPEED, 1, 0.5, -1) == mavutil.mavlink.MAV_RESULT_ACCEPTED
        assert command(mavutil.mavlink.MAV_CMD_DO_CHANGE_SPEED, 1, -5, -1) == mavutil.mavlink.MAV_RESULT_DENIED
        assert command(mavutil.mavlink.MAV_CMD_MISSION_START) == mavutil.mavlink.MAV_RESULT_ACCEPTED
        wait_for(lambda: last_phase(log_dir) == "trajectory", 60, "the second run")
        wait_for(lambda: last_phase(log_dir) == "holding", 90, "the end of the second run")
        assert command(mavutil.mavlink.MAV_CMD_NAV_LAND) == mavutil.mavlink.MAV_RESULT_ACCEPTED
        out = flight.finish()
    finally:
        if conn is not None:
            conn.close()
        flight.close()
    assert proc.returncode == 0 and "flight COMPLETED" in out, out
    events = (log_dir / "events.log").read_text()
    assert "phase holding -> position" in events and "phase position -> speed" in events
    assert "speed mode ended: no velocity target for 1 s; hovering" in events
    # The ground-station link is logged: our commands in, the phase announcements out.
    tlog = mavutil.mavlink_connection(str(log_dir / "gcs0.tlog"))
    texts, commands = [], []
    while (m := tlog.recv_match(type=["STATUSTEXT", "COMMAND_LONG"])) is not None:
        (texts.append(m.text) if m.get_type() == "STATUSTEXT" else commands.append(m.command))
    assert {"companion: trajectory", "companion: position", "companion: speed", "companion: landing"} <= set(texts)
    assert mavutil.mavlink.MAV_CMD_MISSION_START in commands
    rows = [line.split(",") for line in (log_dir / "flight.csv").read_text().splitlines()[1:]]
    at = {r[2]: r for r in rows}  # the last row of each phase
    assert np.hypot(float(at["position"][4]) - 2.0, float(at["position"][5]) + 1.0) < 0.3  # settled on the target
    speed_rows = [r for r in rows if r[2] == "speed"]
    east_speed = np.median([float(r[8]) for r in speed_rows[len(speed_rows) // 2:]])
    assert east_speed == pytest.approx(0.5, abs=0.1)  # speed mode tracks the commanded velocity
    first, second = analyse(log_dir, run=0)[0], analyse(log_dir, run=1)[0]
    # The cap lowers the speed plan's v_at_max: measured 1.39 m/s uncapped, 0.52 m/s capped at 0.5 (the speed
    # loop's overshoot); 0.1 m/s of margin for a loaded CI machine.
    assert first.truth.v_max_m_s > 1.0 and second.truth.v_max_m_s < 0.5 + 0.1, (first, second)


def test_hovering_unattended_lands_after_the_ground_station_timeout(tmp_path):
    # --then hover with nobody on the ground-station link: after the route it hovers, and after
    # --gcs-timeout seconds of flight without a ground station it lands instead of draining the battery.
    short = tmp_path / "short.yaml"
    short.write_text("mission_version: 1\nname: short\nwaypoints:\n  - [0, 0, -2]\n  - [3, 0, -2]\n")
    flight = Companion(tmp_path, "--mission", str(short), "--then", "hover", "--gcs-timeout", "6",
                       speedup=LOCKSTEP_SPEEDUP, ready="", lockstep=True)
    try:
        out = flight.finish()
    finally:
        flight.close()
    assert flight.proc.returncode == 0 and "flight COMPLETED" in out, out
    events = flight.events()
    assert "no ground station heard for 6 s while holding: landing" in events
    held = [line for line in events.splitlines() if "phase trajectory -> holding" in line or
            "phase holding -> landing" in line]
    assert len(held) == 2, events


def test_a_failsafe_landing_is_told_to_the_ground_station(tmp_path):
    """The failsafe policy's decisions reach ground stations as STATUSTEXT (companion/policy.py): a 2 m/s glitch
    of the vehicle's velocity (the first row of sitl/faults.yaml) ends the flight with a critical message that
    says why, and the landing follows."""
    import threading

    scenario = tmp_path / "glitch.yaml"
    scenario.write_text("scenario_version: 1\nname: glitch\nseed: 1\nfaults:\n"
                        "  - {kind: odometry_glitch, start_s: 20, duration_s: 3, value: 2.0}\n")
    flight = Companion(tmp_path, "--mission", "square", "--laps", "1", speedup=LOCKSTEP_SPEEDUP, ready="",
                       lockstep=True, sitl_args=("--scenario", str(scenario)))
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{flight.gcs_port}", source_system=250, source_component=190)
    done = threading.Event()

    def heartbeats():   # a ground station that is there: the companion answers the peers it has heard
        while not done.wait(0.2):
            conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    sender = threading.Thread(target=heartbeats, daemon=True)
    sender.start()
    try:
        out = flight.finish()
    finally:
        done.set()
        sender.join()
        conn.close()
        flight.close()
    assert flight.proc.returncode == 1 and "then fused: the estimate jumped" in out, out
    tlog = mavutil.mavlink_connection(str(flight.log_dir / "gcs0.tlog"))
    texts = []
    while (m := tlog.recv_match(type="STATUSTEXT")) is not None:
        texts.append((m.severity, m.text))
    landing = [(sev, text) for sev, text in texts if "-> land" in text]
    assert landing and landing[0][0] == mavutil.mavlink.MAV_SEVERITY_CRITICAL, texts
    assert landing[0][1].startswith("companion: integrity untrusted:"), texts
    assert (mavutil.mavlink.MAV_SEVERITY_INFO, "companion: landing") in texts, texts


def test_the_service_tells_systemd_ready_its_phase_watchdog_pings_and_stopping(tmp_path):
    """Issue 17: `companion run` under a service manager's NOTIFY_SOCKET (a real unix datagram socket here, as
    systemd's): READY=1 once waiting on the ground, STATUS= per phase, WATCHDOG=1 every half WATCHDOG_USEC while
    the control loop keeps time and none while the process is stopped, STOPPING=1 after SIGTERM."""
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(tmp_path / "notify"))
    notify.settimeout(0.05)
    got: list[tuple[float, str]] = []

    def drain(seconds: float, until=lambda new: False) -> list[str]:
        """Datagrams for ``seconds``, or until ``until(the texts received in this call)``."""
        start, end = len(got), time.monotonic() + seconds
        while time.monotonic() < end and not until([text for _, text in got[start:]]):
            try:
                got.append((time.monotonic(), notify.recv(4096).decode()))
            except TimeoutError:
                pass
        return [text for _, text in got[start:]]

    def pings_after_ready() -> list[float]:
        texts = [text for _, text in got]
        ready_t = got[texts.index("READY=1")][0] if "READY=1" in texts else float("inf")
        return [t for t, text in got if text == "WATCHDOG=1" and t > ready_t]

    c = Companion(tmp_path, "--wait-for-start", ready="",
                  env={"NOTIFY_SOCKET": str(tmp_path / "notify"), "WATCHDOG_USEC": "400000"})
    try:
        texts = drain(30.0, until=lambda new: len(pings_after_ready()) >= 6)
        assert "READY=1" in texts and "STATUS=waiting" in texts, texts
        assert texts.index("STATUS=connecting") < texts.index("READY=1"), texts
        # every half interval (0.2 s) while waiting on the ground; a generous bound for a loaded machine
        assert max(np.diff(pings_after_ready())) < 0.6, np.diff(pings_after_ready())
        c.proc.send_signal(signal.SIGSTOP)      # the whole process stalls: no pings at all
        try:
            assert drain(1.0) == []
        finally:
            c.proc.send_signal(signal.SIGCONT)
        assert "WATCHDOG=1" in drain(3.0, until=lambda new: "WATCHDOG=1" in new), "pings again once it runs"
        c.proc.send_signal(signal.SIGTERM)
        last = drain(10.0, until=lambda new: any(text.startswith("STOPPING=1") for text in new))
        assert any(text.startswith("STOPPING=1") for text in last), last
        c.proc.wait(20)
    finally:
        c.close()
        notify.close()


PASSPHRASE = "a-passphrase-only-the-tests-know"


def test_a_signing_companion_answers_mavproxy_and_the_cli_with_the_key_and_drops_everything_else(tmp_path):
    """Issue 17: `--gcs-signing require`, the key from `companion keygen`: MAVProxy with `signing key` and the CLI with
    the key file are answered; an unsigned CLI, a wrong key and a signed sender off the allow-list are not, and
    the flight's log counts each; the signing timestamp is saved and a restart signs past it."""
    import json

    keygen = subprocess.run([sys.executable, "-m", "companion.cli", "keygen", "--state-dir", str(tmp_path / "state"),
                             "--passphrase-stdin"], input=PASSPHRASE + "\n", capture_output=True, text=True, env=ENV)
    assert keygen.returncode == 0, keygen.stderr
    key_file = tmp_path / "state" / "signing.key"
    c = Companion(tmp_path, "--wait-for-start", "--gcs-signing", "require", "--gcs-allow", "250,255")
    try:
        assert "requires MAVLink 2 signing from systems [250, 255]" in c.events()
        signed = cli_run("param", "get", "R_CONF", "--connect", c.gcs, "--signing-key", str(key_file))
        assert "R_CONF = 0.25" in signed.stdout, signed.stderr
        unsigned = cli_run("param", "get", "R_CONF", "--connect", c.gcs, "--signing-key", "none", "--timeout", "2")
        assert unsigned.returncode == 1 and "requires signing" in unsigned.stderr, unsigned.stderr
        out = mavproxy(c, [("param fetch", f"Received {len(PARAMS)} parameters")], tmp_path,
                       extra=("--cmd", f"signing key {PASSPHRASE}"))
        assert f"Received {len(PARAMS)} parameters" in out, out
        # pymavlink senders: the right key from a system off the allow-list, and a wrong key
        os.environ["MAVLINK20"] = "1"
        try:
            mavutil.set_dialect("ardupilotmega")
            for system, passphrase in ((42, PASSPHRASE), (255, "not the key")):
                conn = mavutil.mavlink_connection(c.gcs, source_system=system, dialect="ardupilotmega")
                conn.setup_signing(__import__("hashlib").sha256(passphrase.encode()).digest(), sign_outgoing=True)
                for _ in range(3):
                    conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                    conn.mav.param_request_read_send(1, 191, b"R_CONF", -1)
                assert conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=1.5) is None, system
                conn.close()
        finally:
            del os.environ["MAVLINK20"]
            mavutil.set_dialect("ardupilotmega")
        saved_before = int((tmp_path / "state" / "signing.timestamp").read_text())
        c.stop()
        meta = json.loads((c.log_dir / "meta.json").read_text())
        counts = meta["gcs_links"][f"udpin:127.0.0.1:{c.gcs_port}"]
        assert counts["signing"] and counts["accepted"] > 0, counts
        assert counts["unsigned"] > 0 and counts["bad_signature"] >= 6 and counts["not_allowed"] >= 6, counts
        said = (tmp_path / "companion.out").read_text()
        assert "signed accepted; dropped:" in said, said
        saved = int((tmp_path / "state" / "signing.timestamp").read_text())
        assert saved >= saved_before
        # restarted, the companion signs past the timestamp it saved
        c.start()
        again = cli_run("param", "get", "R_CONF", "--connect", c.gcs, "--signing-key", str(key_file))
        assert "R_CONF = 0.25" in again.stdout, again.stderr
        c.stop()
        assert int((tmp_path / "state" / "signing.timestamp").read_text()) > saved
    finally:
        c.close()
