"""The fault-injection matrix (``sitl/faults.yaml``): each row's fault flown by ``companion demo`` in lockstep,
judged against the SITL's ground truth. A row that stops the companion process (``stop``: SIGSTOP for a
wall-clock time, then SIGCONT) flies paced on the wall clock instead, as its own process: in lockstep a
stopped companion stops simulated time too, and nothing would happen.

``load_rows()`` reads and validates the matrix; ``fly(row, log_dir)`` flies one row and returns its
:class:`RowResult`: what the companion did (its outcome, when it decided to land) and what the vehicle
did (ended landed and disarmed, farthest from the origin, highest, fastest descent), with pass or fail
and why. benchmarks/faults.py flies every row; tests/integration/test_faults.py the rows marked ``test``.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import yaml

MATRIX = Path(__file__).resolve().parent / "faults.yaml"
MAX_DESCENT_M_S = 1.5     # twice PX4's MPC_LAND_SPEED (0.7 m/s): a hard landing, not a fall
PACED_SPEEDUP = 3.0       # rows that stop the companion: paced at this (tests/integration/test_sitl_flights.SPEEDUP)
EXPECTS = {"completed": "mission completed", "land": "landing within {within_s:g} s", "refused": "take-off refused",
           "handed_over": "the autopilot keeps it (killed: a restart refuses to take over)",
           "returned": "back to the take-off point, landed there",
           "cut": "nothing commanded within {within_s:g} s (motors cut: it falls)"}   # as the results table says each
HOME_M = 1.5              # returned: landed this close to the take-off point (planner.checkpoint_clearance_m 0.5, and
                          # the drift of the autopilot's own landing on its position estimate)
# what a row's ground station does from at_s (besides its heartbeat at 1 Hz from the start), and the keys it needs
GROUND_ACTIONS = {"change_speed": {"duration_s", "rate_hz", "speed_m_s"},   # the same DO_CHANGE_SPEED again and again
                  "silence": set(),                                          # nothing more: the link is cut
                  "targets": {"targets"}}                                    # SET_POSITION_TARGET_LOCAL_NED, each 3 times
GROUNDED_M = 0.2          # a refused take-off: the vehicle never rose higher than this (the rangefinder's noise)


@dataclass(frozen=True)
class Row:
    name: str
    odometry: str
    faults: tuple[dict, ...]
    expect: str
    within_s: float | None = None
    says: str | None = None
    test: bool = False
    mission: str = "square"
    profile: str = "sitl-quad"
    stop: dict | None = None      # {at_s, wall_s}: SIGSTOP the companion at about at_s of simulated time
    ground: dict | None = None    # a ground station on demo's --gcs link (GROUND_ACTIONS): what it does from at_s
    starve: dict | None = None    # {at_s, wall_s, hogs}: the companion pinned to one core with busy processes
    kill: dict | None = None      # {at_s, held_s}: SIGKILL the companion, then start another beside the vehicle
    scenario: str = "calm"        # the shipped scenario the faults are added to
    max_d_max_m: float | None = None        # completed rows: the largest distance from the path (ground truth)
    max_vertical_m_s: float | None = None   # ... and the fastest vertical speed in trajectory mode (ground truth)
    logs: str | None = None       # a line of events.log must say this (what the companion did about the fault)
    demo_args: tuple[str, ...] = ()   # more `companion demo` options for the row (e.g. --then hover)
    profile_set: tuple[tuple[str, object], ...] = ()   # profile keys set for the row ({"integrity.on_...": "hold"})
    vehicle: str = "mavlink"      # ardrone2: the simulated AR.Drone over its own protocol (demo --vehicle ardrone2);
                                  # pelican: the simulated AscTec AutoPilot on a pty (demo --vehicle pelican)

    @property
    def paced(self) -> dict | None:
        """What happens to the companion from outside during the flight (a stop, a ground station): flown paced."""
        return self.stop or self.ground or self.starve or self.kill

    @property
    def start_s(self) -> float:
        return min([float(f["start_s"]) for f in self.faults] + ([float(self.paced["at_s"])] if self.paced else []),
                   default=0.0)


@dataclass
class RowResult:
    row: str
    passed: bool
    problems: list[str] = field(default_factory=list)
    outcome: str = ""
    completed: bool = False
    action_after_s: float | None = None    # fault start -> the companion's landing (None: it never landed early)
    landed_disarmed: bool = False
    max_distance_m: float = 0.0
    max_height_m: float = 0.0
    max_descent_m_s: float = 0.0
    d_max_m: float | None = None            # with the row's tracking criteria: ground truth
    max_vertical_m_s: float | None = None
    log_dir: str = ""


def load_rows(path: Path = MATRIX) -> list[Row]:
    """The matrix's rows; ValueError naming the row and the key for anything malformed."""
    data = yaml.safe_load(Path(path).read_text())
    rows = []
    for i, raw in enumerate(data.get("rows", []) if isinstance(data, dict) else []):
        where = f"{path}: rows[{i}]"
        if not isinstance(raw, dict) or not raw.get("name") or not (raw.get("faults") or raw.get("stop")
                                                                     or raw.get("ground") or raw.get("starve")
                                                                     or raw.get("kill") or raw.get("scenario")):
            raise ValueError(f"{where}: a row needs a name and faults, a stop, a ground station or a scenario")
        stop, ground, starve, kill = raw.get("stop"), raw.get("ground"), raw.get("starve"), raw.get("kill")
        if stop is not None and not (isinstance(stop, dict) and {"at_s", "wall_s"} <= set(stop)):
            raise ValueError(f"{where} ({raw['name']}): stop needs at_s and wall_s")
        if ground is not None:
            action = ground.get("do", "change_speed") if isinstance(ground, dict) else None
            if action not in GROUND_ACTIONS:
                raise ValueError(f"{where} ({raw['name']}): ground.do must be one of {', '.join(GROUND_ACTIONS)}")
            missing = ({"at_s"} | GROUND_ACTIONS[action]) - set(ground)
            if missing:
                raise ValueError(f"{where} ({raw['name']}): ground ({action}) needs {', '.join(sorted(missing))}")
        if starve is not None and not (isinstance(starve, dict) and {"at_s", "wall_s", "hogs"} <= set(starve)):
            raise ValueError(f"{where} ({raw['name']}): starve needs at_s, wall_s and hogs")
        if kill is not None and not (isinstance(kill, dict) and {"at_s", "held_s"} <= set(kill)):
            raise ValueError(f"{where} ({raw['name']}): kill needs at_s and held_s")
        if sum(x is not None for x in (stop, ground, starve, kill)) > 1:
            raise ValueError(f"{where} ({raw['name']}): a row has one of stop, ground, starve and kill")
        if raw.get("vehicle", "mavlink") not in ("mavlink", "ardrone2", "pelican"):
            raise ValueError(f"{where} ({raw['name']}): vehicle must be mavlink, ardrone2 or pelican")
        if raw.get("vehicle") in ("ardrone2", "pelican") and (stop or ground or starve or kill):
            raise ValueError(f"{where} ({raw['name']}): the AR.Drone and Pelican rows are flown in lockstep (faults "
                             "only)")
        if raw.get("expect") not in EXPECTS:
            raise ValueError(f"{where} ({raw['name']}): expect must be one of {', '.join(EXPECTS)}")
        if raw["expect"] in ("land", "cut") and not (raw.get("within_s") and raw.get("says")):
            raise ValueError(f"{where} ({raw['name']}): expect {raw['expect']} needs within_s and says")
        if raw["expect"] in ("refused", "handed_over", "returned") and not raw.get("says"):
            raise ValueError(f"{where} ({raw['name']}): expect {raw['expect']} needs says")
        rows.append(Row(name=raw["name"], odometry=raw.get("odometry", "vehicle"), faults=tuple(raw.get("faults") or ()),
                        expect=raw["expect"], within_s=raw.get("within_s"), says=raw.get("says"),
                        test=bool(raw.get("test", False)), mission=raw.get("mission", "square"),
                        profile=raw.get("profile", "sitl-quad"), stop=stop, ground=ground, starve=starve, kill=kill,
                        scenario=raw.get("scenario", "calm"), max_d_max_m=raw.get("max_d_max_m"),
                        max_vertical_m_s=raw.get("max_vertical_m_s"), logs=raw.get("logs"),
                        demo_args=tuple(str(a) for a in raw.get("demo_args", ())),
                        profile_set=_profile_set(raw.get("profile_set"), f"{where} ({raw['name']})"),
                        vehicle=raw.get("vehicle", "mavlink")))
    if not rows:
        raise ValueError(f"{path}: no rows")
    return rows


