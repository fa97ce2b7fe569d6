"""The AR.Drone 2.0 driver (issue 15): the drone interface (drivers/base.py) over the drone's own protocol,
AT commands on UDP 5556 and navdata on UDP 5554 (docs/protocols.md A.2, A.3).

Connecting: bind a UDP socket, send the navdata trigger (``01 00 00 00``) to the navdata port, re-sent every
100 ms until a packet arrives (node-ar-drone re-triggers after 100 ms of silence). Configuring: reset the ACK
bit, then, one CONFIG at a time with its acknowledgement (drivers/ardrone/handshake.py):
``general:navdata_demo`` FALSE (every option at 200 Hz: the attitude the flow derotates with, and the
ultrasound echo; demo mode gives 15 Hz), ``video:video_channel`` 1 (the bottom camera on the video port, TCP
5555: ``--camera ardrone:HOST`` flies on its flow), ``control:outdoor`` first and then ``control:euler_angle_max``,
``control:control_vz_max``, ``control:control_yaw`` and ``control:altitude_max`` (they are stored into the
indoor or outdoor set the current ``outdoor`` selects). A key not acknowledged is a DriverError naming it:
the PCMD scaling would be wrong.

Flying: REF and PCMD resent every 30 ms (the guide's rate; the drone's own watchdog lands it after 2 s
without commands), COMWDG whenever the drone reports its communication watchdog (state bit 30). A move
command is PCMD with the progressive bit and the SI target as fractions of the limits just configured; hover
is PCMD with the bit clear (the drone's own hover on its velocity estimate). Navdata older than the last
packet is dropped (drivers/ardrone/navdata.py); none for 0.5 s is link loss.

Telemetry: the demo block's attitude (FRD; no rates in navdata demo: they are left 0), its body velocity
estimate (forward, right) as odometry, its ultrasound height as the rangefinder while the echo is there and
below 6 m, else the pressure altitude (kalman_pressure's ``est_z``, noisier, as the paper found), battery.
"""

from __future__ import annotations

import asyncio
import logging
import math
from dataclasses import dataclass

from companion.clock import Clock
from companion.geometry import euler_rates_to_body
from companion.messages import (AltitudeSample, AttitudeSample, AttitudeTarget, BodyVelocitySample, DroneMode,
                                VehicleStatus)
from drivers.ardrone.at import AtEncoder, AtError, PcmdLimits, datagram, pcmd_fractions
from drivers.ardrone.handshake import ConfigHandshake
from drivers.ardrone.navdata import ControlState, Navdata, NavdataReader, State
from drivers.base import Capabilities, DriverError, DroneDriver

log = logging.getLogger("companion.driver.ardrone")   # beside the base driver's, into events.log

AT_PORT, NAVDATA_PORT = 5556, 5554
FULL_NAVDATA_TIMEOUT_S = 1.0   # the drone switches within a packet or two (200 Hz) of the acknowledged CONFIG
COMMAND_PERIOD_S = 0.03
TRIGGER = b"\x01\x00\x00\x00"
TRIGGER_PERIOD_S = 0.1
LINK_TIMEOUT_S = 0.5
ULTRASOUND_MAX_M = 6.0
SAMPLE_PERIOD_S = 0.0095          # navdata time between published samples (100 Hz, with the time option's jitter)
STATUS_PERIOD_S = 0.1             # status at 10 Hz, and at once when landed or the link changes
PRESSURE_STD_M = 0.3              # the pressure altitude's noise as the EKF takes it: several times the ultrasound's
STATE_TIMEOUT_S = 10.0            # take-off and landing: the control state must follow within this
FLYING_STATES = (ControlState.FLYING, ControlState.HOVERING, ControlState.GOTO_FIX)


@dataclass(frozen=True, slots=True)
class ArdroneLimits:
    """What the driver configures on the drone (SI); PCMD fractions scale the first three."""
    euler_angle_max_rad: float
    control_vz_max_m_s: float
    control_yaw_rad_s: float
    altitude_max_m: float
    outdoor: bool = False

    def config(self) -> list[tuple[str, object]]:
        return [("control:outdoor", self.outdoor), ("control:euler_angle_max", self.euler_angle_max_rad),
                ("control:control_vz_max", round(self.control_vz_max_m_s * 1e3, 3)),
                ("control:control_yaw", self.control_yaw_rad_s),
                ("control:altitude_max", round(self.altitude_max_m * 1e3))]


