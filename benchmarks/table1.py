"""The paper's Table 1 experiment in the SITL: square, hexagon and octagon, 3 laps, ardrone2 profile, wind.

    python benchmarks/table1.py [--speedup 5] [--laps 3] [--missions square hexagon octagon] [--odometry flow]
                                [--vehicle ardrone2|pelican]

Each polygon is flown by ``companion demo`` machinery: the SITL as its own process (profile
``ardrone2``: the AR.Drone 2.0's envelope, climb-rate commands with ArduPilot GUIDED_NOGPS
semantics; scenario ``wind-moderate``: ~2 m/s mean wind with gusts, seeded), the companion over
MAVLink on UDP loopback. For each flight: the Table 1 columns against the estimate (as the paper)
and against ground truth, the final estimate drift, the flown time against the time-optimal speed
profile on the same path and limits, and the SITL's real-time factor with the companion in the loop.
With ``--odometry flow`` the companion ignores the vehicle's odometry and flies on the optical flow of
the SITL's rendered down-facing camera (benchmarks/out/table1-flow.json). With ``--vehicle ardrone2`` the SITL
is the simulated AR.Drone 2.0 on its own protocol (AT commands, navdata) and the companion flies it through the
AR.Drone driver, on the drone's odometry (benchmarks/out/table1-ardrone.json); with ``--vehicle pelican
--profile pelican --scenario calm --odometry flow``, the simulated AscTec AutoPilot on a pseudo-terminal through the
Pelican driver (benchmarks/out/table1-flow-pelican.json).
Writes benchmarks/out/table1.json; docs/results.md summarises it.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from dataclasses import asdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import OUT_DIR, fresh_dir, write_result  # noqa: E402

from companion.flight import demo  # noqa: E402
from companion.report import PAPER_TABLE1, analyse, format_report, plot_report, write_summary  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--speedup", type=float, help="at most this real-time factor (default: lockstep as fast as it goes)")
    parser.add_argument("--laps", type=int, default=3)
    parser.add_argument("--profile", default="ardrone2")
    parser.add_argument("--scenario", default="wind-moderate")
    parser.add_argument("--missions", nargs="+", default=["square", "hexagon", "octagon"])
    parser.add_argument("--odometry", choices=["vehicle", "vehicle-position", "flow"], default="vehicle",
                        help="fly on the vehicle's odometry (default) or on the rendered camera's optical flow")
    parser.add_argument("--vehicle", choices=["mavlink", "ardrone2", "pelican"], default="mavlink",
                        help="ardrone2: the simulated AR.Drone 2.0 over its own protocol, through the AR.Drone driver "
                             "(benchmarks/out/table1-ardrone.json); pelican: the simulated AscTec AutoPilot on a pty, "
                             "through the Pelican driver on the camera's flow (use --profile pelican --scenario calm "
                             "--odometry flow; benchmarks/out/table1-flow-pelican.json)")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    results = {}
    for mission in args.missions:
        name = ("table1" if args.odometry == "vehicle" else "table1-flow") + (
            "-ardrone" if args.vehicle == "ardrone2" else "-pelican" if args.vehicle == "pelican" else "")
        log_dir = OUT_DIR / name / mission
        fresh_dir(log_dir)
        print(f"flying {mission} ({args.laps} laps, {args.profile}, {args.scenario}, speedup {args.speedup or 'unbounded'}) ...",
              flush=True)
        outcome, log_dir, wall_s = demo(args.profile, mission, args.scenario, args.speedup, log_dir, args.laps,
                                        odometry=args.odometry, vehicle=args.vehicle)
        report, arrays = analyse(log_dir)
        write_summary(report, log_dir)
        plot_report(report, arrays, log_dir)
        stats = json.loads((log_dir / "sitl_stats.json").read_text())
        print(format_report(report))
        print(f"SITL real-time factor {stats['achieved_speedup']:.2f} (at most {args.speedup or 'unbounded'}), "
              f"wall {wall_s:.1f} s\n", flush=True)
        results[mission] = {"completed": outcome.completed, "report": asdict(report), "paper": PAPER_TABLE1[mission],
                            "sitl": stats, "wall_s": wall_s, "log_dir": str(log_dir)}
    path = write_result(name, {"profile": args.profile, "scenario": args.scenario, "laps": args.laps,
                               "vehicle": args.vehicle,
                               "speedup": args.speedup, "odometry": args.odometry, "results": results})
    print(f"\n{'':9}{'d_mean est/true/paper':>24}{'d_max est/true/paper':>24}{'v_mean est/true/paper':>24}"
          f"{'v_max true':>11}{'v_at xy/z true':>16}{'t[s]':>7}{'t/t_min':>8}")
    for mission, r in results.items():
        rep, paper = r["report"], r["paper"]
        e, t = rep["estimate"], rep["truth"]
        print(f"{mission:9}{e['d_mean_m']:8.2f}{t['d_mean_m']:8.2f}{paper['d_mean_m']:8.2f}"
              f"{e['d_max_m']:8.2f}{t['d_max_m']:8.2f}{paper['d_max_m']:8.2f}"
              f"{e['v_mean_m_s']:8.2f}{t['v_mean_m_s']:8.2f}{paper['v_mean_m_s']:8.2f}"
              f"{t['v_max_m_s']:11.2f}{t['v_along_xy_max_m_s']:10.2f}{t['v_z_max_m_s']:6.2f}{rep['duration_s']:7.1f}"
              f"{rep['min_time_ratio']:8.2f}")
    print(f"written {path}")
    return 0 if all(r["completed"] for r in results.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
