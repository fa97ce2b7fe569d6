"""SITL real-time factor, paced (``--no-lockstep``): how fast the two processes keep up on the wall clock.

    python benchmarks/sitl_rtf.py [--speedups 5 10 20 40] [--mission square]

Each run is ``companion demo --no-lockstep`` (SITL process + companion process over MAVLink/UDP) with the
same ``--speedup`` for both, one lap of the square with the sitl-quad profile in calm air. Reported per
requested speedup: the achieved factor (simulated seconds / wall seconds, from the SITL), the wall
time, whether the flight completed, and the tracking error against ground truth, which shows when
the machine stops keeping up (late control cycles degrade the flight before the factor drops).
Writes benchmarks/out/sitl_rtf.json. Lockstep (the demo's default, as fast as both can go) is measured by
benchmarks/lockstep.py.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import OUT_DIR, fresh_dir, write_result  # noqa: E402

from companion.flight import demo  # noqa: E402
from companion.report import analyse  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--speedups", type=float, nargs="+", default=[5.0, 10.0, 20.0, 40.0])
    parser.add_argument("--mission", default="square")
    parser.add_argument("--profile", default="sitl-quad")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    rows = []
    print(f"{'requested':>10}{'achieved':>10}{'wall[s]':>9}{'sim[s]':>8}{'completed':>10}{'d_mean_true':>12}{'d_max_true':>11}")
    for speedup in args.speedups:
        log_dir = OUT_DIR / "sitl_rtf" / f"x{speedup:g}"
        fresh_dir(log_dir)
        outcome, log_dir, wall_s = demo(args.profile, args.mission, "calm", speedup, log_dir, 1, lockstep=False)
        stats_path = log_dir / "sitl_stats.json"   # missing when the SITL had to be killed
        stats = json.loads(stats_path.read_text()) if stats_path.exists() else {"achieved_speedup": float("nan"),
                                                                                "simulated_s": float("nan")}
        try:
            report, _ = analyse(log_dir)
            d_mean, d_max = report.truth.d_mean_m, report.truth.d_max_m
        except ValueError:
            d_mean = d_max = float("nan")
        row = {"requested": speedup, "achieved": stats["achieved_speedup"], "wall_s": wall_s,
               "simulated_s": stats["simulated_s"], "completed": outcome.completed, "d_mean_truth_m": d_mean,
               "d_max_truth_m": d_max, "message": outcome.message}
        rows.append(row)
        print(f"{speedup:10g}{row['achieved']:10.2f}{wall_s:9.1f}{row['simulated_s']:8.1f}{str(outcome.completed):>10}"
              f"{d_mean:12.3f}{d_max:11.3f}", flush=True)
    print(f"written {write_result('sitl_rtf', {'mission': args.mission, 'profile': args.profile, 'runs': rows})}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
