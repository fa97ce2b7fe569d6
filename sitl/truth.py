"""truth.csv: the simulated vehicle's true state, one row every 10 ms, written the same way by both simulators
(the MAVLink SITL, sitl/server.py, and the simulated AR.Drone, sitl/ardrone.py).

Flushed at least once a second of simulated time and at once when the vehicle arms, disarms, lifts off or
touches down, so ``tail -f`` and whoever reads it while the simulator runs (a test, a ground station's
operator) see those moments when they happen, not a buffer later.
"""

from __future__ import annotations

import csv
from pathlib import Path

TRUTH_COLUMNS = ["t_s", "north_m", "east_m", "down_m", "vn_m_s", "ve_m_s", "vd_m_s", "roll_rad", "pitch_rad",
                 "yaw_rad", "wind_n_m_s", "wind_e_m_s", "thrust_norm", "armed", "landed", "mode", "battery_pct"]
FLUSH_EVERY_S = 1.0


class TruthLog:
    def __init__(self, path: str | Path):
        self._file = open(path, "w", newline="")
        self._csv = csv.writer(self._file)
        self._csv.writerow(TRUTH_COLUMNS)
        self._flushed_s: float | None = None
        self._flags: tuple[bool, bool] | None = None

    def row(self, t_s: float, state, wind_ne_m_s, armed: bool, mode: str, battery_pct: float) -> None:
        """One row: ``state`` a sitl.dynamics.VehicleState, ``t_s`` the clock the companion's log aligns on
        (the autopilot's boot time, the AR.Drone's navdata time)."""
        s = state
        self._csv.writerow([f"{t_s:.3f}", *(f"{v:.4f}" for v in s.position_ned_m), *(f"{v:.4f}" for v in s.velocity_ned_m_s),
                            f"{s.roll_rad:.5f}", f"{s.pitch_rad:.5f}", f"{s.yaw_rad:.5f}", f"{wind_ne_m_s[0]:.3f}",
                            f"{wind_ne_m_s[1]:.3f}", f"{s.thrust_norm:.4f}", int(armed), int(s.landed), mode,
                            f"{battery_pct:.2f}"])
        flags = (bool(armed), bool(s.landed))
        if flags != self._flags or self._flushed_s is None or t_s - self._flushed_s >= FLUSH_EVERY_S:
            self._file.flush()
            self._flushed_s, self._flags = t_s, flags

    def close(self) -> None:
        self._file.close()