def limits_from_profile(profile) -> ArdroneLimits:
    """What the companion's controller may command, as the drone's own limits: a PCMD fraction of 1 is the
    controller's largest tilt (``control.max_tilt_deg``), climb rate (``envelope.v_z_max_m_s``) and yaw rate
    (``control.yaw_rate_max_deg_s``); the drone's altitude ceiling is the geofence's plus a margin (the
    companion's fence acts first; the drone's own is the last resort). Outdoor when the profile says so."""
    return ArdroneLimits(euler_angle_max_rad=profile.control.max_tilt_rad,
                         control_vz_max_m_s=profile.envelope.v_z_max_m_s,
                         control_yaw_rad_s=profile.control.yaw_rate_max_rad_s,
                         altitude_max_m=profile.geofence.max_altitude_m + 1.0)


def parse_ardrone_connection(text: str) -> tuple[str, int, int]:
    """``ardrone:HOST[:AT_PORT[:NAVDATA_PORT]]`` (the drone: ``ardrone:192.168.1.1``) -> host and ports."""
    parts = text.split(":")
    if parts[0] != "ardrone" or not 2 <= len(parts) <= 4 or not parts[1]:
        raise ValueError(f"{text!r}: expected ardrone:HOST[:AT_PORT[:NAVDATA_PORT]], e.g. ardrone:192.168.1.1")
    try:
        ports = [int(p) for p in parts[2:]]
    except ValueError:
        raise ValueError(f"{text!r}: the ports must be numbers") from None
    if not all(0 < p < 65536 for p in ports):
        raise ValueError(f"{text!r}: ports must be in 1..65535")
    at_port = ports[0] if ports else AT_PORT
    navdata_port = ports[1] if len(ports) > 1 else (at_port - 2 if ports else NAVDATA_PORT)
    return parts[1], at_port, navdata_port


def _state_name(state: int | None) -> str:
    try:
        return ControlState(state).name
    except ValueError:
        return str(state)


class _Navdata(asyncio.DatagramProtocol):
    def __init__(self, driver: ArdroneDriver):
        self.driver = driver

    def datagram_received(self, data: bytes, addr) -> None:
        if self.driver.held is not None:
            self.driver.held.put(data)   # lockstep: released at the step it belongs to
        else:
            self.driver._on_navdata(data)

    def error_received(self, exc) -> None:   # ICMP port unreachable while the drone is not up yet
        log.debug("navdata: %s", exc)


