"""Why the autopilot refuses a command, in its own words (sans-IO).

ArduPilot says why in STATUSTEXT around its COMMAND_ACK: "Arm: Accels inconsistent", "Mode change
to GUIDED failed: requires position" (tests/data/ardupilot-copter-sitl: the text arrives up to
~10 ms before or after the ACK). PX4 1.14 sends no STATUSTEXT at all; it reports its health and
arming checks as EVENT messages (tests/data/px4-sih-sitl), so a refusal there is explained by the
checks of its latest arming report that block the mode concerned ("No valid local position
estimate" for arming in AUTO.LOITER, "No offboard signal" for OFFBOARD).
"""

from __future__ import annotations

import collections

from drivers.mavlink.px4_events import ArmingReport, Px4Event, catalog

TEXT_WINDOW_S = 0.15  # STATUSTEXT this close to a refusal explains it (recorded: within 10 ms of the ACK)
REASON_SEVERITY = 4   # MAV_SEVERITY_WARNING: refusals are WARNING (mode) or CRITICAL (arming); INFO is chatter


class Refusals:
    def __init__(self) -> None:
        self.texts: collections.deque = collections.deque(maxlen=64)   # (stamp_s, severity, text)
        self.arming = ArmingReport()
        self.last_text = ""

    def statustext(self, text: str, severity: int, now_s: float) -> None:
        self.last_text = text
        self.texts.append((now_s, severity, text))

    def event(self, event: Px4Event, now_s: float) -> str:
        """Feed one PX4 EVENT; returns its text (for the log)."""
        self.arming.feed(event)
        return catalog().describe(event)

    def explain(self, at_s: float, custom_mode: int | None = None, max_severity: int = REASON_SEVERITY) -> str:
        """The autopilot's reasons for a refusal answered at ``at_s``: the STATUSTEXT sent within
        TEXT_WINDOW_S of it (at ``max_severity`` or more severe), else the PX4 arming checks that block
        ``custom_mode`` (the mode to be armed in, or switched to)."""
        texts = []
        for stamp, severity, text in self.texts:
            if abs(stamp - at_s) <= TEXT_WINDOW_S and severity <= max_severity and text not in texts:
                texts.append(text)
        if not texts:
            texts = self.arming.reasons(custom_mode)
        return "; ".join(texts)
