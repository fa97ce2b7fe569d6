"""Unit conversions, one function each. Degrees and milliseconds exist only at file, wire and UI edges."""

from __future__ import annotations

import math

GRAVITY_M_S2 = 9.80665


def deg_to_rad(angle_deg: float) -> float:
    """Degrees to radians."""
    return angle_deg * math.pi / 180.0


def rad_to_deg(angle_rad: float) -> float:
    """Radians to degrees."""
    return angle_rad * 180.0 / math.pi


def ms_to_s(time_ms: float) -> float:
    """Milliseconds to seconds."""
    return time_ms / 1000.0


def s_to_ms(time_s: float) -> float:
    """Seconds to milliseconds."""
    return time_s * 1000.0
