"""The command line, run as a user would: a subprocess of the installed console script's module."""


from tests.conftest import companion_run


def run(*args, cwd=None):
    return companion_run(*args, capture_output=True, text=True, cwd=cwd, timeout=120)


def test_plan_prints_turns_and_speed_profile_and_plots(tmp_path):
    png = tmp_path / "plan.png"
    result = run("plan", "pretest01-square", "--profile", "ardrone1", "--plot", str(png))
    assert result.returncode == 0, result.stderr
    out = result.stdout
    assert "arc" in out and "V_turn" in out and "planned speed along the route" in out
    # ardrone1 has R_conf 0.25: a 90 deg turn has R = 0.3018 m and V_turn = sqrt(0.3018 * 0.5) = 0.388 m/s
    assert "0.3018" in out and "0.3884" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plan_rejects_a_bad_mission_with_file_key_and_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("mission_version: 1\nwaypoints:\n  - [0, 0, -1]\n  - [3, 0, 2]\n")
    result = run("plan", str(bad))
    assert result.returncode == 2
    assert f"{bad}:4: waypoints[1]: altitude must be above the ground" in result.stderr


def test_plan_refuses_what_a_flight_refuses(tmp_path):
    # issue 13: `plan` accepted waypoints beyond the geofence that `demo` refuses
    far = tmp_path / "far.yaml"
    far.write_text("mission_version: 1\nname: far\nwaypoints:\n  - [0, 0, -2]\n  - [80, 0, -2]\n")
    for command in (("plan", str(far), "--profile", "sitl-quad"), ("demo", "--mission", str(far),
                                                                  "--log-dir", str(tmp_path / "log"))):
        result = run(*command)
        assert result.returncode == 2, result.stderr
        assert "waypoints[1]" in result.stderr and "outside the geofence" in result.stderr, result.stderr


def test_profile_commands():
    listed = run("profile", "list")
    assert listed.returncode == 0 and "ardrone2" in listed.stdout
    keys = run("profile", "keys")
    assert "envelope.v_at_max_m_s" in keys.stdout and "control.max_tilt_deg" in keys.stdout
    shown = run("profile", "show", "ardrone2")
    assert "max_tilt_deg: 15.0" in shown.stdout and "turn_alpha_min_deg: 75.0\n" in shown.stdout
    assert run("profile", "check", "no-such").returncode == 2


def test_help_teaches():
    result = run("plan", "--help")
    assert result.returncode == 0 and "R = (R_conf/2)" in " ".join(result.stdout.split())


def test_sitl_rejects_a_bad_scenario_with_file_key_and_line(tmp_path):
    bad = tmp_path / "windy.yaml"
    bad.write_text("scenario_version: 1\nwind:\n  mean_ned_m_s: [1, 2, 0]\n  gust_std_m_s: -1\n  gusts: 3\n")
    result = run("sitl", "--scenario", str(bad), "--duration", "1")
    assert result.returncode == 2
    assert f"{bad}:4: wind.gust_std_m_s: must be >= 0.0 m/s, got -1" in result.stderr
    assert f"{bad}:5: wind.gusts: unknown key" in result.stderr