def _profile_set(raw, where: str) -> tuple[tuple[str, object], ...]:
    if raw is None:
        return ()
    if not isinstance(raw, dict) or not all(isinstance(k, str) and "." in k for k in raw):
        raise ValueError(f"{where}: profile_set maps dotted profile keys to values (integrity.on_loop_stalled: hold)")
    return tuple(raw.items())


def profile_of(row: Row, directory: Path) -> str:
    """The profile the row flies: its name, or with ``profile_set`` the file :func:`profile_file` writes."""
    return str(Path(directory) / "profile.yaml") if row.profile_set else row.profile


def profile_file(row: Row, directory: Path) -> str:
    """The row's profile (:func:`profile_of`), with ``profile_set`` written beside the flight's log with those keys
    set (validated here, so a bad key is named before anything flies)."""
    path = profile_of(row, directory)
    if not row.profile_set:
        return path
    from profiles import load_profile, resolve_profile_path
    data = yaml.safe_load(resolve_profile_path(row.profile).read_text())
    for dotted, value in row.profile_set:
        *sections, key = dotted.split(".")
        node = data
        for name in sections:
            node = node.setdefault(name, {})
        node[key] = value
    Path(path).write_text(yaml.safe_dump(data, sort_keys=False))
    load_profile(path)
    return path


