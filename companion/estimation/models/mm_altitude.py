"""Altitude above the ground (rangefinder/sonar, or barometer relative to take-off).

z = [altitude_m] = -down. A downward range reading is converted to altitude at the sensor edge with
:func:`altitude_from_range` (range * cos(roll) * cos(pitch)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.estimation.models.base import Rejection
from companion.estimation.state import D, DIM


def altitude_from_range(range_m: float, roll_rad: float, pitch_rad: float) -> float:
    """Vertical height from a body-down rangefinder over flat ground."""
    return range_m * math.cos(roll_rad) * math.cos(pitch_rad)


@dataclass(frozen=True, slots=True)
class AltitudeModel:
    minimum_m: float
    maximum_m: float
    name: str = "altitude"

    selects = ([D], -1.0)   # H as the state components it picks and their sign (ekf.update's shortcut)

    def h(self, x: np.ndarray) -> np.ndarray:
        return np.array([-x[D]])

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        jac = np.zeros((1, DIM))
        jac[0, D] = -1.0
        return jac

    def residual(self, z: np.ndarray, z_predicted: np.ndarray) -> np.ndarray:
        return z - z_predicted

    def check(self, z: np.ndarray) -> Rejection | None:
        if not np.all(np.isfinite(z)):
            return Rejection.NON_FINITE
        if not self.minimum_m <= float(z[0]) <= self.maximum_m:
            return Rejection.OUT_OF_RANGE
        return None
