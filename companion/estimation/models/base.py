"""What every measurement model provides."""

from __future__ import annotations

import enum
from typing import Protocol

import numpy as np


class Rejection(enum.Enum):
    """Why a measurement was not fused (``None`` when it was)."""

    NON_FINITE = "non-finite value"
    OUT_OF_RANGE = "outside the sensor's valid range"
    GATED = "innovation outside the Mahalanobis gate"


class MeasurementModel(Protocol):
    name: str

    def h(self, x: np.ndarray) -> np.ndarray:
        """Predicted measurement for state x."""

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """dh/dx at x, shape (dim_z, dim_x)."""

    def residual(self, z: np.ndarray, z_predicted: np.ndarray) -> np.ndarray:
        """z - h(x), with angles wrapped where needed."""

    def check(self, z: np.ndarray) -> Rejection | None:
        """Reject measurements outside what the sensor can report."""
