"""The MAVLink autopilot driver: PX4 (OFFBOARD) or ArduPilot Copter (GUIDED_NOGPS), found from the heartbeat.

- Identity: system 1 (configurable), component 191 (MAV_COMP_ID_ONBOARD_COMPUTER), HEARTBEAT at 1 Hz
  as MAV_TYPE_ONBOARD_CONTROLLER.
- Take-off: arm (retried while the autopilot refuses, e.g. sensors settling), [ArduPilot: GUIDED],
  MAV_CMD_NAV_TAKEOFF with param7 = height above the take-off point; done when the vehicle is in the
  air and within 10 % of the height.
- Moving: PX4 needs setpoints streaming before OFFBOARD is accepted, so level setpoints are streamed
  for ``prestream_s`` first; ArduPilot is switched to GUIDED_NOGPS first. Then SET_ATTITUDE_TARGET at
  the control rate: the quaternion carries roll, pitch and the measured yaw (so the autopilot's own
  yaw error stays ~0), the yaw-rate command goes as the body yaw-rate feed-forward, and thrust is
  the controller's normalised thrust (PX4) or the climb rate mapped with WPNAV_SPEED_UP/DN (ArduPilot).
- Hover: AUTO.LOITER (PX4) or GUIDED (ArduPilot). Land: MAV_CMD_NAV_LAND. Emergency: forced disarm.
- Telemetry: ATTITUDE, ODOMETRY (body-frame velocity -> heading frame), DISTANCE_SENSOR (downward),
  HIGHRES_IMU (barometric altitude), HEARTBEAT, EXTENDED_SYS_STATE, SYS_STATUS; STATUSTEXT is logged.
- Link loss: no autopilot heartbeat for ``link_timeout_s`` marks the status ``link_ok = False``.
"""

from __future__ import annotations

import asyncio
import logging
import math
from pathlib import Path

from companion.clock import Clock
from companion.estimation.models.mm_altitude import altitude_from_range
from companion.geometry import frd_to_heading_frame, wrap_pi
from companion.messages import (AltitudeSample, AttitudeSample, AttitudeTarget, BodyVelocitySample, DroneMode,
                                VehicleStatus)
from drivers.base import Capabilities, DriverError, DroneDriver
from drivers.mavlink.conventions import (AUTOPILOT_COMPONENT_ID, COMPANION_COMPONENT_ID, IGNORE_PITCH_RATE,
                                         IGNORE_ROLL_RATE, FlightMode, climb_rate_to_ardupilot_thrust,
                                         euler_to_quaternion, mavlink, mode_from_custom, set_mode_params)
from drivers.mavlink.link import MavlinkLink, TlogWriter

log = logging.getLogger("companion.driver.mavlink")

STREAM_RATES_HZ = {mavlink.MAVLINK_MSG_ID_ATTITUDE: 100, mavlink.MAVLINK_MSG_ID_ODOMETRY: 30,
                   mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR: 20, mavlink.MAVLINK_MSG_ID_HIGHRES_IMU: 20,
                   mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2, mavlink.MAVLINK_MSG_ID_SYS_STATUS: 2}
BARO_STD_M = 0.3
WALL_TIMEOUT_FLOOR_S = 0.3
HIGHRES_IMU_PRESSURE_ALT = 1 << 11  # fields_updated bit (HIGHRES_IMU_UPDATED_PRESSURE_ALT)


