"""Roll and pitch from the autopilot's attitude estimate. z = [roll_rad, pitch_rad]."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.estimation.models.base import Rejection
from companion.estimation.state import DIM, PITCH, ROLL


@dataclass(frozen=True, slots=True)
class AttitudeModel:
    max_tilt_rad: float = math.radians(80.0)
    name: str = "attitude"

    selects = ([ROLL, PITCH], 1.0)   # H as the state components it picks and their sign (ekf.update's shortcut)

    def h(self, x: np.ndarray) -> np.ndarray:
        return np.array([x[ROLL], x[PITCH]])

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        jac = np.zeros((2, DIM))
        jac[0, ROLL] = 1.0
        jac[1, PITCH] = 1.0
        return jac

    def residual(self, z: np.ndarray, z_predicted: np.ndarray) -> np.ndarray:
        return z - z_predicted

    def check(self, z: np.ndarray) -> Rejection | None:
        if not np.all(np.isfinite(z)):
            return Rejection.NON_FINITE
        if np.any(np.abs(z) > self.max_tilt_rad):
            return Rejection.OUT_OF_RANGE
        return None
