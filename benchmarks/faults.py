"""The fault-injection matrix: every row of sitl/faults.yaml flown in the SITL (lockstep), judged against ground truth.

    python benchmarks/faults.py [--quick] [--rows NAME ...]

Prints one line per row (pass or fail, the companion's reaction time, the vehicle's worst excursion)
and a markdown table for docs/results.md; writes benchmarks/out/faults.json. ``--quick``: the rows
the test suite flies (``test: true``) only.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from dataclasses import asdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import OUT_DIR, fresh_dir, write_result  # noqa: E402

from sitl.fault_matrix import EXPECTS, MAX_DESCENT_M_S, fly, load_rows  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="only the rows the test suite flies")
    parser.add_argument("--rows", nargs="+", metavar="NAME", help="only the rows whose name contains one of these")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    rows = [r for r in load_rows() if (r.test or not args.quick)
            and (not args.rows or any(n in r.name for n in args.rows))]
    results = []
    for k, row in enumerate(rows, 1):
        wall0 = time.monotonic()
        slug = "".join(c if c.isalnum() else "-" for c in row.name)
        result = fly(row, fresh_dir(OUT_DIR / "faults" / slug))
        results.append(result)
        reaction = "-" if result.action_after_s is None else f"{result.action_after_s:.2f} s"
        print(f"[{k}/{len(rows)}] {'PASS' if result.passed else 'FAIL'}  {row.name:34} reaction {reaction:>7}  "
              f"max {result.max_distance_m:5.1f} m out, {result.max_height_m:4.1f} m up, descent "
              f"{result.max_descent_m_s:4.2f} m/s  ({time.monotonic() - wall0:.0f} s wall)"
              + ("" if result.passed else f"\n        {'; '.join(result.problems)}"), flush=True)
    print("\n| fault | odometry | expected | what the companion did | reaction | farthest / highest | fastest descent "
          "| result |\n|---|---|---|---|---|---|---|---|")
    for row, r in zip(rows, results):
        expected = EXPECTS[row.expect].format(within_s=row.within_s or 0.0)
        reaction = "" if r.action_after_s is None else f"{r.action_after_s:.2f} s"
        print(f"| {row.name} | {row.odometry} | {expected} | {r.outcome} | {reaction} | {r.max_distance_m:.1f} m / "
              f"{r.max_height_m:.1f} m | {r.max_descent_m_s:.2f} m/s | {'pass' if r.passed else 'FAIL: ' + '; '.join(r.problems)} |")
    passed = sum(r.passed for r in results)
    print(f"\n{passed} of {len(results)} rows pass (descent limit {MAX_DESCENT_M_S:g} m/s)")
    path = write_result("faults", {"rows": [asdict(r) for r in results], "passed": passed, "total": len(results)})
    print(f"wrote {path}")
    return 0 if passed == len(results) else 1


if __name__ == "__main__":
    sys.exit(main())
