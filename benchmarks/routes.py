"""Routes of other shapes than the paper's polygons (issue 13), flown in moderate and in strong wind.

    python benchmarks/routes.py [--quick] [--routes NAME ...] [--scenarios wind-moderate wind-strong]

Each route of ``tests/data/routes/`` (a dense 1000-waypoint spiral, a 40 m out-and-back, 2 m legs with 90
and 135 deg turns, a 3-D zigzag, a reversal) is flown by ``companion demo`` in lockstep with the ``ardrone2``
profile (the paper's envelope: v_at_max 2.0 m/s) in each scenario (``wind-moderate``: 2 m/s mean wind,
``wind-strong``: 6 m/s; both with 0.5 m/s gusts), and judged against ground truth on issue 13's criteria:
the flight completes; the speed never exceeds v_at_max by more than 5 %; the planned path is at most 1.05x
the waypoint polyline; the time-optimal bound is below the flown time; v_mean is positive. Also: d_mean,
d_max, the estimate's drift. ``--quick``: moderate wind only. Writes benchmarks/out/routes.json and a
markdown table for docs/results.md.
"""

from __future__ import annotations

import argparse
import logging
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import OUT_DIR, fresh_dir, write_result  # noqa: E402

from companion.flight import demo, load_flight_inputs  # noqa: E402
from companion.report import analyse, write_summary  # noqa: E402

ROUTES_DIR = Path(__file__).resolve().parent.parent / "tests" / "data" / "routes"
OVER_V_AT_MAX = 1.05   # issue 13: on ground truth, never more than 5 % over v_at_max
PATH_OVER_POLYLINE = 1.05


def judge(report, v_at_max_m_s: float, path_m: float, polyline_m: float, completed: bool) -> list[str]:
    problems = []
    truth = report.truth
    if not completed:
        problems.append("not completed")
    if truth.v_along_xy_max_m_s > OVER_V_AT_MAX * v_at_max_m_s:   # along-track, horizontal: what v_at_max limits
        problems.append(f"v_max {truth.v_along_xy_max_m_s:.2f} m/s over {OVER_V_AT_MAX:g} x v_at_max")
    if path_m > PATH_OVER_POLYLINE * polyline_m:
        problems.append(f"planned path {path_m:.1f} m over {PATH_OVER_POLYLINE:g} x the polyline {polyline_m:.1f} m")
    if not report.min_time_s < report.duration_s:
        problems.append(f"time-optimal bound {report.min_time_s:.1f} s not below the flight's {report.duration_s:.1f} s")
    if truth.v_mean_m_s <= 0.0:
        problems.append(f"v_mean {truth.v_mean_m_s:.2f} m/s")
    return problems


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="moderate wind only")
    parser.add_argument("--routes", nargs="+", metavar="NAME", help="only these routes (file stems)")
    parser.add_argument("--scenarios", nargs="+", default=["wind-moderate", "wind-strong"])
    parser.add_argument("--profile", default="ardrone2")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    scenarios = ["wind-moderate"] if args.quick else args.scenarios
    routes = sorted(p for p in ROUTES_DIR.glob("*.yaml") if not args.routes or p.stem in args.routes)
    results = []
    for scenario in scenarios:
        for route in routes:
            log_dir = fresh_dir(OUT_DIR / "routes" / f"{route.stem}-{scenario}")
            print(f"flying {route.stem} ({args.profile}, {scenario}) ...", flush=True)
            profile, mission = load_flight_inputs(args.profile, str(route), None)
            points = np.array(mission.waypoints_ned_m, dtype=float)
            polyline = float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1)))
            outcome, log_dir, wall_s = demo(args.profile, str(route), scenario, None, log_dir, None)
            report, arrays = analyse(log_dir)
            write_summary(report, log_dir)
            path = float(np.sum(np.linalg.norm(np.diff(arrays["path"], axis=0), axis=1)))
            problems = judge(report, profile.envelope.v_at_max_m_s, path, polyline, outcome.completed)
            results.append({"route": route.stem, "scenario": scenario, "completed": outcome.completed,
                            "polyline_m": polyline, "path_m": path, "problems": problems, "wall_s": wall_s,
                            "report": asdict(report), "log_dir": str(log_dir)})
            print(f"  {'pass' if not problems else 'FAIL: ' + '; '.join(problems)}", flush=True)
    path = write_result("routes", {"profile": args.profile, "scenarios": scenarios, "results": results})
    print("\n| route | wind | completed | along-track horizontal v_max truth [m/s] | d_mean / d_max truth [m] | v_mean truth [m/s] | "
          "path / polyline | flown / bound [s] | drift | result |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in results:
        rep, t = r["report"], r["report"]["truth"]
        print(f"| {r['route']} | {r['scenario']} | {'yes' if r['completed'] else 'no'} | {t['v_along_xy_max_m_s']:.2f} | "
              f"{t['d_mean_m']:.2f} / {t['d_max_m']:.2f} | {t['v_mean_m_s']:.2f} | {r['path_m'] / r['polyline_m']:.3f} | "
              f"{rep['duration_s']:.1f} / {rep['min_time_s']:.1f} | {rep['drift_pct']:.2f} % | "
              f"{'pass' if not r['problems'] else 'FAIL: ' + '; '.join(r['problems'])} |")
    passed = sum(not r["problems"] for r in results)
    print(f"\n{passed} of {len(results)} flights pass; written {path}")
    return 0 if passed == len(results) else 1


if __name__ == "__main__":
    sys.exit(main())
