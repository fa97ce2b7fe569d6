"""Point-mass multirotor dynamics (paper Eqs. 1-2). Pure: ``step(state, command, params, dt_s) -> state``.

Frames: world NED (z down), body FRD. The motors' collective thrust acts along -body z; air friction
is linear plus quadratic in the air-relative velocity (wind is an input); gravity pulls along +z.
Roll and pitch follow their commands with a first-order lag (paper: 200-300 ms rise time), the yaw
rate and the thrust too. A command gives either ``thrust_norm`` (0..1, PX4 semantics: hover at
``hover_thrust_norm``) or ``velocity_down_m_s``, which the vehicle's own climb-rate loop turns into
thrust (the AR.Drone, ArduPilot GUIDED_NOGPS). The ground is z = 0: the vehicle cannot go below it
and is ``landed`` while resting on it, level and still.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.units import GRAVITY_M_S2


@dataclass(frozen=True, slots=True, kw_only=True)
class VehicleParams:
    attitude_tau_s: float = 0.08       # ~0.18 s 10-90 % rise time
    yaw_rate_tau_s: float = 0.1
    thrust_tau_s: float = 0.05
    climb_tau_s: float = 0.3
    hover_thrust_norm: float = 0.5
    drag_linear_per_s: float = 0.3
    drag_quadratic_per_m: float = 0.05
    max_tilt_rad: float = math.radians(30.0)

    @classmethod
    def from_sim(cls, sim, payload_kg: float = 0.0) -> "VehicleParams":
        """From a profile's ``sim`` section (profiles.schema.SimSettings), plus a payload.

        The profile gives the vehicle at ``mass_kg``; a payload makes it heavier with the same motors
        and the same air friction force: the true hover thrust rises by (m + payload) / m and the
        friction deceleration falls by m / (m + payload). A controller tuned for the nominal hover
        thrust then has to find the difference with its thrust integrator.
        """
        heavier = (sim.mass_kg + payload_kg) / sim.mass_kg
        return cls(attitude_tau_s=sim.attitude_tau_s, yaw_rate_tau_s=sim.yaw_rate_tau_s, thrust_tau_s=sim.thrust_tau_s,
                   climb_tau_s=sim.climb_tau_s, hover_thrust_norm=min(sim.hover_thrust_norm * heavier, 0.95),
                   drag_linear_per_s=sim.drag_linear_per_s / heavier,
                   drag_quadratic_per_m=sim.drag_quadratic_per_m / heavier, max_tilt_rad=sim.max_tilt_rad)


@dataclass(frozen=True, slots=True, kw_only=True)
class VehicleState:
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0
    thrust_norm: float = 0.0
    acceleration_ned_m_s2: np.ndarray | None = None  # of the last step, for the IMU
    landed: bool = False


@dataclass(frozen=True, slots=True)
class VehicleCommand:
    """Roll, pitch (absolute, rad), yaw rate, and either thrust (0..1) or a vertical speed (down positive)."""

    roll_rad: float
    pitch_rad: float
    yaw_rate_rad_s: float
    velocity_down_m_s: float | None = None
    thrust_norm: float | None = None


def rotation_body_to_ned(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """R such that v_ned = R @ v_frd (ZYX Euler angles)."""
    cr, sr, cp, sp = math.cos(roll_rad), math.sin(roll_rad), math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def friction_m_s2(air_velocity_ned_m_s: np.ndarray, params: VehicleParams) -> np.ndarray:
    """Air friction deceleration (k1 + k2 |v|) v against the air-relative velocity."""
    speed = float(np.linalg.norm(air_velocity_ned_m_s))
    return (params.drag_linear_per_s + params.drag_quadratic_per_m * speed) * air_velocity_ned_m_s


def climb_thrust_norm(state: VehicleState, velocity_down_m_s: float, params: VehicleParams) -> float:
    """The vehicle's own climb-rate loop: thrust that makes the vertical speed approach the command with climb_tau."""
    tilt_cos = max(math.cos(state.roll_rad) * math.cos(state.pitch_rad), 0.5)
    accel_down = (velocity_down_m_s - state.velocity_ned_m_s[2]) / params.climb_tau_s
    drag_down = friction_m_s2(state.velocity_ned_m_s, params)[2]  # still air assumed vertically
    # thrust so that g - f cos(tilt) - drag_down = accel_down (drag fed forward: no steady-state error)
    return params.hover_thrust_norm * (1.0 - (accel_down + drag_down) / GRAVITY_M_S2) / tilt_cos


