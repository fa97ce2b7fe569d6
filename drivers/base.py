"""The drone interface every vehicle driver implements (MAVwork's model, paper section 3.2).

Modes: IDLE (on the ground) -> TAKING_OFF -> HOVERING <-> MOVING -> LANDING -> IDLE, and EMERGENCY
(motors stopped) from anywhere. The base class enforces that state machine, so a driver only
implements the hooks (``_takeoff``, ``_hover``, ``_start_moving``, ``_move``, ``_land``,
``_emergency``) and its I/O task (``run``). It also enforces the command timeout: in MOVING, a
command older than ``command_timeout_s`` makes the driver hover the vehicle itself, so a stalled
control loop never leaves a stale setpoint in force.

Telemetry goes out on one bounded queue (oldest dropped when full) of typed samples from
``companion.messages`` (AttitudeSample, BodyVelocitySample, AltitudeSample, VehicleStatus).

``Capabilities`` says what a vehicle takes and reports; e.g. the AR.Drone 2.0 takes a climb rate and
reports its own body velocity, the AscTec Pelican takes thrust and reports no velocity, a MAVLink
autopilot takes thrust (PX4) or a climb-rate demand (ArduPilot) and may report odometry.
"""

from __future__ import annotations

import abc
import asyncio
import logging
from dataclasses import dataclass

from companion.clock import Clock
from companion.messages import AttitudeTarget, DroneMode, VehicleStatus

log = logging.getLogger("companion.driver")

_ALLOWED = {
    "takeoff": {DroneMode.IDLE},
    "hover": {DroneMode.TAKING_OFF, DroneMode.HOVERING, DroneMode.MOVING},
    "start_moving": {DroneMode.HOVERING, DroneMode.MOVING},
    "land": {DroneMode.TAKING_OFF, DroneMode.HOVERING, DroneMode.MOVING, DroneMode.LANDING},
}