def test_flight_commands_reject_bad_arguments_before_starting(tmp_path):
    bad_connection = run("run", "--mission", "square", "--connect", "mavlink:udpin:127.0.0.1:notaport")
    assert bad_connection.returncode == 2 and "port 'notaport' is not a number" in bad_connection.stderr
    # the Pelican flies on the camera's flow (its profile's odometry): without a camera that is refused first
    no_camera = run("run", "--mission", "square", "--profile", "pelican")
    assert no_camera.returncode == 2 and "flow needs --camera" in no_camera.stderr, no_camera.stderr
    bad_baud = run("run", "--mission", "square", "--connect", "pelican:/dev/ttyUSB0:56000")
    assert bad_baud.returncode == 2 and "baud rate 56000 is not one of" in bad_baud.stderr, bad_baud.stderr
    # a bare pymavlink string is a MAVLink connection (the fault matrix's restarted companion passes demo's own,
    # udpin:HOST:PORT; f53e6ee once refused it): accepted, so the next check speaks (flow without a camera)
    bare = run("run", "--mission", "square", "--connect", "udpin:127.0.0.1:14999", "--odometry", "flow")
    assert bare.returncode == 2 and "flow needs --camera" in bare.stderr, bare.stderr
    unknown = run("run", "--mission", "square", "--connect", "bogus:thing")
    assert unknown.returncode == 2 and "--connect" in unknown.stderr, unknown.stderr
    bad_ardrone = run("run", "--mission", "square", "--connect", "ardrone:192.168.1.1:notaport")
    assert bad_ardrone.returncode == 2 and "the ports must be numbers" in bad_ardrone.stderr
    laps = run("demo", "--mission", "pretest01-square", "--laps", "0")
    assert laps.returncode == 2 and "must be positive" in laps.stderr
    not_a_log = run("report", str(tmp_path))
    assert not_a_log.returncode == 2 and "not a flight log directory" in not_a_log.stderr


def test_sitl_runs_for_a_duration_and_reports_its_real_time_factor(tmp_path):
    truth = tmp_path / "truth.csv"
    result = run("sitl", "--connect", "udpout:127.0.0.1:9", "--speedup", "10", "--duration", "2", "--truth", str(truth))
    assert result.returncode == 0, result.stderr
    assert "SITL stopped after 2.0 s simulated" in result.stderr
    rows = truth.read_text().splitlines()
    assert rows[0].startswith("t_s,north_m") and len(rows) == 201  # header + one row per 10 ms tick
    assert (tmp_path / "sitl_stats.json").exists()


def test_flow_flight_rejects_waypoints_outside_the_flow_altitude_band(tmp_path):
    high = tmp_path / "high.yaml"
    high.write_text("mission_version: 1\nwaypoints:\n  - [0, 0, -2]\n  - [6, 0, -0.2]\n  - [60, 0, -2]\n")
    result = run("demo", "--mission", str(high), "--odometry", "flow")
    assert result.returncode == 2
    assert "waypoints[1]: altitude 0.2 m is outside the optical flow's band 0.3-10 m" in result.stderr
    assert "waypoints[2]: 60.0 m from the origin is outside the geofence (geofence.radius_m = 50" in result.stderr


def test_mission_show_prints_converts_and_plots(tmp_path):
    png, plan = tmp_path / "hex.png", tmp_path / "hex.plan"
    result = run("mission", "show", "hexagon", "--plot", str(png), "--write", str(plan))
    assert result.returncode == 0, result.stderr
    assert "mission hexagon: 6 waypoints, periodic route, 3 laps" in result.stdout
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    again = run("mission", "show", str(plan))
    assert "6 waypoints, periodic route, 3 laps" in again.stdout  # the DO_JUMP carries the laps


def test_ground_station_commands_reject_bad_input_and_report_no_companion(tmp_path):
    bad = tmp_path / "bad.waypoints"
    bad.write_text("QGC WPL 110\n0\t1\t3\t16\t0\t0\t0\t0\t47.3\t8.5\t10\t1\n")
    shown = run("mission", "show", str(bad))
    assert shown.returncode == 2 and f"{bad}:2: item 0: global frame 3 needs GPS" in shown.stderr
    upload = run("mission", "upload", str(bad))
    assert upload.returncode == 2 and "global frame 3" in upload.stderr  # checked here, nothing sent
    assert run("mission", "upload").returncode == 2
    unknown = run("param", "set", "NOPE", "1")
    assert unknown.returncode == 2 and "unknown parameter" in unknown.stderr and "V_AT_MAX" in unknown.stderr
    nan = run("param", "set", "V_AT_MAX", "fast")
    assert nan.returncode == 2 and "'fast' is not a number" in nan.stderr
    goto = run("command", "goto", "1", "2")
    assert goto.returncode == 2 and "usage: companion command goto NORTH EAST DOWN" in goto.stderr
    speed = run("command", "speed", "fast")
    assert speed.returncode == 2 and "not a number" in speed.stderr
    # Nobody listens on this port: a clear failure after the timeout, not a hang.
    import socket
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    absent = run("param", "list", "--connect", f"udpout:127.0.0.1:{port}", "--timeout", "1")
    assert absent.returncode == 1 and f"no heartbeat from 1/191 on udpout:127.0.0.1:{port}" in absent.stderr


