"""Wind in the estimator (issue 13): drift and the wind estimate in strong wind, with and without the wind states.

    python benchmarks/wind.py [--quick] [--laps N] [--profile NAME]

The Table 1 polygons flown by ``companion demo`` in lockstep with the ``ardrone2`` profile on the vehicle's
odometry, in ``wind-strong`` (6 m/s mean from the south-west, 0.5 m/s gusts of 3 s) and ``wind-moderate``
(2 m/s), each twice: with the estimator's wind (the profile as shipped) and without it (the same profile with
``estimation.wind_walk_m_s_per_sqrt_s`` and ``initial_wind_std_m_s`` at 0: the original's model). Judged on
ground truth against issue 13's targets: the estimate's drift at the end within 1 % of the distance flown, and
the wind estimate at the end within 0.5 m/s of the scenario's mean wind. Also d_mean / d_max / v_max on truth
and the share of cycles the integrity monitor found untrusted. ``--quick``: the square in strong wind only.
Writes benchmarks/out/wind.json and a markdown table for docs/results.md.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
from dataclasses import asdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import OUT_DIR, fresh_dir, write_result  # noqa: E402

import yaml  # noqa: E402

from companion.config.yamlio import load_yaml_file  # noqa: E402
from companion.flight import demo  # noqa: E402
from companion.report import analyse, write_summary  # noqa: E402
from profiles import resolve_profile_path  # noqa: E402
from sitl.scenario import load_scenario  # noqa: E402

DRIFT_PCT_MAX = 1.0        # issue 13: drift within 1 % of the distance flown
WIND_ERROR_MAX_M_S = 0.5   # issue 13: the wind estimate within 0.5 m/s of the scenario's mean wind


def without_wind(profile: str, directory: Path) -> Path:
    """A copy of the profile with the wind states switched off (the original's model)."""
    data, _ = load_yaml_file(resolve_profile_path(profile))
    data.setdefault("estimation", {}).update(wind_walk_m_s_per_sqrt_s=0.0, initial_wind_std_m_s=0.0)
    data["name"] = f"{data['name']}-no-wind"
    path = directory / f"{data['name']}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def fly(profile: str, variant: str, mission: str, scenario: str, laps: int) -> dict:
    log_dir = fresh_dir(OUT_DIR / "wind" / f"{mission}-{scenario}-{variant}")
    outcome, log_dir, wall_s = demo(profile, mission, scenario, None, log_dir, laps, odometry="vehicle")
    report, _ = analyse(log_dir)
    write_summary(report, log_dir)
    mean = load_scenario(scenario).wind.mean_ned_m_s
    w = report.wind or {}
    error_mean = (math.hypot(w["end_ne_m_s"][0] - mean[0], w["end_ne_m_s"][1] - mean[1])
                  if w.get("end_ne_m_s") else None)
    problems = []
    if not outcome.completed:
        problems.append("not completed")
    if report.drift_pct > DRIFT_PCT_MAX:
        problems.append(f"drift {report.drift_pct:.2f} %")
    if error_mean is None or error_mean > WIND_ERROR_MAX_M_S:
        problems.append("no wind estimate" if error_mean is None else f"wind {error_mean:.2f} m/s off the mean")
    return {"mission": mission, "scenario": scenario, "variant": variant, "completed": outcome.completed,
            "wind_error_vs_mean_m_s": error_mean, "problems": problems, "wall_s": wall_s, "report": asdict(report),
            "log_dir": str(log_dir)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="the square in strong wind only")
    parser.add_argument("--laps", type=int, default=1, help="laps of each polygon (default 1)")
    parser.add_argument("--profile", default="ardrone2")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    missions = ["square"] if args.quick else ["square", "hexagon", "octagon"]
    scenarios = ["wind-strong"] if args.quick else ["wind-strong", "wind-moderate"]
    (OUT_DIR / "wind").mkdir(parents=True, exist_ok=True)
    variants = {"wind": args.profile, "no wind": str(without_wind(args.profile, OUT_DIR / "wind"))}
    results = []
    for scenario in scenarios:
        for mission in missions:
            for variant, profile in variants.items():
                print(f"flying {mission} in {scenario}, {variant} ...", flush=True)
                results.append(fly(profile, variant.replace(" ", "-"), mission, scenario, args.laps))
    path = write_result("wind", {"profile": args.profile, "laps": args.laps, "results": results})
    print("\n| polygon | wind | estimator | d_mean / d_max truth [m] | v_max truth [m/s] | drift | wind at the end "
          "(N / E) [m/s] | off the mean / RMS vs truth [m/s] | untrusted |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in results:
        rep, t, w = r["report"], r["report"]["truth"], r["report"]["wind"] or {}
        end = w.get("end_ne_m_s") or (math.nan, math.nan)
        off = r["wind_error_vs_mean_m_s"]
        print(f"| {r['mission']} | {r['scenario']} | {r['variant']} | {t['d_mean_m']:.2f} / {t['d_max_m']:.2f} | "
              f"{t['v_max_m_s']:.2f} | {rep['drift_pct']:.2f} % | {end[0]:.2f} / {end[1]:.2f} | "
              f"{off if off is not None else math.nan:.2f} / {w.get('error_rms_m_s') or math.nan:.2f} | "
              f"{rep['integrity']['untrusted_pct']:.1f} % |")
    judged = [r for r in results if r["variant"] == "wind"]
    passed = sum(not r["problems"] for r in judged)
    for r in judged:
        if r["problems"]:
            print(f"{r['mission']} in {r['scenario']}: {'; '.join(r['problems'])}")
    print(f"\nwith the wind: {passed} of {len(judged)} flights meet the targets; written {path}")
    return 0 if passed == len(judged) else 1


if __name__ == "__main__":
    sys.exit(main())
