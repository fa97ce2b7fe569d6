"""Planning cost on long missions: merging close waypoints, planning, and ``companion plan``.

    python benchmarks/planner.py [--quick]

- merge: ``_merge_close_waypoints`` on 100,000 points of a random walk where 20 % of the steps are shorter
  than R_conf (near-duplicates to merge);
- plan: ``plan_trajectory`` on a 10,000-waypoint random walk (what a re-plan in flight costs);
- ``companion plan``: the command on that mission written as a YAML file, as a user runs it (a
  subprocess, so start-up and the printed table count).

``--quick``: a tenth of the sizes. Writes benchmarks/out/planner.json.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import OUT_DIR, fresh_dir, write_result  # noqa: E402

from companion.planning.trajectory import PlannerConfig, _merge_close_waypoints, plan_trajectory  # noqa: E402
from profiles import load_profile  # noqa: E402


def random_walk(n: int, r_conf_m: float, near_fraction: float, rng) -> list[np.ndarray]:
    points, p = [], np.array([0.0, 0.0, -2.0])
    for _ in range(n):
        near = rng.random() < near_fraction
        step = rng.uniform(0.01, 0.5 * r_conf_m) if near else rng.uniform(1.5 * r_conf_m, 3.0 * r_conf_m)
        angle = rng.uniform(0.0, 2.0 * np.pi)
        p = p + np.array([step * np.cos(angle), step * np.sin(angle), 0.0])
        points.append(p)
    return points


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="a tenth of the sizes")
    args = parser.parse_args()
    scale = 10 if args.quick else 1
    n_merge, n_plan = 100_000 // scale, 10_000 // scale
    profile = load_profile("sitl-quad")
    config = PlannerConfig.from_profile(profile)
    rng = np.random.default_rng(11)

    walk = random_walk(n_merge, config.r_conf_m, 0.2, rng)
    t0 = time.perf_counter()
    _, kept, removed = _merge_close_waypoints(list(walk), list(range(len(walk))), False, config.r_conf_m)
    merge_s = time.perf_counter() - t0

    route = random_walk(n_plan, config.r_conf_m, 0.0, rng)
    t0 = time.perf_counter()
    plan = plan_trajectory(route, False, config)
    plan_s = time.perf_counter() - t0

    out = fresh_dir(OUT_DIR / "planner")
    mission = out / f"walk-{n_plan}.yaml"
    mission.write_text("mission_version: 1\nname: walk\nframe: local_ned\nperiodic: false\nyaw: {mode: hold}\n"
                       "waypoints:\n" + "".join(f"  - [{p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}]\n" for p in route))
    t0 = time.perf_counter()
    cli = subprocess.run([sys.executable, "-m", "companion.cli", "plan", str(mission), "--profile", profile.name],
                         capture_output=True, text=True)
    cli_s = time.perf_counter() - t0
    result = {"merge_points": n_merge, "merge_removed": len(removed), "merge_s": merge_s,
              "plan_waypoints": n_plan, "plan_s": plan_s, "planned_waypoints": len(plan),
              "companion_plan_s": cli_s, "companion_plan_exit": cli.returncode}
    print(f"merge {n_merge} points ({len(removed)} near-duplicates removed): {merge_s:.3f} s")
    print(f"plan_trajectory on {n_plan} waypoints: {plan_s:.3f} s")
    print(f"companion plan on {n_plan} waypoints: {cli_s:.2f} s (exit {cli.returncode})")
    print(f"written {write_result('planner', result)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