class DriverError(Exception):
    """A command the vehicle refused or could not execute; the message says which and why."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Capabilities:
    takes_thrust: bool                 # AttitudeTarget.thrust_norm is used (else velocity_down_m_s)
    reports_body_velocity: bool        # the vehicle measures its own horizontal velocity
    reports_range: bool                # a downward rangefinder
    has_camera: bool = False
    min_command_rate_hz: float = 5.0   # the vehicle's own timeout needs commands at least this often


class DroneDriver(abc.ABC):
    """Base class: mode state machine, command timeout, telemetry queue."""

    capabilities: Capabilities
    link_timeout_s: float | None = None   # heard from less recently than this: the link is down (None: not judged)

    def __init__(self, clock: Clock, command_timeout_s: float = 0.5, telemetry_queue: int = 1000):
        self.clock = clock
        self.command_timeout_s = command_timeout_s
        self._timeout_hover: asyncio.Task | None = None
        self.mode = DroneMode.IDLE
        self.status: VehicleStatus | None = None
        self.telemetry: asyncio.Queue = asyncio.Queue(maxsize=telemetry_queue)
        self.dropped_telemetry = 0
        self._last_command_s: float | None = None
        self.timeouts = 0
        self.last_heard_s: float | None = None   # this clock, at the vehicle's last message (set by the driver)

    @property
    def link_ok(self) -> bool:
        """False when the vehicle has not been heard from for the driver's ``link_timeout_s``."""
        if self.link_timeout_s is None:
            return True
        age = self.telemetry_age_s()
        return age is not None and age <= self.link_timeout_s

    # ---- public interface ------------------------------------------------------------------------
    @abc.abstractmethod
    async def connect(self, timeout_s: float) -> None:
        """Open the link and wait until the vehicle answers; raise DriverError on timeout."""

    @abc.abstractmethod
    async def run(self) -> None:
        """The driver's I/O task: read telemetry, keep the link alive. Runs until cancelled."""

    async def configure(self, uses_thrust_stage: bool = True) -> None:
        """After ``connect``: ask the vehicle for its telemetry, read its settings; DriverError when the vehicle
        and the profile cannot fly together."""

    def sources(self) -> dict[str, str]:
        """Per quantity (attitude, altitude, horizontal velocity, horizontal position): where it comes from."""
        return {}

    def why_missing(self, quantity: str) -> str:
        """What the driver saw of the messages that could give ``quantity`` (for a refusal to fly)."""
        return ""

    def refused_streams(self) -> list[str]:
        return []

    def height_disagreement_m(self) -> tuple[float, str] | None:
        """How far the vehicle's two heights (a rangefinder and another source) have moved apart, and what they
        are; None when the vehicle does not have both (the integrity monitor's plausibility check)."""
        return None

    def sensor_faults(self) -> tuple[str, ...]:
        """Faults the driver sees in the vehicle's sensors (a rangefinder stuck on one reading), each a reason."""
        return ()

    def telemetry_age_s(self) -> float | None:
        """Seconds since the vehicle's last telemetry message of any kind, whatever its content (None: unknown):
        a flight that loses its attitude knows whether the link or the values failed."""
        return None if self.last_heard_s is None else self.clock.now_s() - self.last_heard_s

    def left_control_reason(self) -> str | None:
        """Why the vehicle is no longer the companion's to command, when the vehicle says (the Pelican's pilot took
        over with the serial switch); None: the mode it is in says it."""
        return None

    def attach_estimate(self, estimate) -> None:
        """The companion's estimate (a callable returning the current StateEstimate, or None before it starts),
        for a vehicle whose driver flies its own take-off, hover and landing on it (the Pelican has no hover of its
        own without GPS); the others ignore it."""

    def hover_thrust_norm(self) -> float | None:
        """The thrust that held the vehicle in its own hover before the companion took over (e.g. what the
        autopilot's hover-thrust estimator found), or None when the vehicle does not say."""
        return None

    async def rest(self) -> None:
        """Landed and disarmed: leave the vehicle ready to be armed again (e.g. in the mode it boots in)."""

    def in_the_air(self) -> str | None:
        """Why the vehicle is not standing on the ground (None: it is). A companion started, or restarted, while
        the vehicle flies (its own failsafe holding or landing it after the companion died) never takes control
        of it: take-off is refused."""
        return None if self._on_ground() else "the vehicle reports it is in the air"

    def refuse_if_in_the_air(self) -> None:
        """DriverError when the vehicle is not on the ground (:meth:`in_the_air`): nothing may take it over."""
        if (why := self.in_the_air()) is not None:
            raise DriverError(f"refusing to take off: {why}; a companion never takes control of a flying vehicle "
                              "(land it with the autopilot's own means first)")

    async def takeoff(self, altitude_m: float) -> None:
        self._require("takeoff")
        self.refuse_if_in_the_air()
        self._set_mode(DroneMode.TAKING_OFF)
        try:
            await self._takeoff(altitude_m)
        except BaseException:
            self._set_mode(DroneMode.IDLE if self._on_ground() else DroneMode.HOVERING)
            raise
        self._set_mode(DroneMode.HOVERING)

    async def hover(self) -> None:
        self._require("hover")
        await self._after_timeout_hover()
        await self._hover()
        self._set_mode(DroneMode.HOVERING)

    async def start_moving(self, first: AttitudeTarget, latest=None) -> None:
        """Enter MOVING: the vehicle follows ``move`` commands from now on. Until then (a handover can take a
        second: PX4 wants a setpoint stream before OFFBOARD) the vehicle gets ``latest()``, the newest command
        of a control loop that keeps running meanwhile, or ``first`` without it: a first command held for the
        whole handover once dropped every flight by 1.4-2.3 m/s right after take-off."""
        self._require("start_moving")
        await self._after_timeout_hover()
        await self._start_moving(first, latest or (lambda: first))
        self._last_command_s = self.clock.now_s()
        self._set_mode(DroneMode.MOVING)

    def move(self, target: AttitudeTarget) -> None:
        """Send one attitude command; only in MOVING (anything else is a DriverError, not a silent drop)."""
        if self.mode is not DroneMode.MOVING:
            raise DriverError(f"move refused in mode {self.mode.value}")
        self._last_command_s = self.clock.now_s()
        self._move(target)

    async def land(self) -> None:
        self._require("land")
        self._set_mode(DroneMode.LANDING)
        await self._after_timeout_hover()
        await self._land()

    async def emergency_stop(self) -> None:
        self._set_mode(DroneMode.EMERGENCY)
        await self._emergency()   # at once: a pending hover's answer is not worth waiting for

    def check_command_timeout(self) -> bool:
        """Called by the driver's own loop: hover when MOVING commands stopped. Returns True if it fired."""
        if self.mode is not DroneMode.MOVING or self._last_command_s is None:
            return False
        if self.clock.now_s() - self._last_command_s <= self.command_timeout_s:
            return False
        self.timeouts += 1
        log.warning("no command for %.2f s in MOVING: hovering", self.clock.now_s() - self._last_command_s)
        self._set_mode(DroneMode.HOVERING)
        self._timeout_hover = asyncio.get_running_loop().create_task(self._hover_quietly())
        return True

    async def _after_timeout_hover(self) -> None:
        """A command timeout's hover still going out is finished first, so that the command given now is the
        last word: a land sent in the same millisecond was once overridden by it, and the vehicle held for ever."""
        task, self._timeout_hover = self._timeout_hover, None
        if task is not None and not task.done():
            await asyncio.shield(task)

    async def _hover_quietly(self) -> None:
        try:
            await self._hover()
        except DriverError as exc:
            log.error("hover after command timeout failed: %s", exc)

    # ---- for implementations -------------------------------------------------------------------------
    def publish(self, sample) -> None:
        if self.telemetry.full():
            self.telemetry.get_nowait()
            self.dropped_telemetry += 1
        self.telemetry.put_nowait(sample)

    def vehicle_landed(self) -> None:
        """Implementations call this when the vehicle reports it is on the ground after LANDING."""
        if self.mode in (DroneMode.LANDING, DroneMode.TAKING_OFF) or self.mode is DroneMode.IDLE:
            self._set_mode(DroneMode.IDLE)

    def _on_ground(self) -> bool:
        return self.status is None or self.status.landed

    def _require(self, action: str) -> None:
        if self.mode not in _ALLOWED[action]:
            raise DriverError(f"{action} refused in mode {self.mode.value}")

    def _set_mode(self, mode: DroneMode) -> None:
        if mode is not self.mode:
            log.info("drone mode %s -> %s", self.mode.value, mode.value)
            self.mode = mode

    @abc.abstractmethod
    async def _takeoff(self, altitude_m: float) -> None: ...

    @abc.abstractmethod
    async def _hover(self) -> None: ...

    @abc.abstractmethod
    async def _start_moving(self, first: AttitudeTarget, latest) -> None: ...

    @abc.abstractmethod
    def _move(self, target: AttitudeTarget) -> None: ...

    @abc.abstractmethod
    async def _land(self) -> None: ...

    @abc.abstractmethod
    async def _emergency(self) -> None: ...