class ArdroneDriver(DroneDriver):
    capabilities = Capabilities(takes_thrust=False, reports_body_velocity=True, reports_range=True, has_camera=True,
                                min_command_rate_hz=1.0 / COMMAND_PERIOD_S)
    link_timeout_s = LINK_TIMEOUT_S

    def __init__(self, connection: str, clock: Clock, limits: ArdroneLimits, *, command_timeout_s: float = 0.5,
                 velocity_std_m_s: float | None = None):
        super().__init__(clock, command_timeout_s)
        self.host, self.at_port, self.navdata_port = parse_ardrone_connection(connection)
        self.limits = limits
        self.pcmd_limits = PcmdLimits(limits.euler_angle_max_rad, limits.control_vz_max_m_s, limits.control_yaw_rad_s)
        self.velocity_std_m_s = velocity_std_m_s
        self.encoder = AtEncoder()
        self.handshake = ConfigHandshake(self.encoder)
        self.reader = NavdataReader()
        self.navdata: Navdata | None = None
        self._at = self._nav = None
        self._takeoff_bit = False
        self._emergency_bit = False
        self._pcmd: tuple[float, float, float, float] | None = None   # None: the drone's own hover
        self._published_s: float | None = None
        self._published_attitude: AttitudeSample | None = None
        self.held = None                  # companion.lockstep.Held in lockstep
        self.sent_datagrams = 0
        self.bad_commands = 0

    # ---- link --------------------------------------------------------------------------------------------
    def sources(self) -> dict[str, str]:
        return {"attitude": "navdata demo (AR.Drone IMU)", "altitude": "ultrasound below 6 m, pressure above",
                "horizontal velocity": "navdata demo vx, vy (the drone's own visual odometry)"}

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        self._at, _ = await loop.create_datagram_endpoint(asyncio.DatagramProtocol,
                                                          remote_addr=(self.host, self.at_port))
        self._nav, _ = await loop.create_datagram_endpoint(lambda: _Navdata(self),
                                                           remote_addr=(self.host, self.navdata_port))

    def close(self) -> None:
        for transport in (self._at, self._nav):
            if transport is not None:
                transport.close()

    def _send(self, commands: list[str]) -> None:
        if commands and self._at is not None:
            self._at.sendto(datagram(commands))
            self.sent_datagrams += 1

    def hold(self):
        """Lockstep: hold received navdata until ``held.release(n)``; returns the Held. The lockstep counts
        ``sent_datagrams`` (AT commands and navdata triggers) as the messages the companion sent."""
        from companion.lockstep import Held

        self.held = Held(self._on_navdata)
        return self.held

    async def connect(self, timeout_s: float = 15.0) -> None:
        if self._at is None:
            await self.open()
        await self._first_step()
        deadline = self.clock.now_s() + timeout_s
        while self.navdata is None:
            self._nav.sendto(TRIGGER)
            self.sent_datagrams += 1
            if self.clock.now_s() > deadline:
                raise DriverError(f"no navdata from the AR.Drone at {self.host}:{self.navdata_port} within "
                                  f"{timeout_s:g} s (is this computer on the drone's Wi-Fi?)")
            await self.clock.sleep_until(self.clock.now_s() + TRIGGER_PERIOD_S)
        self._send([self.encoder.ctrl(5)])   # the ACK bit from an earlier session cleared
        log.info("AR.Drone navdata from %s:%d (%s)", self.host, self.navdata_port,
                 "bootstrap" if self.navdata.bootstrap else "configured")

    async def configure(self, uses_thrust_stage: bool = True) -> None:
        """Full navdata and the limits the PCMD scaling assumes, each acknowledged by the drone."""
        self.handshake.put("general:navdata_demo", False)
        self.handshake.put("video:video_channel", 1)   # the bottom camera on the video port: the flow's camera
        for key, value in self.limits.config():
            self.handshake.put(key, value)
        deadline = self.clock.now_s() + 10.0
        while not self.handshake.idle:
            if self.clock.now_s() > deadline:
                raise DriverError("the AR.Drone's configuration did not finish within 10 s")
            await self.clock.sleep_until(self.clock.now_s() + 0.01)
        failed = [r for r in self.handshake.results if not r.ok]
        if failed:
            raise DriverError("the AR.Drone did not take " + "; ".join(f"{r.key} = {r.value} ({r.reason})"
                                                                      for r in failed))
        await self._until_full_navdata()
        log.info("AR.Drone configured: tilt %.3f rad, climb %.2f m/s, yaw %.2f rad/s, altitude %.1f m, %s",
                 self.limits.euler_angle_max_rad, self.limits.control_vz_max_m_s, self.limits.control_yaw_rad_s,
                 self.limits.altitude_max_m, "outdoor" if self.limits.outdoor else "indoor")

    async def _until_full_navdata(self) -> None:
        """The full navdata the configuration asked for (no demo bit, the time option): a drone that acknowledged
        ``general:navdata_demo`` FALSE and still sends demo packets did not take its configuration, and then
        neither the limits the PCMD scaling assumes can be trusted (DriverError: the take-off is refused)."""
        deadline = self.clock.now_s() + FULL_NAVDATA_TIMEOUT_S
        while not self._full_navdata():
            if self.clock.now_s() > deadline:
                raise DriverError(f"the AR.Drone still sends navdata in demo mode only (15 Hz, no time nor raw "
                                  f"measures) {FULL_NAVDATA_TIMEOUT_S:g} s after it acknowledged "
                                  "general:navdata_demo = FALSE: it did not take its configuration, so the limits "
                                  "the commands are scaled with cannot be trusted either")
            await self.clock.sleep_until(self.clock.now_s() + 0.01)

    def _full_navdata(self) -> bool:
        packet = self.navdata
        return packet is not None and not packet.state & State.NAVDATA_DEMO and packet.time_s is not None

    async def _first_step(self) -> None:
        """In lockstep, nothing goes out before the first step: a datagram sent before the simulated drone has
        bound its ports would be counted by the lockstep as sent, and never arrive."""
        if self.held is not None:
            await self.clock.sleep_until(1e-6)

    async def run(self) -> None:
        """Every 30 ms: the handshake's commands, REF and PCMD (and COMWDG when the drone asks for it)."""
        await self._first_step()
        while True:
            state = self.navdata.state if self.navdata is not None else None
            commands = self.handshake.poll(self.clock.now_s(), state)
            if state is not None and state & State.COM_WATCHDOG:
                commands.append(self.encoder.comwdg())
            commands.append(self.encoder.ref(self._takeoff_bit, self._emergency_bit))
            if self._pcmd is None:
                commands.append(self.encoder.pcmd(0, 0, 0, 0, progressive=False))
            else:
                commands.append(self.encoder.pcmd(*self._pcmd))
            self._send(commands)
            if self.last_heard_s is not None and not self.link_ok and self.status is not None and self.status.link_ok:
                self._publish_status()   # the link is lost: said at once
            self.check_command_timeout()
            await self.clock.sleep_until(self.clock.now_s() + COMMAND_PERIOD_S)

    # ---- navdata -------------------------------------------------------------------------------------------
    @property
    def control_state(self) -> int | None:
        return self.navdata.demo.control_state if self.navdata is not None and self.navdata.demo else None

    def _on_navdata(self, data: bytes) -> None:
        packet = self.reader.feed(data)
        if packet is None:
            if self.reader.rejected == 1 or self.reader.rejected % 100 == 0:
                log.warning("navdata packet rejected (%d so far): %s", self.reader.rejected, self.reader.last_problem)
            return
        now = self.clock.now_s()
        self.navdata, self.last_heard_s = packet, now
        if packet.state & State.EMERGENCY and self.mode not in (DroneMode.IDLE, DroneMode.EMERGENCY):
            self._emergency_seen()
        demo = packet.demo
        if demo is None:
            return
        if self.mode is DroneMode.LANDING and demo.control_state == ControlState.LANDED:
            self.vehicle_landed()
        landed = self._landed(demo)
        if self.status is None or landed != self.status.landed or not self.status.link_ok or \
                now - self.status.stamp_s >= STATUS_PERIOD_S:
            self._publish_status()
        # 200 Hz of navdata, 100 Hz of samples (as PX4's ATTITUDE): the estimator's and the flow's rate, at half
        # the companion's CPU
        stamp = packet.time_s if packet.time_s is not None else now
        if self._published_s is not None and 0.0 <= stamp - self._published_s < SAMPLE_PERIOD_S:
            return
        rates = (0.0, 0.0, 0.0)
        before = self._published_attitude
        if before is not None and packet.time_s is not None and before.vehicle_time_s is not None and \
                packet.time_s > before.vehicle_time_s:
            # navdata carries no rates: the attitude's change over the interval, as body rates (the flow derotates
            # with them: without, a pitching drone's image motion read as speed)
            dt = packet.time_s - before.vehicle_time_s
            rates = euler_rates_to_body(demo.roll_rad, demo.pitch_rad, (demo.roll_rad - before.roll_rad) / dt,
                                        (demo.pitch_rad - before.pitch_rad) / dt,
                                        math.remainder(demo.yaw_rad - before.yaw_rad, 2 * math.pi) / dt)
        self._published_s = stamp
        self._published_attitude = sample = AttitudeSample(
            stamp_s=now, roll_rad=demo.roll_rad, pitch_rad=demo.pitch_rad, yaw_rad=demo.yaw_rad,
            roll_rate_rad_s=rates[0], pitch_rate_rad_s=rates[1], yaw_rate_rad_s=rates[2],
            vehicle_time_s=packet.time_s, source="navdata")
        self.publish(sample)
        forward, right, _ = demo.velocity_body_m_s
        self.publish(BodyVelocitySample(stamp_s=now, forward_m_s=forward, right_m_s=right,
                                        std_m_s=self.velocity_std_m_s, source="navdata"))
        echo = packet.raw is None or packet.raw.nb_echo > 0
        if echo and 0.0 < demo.height_m <= ULTRASOUND_MAX_M:
            self.publish(AltitudeSample(stamp_s=now, altitude_m=demo.height_m, source="rangefinder"))
        elif packet.kalman_pressure is not None:
            self.publish(AltitudeSample(stamp_s=now, altitude_m=packet.kalman_pressure.est_z_m, std_m=PRESSURE_STD_M,
                                        source="barometer"))

    def _emergency_seen(self) -> None:
        """The drone went into its emergency state on its own (a collision, a blocked propeller, its safety
        cut-out): the motors are cut. Nothing more is commanded (no PCMD, the take-off bit cleared, so nothing
        restarts it), and the mode says so at once (the executor ends the flight with it)."""
        log.error("the AR.Drone is in its emergency state: motors cut (a collision, a blocked propeller or its own "
                  "cut-out); nothing more is commanded")
        self._pcmd = None
        self._takeoff_bit = False
        self._set_mode(DroneMode.EMERGENCY)
        self._publish_status()

    @staticmethod
    def _landed(demo) -> bool:
        return demo is None or demo.control_state in (ControlState.LANDED, ControlState.DEFAULT, ControlState.INIT)

    def _publish_status(self) -> None:
        demo = self.navdata.demo if self.navdata is not None else None
        landed = self._landed(demo)
        self.status = VehicleStatus(stamp_s=self.clock.now_s(), mode=self.mode, armed=not landed, landed=landed,
                                    battery_pct=float(demo.battery_pct) if demo else None, link_ok=self.link_ok,
                                    source="navdata")
        self.publish(self.status)

    def in_the_air(self) -> str | None:
        state = self.control_state
        if state is None or state in (ControlState.LANDED, ControlState.DEFAULT, ControlState.INIT):
            return None
        return f"the AR.Drone's control state is {_state_name(state)}"

    async def _until_state(self, states, what: str) -> None:
        deadline = self.clock.now_s() + STATE_TIMEOUT_S
        while self.control_state not in states:
            if self.navdata is not None and self.navdata.state & State.EMERGENCY:
                raise DriverError(f"{what}: the AR.Drone is in its emergency state (motors cut)")
            if self.clock.now_s() > deadline:
                raise DriverError(f"{what}: the AR.Drone's control state is {_state_name(self.control_state)}, not "
                                  f"{', '.join(s.name for s in states)} after {STATE_TIMEOUT_S:g} s")
            await self.clock.sleep_until(self.clock.now_s() + 0.02)

    # ---- commands -------------------------------------------------------------------------------------------
    async def _takeoff(self, altitude_m: float) -> None:
        if not self.link_ok:
            raise DriverError("take-off refused: no navdata from the AR.Drone")
        self._pcmd = None
        self._send([self.encoder.ftrim()])   # flat trim, on the ground only
        self._takeoff_bit = True
        await self._until_state((ControlState.HOVERING,), "take-off")
        # The drone's own take-off ends hovering at about 1 m, holding itself against the wind on its velocity
        # estimate. The rest of the climb to the height asked for is the companion's (its position mode onto the
        # first waypoint, climb included): climbing here on PCMD's gaz would fly level, not hold, and drift with
        # the wind (5.7 m in the hexagon's 2 m/s wind while climbing 4 m).
        demo = self.navdata.demo
        log.info("AR.Drone take-off done at %.2f m (asked %.2f m: the companion climbs the rest)", demo.height_m,
                 altitude_m)

    async def _hover(self) -> None:
        self._pcmd = None

    async def _start_moving(self, first: AttitudeTarget, latest) -> None:
        self._move(latest() or first)

    def _move(self, target: AttitudeTarget) -> None:
        try:
            self._pcmd = pcmd_fractions(target.roll_rad, target.pitch_rad, -target.velocity_down_m_s,
                                        target.yaw_rate_rad_s, self.pcmd_limits)
        except AtError as exc:
            self.bad_commands += 1
            self._pcmd = None
            raise DriverError(f"command not sent, the drone hovers: {exc}") from None

    async def _land(self) -> None:
        self._pcmd = None
        self._takeoff_bit = False

    async def _emergency(self) -> None:
        """Motors cut: a rising REF bit 8 (the next REF goes out within 30 ms)."""
        self._pcmd = None
        self._takeoff_bit = False
        self._emergency_bit = True
        await self.clock.sleep_until(self.clock.now_s() + 0.2)
        self._emergency_bit = False
