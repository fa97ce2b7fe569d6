"""Body-frame horizontal velocity (optical flow or the vehicle's own odometry).

z = [v_forward_m_s, v_right_m_s] = R(yaw)^T [v_north, v_east]: the yaw-aligned (level) body frame,
as the AR.Drone's navdata and the Pelican's flow estimator report it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.estimation.models.base import Rejection
from companion.estimation.state import DIM, VE, VN, YAW


@dataclass(frozen=True, slots=True)
class BodyVelocityModel:
    max_speed_m_s: float
    name: str = "body_velocity"

    def h(self, x: np.ndarray) -> np.ndarray:
        c, s = math.cos(x[YAW]), math.sin(x[YAW])
        return np.array([c * x[VN] + s * x[VE], -s * x[VN] + c * x[VE]])

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        c, s = math.cos(x[YAW]), math.sin(x[YAW])
        jac = np.zeros((2, DIM))
        jac[0, VN], jac[0, VE], jac[0, YAW] = c, s, -s * x[VN] + c * x[VE]
        jac[1, VN], jac[1, VE], jac[1, YAW] = -s, c, -c * x[VN] - s * x[VE]
        return jac

    def residual(self, z: np.ndarray, z_predicted: np.ndarray) -> np.ndarray:
        return z - z_predicted

    def check(self, z: np.ndarray) -> Rejection | None:
        if not np.all(np.isfinite(z)):
            return Rejection.NON_FINITE
        if float(np.hypot(z[0], z[1])) > self.max_speed_m_s:
            return Rejection.OUT_OF_RANGE
        return None
