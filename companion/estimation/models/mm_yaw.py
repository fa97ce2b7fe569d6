"""Heading (the vehicle's own yaw estimate: gyro + magnetometer). z = [yaw_rad]; the residual is wrapped."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.estimation.models.base import Rejection
from companion.estimation.state import DIM, YAW
from companion.geometry import wrap_pi


@dataclass(frozen=True, slots=True)
class YawModel:
    name: str = "yaw"

    selects = ([YAW], 1.0)   # H as the state components it picks and their sign (ekf.update's shortcut)

    def h(self, x: np.ndarray) -> np.ndarray:
        return np.array([x[YAW]])

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        jac = np.zeros((1, DIM))
        jac[0, YAW] = 1.0
        return jac

    def residual(self, z: np.ndarray, z_predicted: np.ndarray) -> np.ndarray:
        return np.array([wrap_pi(float(z[0] - z_predicted[0]))])

    def check(self, z: np.ndarray) -> Rejection | None:
        if not np.all(np.isfinite(z)):
            return Rejection.NON_FINITE
        return None
