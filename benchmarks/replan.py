"""A re-plan of a long mission in flight: does any control cycle run late while it is computed?

    python benchmarks/replan.py [--quick]

``companion sitl`` and ``companion run`` as two processes on the wall clock (paced at 1x, as a real flight),
flying a 10,000-waypoint random walk (folded into the geofence) on the vehicle's odometry. Once in trajectory
mode, the ground station caps the speed (``companion command speed``: MAV_CMD_DO_CHANGE_SPEED) and later
lifts the cap: each re-plans the whole route (``Clock.run_steps``: in slices between control cycles) and
swaps it in at a cycle boundary. From flight.csv: every cycle's lateness (start behind its measurement or its
timer) and duration, over the whole trajectory phase and in the windows from each command to the swap
(events.log: "re-planning" ... "route re-planned").

``--quick``: 1,000 waypoints. Writes benchmarks/out/replan.json.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import OUT_DIR, fresh_dir, write_result  # noqa: E402
from latency import percentiles  # noqa: E402

from companion.flight import free_port  # noqa: E402
from companion.logs import last_phase  # noqa: E402
from companion.planning.trajectory import PlannerConfig  # noqa: E402
from profiles import load_profile  # noqa: E402


def bounded_walk(n: int, r_conf_m: float, half_width_m: float, rng) -> list[tuple[float, float, float]]:
    """benchmarks/planner.py's random walk (steps 1.5-3 R_conf), folded back into a square of
    +-``half_width_m`` so that it stays inside the profile's geofence."""
    points, p = [], np.array([0.0, 0.0])
    for _ in range(n):
        angle = rng.uniform(0.0, 2.0 * np.pi)
        p = p + rng.uniform(1.5 * r_conf_m, 3.0 * r_conf_m) * np.array([np.cos(angle), np.sin(angle)])
        p = np.where(p > half_width_m, 2 * half_width_m - p, np.where(p < -half_width_m, -2 * half_width_m - p, p))
        points.append((float(p[0]), float(p[1]), -2.0))
    return points


def wait_until(condition, timeout_s: float, what: str, proc) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if proc.poll() is not None or time.monotonic() > deadline:
            raise SystemExit(f"gave up waiting for {what}")
        time.sleep(0.1)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="1,000 waypoints instead of 10,000")
    args = parser.parse_args()
    n = 1_000 if args.quick else 10_000
    profile = load_profile("sitl-quad")
    out = fresh_dir(OUT_DIR / "replan")
    route = bounded_walk(n, PlannerConfig.from_profile(profile).r_conf_m, 0.8 * profile.geofence.radius_m / math.sqrt(2),
                         np.random.default_rng(11))
    mission = out / f"walk-{n}.yaml"
    mission.write_text("mission_version: 1\nname: walk\nframe: local_ned\nperiodic: false\nyaw: {mode: hold}\n"
                       "waypoints:\n" + "".join(f"  - [{p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}]\n" for p in route))
    log_dir = out / "flight"
    port, gcs_port = free_port(), free_port()
    cli = [sys.executable, "-m", "companion.cli"]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    sitl = subprocess.Popen(cli + ["sitl", "--profile", profile.name, "--connect", f"udpout:127.0.0.1:{port}",
                                   "--truth", str(out / "truth.csv")],
                            stdout=subprocess.DEVNULL, stderr=open(out / "sitl.log", "w"), env=env)
    run = subprocess.Popen(cli + ["run", "--profile", profile.name, "--connect", f"mavlink:udpin:127.0.0.1:{port}",
                                  "--gcs", f"udpin:127.0.0.1:{gcs_port}", "--mission", str(mission),
                                  "--log-dir", str(log_dir), "--state-dir", str(out / "state")],
                           stdout=subprocess.DEVNULL, stderr=open(out / "run.log", "w"), env=env)
    commands = []
    try:
        wait_until(lambda: log_dir.exists() and last_phase(log_dir) == "trajectory", 120, "trajectory mode", run)
        for value in (["1.0"], []):          # cap the speed, then lift the cap: two re-plans of the whole route
            time.sleep(4.0)
            done = subprocess.run(cli + ["command", "speed", *value, "--connect", f"udpout:127.0.0.1:{gcs_port}"],
                                  capture_output=True, text=True, env=env, timeout=30)
            commands.append({"speed": value[0] if value else None, "exit": done.returncode})
        time.sleep(4.0)
        run.send_signal(signal.SIGINT)       # lands
        run.wait(120)
    finally:
        for proc in (run, sitl):
            if proc.poll() is None:
                proc.terminate()
                proc.wait(20)
    events = (log_dir / "events.log").read_text()
    stamp = r"t=([0-9.]+) s"
    starts = [float(m) for m in re.findall(stamp + r"[^\n]*re-planning the route", events)]
    swaps = [float(m) for m in re.findall(r"route re-planned[^\n]*t=([0-9.]+) s", events)]
    with open(log_dir / "flight.csv", newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["phase"] == "trajectory" and r["lateness_ms"]]
    t = np.array([float(r["t_s"]) for r in rows])
    late = np.array([float(r["lateness_ms"]) for r in rows])
    cycle = np.array([float(r["cycle_ms"]) for r in rows])
    windows = []
    for start in starts:
        end = min([s for s in swaps if s >= start], default=None)
        if end is None:
            continue
        inside = (t >= start) & (t <= end + 0.1)
        windows.append({"from_s": start, "swapped_s": end, "replan_s": end - start, "cycles": int(inside.sum()),
                        "max_lateness_ms": float(late[inside].max()) if inside.any() else None,
                        "max_cycle_ms": float(cycle[inside].max()) if inside.any() else None})
    result = {"waypoints": n, "commands": commands, "replans": windows,
              "lateness_ms": percentiles(late), "cycle_ms": percentiles(cycle),
              "cycles_later_than_2ms": int(np.sum(late > 2.0)), "log_dir": str(log_dir)}
    for w in windows:
        print(f"re-plan at t={w['from_s']:.2f} s swapped after {1e3 * w['replan_s']:.0f} ms: {w['cycles']} cycles, "
              f"max lateness {w['max_lateness_ms']:.2f} ms, max cycle {w['max_cycle_ms']:.2f} ms")
    for name in ("lateness_ms", "cycle_ms"):
        p = result[name]
        print(f"{name:12} p50 {p['p50']:6.2f}  p99 {p['p99']:6.2f}  max {p['max']:6.2f}  (n {p['n']}, trajectory phase)")
    print(f"cycles later than 2 ms: {result['cycles_later_than_2ms']}")
    print(f"written {write_result('replan', result)}")
    return 0 if len(windows) == 2 else 1


if __name__ == "__main__":
    sys.exit(main())
