"""Refuse to fly blind: the sources a flight needs, checked before take-off and in every phase of flight.

What the EKF must keep receiving, by odometry source (``companion.estimation.fusion``):

- always: attitude, and a height above the ground (an estimate with no altitude once climbed for
  60 s to 62.5 m against a real ArduCopter);
- ``vehicle``: the vehicle's horizontal velocity; ``vehicle-position``: its position estimate
  (without them the estimate is dead reckoning on attitude, and a square flown 2.7-7 m off was
  reported as completed);
- ``flow``: the camera's velocity is watched by the odometry envelope and ``flow.lost_land_after_s``.

A quantity counts only when the EKF *accepted* a sample of it within ``MAX_AGE_S``: a barometer
whose every sample is rejected as out of range is no altitude. The problem text names the quantity,
how long it has been missing, why the last sample was refused, and what the driver saw of every
message that could give it (a denied stream request with the autopilot's answer, a message never
received, one in an unsupported frame).
"""

from __future__ import annotations

import math

from companion.estimation.fusion import ALTITUDE, ATTITUDE, POSITION, VELOCITY

REQUIRED = {"vehicle": (ATTITUDE, ALTITUDE, VELOCITY), "vehicle-position": (ATTITUDE, ALTITUDE, POSITION),
            "flow": (ATTITUDE, ALTITUDE)}
MAX_AGE_S = 1.0   # the slowest stream used is 20 Hz; 1 s is 20 samples missed


def missing_sources(fusion, odometry: str, now_s: float, why_missing=None) -> list[str]:
    """One line per required quantity the EKF has not fused within MAX_AGE_S (empty: all present).
    ``why_missing(quantity)``: the driver's account of the messages that could give it."""
    problems = []
    for quantity in REQUIRED[odometry]:
        age = fusion.age_s(quantity, now_s)
        if age <= MAX_AGE_S:
            continue
        when = "never measured" if math.isinf(age) else f"not measured for {age:.1f} s"
        details = [d for d in (fusion.rejected.get(quantity), why_missing(quantity) if why_missing else None) if d]
        problems.append(f"no {quantity}: {when}" + (f" ({'; '.join(details)})" if details else ""))
    return problems
