"""Point-mass multirotor dynamics (paper Eqs. 1-2). Pure: ``step(state, command, params, dt_s) -> state``.

Frames: world NED (z down), body FRD. Thrust acts along -body z; friction is quadratic (plus linear)
in the air-relative velocity; the attitude follows the commanded roll/pitch with a first-order lag
(paper: 200-300 ms rise time), the yaw rate and the vertical speed follow their commands with
first-order lags as well (an AR.Drone-style autopilot that takes climb-rate commands). The ground
is at z = 0: the vehicle cannot go below it and is ``landed`` while resting on it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from companion.units import GRAVITY_M_S2


@dataclass(frozen=True, slots=True, kw_only=True)
class VehicleParams:
    attitude_tau_s: float = 0.08       # ~0.18 s 10-90 % rise time
    yaw_rate_tau_s: float = 0.1
    climb_tau_s: float = 0.3
    drag_linear_per_s: float = 0.3
    drag_quadratic_per_m: float = 0.05
    max_tilt_rad: float = math.radians(30.0)


@dataclass(frozen=True, slots=True, kw_only=True)
class VehicleState:
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0
    landed: bool = False


@dataclass(frozen=True, slots=True)
class VehicleCommand:
    roll_rad: float
    pitch_rad: float
    yaw_rate_rad_s: float
    velocity_down_m_s: float


def step(state: VehicleState, command: VehicleCommand, params: VehicleParams, dt_s: float,
         wind_ned_m_s: np.ndarray | None = None) -> VehicleState:
    """Advance the vehicle by ``dt_s`` (explicit Euler; use dt <= 5 ms)."""
    lag = lambda value, target, tau: value + (target - value) * (1.0 - math.exp(-dt_s / tau))  # noqa: E731
    roll = lag(state.roll_rad, max(-params.max_tilt_rad, min(params.max_tilt_rad, command.roll_rad)), params.attitude_tau_s)
    pitch = lag(state.pitch_rad, max(-params.max_tilt_rad, min(params.max_tilt_rad, command.pitch_rad)), params.attitude_tau_s)
    yaw_rate = lag(state.yaw_rate_rad_s, command.yaw_rate_rad_s, params.yaw_rate_tau_s)
    yaw = state.yaw_rad + yaw_rate * dt_s
    air = state.velocity_ned_m_s - (wind_ned_m_s if wind_ned_m_s is not None else 0.0)
    # Horizontal: thrust ~ m g / (cos roll cos pitch) along -body z at constant altitude (Eq. 2, not linearised).
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    thrust_dir = -np.array([cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr])  # -body z in NED
    accel_xy = GRAVITY_M_S2 * thrust_dir[:2] / (cp * cr)
    air_xy = air[:2]
    drag = (params.drag_linear_per_s + params.drag_quadratic_per_m * float(np.linalg.norm(air_xy))) * air_xy
    velocity = state.velocity_ned_m_s.copy()
    velocity[:2] += (accel_xy - drag) * dt_s
    velocity[2] = lag(velocity[2], command.velocity_down_m_s, params.climb_tau_s)
    position = state.position_ned_m + velocity * dt_s
    landed = False
    if position[2] >= 0.0:  # ground contact: z = 0 is the floor
        position[2] = 0.0
        if velocity[2] > 0.0:
            velocity[2] = 0.0
        velocity[:2] = 0.0
        landed = True
    return replace(state, position_ned_m=position, velocity_ned_m_s=velocity, roll_rad=roll, pitch_rad=pitch,
                   yaw_rad=yaw, yaw_rate_rad_s=yaw_rate, landed=landed)
