"""The failsafe policy: what the integrity monitor's verdicts make the vehicle do. One place decides.

Pure and clock-free: :meth:`Policy.update` takes each cycle's verdict (companion.integrity) and the
time, and returns the :class:`Response` in force; the app carries it out (the speed limit, or the end
of the flight and the landing) and logs each change.

| verdict | response |
|---|---|
| ok | ``fly``: the mission as planned (after ``slow``: once ok for ``integrity.recover_after_s``, so a verdict at its bound does not flap the speed) |
| degraded | ``slow``: fly on, at most ``integrity.degraded_speed_m_s`` (the odometry stays trustworthy at low speed; the plan brakes to it) |
| untrusted by a check that carries its own time (``IMMEDIATE``: the loop stalled, the link silent, the battery critical, a source missing for 1 s, the flow lost for ``flow.lost_land_after_s``, a sensor fault seen for 0.5 s) | ``land`` at once |
| untrusted otherwise, for less than ``integrity.untrusted_land_after_s`` | ``slow`` (one bad cycle is not a failure; the speed is already capped) |
| untrusted otherwise, for ``integrity.untrusted_land_after_s`` or longer | ``land``: the flight ends and the autopilot lands on its own estimate (the companion's cannot hold a position) |
| the event "the vehicle left offboard control" (its own failsafe, a pilot) | ``land`` (the executor asks the autopilot to land; it may already be landing or holding on its own) |
| the battery low (a degraded ``battery`` finding, ``integrity.battery_return_pct``) | ``return``: back to the take-off point at the current height, then land there (the executor flies it as MAV_CMD_NAV_RETURN_TO_LAUNCH) |

``return`` is latched too, until it becomes ``land`` (a worse verdict on the way, or the landing at home).
``land`` is latched: nothing after it returns the vehicle to the companion's commands; its reason is
the flight's outcome ("flying blind: no altitude: ...", "telemetry lost: ...", "control cycle 2998 ms
late ...: the loop was stopped or starved of CPU", "estimate untrusted for 0.3 s: ...").

The other external events keep their own handling, each in one place: a silent ground station
(``--gcs-timeout``: land), the geofence for targets and missions (refused; speed mode stops at its
edge), SIGINT/SIGTERM (land, or hover with ``--on-stop hover``), the driver's command timeout (hover,
which a land always overrides: drivers.base).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from companion.integrity import Finding, Level, Verdict

IMMEDIATE = ("loop", "link", "battery", "sources", "flow", "sensor")   # checks that already waited their own time


class Response(enum.Enum):
    FLY = "fly"
    SLOW = "slow"
    RETURN = "return"
    LAND = "land"


@dataclass(frozen=True, slots=True)
class PolicySettings:
    untrusted_land_after_s: float
    degraded_speed_m_s: float
    recover_after_s: float

    @classmethod
    def from_profile(cls, profile) -> "PolicySettings":
        i = profile.integrity
        return cls(untrusted_land_after_s=i.untrusted_land_after_s, degraded_speed_m_s=i.degraded_speed_m_s,
                   recover_after_s=i.recover_after_s)


class Policy:
    def __init__(self, settings: PolicySettings):
        self.settings = settings
        self.response = Response.FLY
        self.reason = ""
        self._untrusted_since_s: float | None = None
        self._ok_since_s: float | None = None

    def update(self, verdict: Verdict, now_s: float) -> Response:
        """The response to this cycle's verdict (``land`` once decided, for good)."""
        if self.response is Response.LAND:
            return self.response
        immediate = [f for f in verdict.findings if f.check in IMMEDIATE and f.level is Level.UNTRUSTED]
        if immediate:
            self.response, self.reason = Response.LAND, _land_reason(immediate)
            return self.response
        if self.response is Response.RETURN:
            return self._untrusted_lands(verdict, now_s) or self.response
        low = [f for f in verdict.findings if f.check == "battery" and f.level is Level.DEGRADED]
        if low:
            self.response, self.reason = Response.RETURN, low[0].reason
            return self.response
        if self._untrusted_lands(verdict, now_s):
            return self.response
        if verdict.level is Level.OK:
            if self._ok_since_s is None:
                self._ok_since_s = now_s
            if self.response is Response.SLOW and now_s - self._ok_since_s < self.settings.recover_after_s:
                return self.response   # still slow, for the reason it slowed down
            self.response, self.reason = Response.FLY, ""
        else:
            self._ok_since_s = None
            self.response, self.reason = Response.SLOW, verdict.reason
        return self.response

    def _untrusted_lands(self, verdict: Verdict, now_s: float) -> Response | None:
        """``land`` once the verdict has been untrusted for ``untrusted_land_after_s`` in one piece (None: not)."""
        if verdict.level is not Level.UNTRUSTED:
            self._untrusted_since_s = None
            return None
        if self._untrusted_since_s is None:
            self._untrusted_since_s = now_s
        if now_s - self._untrusted_since_s < self.settings.untrusted_land_after_s:
            return None
        self.response = Response.LAND
        self.reason = f"estimate untrusted for {self.settings.untrusted_land_after_s:g} s: {verdict.reason}"
        return self.response

    def event(self, reason: str) -> Response:
        """An external event that ends the flight (the vehicle left offboard control): ``land``, for good."""
        if self.response is not Response.LAND:
            self.response, self.reason = Response.LAND, reason
        return self.response

    def speed_limit_m_s(self) -> float | None:
        """The cap this response puts on the horizontal speed (None: none; returning home on a low battery is no
        reason to fly slower)."""
        return None if self.response in (Response.FLY, Response.RETURN) else self.settings.degraded_speed_m_s


def _land_reason(findings: list[Finding]) -> str:
    """The outcome's words for an immediate landing: the missing sources as "flying blind", the rest as found."""
    sources = [f.reason for f in findings if f.check == "sources"]
    others = [f.reason for f in findings if f.check != "sources"]
    return "; ".join(others + (["flying blind: " + "; ".join(sources)] if sources else []))