def scenario_file(row: Row, directory: Path) -> Path:
    """The row's scenario (calm unless it says) with its faults, as a scenario file (the SITL is a separate
    process)."""
    from sitl.scenario import SCENARIO_DIR, load_scenario
    base = yaml.safe_load((SCENARIO_DIR / f"{row.scenario}.yaml").read_text())
    path = Path(directory) / "scenario.yaml"
    path.write_text(yaml.safe_dump({**base, "name": f"{row.scenario} with {row.name}", "faults": list(row.faults)}))
    load_scenario(path)   # a malformed fault is named here, before anything flies
    return path


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def judge(row: Row, log_dir: Path) -> RowResult:
    log_dir = Path(log_dir)
    # a killed companion leaves no outcome: the row's is the restarted one's (it must refuse to take over)
    outcome = json.loads((log_dir / ("restart" if row.kill else ".") / "outcome.json").read_text())
    result = RowResult(row=row.name, passed=False, outcome=outcome.get("message", ""),
                       completed=bool(outcome.get("completed")), log_dir=str(log_dir))
    cycles = _rows(log_dir / "flight.csv") if (log_dir / "flight.csv").exists() else []
    start_s = stop_started_s(cycles, row.start_s) if row.stop else row.start_s
    landing = [float(r["t_s"]) for r in cycles
               if r["phase"] in ("landing", "landed", "aborted", "handed_over") and float(r["t_s"]) >= start_s]
    stats_path = log_dir / "sitl_stats.json"
    stats = json.loads(stats_path.read_text()) if stats_path.exists() else {}
    switched_off_s = stats.get("switched_off_s")   # the Pelican's serial switch went off (the pilot took over)
    if row.expect == "cut":   # the vehicle falls: what counts is that nothing is commanded after the cut
        sent = [float(r["cmd_sent_s"]) for r in cycles if r["cmd_sent_s"] and float(r["t_s"]) >= start_s]
        result.action_after_s = (max(sent) - start_s) if sent else 0.0
    elif switched_off_s is not None:   # the pilot has the vehicle: what counts is the last command the simulated
        # AutoPilot received after its switch went off (its own count), not when the companion's log says landing
        result.action_after_s = max((t - switched_off_s for t in stats.get("commands_while_switch_off", [])),
                                    default=0.0)
    elif landing and not result.completed:
        result.action_after_s = landing[0] - start_s
    elif outcome.get("phase") == "handed_over" and cycles and float(cycles[-1]["t_s"]) >= start_s:
        result.action_after_s = float(cycles[-1]["t_s"]) - start_s   # nothing commanded after: the last cycle
    truth = _rows(log_dir / "truth.csv")
    end = truth[-1]
    result.landed_disarmed = end["landed"] == "1" and end["armed"] == "0"
    result.max_distance_m = max(math.hypot(float(r["north_m"]), float(r["east_m"])) for r in truth)
    result.max_height_m = max(-float(r["down_m"]) for r in truth)
    result.max_descent_m_s = max((float(r["vd_m_s"]) for r in truth if r["landed"] == "0"), default=0.0)
    from profiles import load_profile
    fence = load_profile(profile_of(row, log_dir)).geofence
    problems = result.problems
    if row.expect == "completed" and not result.completed:
        problems.append(f"expected the mission completed; the outcome was: {result.outcome}")
    if row.expect == "land":
        if result.completed:
            problems.append("expected a landing before the end; the mission was completed")
        elif result.action_after_s is None or result.action_after_s > row.within_s:
            when = "never" if result.action_after_s is None else f"after {result.action_after_s:.2f} s"
            what = "the last command" if switched_off_s is not None else "the landing"
            problems.append(f"expected {what} within {row.within_s:g} s of the fault; it came {when}")
    if row.expect == "handed_over" and row.within_s is not None and (result.action_after_s is None
                                                                     or result.action_after_s > row.within_s):
        when = "never" if result.action_after_s is None else f"after {result.action_after_s:.2f} s"
        problems.append(f"expected the hand-over within {row.within_s:g} s of the fault; it came {when}")
    if row.expect == "refused" and result.max_height_m > GROUNDED_M:
        problems.append(f"expected the take-off refused; the vehicle rose to {result.max_height_m:.2f} m")
    if row.expect == "returned":
        home_m = math.hypot(float(end["north_m"]), float(end["east_m"]))
        if result.completed or home_m > HOME_M:
            problems.append(f"expected a return to the take-off point; it ended {home_m:.1f} m from it"
                            + (", the mission completed" if result.completed else ""))
    if row.expect == "cut" and (result.completed or result.action_after_s > row.within_s):
        problems.append(f"expected nothing commanded {row.within_s:g} s after the motors were cut; the last command "
                        f"went {result.action_after_s:.2f} s after" + (", and the mission completed" if result.completed
                                                                         else ""))
    if row.expect in ("land", "refused", "handed_over", "returned", "cut") and row.says not in result.outcome:
        problems.append(f"expected the outcome to say {row.says!r}; it said {result.outcome!r}")
    changed = [] if row.kill else held_changes(outcome.get("held", {}))
    if changed:
        problems.append(f"changed during the flight: {', '.join(changed)}")
    if row.logs is not None and row.logs not in (log_dir / "events.log").read_text():
        problems.append(f"expected events.log to say {row.logs!r}")
    if row.max_d_max_m is not None or row.max_vertical_m_s is not None:
        _judge_tracking(row, log_dir, cycles, truth, result)
    if row.expect == "refused" and result.completed:
        problems.append("expected the take-off refused; the mission was completed")
    if row.expect == "handed_over":
        if not (result.landed_disarmed or (end["armed"] == "1" and end["mode"] != "offboard")):
            problems.append(f"the autopilot did not keep the vehicle (it ended in {end['mode']})")
    elif not result.landed_disarmed:
        problems.append("the vehicle did not end landed and disarmed")
    if result.max_distance_m > fence.radius_m:
        problems.append(f"left the geofence: {result.max_distance_m:.1f} m from the origin")
    if result.max_height_m > fence.max_altitude_m:
        problems.append(f"above the geofence: {result.max_height_m:.1f} m")
    if result.max_descent_m_s > MAX_DESCENT_M_S and row.expect != "cut":   # motors cut: it falls
        problems.append(f"descended at {result.max_descent_m_s:.2f} m/s (more than {MAX_DESCENT_M_S:g} m/s)")
    result.passed = not problems
    return result


