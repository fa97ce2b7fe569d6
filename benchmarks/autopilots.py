"""Real autopilots: the recorded sessions replayed, and the Table 1 square flown on the SITL's personalities.

    python benchmarks/autopilots.py [--quick] [--speedup 5]     # writes benchmarks/out/autopilots.json

1. Replays (no network): the recorded ArduCopter sessions with and without GPS and the PX4 1.14.3 SIH
   session (tests/data/) through the MAVLink driver's telemetry decoder and the companion's EKF, against
   the simulators' own truth (SIM_STATE, HIL_STATE_QUATERNION): height and horizontal velocity errors while
   airborne, the autopilot's own velocity error beside them, and what each quantity came from. Also with
   DISTANCE_SENSOR left out (a vehicle without a rangefinder).
2. Flights: ``companion demo`` of the paper's square (3 laps; 1 with --quick) on the ``sitl-quad`` profile
   through the ArduPilot and the PX4 personality, in calm air and in wind-moderate, against ground truth;
   and on the ``px4-sih`` scenario (PX4's recorded velocity error: 0.22 m/s drift, tau 2.5 s) on
   ``vehicle`` odometry and on ``vehicle-position``.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from dataclasses import asdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from _common import OUT_DIR, fresh_dir, write_result  # noqa: E402

from companion.flight import demo  # noqa: E402
from companion.replay.autopilot_log import replay_autopilot_log  # noqa: E402
from companion.report import analyse, format_report, write_summary  # noqa: E402
from profiles import load_profile  # noqa: E402
from tests.datafiles import data_file  # noqa: E402

LOGS = {"arducopter-gps": "ardupilot-copter-sitl/arducopter-gps.tlog",
        "arducopter-nogps-flow": "ardupilot-copter-sitl/arducopter-nogps-flow.tlog",
        "px4-sih": "px4-sih-sitl/px4-sih.tlog"}
FLIGHTS = [("ardupilot", "calm", None), ("px4", "calm", None), ("ardupilot", "wind-moderate", None),
           ("px4", "wind-moderate", None), ("px4", "px4-sih", "vehicle"), ("px4", "px4-sih", "vehicle-position")]


def replays() -> dict:
    profile = load_profile("sitl-quad")
    out = {}
    for name, path in LOGS.items():
        for without in (frozenset(), frozenset({"DISTANCE_SENSOR"})):
            for odometry in ("vehicle", "vehicle-position"):
                key = f"{name}/{odometry}" + ("/no-rangefinder" if without else "")
                replay = replay_autopilot_log(data_file(path), profile, odometry, without)
                out[key] = {**replay.summary(),
                            "refused_streams": [s.describe() for s in replay.streams.values() if s.refused],
                            "refusals": sorted({f"{f.command} {f.result}: {f.reasons}" for f in replay.refusals})}
                s = out[key]
                print(f"{key:48} height rms {s['height_rms_m']:.3f} max {s['height_max_m']:.3f} m, velocity rms "
                      f"{s['velocity_rms_m_s']:.3f} m/s (the autopilot's own {s['autopilot_velocity_rms_m_s']:.3f}); "
                      f"altitude from {s['sources'].get('altitude')}, velocity from "
                      f"{s['sources'].get('horizontal velocity')}", flush=True)
    return out


def flights(laps: int, speedup: float | None) -> dict:
    out = {}
    for autopilot, scenario, odometry in FLIGHTS:
        key = f"{autopilot}/{scenario}" + (f"/{odometry}" if odometry else "")
        log_dir = OUT_DIR / "autopilots" / key.replace("/", "-")
        fresh_dir(log_dir)
        print(f"flying the square ({laps} laps) on {key}, speedup {speedup or 'unbounded'} ...", flush=True)
        outcome, log_dir, wall_s = demo("sitl-quad", "square", scenario, speedup, log_dir, laps, autopilot, odometry)
        entry = {"completed": outcome.completed, "message": outcome.message, "wall_s": wall_s}
        if outcome.completed:
            report, _ = analyse(log_dir)
            write_summary(report, log_dir)
            print(format_report(report), flush=True)
            entry["report"] = asdict(report)
        meta = json.loads((log_dir / "meta.json").read_text())
        entry["telemetry_sources"] = meta.get("telemetry_sources")
        out[key] = entry
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="one lap per flight instead of three")
    parser.add_argument("--speedup", type=float, help="at most this real-time factor (default: lockstep as fast as it goes)")
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR, format="%(levelname)s %(name)s: %(message)s")
    laps = 1 if args.quick else 3
    result = {"replays": replays(), "flights": flights(laps, args.speedup), "laps": laps, "speedup": args.speedup}
    print(f"\n{'flight':34}{'d_mean est/true':>18}{'d_max est/true':>18}{'v_mean true':>12}{'drift %':>9}")
    for key, entry in result["flights"].items():
        if "report" not in entry:
            print(f"{key:34} NOT completed: {entry['message']}")
            continue
        rep = entry["report"]
        e, t = rep["estimate"], rep["truth"]
        print(f"{key:34}{e['d_mean_m']:9.2f}{t['d_mean_m']:9.2f}{e['d_max_m']:9.2f}{t['d_max_m']:9.2f}"
              f"{t['v_mean_m_s']:12.2f}{rep['drift_pct']:9.2f}")
    path = write_result("autopilots", result)
    print(f"written {path}")
    return 0 if all(entry["completed"] for entry in result["flights"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
