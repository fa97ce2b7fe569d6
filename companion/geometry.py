"""Small geometry helpers shared by planner, controller and estimator.

Frames: world NED (z down), body FRD. Yaw psi rotates the body about the world z axis, positive
clockwise seen from above, so a world vector v has body components ``world_to_body_xy(v, psi)``.
"""

from __future__ import annotations

import math

import numpy as np

Vec3 = tuple[float, float, float]


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    wrapped = math.fmod(angle_rad + math.pi, 2.0 * math.pi)
    if wrapped < 0.0:
        wrapped += 2.0 * math.pi
    return wrapped - math.pi


def angle_near(angle_rad: float, reference_rad: float) -> float:
    """Return ``angle_rad`` shifted by multiples of 2 pi to lie within pi of ``reference_rad``."""
    return reference_rad + wrap_pi(angle_rad - reference_rad)


def world_to_body_xy(vx_world: float, vy_world: float, yaw_rad: float) -> tuple[float, float]:
    """Rotate a horizontal world (north, east) vector into the yaw-aligned body frame (forward, right)."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return c * vx_world + s * vy_world, -s * vx_world + c * vy_world


def body_to_world_xy(vx_body: float, vy_body: float, yaw_rad: float) -> tuple[float, float]:
    """Rotate a yaw-aligned body (forward, right) vector into the world (north, east) frame."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return c * vx_body - s * vy_body, s * vx_body + c * vy_body


def norm(vector) -> float:
    """Euclidean norm of a 1-D vector: for 2 and 3 components sqrt(x^2 + y^2 [+ z^2]) on floats, the value
    ``np.linalg.norm`` computes (to the bit) at a tenth of its cost in a control cycle; numpy's beyond."""
    if len(vector) == 3:
        x, y, z = float(vector[0]), float(vector[1]), float(vector[2])
        return math.sqrt(x * x + y * y + z * z)
    if len(vector) == 2:
        x, y = float(vector[0]), float(vector[1])
        return math.sqrt(x * x + y * y)
    return float(np.linalg.norm(vector))


def saturate_norm(vector: np.ndarray, limit: float) -> np.ndarray:
    """Scale ``vector`` down so its Euclidean norm is at most ``limit`` (direction kept)."""
    length = norm(vector)
    if length > limit and length > 0.0:
        return vector * (limit / length)
    return vector


def unit(vector: np.ndarray) -> np.ndarray:
    """Unit vector of ``vector``; the zero vector stays zero."""
    length = norm(vector)
    if length == 0.0:
        return np.zeros_like(vector)
    return vector / length


def euler_rates_to_body(roll_rad: float, pitch_rad: float, roll_rate: float, pitch_rate: float,
                        yaw_rate: float) -> tuple[float, float, float]:
    """Body rates (p, q, r) of the rates of change of the ZYX Euler angles, at that roll and pitch."""
    return (roll_rate - yaw_rate * math.sin(pitch_rad),
            pitch_rate * math.cos(roll_rad) + yaw_rate * math.cos(pitch_rad) * math.sin(roll_rad),
            -pitch_rate * math.sin(roll_rad) + yaw_rate * math.cos(pitch_rad) * math.cos(roll_rad))


def as_vec3(vector: np.ndarray) -> Vec3:
    """Convert a length-3 array to the plain float tuple used in messages."""
    return (float(vector[0]), float(vector[1]), float(vector[2]))


def frd_to_heading_frame(v_frd, roll_rad: float, pitch_rad: float) -> tuple[float, float, float]:
    """A body-FRD vector -> the heading frame (forward and right level, down vertical): undo roll, then pitch.

    This is what the EKF's body-velocity model measures: horizontal velocity along and across the heading.
    """
    x, y, z = (float(v) for v in v_frd)
    cr, sr, cp, sp = math.cos(roll_rad), math.sin(roll_rad), math.cos(pitch_rad), math.sin(pitch_rad)
    y, z = cr * y - sr * z, sr * y + cr * z          # R_x(roll)
    x, z = cp * x + sp * z, -sp * x + cp * z         # R_y(pitch)
    return x, y, z