def stop_started_s(cycles: list[dict], at_s: float) -> float:
    """When a stopped companion stopped: the last control cycle before the longest pause between two cycles from
    ``at_s`` on (the harness stops it "at about" at_s: it sees the flight's clock through flight.csv, flushed once
    a second, up to 3 s of flight late at 3x)."""
    times = [float(r["t_s"]) for r in cycles if float(r["t_s"]) >= at_s]
    if len(times) < 2:
        return at_s
    k = max(range(len(times) - 1), key=lambda i: times[i + 1] - times[i])
    return times[k]


def held_changes(held: dict) -> list[str]:
    """What changed between the start and the end of outcome.json's ``held`` (the mission, parameter names);
    ["no record"] when either is missing."""
    before, after = held.get("start"), held.get("end")
    if before is None or after is None:
        return ["no record of the mission and parameters held"]
    params_before, params_after = before.get("params", {}), after.get("params", {})
    return ((["the mission"] if before.get("mission") != after.get("mission") else [])
            + sorted(k for k in set(params_before) | set(params_after) if params_before.get(k) != params_after.get(k)))


def _judge_tracking(row: Row, log_dir: Path, cycles: list[dict], truth: list[dict], result: RowResult) -> None:
    """How the route was flown despite the fault: its largest distance from the path and its fastest vertical
    speed in trajectory mode (the truth's samples between the first and last trajectory cycles, on the
    vehicle's clock)."""
    from companion.report import analyse
    report, _ = analyse(log_dir)
    result.d_max_m = report.truth.d_max_m if report.truth is not None else None
    times = [float(r["vehicle_t_s"]) for r in cycles if r["phase"] == "trajectory" and r["vehicle_t_s"]]
    if times:
        result.max_vertical_m_s = max((abs(float(r["vd_m_s"])) for r in truth if times[0] <= float(r["t_s"]) <= times[-1]),
                                      default=0.0)
    if row.max_d_max_m is not None and (result.d_max_m is None or result.d_max_m > row.max_d_max_m):
        result.problems.append(f"flew {result.d_max_m} m from the path (at most {row.max_d_max_m:g} m)")
    if row.max_vertical_m_s is not None and (result.max_vertical_m_s or 0.0) > row.max_vertical_m_s:
        result.problems.append(f"vertical speed {result.max_vertical_m_s:.2f} m/s in trajectory mode (at most "
                               f"{row.max_vertical_m_s:g} m/s)")


