"""The failsafe policy: what the integrity monitor's verdicts and the flight's external events make the vehicle
do. One place decides.

Pure and clock-free: :meth:`Policy.update` takes each cycle's verdict (companion.integrity) and the time, and
:meth:`Policy.event` an external event; both return the :class:`Response` in force; the control loop and the
executor carry it out (the speed limit, a return, or the end of the flight) and log each change.

| verdict or event | trigger (profile key) | response by default | may be set to |
|---|---|---|---|
| ok | | ``fly``: the mission as planned (after ``slow``: once ok for ``integrity.recover_after_s``, so a verdict at its bound does not flap the speed) | |
| degraded | | ``slow``: fly on in a reduced envelope: per finding, ``integrity.reduced_envelope`` (a horizontal and a vertical speed cap), else at most ``integrity.degraded_speed_m_s`` (the odometry stays trustworthy at low speed; the plan brakes to it) | |
| untrusted otherwise, for less than ``integrity.untrusted_land_after_s`` | | ``slow`` (one bad cycle is not a failure; the speed is already capped) | |
| untrusted for ``integrity.untrusted_land_after_s`` in one piece, or a check that waited its own time: a source missing for 1 s, the flow lost for ``flow.lost_land_after_s``, a sensor fault seen for 0.5 s | ``integrity.on_estimate_untrusted`` | ``land`` | ``hold`` |
| the loop stalled (``control.max_lateness_s``; also found by the executor when no cycle ran at all) | ``integrity.on_loop_stalled`` | ``land`` | ``hold`` |
| telemetry lost (``integrity.max_silence_s``) | ``integrity.on_telemetry_lost`` | ``land`` | ``hold`` |
| the battery low (``integrity.battery_return_pct``) | ``integrity.on_battery_low`` | ``return``: back to the take-off point at the current height, then land there (MAV_CMD_NAV_RETURN_TO_LAUNCH) | ``land``, ``slow`` |
| the battery critical (``integrity.battery_land_pct``) | | ``land`` | |
| the vehicle left offboard control (its own failsafe, a pilot) | ``integrity.on_left_offboard`` | ``land`` (the autopilot is asked to land; it may already be landing or holding on its own) | ``hold`` |
| no ground station heard while hovering idle (``--gcs-timeout``) | ``integrity.on_gcs_silent`` | ``land`` | ``return``, ``hold`` |
| a stop requested (SIGINT, SIGTERM; ``companion run --on-stop`` overrides the profile) | ``integrity.on_stop_requested`` | ``land`` | ``hold`` |
| the vehicle cut its motors itself (the AR.Drone's emergency state) | | ``land``: the flight ends, nothing more is commanded (it is falling or down) | |
| a node of the companion failed (an error it could not recover from) | | ``land`` | |

``hold`` hands the vehicle over to the autopilot's own position hold and stops commanding it: for an autopilot
that holds a position without the companion (its own flow sensor, GPS), where a landing where it stands is
worse (water, people). The executor switches a vehicle still under offboard control to the autopilot's hold
(PX4 AUTO.LOITER, ArduPilot GUIDED); a vehicle already in another mode (a pilot's) is left in it; a hold the
autopilot refuses becomes a landing.

``land`` and ``hold`` end the flight and are latched: nothing after them returns the vehicle to the companion's
commands. When findings ask for both at once, ``land`` wins. Their reason is the flight's outcome ("flying
blind: no altitude: ...", "telemetry lost: ...", "control cycle 2998 ms late ...: the loop was stopped or
starved of CPU", "estimate untrusted for 0.3 s: ..."). ``return`` is latched too, until it becomes ``land`` or
``hold`` (a worse verdict on the way, or the landing at home).

Elsewhere, each in one place: the geofence for targets and missions (refused; speed mode stops at its edge),
the driver's command timeout (hover, which a land always overrides: drivers.base).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from companion.integrity import Finding, Level, Verdict


class Response(enum.Enum):
    FLY = "fly"
    SLOW = "slow"
    RETURN = "return"
    LAND = "land"
    HOLD = "hold"     # handed over to the autopilot's own position hold; the companion commands no more

    @property
    def ends_flight(self) -> bool:
        return self in (Response.LAND, Response.HOLD)


class Trigger(enum.Enum):
    """What the configurable responses answer (the profile's ``integrity.on_<trigger>`` keys)."""

    ESTIMATE_UNTRUSTED = "estimate_untrusted"
    LOOP_STALLED = "loop_stalled"
    TELEMETRY_LOST = "telemetry_lost"
    BATTERY_LOW = "battery_low"
    BATTERY_CRITICAL = "battery_critical"
    LEFT_OFFBOARD = "left_offboard"
    GCS_SILENT = "gcs_silent"
    NODE_FAILED = "node_failed"
    STOP_REQUESTED = "stop_requested"
    MOTORS_CUT = "motors_cut"


# The checks that already waited their own time, and what each answers to (companion.integrity's check names)
IMMEDIATE = {"loop": Trigger.LOOP_STALLED, "link": Trigger.TELEMETRY_LOST, "battery": Trigger.BATTERY_CRITICAL,
             "sources": Trigger.ESTIMATE_UNTRUSTED, "flow": Trigger.ESTIMATE_UNTRUSTED,
             "sensor": Trigger.ESTIMATE_UNTRUSTED}
# What each configurable trigger may be answered with (the first: the default); the others always land.
CHOICES = {Trigger.ESTIMATE_UNTRUSTED: (Response.LAND, Response.HOLD),
           Trigger.LOOP_STALLED: (Response.LAND, Response.HOLD),
           Trigger.TELEMETRY_LOST: (Response.LAND, Response.HOLD),
           Trigger.BATTERY_LOW: (Response.RETURN, Response.LAND, Response.SLOW),
           Trigger.LEFT_OFFBOARD: (Response.LAND, Response.HOLD),
           Trigger.GCS_SILENT: (Response.LAND, Response.RETURN, Response.HOLD),
           Trigger.STOP_REQUESTED: (Response.LAND, Response.HOLD)}


@dataclass(frozen=True, slots=True)
class Envelope:
    """The caps a reduced envelope puts on the commanded speeds (None: the profile's own envelope)."""

    speed_m_s: float | None = None    # horizontal
    climb_m_s: float | None = None    # vertical, up and down

    def within(self, other: "Envelope") -> "Envelope":
        """The smaller of the two envelopes, cap by cap."""
        def least(a, b):
            return b if a is None else a if b is None else min(a, b)
        return Envelope(least(self.speed_m_s, other.speed_m_s), least(self.climb_m_s, other.climb_m_s))


FULL = Envelope()


@dataclass(frozen=True, slots=True)
class PolicySettings:
    untrusted_land_after_s: float
    degraded_speed_m_s: float
    recover_after_s: float
    responses: tuple[tuple[Trigger, Response], ...] = ()   # the configured ones; the rest as CHOICES' first
    reductions: tuple[tuple[str, Envelope], ...] = ()      # per check (integrity.reduced_envelope)

    @classmethod
    def from_profile(cls, profile) -> "PolicySettings":
        i = profile.integrity
        responses = tuple((trigger, Response(getattr(i, f"on_{trigger.value}").value)) for trigger in CHOICES)
        reductions = tuple((r.check.value, Envelope(r.speed_m_s, r.climb_m_s)) for r in i.reduced_envelope)
        return cls(untrusted_land_after_s=i.untrusted_land_after_s, degraded_speed_m_s=i.degraded_speed_m_s,
                   recover_after_s=i.recover_after_s, responses=responses, reductions=reductions)

    def envelope_for(self, findings) -> Envelope:
        """The reduced envelope for these findings: each one's (integrity.reduced_envelope, else the horizontal
        ``degraded_speed_m_s``), the smallest cap of each kind."""
        named = dict(self.reductions)
        envelope = FULL
        for finding in findings:
            envelope = envelope.within(named.get(finding.check, Envelope(self.degraded_speed_m_s)))
        return envelope if findings else Envelope(self.degraded_speed_m_s)

    def response_to(self, trigger: Trigger) -> Response:
        """The response the profile sets for ``trigger`` (land for the triggers that are not configurable)."""
        if trigger not in CHOICES:
            return Response.LAND
        configured = dict(self.responses).get(trigger, CHOICES[trigger][0])
        if configured not in CHOICES[trigger]:
            raise ValueError(f"{trigger.value}: {configured.value} is not one of "
                             f"{', '.join(r.value for r in CHOICES[trigger])}")
        return configured


class Policy:
    def __init__(self, settings: PolicySettings):
        self.settings = settings
        self.response = Response.FLY
        self.reason = ""
        self._untrusted_since_s: float | None = None
        self._ok_since_s: float | None = None
        self.envelope: Envelope = FULL   # the reduced envelope in force while slow

    def update(self, verdict: Verdict, now_s: float) -> Response:
        """The response to this cycle's verdict (``land`` or ``hold`` once decided, for good)."""
        if self.response.ends_flight:
            return self.response
        immediate = [f for f in verdict.findings if f.check in IMMEDIATE and f.level is Level.UNTRUSTED]
        if immediate:
            ends = [self.settings.response_to(IMMEDIATE[f.check]) for f in immediate]
            self.response = Response.LAND if Response.LAND in ends else Response.HOLD
            self.reason = _land_reason(immediate)
            return self.response
        if self.response is Response.RETURN:
            return self._untrusted_ends(verdict, now_s) or self.response
        low = [f for f in verdict.findings if f.check == "battery" and f.level is Level.DEGRADED]
        answer = self.settings.response_to(Trigger.BATTERY_LOW) if low else None
        if answer in (Response.RETURN, Response.LAND):
            self.response, self.reason = answer, low[0].reason
            return self.response
        if self._untrusted_ends(verdict, now_s):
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
            self.envelope = self.settings.envelope_for(verdict.findings)
        return self.response

    def _untrusted_ends(self, verdict: Verdict, now_s: float) -> Response | None:
        """The end of the flight once the verdict has been untrusted for ``untrusted_land_after_s`` in one piece
        (None: not)."""
        if verdict.level is not Level.UNTRUSTED:
            self._untrusted_since_s = None
            return None
        if self._untrusted_since_s is None:
            self._untrusted_since_s = now_s
        if now_s - self._untrusted_since_s < self.settings.untrusted_land_after_s:
            return None
        self.response = self.settings.response_to(Trigger.ESTIMATE_UNTRUSTED)
        self.reason = f"estimate untrusted for {self.settings.untrusted_land_after_s:g} s: {verdict.reason}"
        return self.response

    def event(self, reason: str, trigger: Trigger = Trigger.NODE_FAILED) -> Response:
        """An external event (the vehicle left offboard control, the loop found stalled, the ground station
        silent, a node failed, a stop requested): its configured response. One that ends the flight is latched with ``reason``; a
        return is latched until something ends the flight; once ended, nothing changes."""
        if self.response.ends_flight:
            return self.response
        answer = self.settings.response_to(trigger)
        if answer.ends_flight or answer is Response.RETURN:
            self.response, self.reason = answer, reason
        return self.response

    def hold_refused(self, why: str) -> Response:
        """The autopilot refused the hold this policy handed the vehicle over to: ``land`` instead, for good."""
        self.response = Response.LAND
        self.reason = f"{self.reason}; the autopilot refused its hold ({why}): landing instead"
        return self.response

    def limits(self) -> Envelope:
        """The envelope this response flies in: the full one flying or returning (a low battery is no reason to fly
        home slower); while slow, the reduced envelope of the findings that slowed it down (kept while it recovers);
        once the flight has ended, the degraded cap (nothing is commanded then)."""
        if self.response in (Response.FLY, Response.RETURN):
            return FULL
        if self.response is Response.SLOW:
            return self.envelope
        return Envelope(self.settings.degraded_speed_m_s)

    def speed_limit_m_s(self) -> float | None:
        """The cap this response puts on the horizontal speed (None: none)."""
        return self.limits().speed_m_s


def _land_reason(findings: list[Finding]) -> str:
    """The outcome's words for an immediate end: the missing sources as "flying blind", the rest as found."""
    sources = [f.reason for f in findings if f.check == "sources"]
    others = [f.reason for f in findings if f.check != "sources"]
    return "; ".join(others + (["flying blind: " + "; ".join(sources)] if sources else []))
