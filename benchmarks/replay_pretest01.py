"""Accuracy of the planner and the EKF against the real 2013 flight log PreTest01.

    python benchmarks/replay_pretest01.py      # writes benchmarks/out/replay_pretest01.json
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from _common import write_result  # noqa: E402

from tests.datafiles import data_file  # noqa: E402

from companion.replay import pretest01  # noqa: E402
from profiles import load_profile  # noqa: E402


def main() -> int:
    records = pretest01.load(data_file("mavwork-flight-2013-01-04/PreTest01.txt"))
    planner = pretest01.replay_planner(records)
    errors = planner.errors_m_s[np.isfinite(planner.errors_m_s)]
    wp = planner.plan.waypoints[0]
    ekf = pretest01.replay_ekf(records, load_profile("ardrone1"))
    result = {
        "planner": {"tc_straight_samples": planner.samples, "within_1e-3_m_s": planner.matched,
                    "fraction": round(planner.fraction, 4), "median_error_m_s": float(np.median(errors)),
                    "turn_radius_m": round(wp.turn_radius_m, 6), "turn_speed_m_s": round(wp.turn_speed_m_s, 6),
                    "straight_end_m": round(wp.straight_end_m, 6)},
        "ekf": {"window_s": [float(ekf.times_s[0]), float(ekf.times_s[-1])],
                "distance_travelled_m": round(float(ekf.distance_m[-1]), 3),
                "max_difference_m": round(float(ekf.errors_m.max()), 3),
                "max_difference_fraction_of_distance": round(ekf.max_error_fraction, 4),
                "final_difference_m": round(float(ekf.errors_m[-1]), 3),
                "final_difference_fraction_of_distance": round(ekf.final_error_fraction, 4),
                "rejections": ekf.rejections},
    }
    path = write_result("replay_pretest01", result)
    print(f"planner: {planner.matched}/{planner.samples} = {planner.fraction:.1%} tc_straight samples within 1e-3 m/s; "
          f"turn R = {wp.turn_radius_m:.4f} m, V_turn = {wp.turn_speed_m_s:.4f} m/s")
    print(f"EKF: over {ekf.distance_m[-1]:.2f} m the track differs from the original's by at most "
          f"{ekf.errors_m.max():.3f} m ({ekf.max_error_fraction:.1%}), {ekf.errors_m[-1]:.3f} m at the end")
    print(f"written to {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