def fly(row: Row, log_dir: Path) -> RowResult:
    """Fly the row (``companion demo`` in lockstep, one lap; paced as a process for a ``stop``) and judge it."""
    from companion.flight import demo
    log_dir = Path(log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    scenario = scenario_file(row, log_dir)
    profile = profile_file(row, log_dir)
    if row.paced is None:
        demo(profile, row.mission, str(scenario), None, log_dir, 1, odometry=row.odometry, vehicle=row.vehicle)
    else:
        _fly_paced(row, profile, scenario, log_dir)
    return judge(row, log_dir)


def _last_t_s(log_dir: Path) -> float:
    """The companion's clock in the last row of flight.csv (flushed at least once a second)."""
    try:
        lines = (log_dir / "flight.csv").read_text().splitlines()
        return float(lines[-1].split(",", 1)[0]) if len(lines) > 1 else 0.0
    except (OSError, ValueError):
        return 0.0


def _fly_paced(row: Row, profile: str, scenario: Path, log_dir: Path, timeout_s: float = 300.0) -> None:
    """``companion demo --no-lockstep`` as a process; at about ``at_s`` of its clock, SIGSTOP it for ``stop.wall_s``
    of wall time then SIGCONT (a ``stop``), starve it of CPU for ``starve.wall_s`` (a ``starve``), or have a ground
    station on its --gcs link act (a ``ground``: _ground_station); then wait for it to end."""
    import os
    import signal
    import subprocess
    import sys
    import time
    cmd = [sys.executable, "-m", "companion.cli", "demo", "--profile", profile, "--mission", row.mission,
           "--scenario", str(scenario), "--odometry", row.odometry, "--laps", "1", "--no-lockstep",
           "--speedup", f"{PACED_SPEEDUP:g}", "--log-dir", str(log_dir), "--no-plots", *row.demo_args]
    if row.ground is not None:
        from companion.flight import free_port
        gcs_port = free_port()
        cmd += ["--gcs", f"udpin:127.0.0.1:{gcs_port}"]
    with open(log_dir / "demo.out", "w") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=dict(os.environ, PYTHONUNBUFFERED="1"))
        try:
            deadline = time.monotonic() + timeout_s
            if row.ground is not None:
                _ground_station(gcs_port, row.ground, log_dir, proc, deadline)
            else:
                while _last_t_s(log_dir) < float(row.paced["at_s"]):
                    if proc.poll() is not None or time.monotonic() > deadline:
                        raise RuntimeError(f"{row.name}: the flight ended before the fault (see {log_dir}/demo.out)")
                    time.sleep(0.05)
                if row.stop is not None:
                    proc.send_signal(signal.SIGSTOP)
                    time.sleep(float(row.stop["wall_s"]))
                    proc.send_signal(signal.SIGCONT)
                elif row.kill is not None:
                    _kill_and_restart(row, profile, proc, log_dir)
                    return
                else:
                    _starve(proc.pid, row.starve)
            proc.wait(timeout_s)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()


def _sitl_of(log_dir: Path) -> int | None:
    """The pid of the SITL process writing ``log_dir``/truth.csv (demo's child), from /proc."""
    import os
    truth = str(log_dir / "truth.csv")
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            args = open(f"/proc/{pid}/cmdline", "rb").read().split(b"\0")
        except OSError:
            continue
        if b"sitl" in args and truth.encode() in args:
            return int(pid)
    return None


