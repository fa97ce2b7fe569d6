"""Telemetry stream requests (MAV_CMD_SET_MESSAGE_INTERVAL) and how the autopilot answered them.

ArduCopter streams nothing until asked and DENIES what it cannot send, with a STATUSTEXT ("No
ap_message for mavlink id (331)" for ODOMETRY, "(230)" for ESTIMATOR_STATUS); PX4 streams its
onboard-mode set unasked and accepted every request in the recorded session
(tests/data/*/README.md). A denied or unanswered request is a warning; whether the quantity is
then missing is decided from what actually arrives (``telemetry.Telemetry.source``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from drivers.mavlink.conventions import mavlink

log = logging.getLogger("companion.driver.mavlink")


def message_name(message_id: int) -> str:
    entry = mavlink.mavlink_map.get(message_id)
    return entry.msgname if entry is not None else f"message {message_id}"


def command_name(command: int) -> str:
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"command {command}"


def result_name(result: int | None) -> str:
    if result is None:
        return "no answer"
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name.removeprefix("MAV_RESULT_") if entry is not None else f"result {result}"


@dataclass
class StreamRequest:
    message_id: int
    rate_hz: float
    result: int | None = None
    answered_s: float | None = None
    reason: str = ""

    def answered(self, result: int, now_s: float) -> None:
        self.result, self.answered_s = result, now_s

    @property
    def name(self) -> str:
        return message_name(self.message_id)

    @property
    def refused(self) -> bool:
        return self.result != mavlink.MAV_RESULT_ACCEPTED

    def describe(self) -> str:
        why = f" ({self.reason})" if self.reason else ""
        return f"{self.name} at {self.rate_hz:.3g} Hz: {result_name(self.result)}{why}"


def warn_refused(request: StreamRequest) -> None:
    """The warning a refused stream request gives (whether the quantity is missing is decided later)."""
    log.warning("stream request %s (the autopilot cannot send it; other messages may give the same quantity)",
                request.describe())
