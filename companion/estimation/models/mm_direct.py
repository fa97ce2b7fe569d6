"""Direct measurements of state components: the autopilot's own local estimate.

An autopilot with its own estimator (ArduPilot EKF3, PX4 EKF2) reports its local-frame velocity and
position (LOCAL_POSITION_NED, ODOMETRY in LOCAL_NED). In the companion's world frame (local NED,
north from the same autopilot yaw) those are direct measurements of state components:

- velocity: z = [v_north_m_s, v_east_m_s], H selects VN, VE;
- position: z = [north_m, east_m] relative to the autopilot's position at the odometry origin,
  H selects N, E.

A reading beyond ``limit`` (a speed, or a distance from the origin) is rejected as out of range.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.estimation.models.base import Rejection
from companion.estimation.state import DIM, E, N, VE, VN
from companion.geometry import norm


@dataclass(frozen=True, slots=True)
class DirectModel:
    name: str
    indices: tuple[int, ...]
    limit: float

    @property
    def selects(self) -> tuple[list[int], float]:
        """H as the state components it picks and their sign (ekf.update's shortcut)."""
        return list(self.indices), 1.0

    def h(self, x: np.ndarray) -> np.ndarray:
        return np.array([x[i] for i in self.indices])

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        jac = np.zeros((len(self.indices), DIM))
        for row, column in enumerate(self.indices):
            jac[row, column] = 1.0
        return jac

    def residual(self, z: np.ndarray, z_predicted: np.ndarray) -> np.ndarray:
        return z - z_predicted

    def check(self, z: np.ndarray) -> Rejection | None:
        if not np.all(np.isfinite(z)):
            return Rejection.NON_FINITE
        if norm(z) > self.limit:
            return Rejection.OUT_OF_RANGE
        return None


def velocity_ned_model(max_speed_m_s: float) -> DirectModel:
    return DirectModel("velocity_ned", (VN, VE), max_speed_m_s)


def position_ne_model(max_distance_m: float) -> DirectModel:
    return DirectModel("position_ne", (N, E), max_distance_m)