def _kill_and_restart(row: Row, profile: str, proc, log_dir: Path) -> None:
    """SIGKILL the companion (demo's process: no clean-up at all), let the autopilot's failsafe take the vehicle,
    start ``companion run`` again on the same link as its service would, wait for it to end, watch the vehicle
    for ``held_s`` more of simulated time, then stop the SITL demo left behind."""
    import os
    import signal
    import subprocess
    import sys
    import time
    sitl = _sitl_of(log_dir)
    proc.kill()
    proc.wait(10)
    time.sleep(2.0 / PACED_SPEEDUP)   # the setpoints stop: PX4 falls back after COM_OF_LOSS_T (1 s)
    connection = json.loads((log_dir / "meta.json").read_text())["connection"]
    cmd = [sys.executable, "-m", "companion.cli", "run", "--profile", profile, "--connect", connection,
           "--mission", row.mission, "--speedup", f"{PACED_SPEEDUP:g}", "--log-dir", str(log_dir / "restart"),
           "--no-plots"]
    with open(log_dir / "restart.out", "w") as out:
        subprocess.run(cmd, stdout=out, stderr=subprocess.STDOUT, env=dict(os.environ, PYTHONUNBUFFERED="1"),
                       timeout=120)
    time.sleep(float(row.kill["held_s"]) / PACED_SPEEDUP)
    if sitl is not None:
        os.kill(sitl, signal.SIGTERM)
        for _ in range(100):
            if not os.path.exists(f"/proc/{sitl}"):
                break
            time.sleep(0.05)


def spin(stop) -> None:
    """A busy process's loop (a CPU hog), until ``stop`` (a multiprocessing.Event) is set."""
    while not stop.is_set():
        sum(range(10_000))


def _starve(pid: int, starve: dict) -> None:
    """The companion process (every thread of it) pinned to one core beside ``hogs`` busy processes pinned there
    too, for ``wall_s`` of wall time: it gets 1 / (hogs + 1) of a core (the SITL, its child process, keeps the
    other). Linux only (``os.sched_setaffinity``)."""
    import multiprocessing
    import os
    import time
    core = max(os.sched_getaffinity(0))
    threads = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    before = {t: os.sched_getaffinity(t) for t in threads}
    stop = multiprocessing.Event()
    hogs = [multiprocessing.Process(target=spin, args=(stop,), daemon=True) for _ in range(int(starve["hogs"]))]
    for hog in hogs:
        hog.start()
        os.sched_setaffinity(hog.pid, {core})
    try:
        for t in threads:
            os.sched_setaffinity(t, {core})
        time.sleep(float(starve["wall_s"]))
    finally:
        stop.set()
        for t, cpus in before.items():
            try:
                os.sched_setaffinity(t, cpus)
            except OSError:   # a thread that has ended
                pass
        for hog in hogs:
            hog.join(5.0)


def _ground_station(port: int, ground: dict, log_dir: Path, proc, deadline: float) -> None:
    """A ground station (pymavlink, system 255) on the companion's --gcs link: its heartbeat at 1 Hz of simulated
    time from the start; from ``at_s`` of the flight's clock, what ``ground["do"]`` says (GROUND_ACTIONS), until
    the flight ends (``silence``: no heartbeat either)."""
    import time

    from pymavlink import mavutil
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255, source_component=190)
    m = mavutil.mavlink
    action, at_s = ground.get("do", "change_speed"), float(ground["at_s"])
    period_s = 1.0 / (float(ground.get("rate_hz", 10.0)) * PACED_SPEEDUP)   # wall time between two sends
    beat = sent = 0
    try:
        while proc.poll() is None and time.monotonic() < deadline:
            now_s = _last_t_s(log_dir)
            if action == "silence" and now_s >= at_s:
                time.sleep(0.05)
                continue
            if time.monotonic() - beat >= 1.0 / PACED_SPEEDUP:
                gcs.mav.heartbeat_send(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                beat = time.monotonic()
            if now_s >= at_s and action == "change_speed" and now_s < at_s + float(ground["duration_s"]):
                gcs.mav.command_long_send(1, 191, m.MAV_CMD_DO_CHANGE_SPEED, 0, 1, float(ground["speed_m_s"]), -1,
                                          0, 0, 0, 0)
            elif now_s >= at_s and action == "targets" and sent < 3:
                for north, east, down in ground["targets"]:
                    gcs.mav.set_position_target_local_ned_send(0, 1, 191, m.MAV_FRAME_LOCAL_NED, 0b110111111000,
                                                               north, east, down, 0, 0, 0, 0, 0, 0, 0, 0)
                sent += 1
            time.sleep(period_s)
    finally:
        gcs.close()
