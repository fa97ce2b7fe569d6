"""Tilt feed-forward from the planned acceleration (paper section 4.3, Eqs. 4-5). Pure.

The along-track speed command is differentiated and smoothed (filtered derivative, response time
``tr_s``) to get the planned world acceleration, which is rotated into the body frame by yaw (the
original added the world-frame value unrotated, exact only at yaw 0) and turned into attitude:
pitch_ff = -asin(a_forward / g), roll_ff = asin(a_right / g), ignoring friction.

The acceleration is limited to ``accel_limit_m_s2`` so that a jump in the command (a mode change,
arriving at HOVER) cannot produce a large tilt pulse.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.control.filters import DerivativeState, filtered_derivative_step
from companion.geometry import world_to_body_xy
from companion.units import GRAVITY_M_S2


@dataclass(frozen=True, slots=True)
class TiltFeedforwardState:
    north: DerivativeState = DerivativeState()
    east: DerivativeState = DerivativeState()


def tilt_feedforward_step(state: TiltFeedforwardState, velocity_ff_ned_m_s: tuple[float, float, float],
                          yaw_rad: float, dt_s: float, tr_s: float,
                          accel_limit_m_s2: float) -> tuple[TiltFeedforwardState, float, float]:
    """Return the new state and the body (pitch, roll) feed-forward in rad."""
    north = filtered_derivative_step(state.north, velocity_ff_ned_m_s[0], dt_s, tr_s)
    east = filtered_derivative_step(state.east, velocity_ff_ned_m_s[1], dt_s, tr_s)
    accel_n, accel_e = north.filtered.output, east.filtered.output
    norm = math.hypot(accel_n, accel_e)
    if norm > accel_limit_m_s2 > 0.0:
        accel_n, accel_e = accel_n * accel_limit_m_s2 / norm, accel_e * accel_limit_m_s2 / norm
    forward, right = world_to_body_xy(accel_n, accel_e, yaw_rad)
    pitch = -math.asin(max(-1.0, min(1.0, forward / GRAVITY_M_S2)))
    roll = math.asin(max(-1.0, min(1.0, right / GRAVITY_M_S2)))
    return TiltFeedforwardState(north, east), pitch, roll
