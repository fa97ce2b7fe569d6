"""Lockstep: how fast the SITL and the companion fly together, and whether the same seed gives the same flight.

    python benchmarks/lockstep.py [--quick] [--laps N]

Each flight is ``companion demo`` in lockstep (its default): the Table 1 square with the sitl-quad
profile in calm air, once on the vehicle's odometry and once on the rendered camera's optical flow.
Reported per flight: the real-time factor (simulated seconds / wall seconds, from the SITL) and, for
determinism, the largest difference between two runs' ground-truth trajectories, sample by sample:
the second run as the first, the third with a CPU hog (one busy process per core) beside it.
``--quick``: one lap instead of the paper's three. Writes benchmarks/out/lockstep.json.
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import multiprocessing
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import OUT_DIR, fresh_dir, write_result  # noqa: E402

from companion.flight import demo  # noqa: E402
from companion.report import analyse  # noqa: E402
from sitl.fault_matrix import spin  # noqa: E402


def _truth(log_dir: Path) -> list[tuple[float, float, float, float]]:
    with open(log_dir / "truth.csv", newline="") as f:
        return [(float(r["t_s"]), float(r["north_m"]), float(r["east_m"]), float(r["down_m"])) for r in csv.DictReader(f)]


def _difference_m(a, b) -> float:
    """Largest coordinate difference between two trajectories; inf when they differ in length."""
    if len(a) != len(b):
        return float("inf")
    return max((max(abs(x - y) for x, y in zip(p, q)) for p, q in zip(a, b)), default=0.0)


def fly(odometry: str, laps: int, tag: str) -> dict:
    log_dir = fresh_dir(OUT_DIR / "lockstep" / f"{odometry}-{tag}")
    wall0 = time.monotonic()
    outcome, log_dir, _ = demo("sitl-quad", "square", "calm", None, log_dir, laps, odometry=odometry)
    wall_s = time.monotonic() - wall0
    stats = json.loads((log_dir / "sitl_stats.json").read_text())
    report, _ = analyse(log_dir)
    return {"odometry": odometry, "run": tag, "completed": outcome.completed, "simulated_s": stats["simulated_s"],
            "sitl_wall_s": stats["wall_s"], "demo_wall_s": wall_s, "rtf": stats["achieved_speedup"],
            "d_mean_truth_m": report.truth.d_mean_m, "d_max_truth_m": report.truth.d_max_m, "log_dir": str(log_dir)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="one lap instead of three")
    parser.add_argument("--laps", type=int, help="laps of the square (default 3, or 1 with --quick)")
    parser.add_argument("--odometry", nargs="+", default=["vehicle", "flow"], choices=["vehicle", "flow"])
    args = parser.parse_args()
    laps = args.laps or (1 if args.quick else 3)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    rows, determinism = [], {}
    print(f"{'odometry':>9}{'run':>7}{'sim[s]':>8}{'wall[s]':>9}{'RTF':>7}{'d_mean':>8}{'d_max':>7}{'diff[m]':>10}",
          flush=True)
    for odometry in args.odometry:
        truths = {}
        for tag in ("first", "second", "hog"):
            stop = multiprocessing.Event()
            hogs = [multiprocessing.Process(target=spin, args=(stop,), daemon=True)
                    for _ in range(os.cpu_count() or 1)] if tag == "hog" else []
            for h in hogs:
                h.start()
            try:
                row = fly(odometry, laps, tag)
            finally:
                stop.set()
                for h in hogs:
                    h.join()
            truths[tag] = _truth(Path(row["log_dir"]))
            row["max_difference_to_first_m"] = _difference_m(truths["first"], truths[tag])
            rows.append(row)
            print(f"{odometry:>9}{tag:>7}{row['simulated_s']:8.1f}{row['sitl_wall_s']:9.1f}{row['rtf']:7.1f}"
                  f"{row['d_mean_truth_m']:8.3f}{row['d_max_truth_m']:7.3f}{row['max_difference_to_first_m']:10.2e}",
                  flush=True)
        determinism[odometry] = {"same_seed_m": rows[-2]["max_difference_to_first_m"],
                                 "with_cpu_hog_m": rows[-1]["max_difference_to_first_m"]}
    path = write_result("lockstep", {"mission": "square", "profile": "sitl-quad", "laps": laps, "runs": rows,
                                     "determinism": determinism})
    print(f"written {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
