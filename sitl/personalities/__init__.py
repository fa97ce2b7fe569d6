"""The autopilots the SITL can be: one module of data each (``base.Personality``), chosen by the profile's
``sim.autopilot``."""

from __future__ import annotations

from profiles.schema import AutopilotKind
from sitl.personalities.ardupilot import ARDUCOPTER
from sitl.personalities.base import Personality, PositionSource
from sitl.personalities.px4 import PX4

PERSONALITIES = {AutopilotKind.ARDUPILOT: ARDUCOPTER, AutopilotKind.PX4: PX4}
DEFAULT_POSITION = {AutopilotKind.ARDUPILOT: PositionSource.FLOW, AutopilotKind.PX4: PositionSource.GPS}


def personality(kind: AutopilotKind) -> Personality:
    return PERSONALITIES[kind]


__all__ = ["Personality", "PositionSource", "personality", "PERSONALITIES", "DEFAULT_POSITION"]
