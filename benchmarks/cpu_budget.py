"""Where the companion's CPU goes in a lockstep flight, per simulated second: what caps the real-time factor.

    python benchmarks/cpu_budget.py [--quick] [--odometry vehicle|flow]

The Table 1 square (`sitl-quad`, calm; 3 laps, `--quick`: 1) is flown by ``companion demo`` in lockstep, the
companion in this process with a CPU timer (``time.thread_time``: its event loop's thread, so the flow worker's
thread is not in it) around each stage's entry point:

- the control cycle (ControlLoop.cycle), and within it the estimate (the EKF predicted to now), the integrity
  verdict, the planner, the controller, the command sent to the driver, the flight.csv row;
- the estimator's fusion of each sample (EstimatorNode.fuse), and within it the EKF's predict and update;
  (a part is counted only within its stage: the EKF's predict in a cycle's estimate is the estimate's)
- MAVLink parsing (MavlinkLink.feed: bytes to messages) and the driver's handling of each message;
- the rest: the event loop, the lockstep handshake, timers, the tlog.

In lockstep the SITL integrates tick k + 1 while the companion handles tick k, so the flight goes at most as
fast as the companion: 1000 / (its milliseconds of CPU per simulated second) times real time, if the SITL and
the handshake cost nothing. Writes benchmarks/out/cpu_budget.json (cpu_budget-flow.json with ``--odometry flow``).
"""

from __future__ import annotations

import argparse
import json
import logging
import resource
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import OUT_DIR, fresh_dir, write_result  # noqa: E402

import companion.estimation.ekf as ekf  # noqa: E402
import companion.lockstep as lockstep  # noqa: E402
import companion.nodes.control as control_node  # noqa: E402
from companion.flight import demo  # noqa: E402
from companion.nodes.estimator import EstimatorNode  # noqa: E402
from drivers.base import DroneDriver  # noqa: E402
from drivers.mavlink.driver import MavlinkDriver  # noqa: E402
from drivers.mavlink.link import MavlinkLink  # noqa: E402

# (label, owner, attribute, the stage it is part of or None)
STAGES = [
    ("control cycle", control_node.ControlLoop, "cycle", None),
    ("  estimate (EKF predicted to now)", EstimatorNode, "estimate", "control cycle"),
    ("  integrity verdict and policy", control_node.ControlLoop, "_judge", "control cycle"),
    ("  planner (state machine, speed plan)", control_node.pl, "plan_step", "control cycle"),
    ("  controller (cascade)", control_node, "control", "control cycle"),
    ("  command to the driver (MAVLink out)", DroneDriver, "move", "control cycle"),
    ("  flight.csv row", control_node.ControlLoop, "_log_row", "control cycle"),
    ("estimator fusion", EstimatorNode, "fuse", None),
    ("  EKF predict", ekf, "predict", "estimator fusion"),
    ("  EKF update", ekf, "update", "estimator fusion"),
    ("MAVLink parsing", MavlinkLink, "feed", None),
    ("driver's handling of messages", MavlinkDriver, "_handle", None),
]


def _instrument(spent: dict, calls: Counter) -> None:
    active = Counter()   # a stage entered again from inside itself is counted once

    for label, owner, name, parent in STAGES:
        original = getattr(owner, name)

        def timed(*args, _original=original, _label=label, _parent=parent, **kwargs):
            if active[_label] or (_parent is not None and not active[_parent]):   # a part counts within its stage
                return _original(*args, **kwargs)
            active[_label] += 1
            started = time.thread_time()
            try:
                return _original(*args, **kwargs)
            finally:
                spent[_label] += time.thread_time() - started
                calls[_label] += 1
                active[_label] -= 1

        setattr(owner, name, timed)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="one lap instead of three")
    parser.add_argument("--odometry", default="vehicle", choices=["vehicle", "flow"])
    args = parser.parse_args()
    laps = 1 if args.quick else 3
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    spent: dict = defaultdict(float)
    calls: Counter = Counter()
    _instrument(spent, calls)
    loop_cpu = {}
    run = lockstep.LockstepClient.run

    async def measured_run(self):   # the companion's thread CPU from the first step to the last
        started = time.thread_time()
        try:
            await run(self)
        finally:
            loop_cpu.update(cpu_s=time.thread_time() - started, steps=self.steps, wall_s=self.wall_s)

    lockstep.LockstepClient.run = measured_run
    log_dir = fresh_dir(OUT_DIR / "cpu_budget" / args.odometry)
    outcome, log_dir, _ = demo("sitl-quad", "square", "calm", None, log_dir, laps, odometry=args.odometry)
    stats = json.loads((log_dir / "sitl_stats.json").read_text())
    sitl = resource.getrusage(resource.RUSAGE_CHILDREN)
    simulated_s = loop_cpu["steps"] / 100.0     # the SITL's 10 ms ticks
    total_s = loop_cpu["cpu_s"]
    stages = []
    print(f"{'stage':40s}{'CPU [s]':>9}{'share':>8}{'calls':>8}{'us/call':>9}{'ms per sim s':>14}")
    for label, _, _, parent in STAGES + [("rest (event loop, lockstep, timers, tlog)", None, None, None)]:
        s = spent[label] if label in spent else total_s - sum(spent[lb] for lb, _, _, p in STAGES if p is None)
        n = calls.get(label, 0)
        stages.append({"stage": label.strip(), "part_of": parent, "cpu_s": s, "calls": n,
                       "us_per_call": 1e6 * s / n if n else None, "ms_per_simulated_s": 1e3 * s / simulated_s})
        print(f"{label:40s}{s:9.2f}{100 * s / total_s:7.1f}%{n:8d}{(1e6 * s / n if n else 0):9.1f}"
              f"{1e3 * s / simulated_s:14.2f}")
    per_sim_s_ms = 1e3 * total_s / simulated_s
    print(f"companion: {per_sim_s_ms:.1f} ms of CPU per simulated second (its thread, from the first step): at most "
          f"{1e3 / per_sim_s_ms:.1f}x real time; achieved {stats['achieved_speedup']:.1f}x; the SITL process "
          f"{sitl.ru_utime + sitl.ru_stime:.2f} s of CPU in all (start-up included)")
    path = write_result("cpu_budget" if args.odometry == "vehicle" else "cpu_budget-flow", {"mission": "square", "profile": "sitl-quad", "laps": laps,
                                       "odometry": args.odometry, "completed": outcome.completed,
                                       "simulated_s": simulated_s, "companion_cpu_s": total_s,
                                       "companion_ms_per_simulated_s": per_sim_s_ms,
                                       "ceiling_real_time_factor": 1e3 / per_sim_s_ms,
                                       "achieved_real_time_factor": stats["achieved_speedup"],
                                       "sitl_process_cpu_s": sitl.ru_utime + sitl.ru_stime, "stages": stages})
    print(f"written {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
