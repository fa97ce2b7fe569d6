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
EXPECTS = ("completed", "land", "refused")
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
    scenario: str = "calm"        # the shipped scenario the faults are added to

    @property
    def start_s(self) -> float:
        return min([float(f["start_s"]) for f in self.faults] + ([float(self.stop["at_s"])] if self.stop else []),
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
    log_dir: str = ""


def load_rows(path: Path = MATRIX) -> list[Row]:
    """The matrix's rows; ValueError naming the row and the key for anything malformed."""
    data = yaml.safe_load(Path(path).read_text())
    rows = []
    for i, raw in enumerate(data.get("rows", []) if isinstance(data, dict) else []):
        where = f"{path}: rows[{i}]"
        if not isinstance(raw, dict) or not raw.get("name") or not (raw.get("faults") or raw.get("stop")
                                                                     or raw.get("scenario")):
            raise ValueError(f"{where}: a row needs a name and faults, a stop or a scenario")
        stop = raw.get("stop")
        if stop is not None and not (isinstance(stop, dict) and {"at_s", "wall_s"} <= set(stop)):
            raise ValueError(f"{where} ({raw['name']}): stop needs at_s and wall_s")
        if raw.get("expect") not in EXPECTS:
            raise ValueError(f"{where} ({raw['name']}): expect must be one of {', '.join(EXPECTS)}")
        if raw["expect"] == "land" and not (raw.get("within_s") and raw.get("says")):
            raise ValueError(f"{where} ({raw['name']}): expect land needs within_s and says")
        if raw["expect"] == "refused" and not raw.get("says"):
            raise ValueError(f"{where} ({raw['name']}): expect refused needs says")
        rows.append(Row(name=raw["name"], odometry=raw.get("odometry", "vehicle"), faults=tuple(raw.get("faults") or ()),
                        expect=raw["expect"], within_s=raw.get("within_s"), says=raw.get("says"),
                        test=bool(raw.get("test", False)), mission=raw.get("mission", "square"),
                        profile=raw.get("profile", "sitl-quad"), stop=stop, scenario=raw.get("scenario", "calm")))
    if not rows:
        raise ValueError(f"{path}: no rows")
    return rows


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
    outcome = json.loads((log_dir / "outcome.json").read_text())
    result = RowResult(row=row.name, passed=False, outcome=outcome.get("message", ""),
                       completed=bool(outcome.get("completed")), log_dir=str(log_dir))
    landing = [float(r["t_s"]) for r in _rows(log_dir / "flight.csv")
               if r["phase"] in ("landing", "landed", "aborted") and float(r["t_s"]) >= row.start_s]
    if landing and not result.completed:
        result.action_after_s = landing[0] - row.start_s
    truth = _rows(log_dir / "truth.csv")
    end = truth[-1]
    result.landed_disarmed = end["landed"] == "1" and end["armed"] == "0"
    result.max_distance_m = max(math.hypot(float(r["north_m"]), float(r["east_m"])) for r in truth)
    result.max_height_m = max(-float(r["down_m"]) for r in truth)
    result.max_descent_m_s = max((float(r["vd_m_s"]) for r in truth if r["landed"] == "0"), default=0.0)
    from profiles import load_profile
    fence = load_profile(row.profile).geofence
    problems = result.problems
    if row.expect == "completed" and not result.completed:
        problems.append(f"expected the mission completed; the outcome was: {result.outcome}")
    if row.expect == "land":
        if result.completed:
            problems.append("expected a landing before the end; the mission was completed")
        elif result.action_after_s is None or result.action_after_s > row.within_s:
            when = "never" if result.action_after_s is None else f"after {result.action_after_s:.2f} s"
            problems.append(f"expected the landing within {row.within_s:g} s of the fault; it came {when}")
    if row.expect == "refused" and result.max_height_m > GROUNDED_M:
        problems.append(f"expected the take-off refused; the vehicle rose to {result.max_height_m:.2f} m")
    if row.expect in ("land", "refused") and row.says not in result.outcome:
        problems.append(f"expected the outcome to say {row.says!r}; it said {result.outcome!r}")
    if row.expect == "refused" and result.completed:
        problems.append("expected the take-off refused; the mission was completed")
    if not result.landed_disarmed:
        problems.append("the vehicle did not end landed and disarmed")
    if result.max_distance_m > fence.radius_m:
        problems.append(f"left the geofence: {result.max_distance_m:.1f} m from the origin")
    if result.max_height_m > fence.max_altitude_m:
        problems.append(f"above the geofence: {result.max_height_m:.1f} m")
    if result.max_descent_m_s > MAX_DESCENT_M_S:
        problems.append(f"descended at {result.max_descent_m_s:.2f} m/s (more than {MAX_DESCENT_M_S:g} m/s)")
    result.passed = not problems
    return result


def fly(row: Row, log_dir: Path) -> RowResult:
    """Fly the row (``companion demo`` in lockstep, one lap; paced as a process for a ``stop``) and judge it."""
    from companion.flight import demo
    log_dir = Path(log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    scenario = scenario_file(row, log_dir)
    if row.stop is None:
        demo(row.profile, row.mission, str(scenario), None, log_dir, 1, odometry=row.odometry)
    else:
        _fly_stopped(row, scenario, log_dir)
    return judge(row, log_dir)


def _last_t_s(log_dir: Path) -> float:
    """The companion's clock in the last row of flight.csv (flushed at least once a second)."""
    try:
        lines = (log_dir / "flight.csv").read_text().splitlines()
        return float(lines[-1].split(",", 1)[0]) if len(lines) > 1 else 0.0
    except (OSError, ValueError):
        return 0.0


def _fly_stopped(row: Row, scenario: Path, log_dir: Path, timeout_s: float = 300.0) -> None:
    """``companion demo --no-lockstep`` as a process; SIGSTOP it at about ``stop.at_s`` of its clock for
    ``stop.wall_s`` of wall time, SIGCONT, and wait for it to end."""
    import os
    import signal
    import subprocess
    import sys
    import time
    cmd = [sys.executable, "-m", "companion.cli", "demo", "--profile", row.profile, "--mission", row.mission,
           "--scenario", str(scenario), "--odometry", row.odometry, "--laps", "1", "--no-lockstep",
           "--speedup", f"{PACED_SPEEDUP:g}", "--log-dir", str(log_dir)]
    with open(log_dir / "demo.out", "w") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=dict(os.environ, PYTHONUNBUFFERED="1"))
        try:
            deadline = time.monotonic() + timeout_s
            while _last_t_s(log_dir) < float(row.stop["at_s"]):
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"{row.name}: the flight ended before the stop (see {log_dir}/demo.out)")
                time.sleep(0.05)
            proc.send_signal(signal.SIGSTOP)
            time.sleep(float(row.stop["wall_s"]))
            proc.send_signal(signal.SIGCONT)
            proc.wait(timeout_s)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
