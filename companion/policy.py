"""The failsafe policy: what the integrity monitor's verdicts make the vehicle do. One place decides.

Pure and clock-free: :meth:`Policy.update` takes each cycle's verdict (companion.integrity) and the
time, and returns the :class:`Response` in force; the app carries it out (the speed limit, or the end
of the flight and the landing) and logs each change.

| verdict | response |
|---|---|
| ok | ``fly``: the mission as planned (after ``slow``: once ok for ``integrity.recover_after_s``, so a verdict at its bound does not flap the speed) |
| degraded | ``slow``: fly on, at most ``integrity.degraded_speed_m_s`` (the odometry stays trustworthy at low speed; the plan brakes to it) |
| untrusted, for less than ``integrity.untrusted_land_after_s`` | ``slow`` (one bad cycle is not a failure; the speed is already capped) |
| untrusted, for ``integrity.untrusted_land_after_s`` or longer | ``land``: the flight ends and the autopilot lands on its own estimate (the companion's cannot hold a position) |

``land`` is latched: nothing after it returns the vehicle to the companion's commands. A stalled loop
(a cycle later than ``control.max_lateness_s``) ends the flight at once, without the hold: the process
was stopped and nothing it holds is current (companion.app).

The external events keep their own handling for now, each in one place: the autopilot link lost or
offboard control left (the executor ends the flight), a silent ground station (``--gcs-timeout``:
land), the geofence (targets and missions refused; speed mode stops at its edge), SIGINT/SIGTERM
(land, or hover with ``--on-stop hover``), the driver's command timeout (hover, which a land always
overrides: drivers.base).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from companion.integrity import Level, Verdict


class Response(enum.Enum):
    FLY = "fly"
    SLOW = "slow"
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
        if verdict.level is Level.UNTRUSTED:
            if self._untrusted_since_s is None:
                self._untrusted_since_s = now_s
            if now_s - self._untrusted_since_s >= self.settings.untrusted_land_after_s:
                self.response, self.reason = Response.LAND, verdict.reason
                return self.response
        else:
            self._untrusted_since_s = None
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

    def speed_limit_m_s(self) -> float | None:
        """The cap this response puts on the horizontal speed (None: none)."""
        return None if self.response is Response.FLY else self.settings.degraded_speed_m_s