class MavlinkDriver(DroneDriver):
    def __init__(self, connection: str, clock: Clock, *, system_id: int = 1, tlog_path: Path | None = None, command_timeout_s: float = 0.5,
                 link_timeout_s: float = 3.0, prestream_s: float = 1.0):
        super().__init__(clock, command_timeout_s)
        self.link = MavlinkLink(connection, system_id, COMPANION_COMPONENT_ID,
                                TlogWriter(tlog_path) if tlog_path else None)
        self.link_timeout_s = link_timeout_s
        self.prestream_s = prestream_s
        self.target_system = 0
        self.autopilot = mavlink.MAV_AUTOPILOT_PX4
        self.vehicle_mode: FlightMode | None = None
        self.armed = False
        self.landed = True
        self.landed_state = mavlink.MAV_LANDED_STATE_UNDEFINED
        self.battery_pct: float | None = None
        self.battery_v: float | None = None
        self.params: dict[str, float] = {}
        self.last_heartbeat_s: float | None = None
        self.attitude: AttitudeSample | None = None
        self.range_m: float | None = None      # the last valid downward range, None when out of range
        self.altitude_m: float | None = None   # from the rangefinder, else the barometer
        self._acks: dict[int, asyncio.Future] = {}
        self._param_waiters: dict[str, asyncio.Future] = {}
        self._last_statustext = ""
        self.on_foreign_message = None  # callback(msg) for what other components (ground stations) send
        self.capabilities = Capabilities(takes_thrust=True, reports_body_velocity=True, reports_range=True)

    @property
    def is_ardupilot(self) -> bool:
        return self.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA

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
        kind = "ArduPilot" if self.is_ardupilot else "PX4"
        self.capabilities = Capabilities(takes_thrust=not self.is_ardupilot, reports_body_velocity=True,
                                         reports_range=True)
        log.info("connected to %s autopilot, system %d, on %s", kind, self.target_system, self.link.connection)

    async def configure(self) -> None:
        """Ask for the telemetry companion needs and read the parameters the command mapping depends on."""
        for message_id, rate in STREAM_RATES_HZ.items():
            await self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, message_id, 1e6 / rate, required=False)
        if self.is_ardupilot:
            for name, default_cm_s in (("WPNAV_SPEED_UP", 250.0), ("WPNAV_SPEED_DN", 150.0)):
                self.params[name] = await self.read_param(name, default_cm_s)

    def _wall(self, clock_s: float) -> float:
        """Clock seconds -> wall seconds (for asyncio timeouts when the clock runs sped up), never below
        WALL_TIMEOUT_FLOOR_S: an answer's network and processing time does not shrink with the speedup."""
        return max(clock_s / getattr(self.clock, "speedup", 1.0), min(clock_s, WALL_TIMEOUT_FLOOR_S))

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
        self.link.send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID,
                                                         0, 0, mavlink.MAV_STATE_ACTIVE, 3))

    @property
    def link_ok(self) -> bool:
        return self.last_heartbeat_s is not None and self.clock.now_s() - self.last_heartbeat_s <= self.link_timeout_s

    # ---- commands ------------------------------------------------------------------------------
    async def command(self, command: int, *params: float, timeout_s: float = 1.0, retries: int = 3,
                      required: bool = True) -> int:
        """COMMAND_LONG with retries; returns the MAV_RESULT. Raises DriverError if required and not accepted."""
        p = list(params) + [0.0] * (7 - len(params))
        result = None
        for attempt in range(retries):
            future = asyncio.get_running_loop().create_future()
            self._acks[command] = future
            self.link.send(mavlink.MAVLink_command_long_message(self.target_system, AUTOPILOT_COMPONENT_ID, command,
                                                                attempt, *p))
            try:
                async with asyncio.timeout(self._wall(timeout_s)):
                    result = await future
                break
            except TimeoutError:
                continue
            finally:
                self._acks.pop(command, None)
        if required and result != mavlink.MAV_RESULT_ACCEPTED:
            name = mavlink.enums["MAV_CMD"][command].name if command in mavlink.enums["MAV_CMD"] else str(command)
            why = "no answer" if result is None else mavlink.enums["MAV_RESULT"][result].name
            text = f" ({self._last_statustext})" if self._last_statustext else ""
            raise DriverError(f"{name} failed: {why}{text}")
        return result if result is not None else -1

    async def read_param(self, name: str, default: float, timeout_s: float = 1.0) -> float:
        future = asyncio.get_running_loop().create_future()
        self._param_waiters[name] = future
        for _ in range(3):
            self.link.send(mavlink.MAVLink_param_request_read_message(self.target_system, AUTOPILOT_COMPONENT_ID,
                                                                      name.encode(), -1))
            try:
                async with asyncio.timeout(self._wall(timeout_s)):
                    return await asyncio.shield(future)
            except TimeoutError:
                continue
        self._param_waiters.pop(name, None)
        log.warning("parameter %s not readable; assuming %g", name, default)
        return default

    async def set_flight_mode(self, mode: FlightMode) -> None:
        await self.command(mavlink.MAV_CMD_DO_SET_MODE, *set_mode_params(self.autopilot, mode))
        self.vehicle_mode = mode  # accepted; the next heartbeat confirms it

    async def _wait_for(self, condition, timeout_s: float, what: str) -> None:
        deadline = self.clock.now_s() + timeout_s
        while not condition():
            if self.clock.now_s() > deadline:
                raise DriverError(f"timed out after {timeout_s:g} s waiting for {what}")
            await self.clock.sleep_until(self.clock.now_s() + 0.05)

    # ---- hooks -----------------------------------------------------------------------------------
    async def _takeoff(self, altitude_m: float) -> None:
        deadline = self.clock.now_s() + 20.0
        while True:  # autopilots refuse to arm while their sensors settle: retry
            try:
                await self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
                break
            except DriverError:
                if self.clock.now_s() > deadline:
                    raise
                await self.clock.sleep_until(self.clock.now_s() + 1.0)
        if self.is_ardupilot:
            await self.set_flight_mode(FlightMode.TAKEOFF)
        await self.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, altitude_m)
        await self._wait_for(lambda: (self.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR and self.altitude_m is not None
                                      and self.altitude_m >= 0.9 * altitude_m), 60.0, f"take-off to {altitude_m:g} m")

    async def _hover(self) -> None:
        await self.set_flight_mode(FlightMode.HOLD)

    async def _start_moving(self, first: AttitudeTarget) -> None:
        if self.is_ardupilot:
            await self.set_flight_mode(FlightMode.OFFBOARD)
        start = self.clock.now_s()
        while self.clock.now_s() - start < self.prestream_s:  # PX4: proof of life before OFFBOARD
            self._move(first)
            await self.clock.sleep_until(self.clock.now_s() + 0.05)
        if not self.is_ardupilot:
            await self.set_flight_mode(FlightMode.OFFBOARD)

    def _move(self, target: AttitudeTarget) -> None:
        # The quaternion's yaw is the latest measured yaw, so the autopilot's yaw error term stays ~0 and
        # the yaw-rate command acts through the feed-forward alone (integrating it into a yaw setpoint
        # would put a second integrator around the companion's yaw loop).
        now = self.clock.now_s()
        yaw = self.attitude.yaw_rad if self.attitude is not None else 0.0
        if self.attitude is not None:
            yaw = wrap_pi(yaw + self.attitude.yaw_rate_rad_s * min(now - self.attitude.stamp_s, 0.1))
        q = euler_to_quaternion(target.roll_rad, target.pitch_rad, yaw)
        if self.is_ardupilot:
            thrust = climb_rate_to_ardupilot_thrust(target.velocity_down_m_s, self.params.get("WPNAV_SPEED_UP", 250.0) / 100.0,
                                                    self.params.get("WPNAV_SPEED_DN", 150.0) / 100.0)
            mask = 0  # ArduPilot: all three rates or none
        else:
            if target.thrust_norm is None:
                raise DriverError("PX4 takes thrust: the profile needs a control.thrust stage")
            thrust = target.thrust_norm
            mask = IGNORE_ROLL_RATE | IGNORE_PITCH_RATE  # yaw rate as feed-forward
        boot_ms = int(now * 1000) & 0xFFFFFFFF
        self.link.send(mavlink.MAVLink_set_attitude_target_message(boot_ms, self.target_system, AUTOPILOT_COMPONENT_ID,
                                                                   mask, q, 0.0, 0.0, target.yaw_rate_rad_s, thrust))

    async def _land(self) -> None:
        await self.command(mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)

    async def _emergency(self) -> None:
        await self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196, required=False)

    # ---- telemetry -------------------------------------------------------------------------------
    def _publish_status(self) -> None:
        self.status = VehicleStatus(stamp_s=self.clock.now_s(), mode=self.mode, armed=self.armed, landed=self.landed,
                                    battery_pct=self.battery_pct, battery_v=self.battery_v, link_ok=self.link_ok)
        self.publish(self.status)

    def _handle(self, msg) -> None:
        kind = msg.get_type()
        now = self.clock.now_s()
        if msg.get_srcComponent() != AUTOPILOT_COMPONENT_ID:
            if self.on_foreign_message is not None:
                self.on_foreign_message(msg)
            if kind != "COMMAND_ACK":
                return
        if kind == "HEARTBEAT":
            if msg.type in (mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER) or msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
                return
            first = self.last_heartbeat_s is None
            self.last_heartbeat_s = now
            self.target_system = msg.get_srcSystem()
            self.autopilot = msg.autopilot
            self.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            mode = mode_from_custom(self.autopilot, msg.custom_mode)
            if mode is not self.vehicle_mode and not first:
                log.info("autopilot mode %s", mode.value if mode else msg.custom_mode)
            self.vehicle_mode = mode
            self._follow_vehicle(mode_changed=True)
        elif kind == "COMMAND_ACK":
            future = self._acks.get(msg.command)
            if future is not None and not future.done():
                future.set_result(msg.result)
        elif kind == "ATTITUDE":
            self.attitude = AttitudeSample(stamp_s=now, roll_rad=msg.roll, pitch_rad=msg.pitch, yaw_rad=msg.yaw,
                                           roll_rate_rad_s=msg.rollspeed, pitch_rate_rad_s=msg.pitchspeed,
                                           yaw_rate_rad_s=msg.yawspeed, vehicle_time_s=msg.time_boot_ms / 1000.0)
            self.publish(self.attitude)
        elif kind == "ODOMETRY":
            if msg.child_frame_id == mavlink.MAV_FRAME_BODY_FRD and self.attitude is not None:
                if all(math.isfinite(v) for v in (msg.vx, msg.vy, msg.vz)):
                    fwd, right, _ = frd_to_heading_frame((msg.vx, msg.vy, msg.vz), self.attitude.roll_rad,
                                                         self.attitude.pitch_rad)
                    var = msg.velocity_covariance[0]
                    std = math.sqrt(var) if math.isfinite(var) and var > 0 else None
                    quality = msg.quality / 100.0 if 0 < msg.quality <= 100 else 1.0
                    self.publish(BodyVelocitySample(stamp_s=now, forward_m_s=fwd, right_m_s=right, std_m_s=std,
                                                    quality_norm=quality))
        elif kind == "DISTANCE_SENSOR":
            if msg.orientation == mavlink.MAV_SENSOR_ROTATION_PITCH_270:
                distance = msg.current_distance / 100.0
                if msg.min_distance / 100.0 <= distance <= msg.max_distance / 100.0:
                    self.range_m = distance
                    if self.attitude is not None:
                        self.altitude_m = altitude_from_range(distance, self.attitude.roll_rad, self.attitude.pitch_rad)
                        self.publish(AltitudeSample(stamp_s=now, altitude_m=self.altitude_m))
                else:
                    self.range_m = None
        elif kind == "HIGHRES_IMU":
            if self.range_m is None and msg.fields_updated & HIGHRES_IMU_PRESSURE_ALT and math.isfinite(msg.pressure_alt):
                self.altitude_m = float(msg.pressure_alt)
                self.publish(AltitudeSample(stamp_s=now, altitude_m=self.altitude_m, std_m=BARO_STD_M, source="baro"))
        elif kind == "EXTENDED_SYS_STATE":
            self.landed_state = msg.landed_state
            self.landed = msg.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
            self._follow_vehicle()
        elif kind == "SYS_STATUS":
            self.battery_v = msg.voltage_battery / 1000.0 if msg.voltage_battery != 65535 else None
            self.battery_pct = float(msg.battery_remaining) if msg.battery_remaining >= 0 else None
        elif kind == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
            self._last_statustext = text.rstrip("\x00")
            log.info("autopilot: %s", self._last_statustext)
        elif kind == "PARAM_VALUE":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
            future = self._param_waiters.pop(name.rstrip("\x00"), None)
            if future is not None and not future.done():
                future.set_result(float(msg.param_value))

    def _follow_vehicle(self, mode_changed: bool = False) -> None:
        """Track what the autopilot does on its own (failsafe hold or land, touchdown)."""
        if mode_changed and self.mode is DroneMode.MOVING and self.vehicle_mode in (FlightMode.HOLD, FlightMode.LAND):
            log.warning("autopilot left offboard control (now %s)", self.vehicle_mode.value)
            self._set_mode(DroneMode.HOVERING if self.vehicle_mode is FlightMode.HOLD else DroneMode.LANDING)
        if self.landed and not self.armed and self.mode in (DroneMode.LANDING, DroneMode.HOVERING, DroneMode.MOVING):
            self.vehicle_landed()
            self._set_mode(DroneMode.IDLE)