def _lag(value: float, target: float, tau_s: float, dt_s: float) -> float:
    """First-order lag of ``value`` towards ``target`` over ``dt_s``."""
    return value + (target - value) * (1.0 - math.exp(-dt_s / tau_s))


def step(state: VehicleState, command: VehicleCommand, params: VehicleParams, dt_s: float,
         wind_ned_m_s: np.ndarray | None = None) -> VehicleState:
    """Advance the vehicle by ``dt_s`` (explicit Euler; use dt <= 5 ms).

    Written out on floats (the SITL integrates at 400 Hz: numpy's per-call cost on 3-vectors was most of the
    time); the same operations in the same order as the vector form, so the same results to the last bit
    (|v| as sqrt(x^2 + y^2 + z^2), which numpy's norm of a 3-vector computes too)."""
    tilt = params.max_tilt_rad
    roll = _lag(state.roll_rad, max(-tilt, min(tilt, command.roll_rad)), params.attitude_tau_s, dt_s)
    pitch = _lag(state.pitch_rad, max(-tilt, min(tilt, command.pitch_rad)), params.attitude_tau_s, dt_s)
    yaw_rate = _lag(state.yaw_rate_rad_s, command.yaw_rate_rad_s, params.yaw_rate_tau_s, dt_s)
    if command.thrust_norm is not None:
        thrust_cmd = command.thrust_norm
    else:
        thrust_cmd = climb_thrust_norm(state, command.velocity_down_m_s or 0.0, params)
    thrust = _lag(state.thrust_norm, max(0.0, min(1.0, thrust_cmd)), params.thrust_tau_s, dt_s)
    yaw = state.yaw_rad + yaw_rate * dt_s

    # -body z in NED: minus the third column of rotation_body_to_ned(roll, pitch, yaw)
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    tn, te, td = -(cy * sp * cr + sy * sr), -(sy * sp * cr - cy * sr), -(cp * cr)
    specific_force = GRAVITY_M_S2 * thrust / params.hover_thrust_norm
    vn, ve, vd = (float(v) for v in state.velocity_ned_m_s)
    if wind_ned_m_s is not None:
        an, ae, ad = vn - float(wind_ned_m_s[0]), ve - float(wind_ned_m_s[1]), vd - float(wind_ned_m_s[2])
    else:
        an, ae, ad = vn - 0.0, ve - 0.0, vd - 0.0
    k = params.drag_linear_per_s + params.drag_quadratic_per_m * math.sqrt(an * an + ae * ae + ad * ad)
    acc_n = (0.0 + specific_force * tn) - k * an
    acc_e = (0.0 + specific_force * te) - k * ae
    acc_d = (GRAVITY_M_S2 + specific_force * td) - k * ad
    vn, ve, vd = vn + acc_n * dt_s, ve + acc_e * dt_s, vd + acc_d * dt_s
    pn, pe, pd = (float(p) for p in state.position_ned_m)
    pn, pe, pd = pn + vn * dt_s, pe + ve * dt_s, pd + vd * dt_s
    if pd >= 0.0 and vd >= 0.0:  # resting on (or hitting) the floor at z = 0
        position = np.array([pn, pe, 0.0]) if not state.landed else state.position_ned_m.copy()
        return VehicleState(position_ned_m=position, velocity_ned_m_s=np.zeros(3), roll_rad=0.0, pitch_rad=0.0,
                            yaw_rad=yaw, yaw_rate_rad_s=0.0, thrust_norm=thrust, acceleration_ned_m_s2=np.zeros(3),
                            landed=True)
    return VehicleState(position_ned_m=np.array([pn, pe, pd]), velocity_ned_m_s=np.array([vn, ve, vd]),
                        roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw, yaw_rate_rad_s=yaw_rate, thrust_norm=thrust,
                        acceleration_ned_m_s2=np.array([acc_n, acc_e, acc_d]), landed=False)