def test_run_without_a_mission_needs_one_stored_or_wait_for_start(tmp_path):
    result = run("run", "--connect", "mavlink:udpin:127.0.0.1:14599", "--state-dir", str(tmp_path))
    assert result.returncode == 2 and "no mission given and none stored" in result.stderr


def test_report_covers_each_mission_run_of_a_flight(tmp_path):
    # A real log of two mission runs (square, then a route uploaded in flight) is made by
    # tests/integration/test_ground_station.py; here a one-run demo log is split into two runs by hand to
    # check the report's layout: one summary and plot set per run, in LOGDIR/run-N.
    import json
    log = tmp_path / "log"
    result = run("demo", "--mission", "corridor", "--log-dir", str(log), "--no-plots")
    assert result.returncode == 0, result.stdout + result.stderr
    import csv
    with open(log / "flight.csv", newline="") as f:
        header, *rows = list(csv.reader(f))
    runs = [json.loads(line) for line in (log / "runs.jsonl").read_text().splitlines()]
    run_col, phase_col = header.index("run"), header.index("phase")
    assert len(runs) == 1 and {r[run_col] for r in rows} <= {"", "0"}   # "" before the run starts
    traj = [i for i, r in enumerate(rows) if r[phase_col] == "trajectory"]
    for r in rows[traj[len(traj) // 2]:]:
        r[run_col] = "1"
    with open(log / "flight.csv", "w", newline="") as f:
        csv.writer(f).writerows([header, *rows])
    (log / "runs.jsonl").write_text("\n".join(json.dumps(dict(runs[0], run=k)) for k in (0, 1)) + "\n")
    report = run("report", str(log), "--no-plots")
    assert report.returncode == 0, report.stderr
    assert "(mission run 0 of runs 0-1" in report.stdout and "(mission run 1 of runs 0-1" in report.stdout
    assert (log / "run-0" / "summary.json").exists() and (log / "run-1" / "summary.json").exists()
    one = run("report", str(log), "--run", "1", "--no-plots")
    assert one.returncode == 0 and "(mission run 1 of runs 0-1" in one.stdout and "run 0 of" not in one.stdout
    bad = run("report", str(log), "--run", "5")
    assert bad.returncode == 2 and "no mission run 5" in bad.stderr


def test_keygen_writes_a_private_key_once_and_a_key_others_can_read_is_refused(tmp_path):
    import os
    import stat

    first = run("keygen", "--state-dir", str(tmp_path))
    key = tmp_path / "signing.key"
    assert first.returncode == 0 and "signing key " in first.stdout, first.stderr
    assert stat.S_IMODE(key.stat().st_mode) == 0o600
    passphrase = key.read_text().strip()
    assert len(passphrase) >= 32 and passphrase in first.stdout
    again = run("keygen", "--state-dir", str(tmp_path))
    assert again.returncode == 2 and "a key exists already" in again.stderr and key.read_text().strip() == passphrase
    os.chmod(key, 0o644)
    refused = run("param", "get", "R_CONF", "--signing-key", str(key), "--timeout", "0.5")
    assert refused.returncode == 2 and "readable by others" in refused.stderr, refused.stderr
    no_key = run("run", "--mission", "square", "--gcs", "udpin::14551", "--gcs-signing", "require",
                 "--state-dir", str(tmp_path / "empty"))
    assert no_key.returncode == 2 and "--signing-key" in no_key.stderr, no_key.stderr
