"""The MAVLink autopilot driver: PX4 (OFFBOARD) or ArduPilot Copter (GUIDED_NOGPS), found from the heartbeat.

What each autopilot really does is in ``tests/data/*/README.md`` (recorded from a real ArduCopter
4.7-dev and a real PX4 1.14.3) and in docs/drivers.md; the autopilot-specific choices are the data
in ``RULES`` below.

- Identity: system 1 (configurable), component 191 (MAV_COMP_ID_ONBOARD_COMPUTER), HEARTBEAT at 1 Hz
  as MAV_TYPE_ONBOARD_CONTROLLER.
- Configure: ask for every stream the companion can use (ArduCopter sends nothing until asked, and
  DENIES what it cannot send); read the parameters the command mapping and the failsafes depend
  on; then ``sources()`` says what each quantity (attitude, altitude, horizontal velocity and
  position) is measured from, at what rate, or why it is missing.
- Take-off, with one deadline (``arm_timeout_s``, 90 s: a cold ArduCopter refuses to arm for ~23 s
  and GUIDED for ~42 s with GPS): the mode to arm in first (ArduPilot GUIDED, which it refuses
  until its EKF has a position; PX4 AUTO.LOITER if it is in a mode it cannot arm in, e.g. the
  OFFBOARD it keeps after a landing), retried while refused, each new reason shown; arm, retried
  while refused; MAV_CMD_NAV_TAKEOFF (ArduPilot: param7 = height; PX4: NaN with MIS_TAKEOFF_ALT
  set, because its param7 is an altitude above mean sea level, to the height plus NAV_MC_ALT_RAD
  because PX4 ends its take-off up to that much short); done when in the air and near the height,
  or when PX4 has ended its take-off.
  Anything that fails before the vehicle is airborne disarms it.
- Moving: PX4 needs setpoints streaming before OFFBOARD is accepted (TEMPORARILY_REJECTED before),
  so setpoints stream from a task while the switch is retried; ArduPilot is switched to
  GUIDED_NOGPS first. Then SET_ATTITUDE_TARGET at the control rate: the quaternion carries roll,
  pitch and the measured yaw (so the autopilot's own yaw error stays ~0), the yaw-rate command goes
  as the body yaw-rate feed-forward, and thrust is the controller's normalised thrust (PX4: raw
  collective thrust, hover ~0.49 in SIH) or the climb rate mapped with WPNAV_SPEED_UP/DN (ArduPilot,
  unless GUID_OPTIONS bit 3 makes it raw thrust).
- Hover: AUTO.LOITER (PX4) or GUIDED (ArduPilot). Land: MAV_CMD_NAV_LAND; once landed and
  disarmed the autopilot is put back in the mode it boots in (ArduPilot stays in LAND otherwise,
  from which it cannot be armed; PX4 stays in OFFBOARD, from which it cannot be armed).
  Emergency: forced disarm.
- Refusals carry the autopilot's reasons: ArduPilot's STATUSTEXT, PX4's EVENT arming checks.
- Link loss: no autopilot heartbeat for ``link_timeout_s`` marks the status ``link_ok = False``.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

from companion.clock import Clock
from companion.geometry import wrap_pi
from companion.messages import AttitudeSample, AttitudeTarget, DroneMode, Quantity, VehicleStatus
from drivers.base import Capabilities, DriverError, DroneDriver
from drivers.mavlink.conventions import (AUTOPILOT_COMPONENT_ID, COMPANION_COMPONENT_ID, IGNORE_PITCH_RATE,
                                         IGNORE_ROLL_RATE, FlightMode, climb_rate_to_ardupilot_thrust,
                                         euler_to_quaternion, mavlink, mode_from_custom, mode_to_custom,
                                         set_mode_params)
from drivers.mavlink.link import MavlinkLink, TlogWriter
from drivers.mavlink.px4_events import EVENT_ID, catalog, decode_event
from drivers.mavlink.refusals import TEXT_WINDOW_S, Refusals
from drivers.mavlink.streams import StreamRequest, command_name, message_name, result_name, warn_refused
from drivers.mavlink.telemetry import CANDIDATES, Telemetry

log = logging.getLogger("companion.driver.mavlink")

M = mavlink
STREAMS_HZ = {M.MAVLINK_MSG_ID_ATTITUDE: 50, M.MAVLINK_MSG_ID_ODOMETRY: 30, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30,
              M.MAVLINK_MSG_ID_DISTANCE_SENSOR: 20, M.MAVLINK_MSG_ID_HIGHRES_IMU: 20,
              M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2, M.MAVLINK_MSG_ID_SYS_STATUS: 2}
UNUSED_STREAMS = (M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,)   # PX4 streams it at 50 Hz unasked; ATTITUDE says the same
RETRY_PERIOD_S = 1.0          # a refused arm or mode change is asked again this often (as the recordings did)
SOURCES_SETTLE_S = 2.0        # after the stream requests, wait this long for the streams to arrive
TAKEOFF_TIMEOUT_S = 60.0
MODE_CONFIRM_S = 1.5          # a mode change counts once a heartbeat shows it (1 Hz heartbeats)
REPEAT_QUIET_S = 10.0         # the same STATUSTEXT again within this is logged at DEBUG only
HOVER_THRUST_WINDOW_S = 1.0   # the autopilot's own thrust (ATTITUDE_TARGET) is averaged over its last second


@dataclass(frozen=True)
class AutopilotRules:
    """What differs between autopilots, as data (sources: tests/data/*/README.md, mavlink-conventions.md)."""

    name: str
    climb_rate_thrust: bool                  # SET_ATTITUDE_TARGET thrust is a climb-rate demand (0.5 = hold)
    arm_mode: FlightMode                     # be in this mode before arming
    arm_modes: tuple[FlightMode, ...]        # modes it can arm in (others are changed to arm_mode first)
    offboard_first: bool                     # switch to the offboard mode before streaming (ArduPilot)
    rest_mode: FlightMode                    # after landing: the mode it boots in
    takeoff_altitude_param: str | None       # set this parameter and send NaN as NAV_TAKEOFF's altitude
    takeoff_ends_in_hold: bool               # the autopilot ends its take-off on its own (PX4: LOITER)
    streams_hz: dict[int, float] = field(default_factory=dict)   # beside STREAMS_HZ
    params: dict[str, float] = field(default_factory=dict)       # read at configure: name -> firmware default


RULES = {
    M.MAV_AUTOPILOT_ARDUPILOTMEGA: AutopilotRules(
        "ArduPilot", climb_rate_thrust=True, arm_mode=FlightMode.HOLD, arm_modes=(FlightMode.HOLD,),  # HOLD = GUIDED
        offboard_first=True, rest_mode=FlightMode.STANDBY, takeoff_altitude_param=None, takeoff_ends_in_hold=False,
        streams_hz={M.MAVLINK_MSG_ID_EKF_STATUS_REPORT: 5},
        params={"WPNAV_SPEED_UP": 250.0, "WPNAV_SPEED_DN": 150.0, "GUID_TIMEOUT": 3.0, "GUID_OPTIONS": 0.0}),
    M.MAV_AUTOPILOT_PX4: AutopilotRules(
        "PX4", climb_rate_thrust=False, arm_mode=FlightMode.HOLD, arm_modes=(FlightMode.HOLD, FlightMode.TAKEOFF),
        offboard_first=False, rest_mode=FlightMode.HOLD, takeoff_altitude_param="MIS_TAKEOFF_ALT",
        takeoff_ends_in_hold=True, streams_hz={M.MAVLINK_MSG_ID_ESTIMATOR_STATUS: 5, M.MAVLINK_MSG_ID_ATTITUDE_TARGET: 10},
        params={"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 0.0, "MPC_THR_HOVER": 0.5, "NAV_MC_ALT_RAD": 0.8}),
}
GUID_OPTIONS_THRUST = 8       # GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET thrust is raw thrust


class MavlinkDriver(DroneDriver):
    def __init__(self, connection: str, clock: Clock, *, system_id: int = 1, tlog_path: Path | None = None,
                 command_timeout_s: float = 0.5, link_timeout_s: float = 3.0, prestream_s: float = 1.0,
                 arm_timeout_s: float = 90.0, attitude_hz: float = 50.0):
        """``attitude_hz``: the ATTITUDE rate to ask for; 50 Hz serves the estimator, flying on the camera needs 100
        (a frame waits for the attitude at its capture time: at most 10 ms, 20 at 50 Hz)."""
        super().__init__(clock, command_timeout_s)
        self.attitude_hz = attitude_hz
        self.link = MavlinkLink(connection, system_id, COMPANION_COMPONENT_ID,
                                TlogWriter(tlog_path) if tlog_path else None)
        self.link_timeout_s = link_timeout_s
        self.prestream_s = prestream_s
        self.arm_timeout_s = arm_timeout_s
        self.target_system = 0
        self.autopilot = M.MAV_AUTOPILOT_PX4
        self.custom_mode: int | None = None
        self.vehicle_mode: FlightMode | None = None
        self.armed = False
        self.landed = True
        self.landed_state = M.MAV_LANDED_STATE_UNDEFINED
        self._own_thrust: deque[tuple[float, float]] = deque()   # (time, thrust x tilt cos) in the autopilot's modes
        self.battery_pct: float | None = None
        self.battery_v: float | None = None
        self.params: dict[str, float] = {}
        self.last_heartbeat_s: float | None = None
        self.telemetry_decoder = Telemetry()
        self.refusals = Refusals()
        self.streams: dict[int, StreamRequest] = {}
        self.thrust_is_thrust = False
        self._acks: dict[int, asyncio.Future] = {}
        self._param_waiters: dict[str, asyncio.Future] = {}
        self.on_foreign_message = None  # callback(msg) for what other components (ground stations) send
        self.capabilities = Capabilities(takes_thrust=True, reports_body_velocity=True, reports_range=True)

    @property
    def rules(self) -> AutopilotRules:
        return RULES.get(self.autopilot, RULES[M.MAV_AUTOPILOT_PX4])

    @property
    def is_ardupilot(self) -> bool:
        return self.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA

    @property
    def attitude(self) -> AttitudeSample | None:
        return self.telemetry_decoder.attitude

    @property
    def altitude_m(self) -> float | None:
        return self.telemetry_decoder.altitude_m

    # ---- connection --------------------------------------------------------------------------
    async def open(self) -> None:
        """Open the link (before ``run`` starts reading it)."""
        await self.link.open()

    async def connect(self, timeout_s: float = 15.0) -> None:
        """Wait for the autopilot's heartbeat (``run`` must be running: it reads the link)."""
        if not self.link.is_open:
            await self.open()
        deadline = self.clock.now_s() + timeout_s
        while self.last_heartbeat_s is None:
            self._send_heartbeat()
            await self.clock.sleep_until(self.clock.now_s() + 0.5)
            if self.last_heartbeat_s is None and self.clock.now_s() > deadline:
                raise DriverError(f"no autopilot heartbeat on {self.link.connection} within {timeout_s:g} s")
        self._set_capabilities()
        log.info("connected to %s autopilot, system %d, on %s", self.rules.name, self.target_system,
                 self.link.connection)

    def _set_capabilities(self) -> None:
        takes_thrust = not self.rules.climb_rate_thrust or self.thrust_is_thrust
        self.capabilities = Capabilities(takes_thrust=takes_thrust, reports_body_velocity=True, reports_range=True)

    async def configure(self, uses_thrust_stage: bool = True) -> None:
        """Ask for the telemetry the companion uses and read the parameters that decide the command mapping
        and the autopilot's own failsafes. ``uses_thrust_stage``: the profile has a control.thrust stage
        (needed where the thrust field is raw thrust). Raises DriverError when the two cannot fly together."""
        rules = self.rules
        for message_id, rate in {**STREAMS_HZ, M.MAVLINK_MSG_ID_ATTITUDE: self.attitude_hz, **rules.streams_hz}.items():
            request = self.streams[message_id] = StreamRequest(message_id, rate)
            answer = await self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, message_id, 1e6 / rate, required=False,
                                        reason_severity=M.MAV_SEVERITY_INFO)
            if answer.result is not None:
                request.answered(answer.result, self.clock.now_s())
            request.reason = answer.reasons
            if request.refused:
                warn_refused(request)
        for message_id in UNUSED_STREAMS:   # interval -1: off (the recorded PX4 session did the same)
            await self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, message_id, -1, required=False)
        for name, default in rules.params.items():
            value = await self.read_param(name)
            self.params[name] = value if value is not None else default
            if value is None:
                log.warning("parameter %s not readable; assuming the firmware default %g", name, default)
        self._check_params(uses_thrust_stage)
        self._set_capabilities()
        await self.clock.sleep_until(self.clock.now_s() + SOURCES_SETTLE_S)

    def _check_params(self, uses_thrust_stage: bool) -> None:
        p = self.params
        if self.is_ardupilot:
            self.thrust_is_thrust = bool(int(p.get("GUID_OPTIONS", 0)) & GUID_OPTIONS_THRUST)
            if self.thrust_is_thrust and not uses_thrust_stage:
                raise DriverError("GUID_OPTIONS has bit 3 (8) set: ArduPilot takes the thrust field as raw thrust, "
                                  "but this profile has no control.thrust stage; clear the bit or add a thrust stage")
            log.info("ArduPilot: thrust field = %s; GUID_TIMEOUT %g s (without targets for this long it levels and "
                     "holds its climb rate at 0)", "raw thrust (GUID_OPTIONS bit 3)" if self.thrust_is_thrust else
                     f"climb rate (0.5 hold, WPNAV_SPEED_UP {p['WPNAV_SPEED_UP']:g} / DN {p['WPNAV_SPEED_DN']:g} cm/s)",
                     p["GUID_TIMEOUT"])
            timeout = p["GUID_TIMEOUT"]
        else:
            action = int(p.get("COM_OBL_RC_ACT", 0))
            names = {0: "Position mode", 1: "Altitude mode", 2: "Manual", 3: "Return", 4: "Land", 5: "Hold",
                     6: "Terminate", 7: "Disarm"}
            log.info("PX4: offboard loss after COM_OF_LOSS_T %g s -> COM_OBL_RC_ACT %d (%s); MPC_THR_HOVER %g",
                     p["COM_OF_LOSS_T"], action, names.get(action, "?"), p["MPC_THR_HOVER"])
            if action in (0, 3, 5):
                log.warning("PX4's offboard-loss action (%s) needs its own position estimate; without GPS set "
                            "COM_OBL_RC_ACT to 4 (Land)", names[action])
            timeout = p["COM_OF_LOSS_T"]
        if timeout < self.command_timeout_s:
            log.warning("the autopilot's own setpoint timeout (%g s) is shorter than the driver's (%g s): a stalled "
                        "companion meets the autopilot's failsafe first", timeout, self.command_timeout_s)

    def sources(self) -> dict[str, str]:
        """Per quantity, the message it is measured from and its rate, or why it is missing."""
        now = self.clock.now_s()
        out = {}
        for quantity in Quantity.ALL:
            found = self.telemetry_decoder.source(quantity, now)
            out[quantity] = f"{found[0]} {found[1]:.0f} Hz" if found else "none"
        return out

    def why_missing(self, quantity: str) -> str:
        """What happened to each message that could give ``quantity`` (for a refusal to fly)."""
        now, decoder = self.clock.now_s(), self.telemetry_decoder
        ids = {message_name(i): i for i in self.streams}
        parts = []
        for message in CANDIDATES[quantity]:
            request = self.streams.get(ids.get(message, -1))
            last = decoder.meter.last_s(message)
            if request is not None and request.refused:
                parts.append(request.describe())
            elif last is None:
                parts.append(f"no {message} received")
            elif now - last > 1.0:
                parts.append(f"{message} silent for {now - last:.1f} s")
            else:
                parts.append(f"{message}: {decoder.why_not(message, quantity, now)}")
        return "; ".join(parts)

    def refused_streams(self) -> list[str]:
        return [request.describe() for request in self.streams.values() if request.refused]

    def height_disagreement_m(self) -> tuple[float, str] | None:
        decoder = self.telemetry_decoder
        value = decoder.height_check.value(self.clock.now_s())
        if value is None:
            return None
        other = "its local z" if decoder.meter.fresh("local_z", self.clock.now_s()) else "its barometer"
        return value, f"the rangefinder and the autopilot's other height ({other})"

    def sensor_faults(self) -> tuple[str, ...]:
        stuck = self.telemetry_decoder.height_check.stuck_now(self.clock.now_s())
        return (stuck,) if stuck else ()

    def telemetry_age_s(self) -> float | None:
        seen = self.telemetry_decoder.meter.seen
        last = max((stamps[-1] for stamps in seen.values() if stamps), default=None)
        return None if last is None else self.clock.now_s() - last

    async def run(self) -> None:
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self._read())
            tg.create_task(self._housekeeping())

    async def _read(self) -> None:
        while True:
            self._handle(await self.link.recv())

    async def _housekeeping(self) -> None:
        """Heartbeat and status at 1 Hz, the command timeout at 20 Hz."""
        next_heartbeat = self.clock.now_s()
        while True:
            now = self.clock.now_s()
            if now >= next_heartbeat:
                self._send_heartbeat()
                self._publish_status()
                next_heartbeat = now + 1.0
            self.check_command_timeout()
            await self.clock.sleep_until(now + 0.05)

    def close(self) -> None:
        self.link.close()

    def _send_heartbeat(self) -> None:
        self.link.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID,
                                                   0, 0, M.MAV_STATE_ACTIVE, 3))

    @property
    def link_ok(self) -> bool:
        return self.last_heartbeat_s is not None and self.clock.now_s() - self.last_heartbeat_s <= self.link_timeout_s

    # ---- commands ------------------------------------------------------------------------------
    async def command(self, command: int, *params: float, timeout_s: float = 1.0, retries: int = 3,
                      required: bool = True, custom_mode: int | None = None,
                      reason_severity: int = M.MAV_SEVERITY_WARNING) -> "Answer":
        """COMMAND_LONG with retries on silence; the answer carries the autopilot's reasons for a refusal
        (``custom_mode``: the mode a PX4 refusal concerns, default the current one). Raises DriverError if
        ``required`` and not accepted."""
        p = list(params) + [0.0] * (7 - len(params))
        result = None
        for attempt in range(retries):
            future = asyncio.get_running_loop().create_future()
            self._acks[command] = future
            self.link.send(M.MAVLink_command_long_message(self.target_system, AUTOPILOT_COMPONENT_ID, command,
                                                          attempt, *p))
            try:
                result = await self.clock.wait_for(future, timeout_s)
                break
            except TimeoutError:
                continue
            finally:
                self._acks.pop(command, None)
        answer = Answer(command, result)
        if result is not None and result not in (M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_IN_PROGRESS):
            refused_s = self.clock.now_s()
            await self.clock.sleep_until(refused_s + TEXT_WINDOW_S)  # its STATUSTEXT may follow the ACK
            answer.reasons = self.refusals.explain(refused_s, self.custom_mode if custom_mode is None else custom_mode,
                                                   reason_severity)
        if required and not answer.accepted:
            raise DriverError(answer.describe())
        return answer

    async def read_param(self, name: str, timeout_s: float = 1.0) -> float | None:
        future = asyncio.get_running_loop().create_future()
        self._param_waiters[name] = future
        for _ in range(3):
            self.link.send(M.MAVLink_param_request_read_message(self.target_system, AUTOPILOT_COMPONENT_ID,
                                                                name.encode(), -1))
            try:
                return await self.clock.wait_for(asyncio.shield(future), timeout_s)
            except TimeoutError:
                continue
        self._param_waiters.pop(name, None)
        return None

    async def set_param(self, name: str, value: float, timeout_s: float = 1.0) -> bool:
        """PARAM_SET, confirmed by the PARAM_VALUE echo."""
        for _ in range(3):
            future = asyncio.get_running_loop().create_future()
            self._param_waiters[name] = future
            self.link.send(M.MAVLink_param_set_message(self.target_system, AUTOPILOT_COMPONENT_ID, name.encode(),
                                                       float(value), M.MAV_PARAM_TYPE_REAL32))
            try:
                echoed = await self.clock.wait_for(future, timeout_s)
            except TimeoutError:
                continue
            if math.isclose(echoed, value, rel_tol=1e-6, abs_tol=1e-6):
                self.params[name] = echoed
                return True
        self._param_waiters.pop(name, None)
        return False

    async def set_flight_mode(self, mode: FlightMode) -> None:
        target = mode_to_custom(self.autopilot, mode)
        await self.command(M.MAV_CMD_DO_SET_MODE, *set_mode_params(self.autopilot, mode), custom_mode=target)
        self.vehicle_mode = mode  # accepted; the next heartbeat confirms it

    async def _until(self, deadline_s: float, attempt, what: str) -> None:
        """Call ``attempt()`` (an async callable returning None when done, else the autopilot's reason) every
        RETRY_PERIOD_S until it succeeds; each new reason is logged once; DriverError at the deadline."""
        said = None
        while True:
            why = await attempt()
            if why is None:
                return
            remaining = deadline_s - self.clock.now_s()
            if remaining <= 0:
                raise DriverError(f"{what}: still refused after {self.arm_timeout_s:g} s ({why})")
            if why != said:
                log.warning("%s refused: %s (retrying for %.0f s more)", what, why, remaining)
                said = why
            await self.clock.sleep_until(self.clock.now_s() + RETRY_PERIOD_S)

    async def _mode_attempt(self, mode: FlightMode) -> str | None:
        """Ask for ``mode``; None once a heartbeat shows it (ArduPilot accepted GUIDED before "ArduPilot
        Ready" and then fell back to STABILIZE by itself, so an ACK alone is not enough)."""
        if self._heartbeat_mode() is mode:
            return None
        target = mode_to_custom(self.autopilot, mode)
        answer = await self.command(M.MAV_CMD_DO_SET_MODE, *set_mode_params(self.autopilot, mode), required=False,
                                    custom_mode=target)
        if not answer.accepted:
            return answer.describe()
        deadline = self.clock.now_s() + MODE_CONFIRM_S
        while self.clock.now_s() < deadline:
            if self._heartbeat_mode() is mode:
                return None
            await self.clock.sleep_until(self.clock.now_s() + 0.05)
        return f"{mode.value} was accepted but the autopilot's heartbeat still shows {self._mode_text()}"

    def _heartbeat_mode(self) -> FlightMode | None:
        return mode_from_custom(self.autopilot, self.custom_mode) if self.custom_mode is not None else None

    def _mode_text(self) -> str:
        mode = self._heartbeat_mode()
        return mode.value if mode is not None else f"custom mode {self.custom_mode}"

    async def _arm_attempt(self) -> str | None:
        if self.armed:
            return None
        answer = await self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, required=False)
        if answer.accepted:
            self.armed = True   # the ACK says so; the next 1 Hz heartbeat confirms it
            return None
        return answer.describe()

    # ---- hooks -----------------------------------------------------------------------------------
    def in_the_air(self) -> str | None:
        if self.landed or not self.armed:   # a disarmed multirotor is not flying (its landed state may be undefined)
            return None
        state = {M.MAV_LANDED_STATE_IN_AIR: "in the air", M.MAV_LANDED_STATE_TAKEOFF: "taking off",
                 M.MAV_LANDED_STATE_LANDING: "landing"}.get(self.landed_state, "not on the ground")
        return f"the autopilot says the vehicle is {state} (EXTENDED_SYS_STATE; armed, mode {self._mode_text()})"

    async def _takeoff(self, altitude_m: float) -> None:
        rules = self.rules
        deadline = self.clock.now_s() + self.arm_timeout_s
        if rules.takeoff_altitude_param is not None:
            # PX4 ends its take-off up to NAV_MC_ALT_RAD short of the height (recorded: 2.32 m for 3.0 m), then
            # loiters there: ask for that much more, so the companion takes over near the height it wants
            asked = altitude_m + self.params.get("NAV_MC_ALT_RAD", 0.8)
            if not await self.set_param(rules.takeoff_altitude_param, asked):
                raise DriverError(f"{rules.takeoff_altitude_param} could not be set to {asked:g} m")
        if self._heartbeat_mode() not in rules.arm_modes:
            await self._until(deadline, lambda: self._mode_attempt(rules.arm_mode), f"mode {rules.arm_mode.value}")
        try:
            await self._until(deadline, self._arm_attempt, "arming")
            if self._heartbeat_mode() not in rules.arm_modes:   # it may have changed by itself since
                await self._until(deadline, lambda: self._mode_attempt(rules.arm_mode), f"mode {rules.arm_mode.value}")
            param7 = math.nan if rules.takeoff_altitude_param is not None else altitude_m
            await self.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, param7)
            await self._wait_airborne(altitude_m)
        except BaseException:
            if self.armed and self.landed:
                log.warning("take-off did not complete: disarming the vehicle on the ground")
                try:
                    await self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, required=False)
                except BaseException:  # noqa: BLE001 - the original error matters more
                    log.error("could not disarm: disarm the vehicle by hand")
            raise

    async def _wait_airborne(self, altitude_m: float) -> None:
        """In the air and near ``altitude_m`` (or PX4's own take-off ended); an altitude far above it is an
        error, not a success (an AMSL reading once passed this check at 584 m)."""
        ceiling = 1.5 * altitude_m + 1.0
        radius = self.params.get("NAV_MC_ALT_RAD", 0.8)
        deadline = self.clock.now_s() + TAKEOFF_TIMEOUT_S
        while True:
            height = self.altitude_m
            if height is not None and height > ceiling:
                raise DriverError(f"take-off to {altitude_m:g} m: the altitude reads {height:.1f} m "
                                  f"({self.telemetry_decoder.altitude_source}); the height source is not plausible")
            if self.landed_state == M.MAV_LANDED_STATE_IN_AIR and height is not None:
                ended = self.rules.takeoff_ends_in_hold and self._heartbeat_mode() is FlightMode.HOLD
                if height >= 0.9 * altitude_m or (ended and height >= altitude_m - radius - 0.5):
                    return
            if self.clock.now_s() > deadline:
                raise DriverError(f"timed out after {TAKEOFF_TIMEOUT_S:g} s waiting for take-off to {altitude_m:g} m "
                                  f"(altitude {height if height is not None else 'unknown'}, "
                                  f"landed state {self.landed_state})")
            await self.clock.sleep_until(self.clock.now_s() + 0.05)

    async def _hover(self) -> None:
        await self.set_flight_mode(FlightMode.HOLD)

    async def _start_moving(self, first: AttitudeTarget, latest) -> None:
        if self.rules.offboard_first:
            await self.set_flight_mode(FlightMode.OFFBOARD)
        stream = asyncio.get_running_loop().create_task(self._stream(first, latest))
        try:
            await self.clock.sleep_until(self.clock.now_s() + self.prestream_s)  # PX4: proof of life first
            if not self.rules.offboard_first:
                deadline = self.clock.now_s() + 5.0
                await self._until(deadline, lambda: self._mode_attempt(FlightMode.OFFBOARD), "OFFBOARD")
        finally:
            stream.cancel()

    async def _stream(self, first: AttitudeTarget, latest) -> None:
        while True:
            self._move(latest() or first)
            await self.clock.sleep_until(self.clock.now_s() + 0.05)

    def _move(self, target: AttitudeTarget) -> None:
        # The quaternion's yaw is the latest measured yaw, so the autopilot's yaw error term stays ~0 and
        # the yaw-rate command acts through the feed-forward alone (integrating it into a yaw setpoint
        # would put a second integrator around the companion's yaw loop).
        now = self.clock.now_s()
        attitude = self.attitude
        yaw = 0.0
        if attitude is not None:
            yaw = wrap_pi(attitude.yaw_rad + attitude.yaw_rate_rad_s * min(now - attitude.stamp_s, 0.1))
        q = euler_to_quaternion(target.roll_rad, target.pitch_rad, yaw)
        if self.is_ardupilot:
            mask = 0  # ArduPilot: all three rates or none
            if self.thrust_is_thrust:
                thrust = self._thrust(target)
            else:
                thrust = climb_rate_to_ardupilot_thrust(target.velocity_down_m_s, self.params["WPNAV_SPEED_UP"] / 100.0,
                                                        self.params["WPNAV_SPEED_DN"] / 100.0)
        else:
            thrust = self._thrust(target)
            mask = IGNORE_ROLL_RATE | IGNORE_PITCH_RATE  # yaw rate as feed-forward
        boot_ms = int(now * 1000) & 0xFFFFFFFF
        self.link.send(M.MAVLink_set_attitude_target_message(boot_ms, self.target_system, AUTOPILOT_COMPONENT_ID,
                                                             mask, q, 0.0, 0.0, target.yaw_rate_rad_s, thrust))

    def _thrust(self, target: AttitudeTarget) -> float:
        if target.thrust_norm is None:
            raise DriverError(f"{self.rules.name} takes raw thrust here: the profile needs a control.thrust stage")
        return target.thrust_norm

    async def _land(self) -> None:
        await self.command(M.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)

    async def _emergency(self) -> None:
        await self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196, required=False)

    async def rest(self) -> None:
        """Landed and disarmed: put the autopilot back in the mode it boots in, so it can be armed again."""
        mode = self.rules.rest_mode
        if self._heartbeat_mode() is mode:
            return
        why = await self._mode_attempt(mode)
        if why is not None:
            log.warning("after landing, %s was refused (%s): set a mode it can be armed in before the next "
                        "flight", mode.value, why)
        else:
            log.info("landed: autopilot back in %s, ready to be armed again", mode.value)

    # ---- telemetry -------------------------------------------------------------------------------
    def _publish_status(self) -> None:
        self.status = VehicleStatus(stamp_s=self.clock.now_s(), mode=self.mode, armed=self.armed, landed=self.landed,
                                    battery_pct=self.battery_pct, battery_v=self.battery_v, link_ok=self.link_ok)
        self.publish(self.status)

    def _handle(self, msg) -> None:
        kind = msg.get_type()
        now = self.clock.now_s()
        if kind == f"UNKNOWN_{EVENT_ID}":  # PX4's events protocol (not in pymavlink's dialects)
            event = decode_event(bytes(msg.get_msgbuf()))
            if event is not None and event.src_component == AUTOPILOT_COMPONENT_ID:
                text = self.refusals.event(event, now)
                definition = catalog().definition(event.event_id)
                if definition is None or definition.group in ("arming_check", "health"):
                    level = logging.DEBUG   # check reports: they explain refusals (Refusals.explain)
                else:
                    level = logging.WARNING if event.log_levels & 0x0F <= 4 else logging.INFO
                log.log(level, "autopilot event: %s", text)
            return
        if kind.startswith("UNKNOWN_"):
            # an id no dialect here has: no CRC to check it by, no way to read it; noise on the link as often as
            # not (a malformed packet parses as one); never a sign of life
            return
        if msg.get_srcComponent() != AUTOPILOT_COMPONENT_ID:
            if self.on_foreign_message is not None:
                self.on_foreign_message(msg)
            if kind != "COMMAND_ACK":
                return
        if kind == "HEARTBEAT":
            if msg.type in (M.MAV_TYPE_GCS, M.MAV_TYPE_ONBOARD_CONTROLLER) or msg.autopilot == M.MAV_AUTOPILOT_INVALID:
                return
            first = self.last_heartbeat_s is None
            self.last_heartbeat_s = now
            self.target_system = msg.get_srcSystem()
            self.autopilot = msg.autopilot
            self.armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            mode = mode_from_custom(self.autopilot, msg.custom_mode)
            if msg.custom_mode != self.custom_mode and not first:
                log.info("autopilot mode %s", mode.value if mode else msg.custom_mode)
            self.custom_mode = msg.custom_mode
            self.vehicle_mode = mode
            self.telemetry_decoder.handle(msg, now)
            self._follow_vehicle(mode_changed=True)
        elif kind == "COMMAND_ACK":
            future = self._acks.get(msg.command)
            if future is not None and not future.done():
                future.set_result(msg.result)
        elif kind == "STATUSTEXT":
            text = (msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")).rstrip("\x00")
            repeated = any(t == text and now - stamp < REPEAT_QUIET_S for stamp, _, t in self.refusals.texts)
            self.refusals.statustext(text, msg.severity, now)
            level = logging.WARNING if msg.severity <= M.MAV_SEVERITY_WARNING else logging.INFO
            log.log(logging.DEBUG if repeated else level, "autopilot: %s", text)   # a refusal repeats every retry
        elif kind == "PARAM_VALUE":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
            future = self._param_waiters.pop(name.rstrip("\x00"), None)
            if future is not None and not future.done():
                future.set_result(float(msg.param_value))
        elif kind == "ATTITUDE_TARGET":
            self._note_own_thrust(msg, now)
        elif kind == "SYS_STATUS":
            self.battery_v = msg.voltage_battery / 1000.0 if msg.voltage_battery != 65535 else None
            self.battery_pct = float(msg.battery_remaining) if msg.battery_remaining >= 0 else None
        else:
            for sample in self.telemetry_decoder.handle(msg, now):
                self.publish(sample)
            if kind == "EXTENDED_SYS_STATE":
                self.landed_state = msg.landed_state
                self.landed = msg.landed_state == M.MAV_LANDED_STATE_ON_GROUND
                self._follow_vehicle()

    def _note_own_thrust(self, msg, now: float) -> None:
        """PX4's ATTITUDE_TARGET: while it flies the vehicle itself (take-off, hold), its thrust is what holds the
        vehicle up (in AUTO.LOITER the recorded 0.492 was its hover-thrust estimate, physically 0.490)."""
        own = self.vehicle_mode in (FlightMode.TAKEOFF, FlightMode.HOLD, FlightMode.POSITION)
        if not (own and self.armed and not self.landed and math.isfinite(msg.thrust) and 0.0 < msg.thrust < 1.0):
            return
        w, x, y, z = msg.q
        tilt_cos = 1.0 - 2.0 * (x * x + y * y)   # the body z axis against the vertical
        if tilt_cos < 0.5:
            return
        self._own_thrust.append((now, msg.thrust * tilt_cos))
        while self._own_thrust and self._own_thrust[0][0] < now - HOVER_THRUST_WINDOW_S:
            self._own_thrust.popleft()

    def hover_thrust_norm(self) -> float | None:
        if not self._own_thrust or self.clock.now_s() - self._own_thrust[-1][0] > HOVER_THRUST_WINDOW_S:
            return None
        return sum(t for _, t in self._own_thrust) / len(self._own_thrust)

    def _follow_vehicle(self, mode_changed: bool = False) -> None:
        """Track what the autopilot does on its own (failsafe hold or land, touchdown)."""
        if mode_changed and self.mode is DroneMode.MOVING and self.vehicle_mode is not FlightMode.OFFBOARD:
            now_in = self.vehicle_mode.value if self.vehicle_mode else f"custom mode {self.custom_mode}"
            log.warning("autopilot left offboard control (now %s)", now_in)
            self._set_mode(DroneMode.LANDING if self.vehicle_mode is FlightMode.LAND else DroneMode.HOVERING)
        if self.landed and not self.armed and self.mode in (DroneMode.LANDING, DroneMode.HOVERING, DroneMode.MOVING):
            self.vehicle_landed()
            self._set_mode(DroneMode.IDLE)


@dataclass
class Answer:
    """How the autopilot answered a command: its MAV_RESULT (None: no answer) and its reasons for a refusal."""

    command: int
    result: int | None
    reasons: str = ""

    @property
    def accepted(self) -> bool:
        return self.result in (M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_IN_PROGRESS)

    def describe(self) -> str:
        why = f": {self.reasons}" if self.reasons else ""
        return f"{command_name(self.command).removeprefix('MAV_CMD_')} {result_name(self.result)}{why}"


__all__ = ["MavlinkDriver", "AutopilotRules", "RULES", "Answer", "message_name"]
