"""A simulated AR.Drone 2.0 that speaks its real protocol (issue 15; docs/protocols.md A.2, A.3, A.8): AT commands
on one UDP port, navdata on another, both on loopback ports of the caller's choice (5556 and 5554 on the drone).

Strict like the real one: a malformed AT command is skipped, a sequence number not above the last one run is
ignored (1 resets), a datagram over 1024 characters is dropped. A client gets navdata after it sends any
datagram to the navdata port; until ``general:navdata_demo`` is set it gets only 24-byte bootstrap packets,
then demo packets (DEMO + VISION_DETECT) at ~15 Hz, or with ``navdata_demo`` FALSE every option the driver
reads at 200 Hz. Each CONFIG sets the command-ACK state bit until ``AT*CTRL=..,5,0``. The watchdog: more than
50 ms without a command sets state bit 30 until ``AT*COMWDG``; more than 2 s (``general:com_watchdog``) sets
COM_LOST and the drone hovers on its own.

Its flight: the shared point-mass physics (sitl/dynamics.py) with AR.Drone-like inner loops. PCMD's fractions
scale ``control:euler_angle_max`` (tilt), ``control:control_vz_max`` (climb rate) and ``control:control_yaw``
(yaw rate); PCMD with the progressive bit clear is the drone's own hover (it brakes on its own velocity
estimate). REF bit 9 takes off (TRANS_TAKEOFF to about 0.8 m, then HOVERING) and lands when cleared; a rising
bit 8 toggles the emergency state (motors cut). Heights come from the ultrasound up to 6 m and from the
noisier pressure altitude above it, as the paper found; the velocity estimate carries the profile's odometry
noise. The limits' defaults are the firmware's indoor ones (A.5).
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from companion.lockstep import LockstepServer, Tally
from drivers.ardrone.at import REF_EMERGENCY, REF_TAKEOFF, SequenceGate, parse_datagram
from drivers.ardrone.navdata import (ControlState, State, Tag, encode_demo, encode_kalman_pressure, encode_packet,
                                     encode_raw_measures, encode_time)
from sitl.dynamics import VehicleCommand, VehicleParams, VehicleState, step
from sitl.scenario import FaultKind, ImuSettings
from sitl.server import AttitudeError, euler_rates, ou_step
from sitl.truth import TruthLog

log = logging.getLogger("sitl.ardrone")

TICK_S = 0.005                   # 200 Hz: the full navdata rate, and the physics step
DEMO_EVERY = 13                  # "200/15 fps": NAVDATA_SUBSAMPLING 13
TAKEOFF_HEIGHT_M = 0.8
TAKEOFF_CLIMB_M_S = 0.7
LANDING_DESCENT_M_S = 0.5
ULTRASOUND_MAX_M = 6.0
HOVER_BRAKE_RAD_PER_M_S = 0.25   # the drone's own hover: tilt against its estimated velocity
WATCHDOG_BIT_S = 0.05
LOST_COM_MINOR = 8               # HOVERING minor state LOST_COM


@dataclass
class DroneConfig:
    """The configuration keys the simulated drone acts on (SI, converted from the keys' units)."""
    navdata_demo: bool | None = None      # None: never set (bootstrap)
    euler_angle_max_rad: float = 0.2094   # control:euler_angle_max (indoor default 12 deg)
    control_vz_max_m_s: float = 0.7      # control:control_vz_max, 700 mm/s
    control_yaw_rad_s: float = 1.745     # control:control_yaw, 100 deg/s
    altitude_max_m: float = 3.0          # control:altitude_max, 3000 mm
    com_watchdog_s: float = 2.0          # general:com_watchdog
    video_channel: int = 0

    def apply(self, key: str, value: str) -> bool:
        """Set ``key`` from its string value; False (ignored, as the drone does) when it is unknown or malformed."""
        try:
            if key == "general:navdata_demo":
                if value not in ("TRUE", "FALSE"):
                    return False
                self.navdata_demo = value == "TRUE"
            elif key == "control:euler_angle_max":
                self.euler_angle_max_rad = min(max(float(value), 0.0), 0.52)
            elif key == "control:control_vz_max":
                self.control_vz_max_m_s = min(max(float(value), 200.0), 2000.0) / 1e3
            elif key == "control:control_yaw":
                self.control_yaw_rad_s = min(max(float(value), 0.7), 6.11)
            elif key == "control:altitude_max":
                self.altitude_max_m = int(value) / 1e3
            elif key == "general:com_watchdog":
                self.com_watchdog_s = float(int(value))
            elif key == "video:video_channel":
                self.video_channel = int(value)
            else:
                return key.count(":") == 1   # accepted and stored by the real drone; nothing to simulate
        except ValueError:
            return False
        return True


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, on_datagram):
        self.on_datagram = on_datagram
        self.transport = None

    def connection_made(self, transport) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr) -> None:
        self.on_datagram(data, addr)


class SimulatedArdrone:
    """``await start()`` binds the two ports; ``await run(duration_s)`` flies paced on the wall clock at
    ``speedup``, ``await run_lockstep(connection, duration_s)`` in lockstep with one companion."""

    def __init__(self, profile, host: str = "127.0.0.1", at_port: int = 5556, navdata_port: int = 5554,
                 seed: int = 0, speedup: float = 1.0, velocity_noise_m_s: float = 0.02, height_noise_m: float = 0.01,
                 pressure_noise_m: float = 0.15, wind_ned_m_s=(0.0, 0.0, 0.0), truth_path=None, scenario=None,
                 camera: str | None = None):
        """``scenario`` (sitl/scenario.py), when given, sets the seed, the wind (mean and gusts), the odometry's
        errors (noise, scale, bias, drift) and the faults the drone honours (``link_cut``: the Wi-Fi drops every
        datagram both ways) over the keyword defaults. ``camera`` (``tcpin:HOST:PORT``, needs ``scenario``): the
        drone's video port, as TCP 5555 on the drone: PaVE frames of H.264 (companion.flow.pave.PaveEncoder), the
        bottom camera's view of the scenario's floor with ``video:video_channel`` 1, the front camera's (no
        floor: a uniform picture) with 0, its default; stamped with the drone's clock (its navdata time) in ms."""
        if scenario is not None:
            seed, velocity_noise_m_s = scenario.seed, scenario.odometry.noise_m_s
            wind_ned_m_s = scenario.wind.mean_ned_m_s
        self.profile, self.scenario = profile, scenario
        self.host, self.at_port, self.navdata_port = host, at_port, navdata_port
        self.speedup = speedup
        self.params = VehicleParams.from_sim(profile.sim, 0.0)
        self.truth = VehicleState(position_ned_m=np.zeros(3), velocity_ned_m_s=np.zeros(3), landed=True)
        self.rng = np.random.default_rng(seed)
        self.velocity_noise_m_s, self.height_noise_m, self.pressure_noise_m = (velocity_noise_m_s, height_noise_m,
                                                                                pressure_noise_m)
        self.config = DroneConfig()
        self.gate = SequenceGate()
        self.control_state = ControlState.LANDED
        self.minor = 0
        self.emergency = False
        self.ack = False
        self.com_watchdog = False
        self.com_lost = False
        self.takeoff_bit = False
        self._emergency_bit = False
        self.pcmd: tuple[int, float, float, float, float] = (0, 0.0, 0.0, 0.0, 0.0)
        self.t_s = 0.0
        self.last_command_s: float | None = None
        self.battery_pct = 100.0
        self.client = None              # where navdata goes (the sender of the last datagram to the navdata port)
        self.sequence = 0
        self.commands_run = 0
        self.problems = 0
        self._ticks = 0
        self._at = self._nav = None
        self.mean_wind = np.asarray(wind_ned_m_s, dtype=float)
        self.wind = self.mean_wind.copy()
        self.gust = np.zeros(2)
        self.velocity_drift = np.zeros(2)
        self.attitude_error = AttitudeError(scenario.imu if scenario is not None else ImuSettings(), self.rng)
        self.datagrams_lost = 0           # to the Wi-Fi cut (link_cut faults), both ways
        self.received = Tally()          # datagrams received on both ports (the lockstep's count of the companion's)
        self.navdata_sent = 0
        self._inputs: deque | None = None   # in lockstep: datagrams wait here for the step they belong to
        self._truth_file = TruthLog(truth_path) if truth_path is not None else None
        self.camera_connection = camera
        self.camera = None               # sitl.camera.CameraServer once started
        self._next_frame_s = 0.0
        self._before = self.truth

    # ---- sockets ----------------------------------------------------------------------------------------
    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        self._at, _ = await loop.create_datagram_endpoint(lambda: _Protocol(self._on_at),
                                                          local_addr=(self.host, self.at_port))
        self._nav, _ = await loop.create_datagram_endpoint(lambda: _Protocol(self._on_navdata_trigger),
                                                           local_addr=(self.host, self.navdata_port))
        self.at_port = self._at.get_extra_info("sockname")[1]
        self.navdata_port = self._nav.get_extra_info("sockname")[1]
        if self.camera_connection is not None:
            from companion.flow.pave import PaveEncoder
            from sitl.camera import CameraServer

            if self.scenario is None:
                raise ValueError("the simulated AR.Drone's camera renders the scenario's floor: give a scenario")
            rate_hz = self.profile.camera.rate_hz
            self.camera = CameraServer(self.profile, self.scenario, self.camera_connection,
                                       lambda kind: True if self._fault_now(kind) else None,
                                       np.random.default_rng(self.scenario.seed + 7), lockstep=False,
                                       encoder=lambda: PaveEncoder(rate_hz))
            await self.camera.open()
            log.info("simulated AR.Drone 2.0: video (PaVE, H.264) on tcp %s", self.camera_connection)
        log.info("simulated AR.Drone 2.0: AT commands on udp %s:%d, navdata on udp %s:%d", self.host, self.at_port,
                 self.host, self.navdata_port)

    def close(self) -> None:
        for transport in (self._at, self._nav):
            if transport is not None:
                transport.close()
        if self.camera is not None:
            self.camera.close()
        if self._truth_file is not None:
            self._truth_file.close()
            self._truth_file = None

    def _write_truth(self) -> None:
        """truth.csv as the MAVLink SITL writes it (sitl/truth.py), every 10 ms; t_s is the drone's navdata time,
        the clock the companion's log aligns on."""
        self._truth_file.row(self.t_s, self.truth, self.wind, not self.truth.landed and not self.emergency,
                             self.control_state.name.lower(), self.battery_pct)

    def _input(self, handle, argument) -> None:
        """A datagram on either port: handled now, or in lockstep at the next step boundary (unless the Wi-Fi
        is cut then: counted for the lockstep, and lost)."""
        self.received.add()
        if self._inputs is not None:
            self._inputs.append((handle, argument))
        else:
            self._deliver(handle, argument)

    def _deliver(self, handle, argument) -> None:
        if self.wifi_cut:
            self.datagrams_lost += 1
        else:
            handle(argument)

    def _fault_now(self, kind: FaultKind) -> bool:
        return self.scenario is not None and bool(self.scenario.faults) and \
            self.scenario.fault(kind, self.t_s) is not None

    @property
    def wifi_cut(self) -> bool:
        return self._fault_now(FaultKind.LINK_CUT)

    def _on_navdata_trigger(self, data: bytes, addr) -> None:
        self._input(self._take_trigger, addr)

    def _take_trigger(self, addr) -> None:
        self.client = addr

    def _on_at(self, data: bytes, addr) -> None:
        self._input(self._handle_at, data)

    def _handle_at(self, data: bytes) -> None:
        commands, problems = parse_datagram(data)
        self.problems += len(problems)
        for command in commands:
            if self.gate.accept(command):
                self.last_command_s = self.t_s
                self.commands_run += 1
                self._run(command)

    def _run(self, c) -> None:
        try:
            if c.name == "REF" and c.args:
                bits = c.args[0]
                self.takeoff_bit = bool(bits & REF_TAKEOFF)
                emergency_bit = bool(bits & REF_EMERGENCY)
                if emergency_bit and not self._emergency_bit:   # a rising bit 8 toggles
                    self.emergency = not self.emergency
                    if self.emergency:
                        log.warning("emergency: motors cut")
                        self.control_state = ControlState.LANDED if self.truth.landed else ControlState.DEFAULT
                self._emergency_bit = emergency_bit
            elif c.name in ("PCMD", "PCMD_MAG") and len(c.args) >= 5:
                self.pcmd = (c.args[0], *(max(-1.0, min(1.0, c.float_arg(i))) for i in range(1, 5)))
                if not all(math.isfinite(v) for v in self.pcmd[1:]):
                    self.pcmd = (0, 0.0, 0.0, 0.0, 0.0)
            elif c.name == "CONFIG" and len(c.args) == 2 and all(isinstance(a, str) for a in c.args):
                key, value = c.args
                if key == "general:navdata_demo" and self._fault_now(FaultKind.NAVDATA_DEMO_ONLY):
                    value = "TRUE"   # acknowledged, not taken
                if self.config.apply(key, value):
                    self.ack = True
            elif c.name == "CTRL" and c.args[:1] == (5,):
                self.ack = False
            elif c.name == "COMWDG":
                self.com_watchdog = False
            elif c.name == "FTRIM":
                pass   # accepted on the ground only; nothing to trim in the simulation
        except (IndexError, ValueError) as exc:   # a command with the wrong arguments is ignored, as the drone does
            self.problems += 1
            log.debug("AT*%s ignored: %s", c.name, exc)

    # ---- flight -----------------------------------------------------------------------------------------
    @property
    def height_m(self) -> float:
        return -float(self.truth.position_ned_m[2])

    def _body_velocity(self) -> np.ndarray:
        yaw = self.truth.yaw_rad
        c, s = math.cos(yaw), math.sin(yaw)
        vn, ve = self.truth.velocity_ned_m_s[:2]
        return np.array([c * vn + s * ve, -s * vn + c * ve])

    def _odometry(self) -> np.ndarray:
        """The drone's velocity estimate (forward, right): the truth with the scenario's scale error, bias, drift
        and white noise (as the MAVLink SITL's odometry, sitl/server.py)."""
        velocity = self._body_velocity()
        if self.scenario is not None:
            od = self.scenario.odometry
            velocity = velocity * (1.0 + od.scale_error_pct / 100.0) + np.array(od.bias_frd_m_s) + self.velocity_drift
        return velocity + self.velocity_noise_m_s * self.rng.standard_normal(2)

    def _command(self) -> VehicleCommand | None:
        cfg = self.config
        flying = self.control_state in (ControlState.FLYING, ControlState.HOVERING)
        if self.emergency or self.control_state is ControlState.LANDED and not self.takeoff_bit:
            return None
        brake = -HOVER_BRAKE_RAD_PER_M_S * self._body_velocity()     # the drone's own hover
        hover = VehicleCommand(roll_rad=float(brake[1]), pitch_rad=float(-brake[0]), yaw_rate_rad_s=0.0,
                               velocity_down_m_s=0.0)
        if self.control_state is ControlState.TAKING_OFF:
            return VehicleCommand(roll_rad=hover.roll_rad, pitch_rad=hover.pitch_rad, yaw_rate_rad_s=0.0,
                                  velocity_down_m_s=-TAKEOFF_CLIMB_M_S)
        if self.control_state is ControlState.LANDING:
            return VehicleCommand(roll_rad=hover.roll_rad, pitch_rad=hover.pitch_rad, yaw_rate_rad_s=0.0,
                                  velocity_down_m_s=LANDING_DESCENT_M_S)
        flag, roll, pitch, gaz, yaw = self.pcmd
        if not flying or not flag & 1 or self.com_lost:
            return hover
        climb = gaz * cfg.control_vz_max_m_s
        if self.height_m >= cfg.altitude_max_m and climb > 0.0:
            climb = 0.0
        return VehicleCommand(roll_rad=roll * cfg.euler_angle_max_rad, pitch_rad=pitch * cfg.euler_angle_max_rad,
                              yaw_rate_rad_s=yaw * cfg.control_yaw_rad_s, velocity_down_m_s=-climb)

    def _update_state(self) -> None:
        since = None if self.last_command_s is None else self.t_s - self.last_command_s
        if since is not None and since > WATCHDOG_BIT_S:
            self.com_watchdog = True
        self.com_lost = since is not None and since > self.config.com_watchdog_s
        state = self.control_state
        if self.emergency:
            if self.truth.landed:
                self.control_state = ControlState.LANDED
            return
        if state is ControlState.LANDED and self.takeoff_bit and not self.com_lost:
            self.control_state = ControlState.TAKING_OFF
        elif state is ControlState.TAKING_OFF and self.height_m >= TAKEOFF_HEIGHT_M:
            self.control_state = ControlState.HOVERING
        elif state in (ControlState.TAKING_OFF, ControlState.FLYING, ControlState.HOVERING) and not self.takeoff_bit:
            self.control_state = ControlState.LANDING
        elif state is ControlState.LANDING and self.truth.landed:
            self.control_state = ControlState.LANDED
        elif state in (ControlState.FLYING, ControlState.HOVERING):
            moving = self.pcmd[0] & 1 and not self.com_lost
            self.control_state = ControlState.FLYING if moving else ControlState.HOVERING
        self.minor = LOST_COM_MINOR if self.com_lost and self.control_state is ControlState.HOVERING else 0

    def _weather(self) -> None:
        """The scenario's gusts (Ornstein-Uhlenbeck, as sitl/server.py) and its odometry's slow drift."""
        if self.scenario is None:
            return
        w, od = self.scenario.wind, self.scenario.odometry
        if w.gust_std_m_s > 0.0:
            self.gust = ou_step(self.gust, self.rng, TICK_S, w.gust_std_m_s, w.gust_tau_s)
        self.wind = self.mean_wind + np.array([self.gust[0], self.gust[1], 0.0])
        if od.drift_std_m_s > 0.0:
            self.velocity_drift = ou_step(self.velocity_drift, self.rng, TICK_S, od.drift_std_m_s, od.drift_tau_s)
        self.attitude_error.step(TICK_S)

    def tick(self) -> None:
        """One 5 ms step: the drone's state machine, its inner loops, the physics, then navdata."""
        if not self.emergency and not self.truth.landed and self._fault_now(FaultKind.EMERGENCY):
            log.warning("emergency (the scenario's fault): motors cut in flight")
            self.emergency = True
            self.control_state = ControlState.DEFAULT
        self._weather()
        self._update_state()
        command = self._command()
        if command is None:   # motors off: the vehicle falls or rests
            command = VehicleCommand(roll_rad=0.0, pitch_rad=0.0, yaw_rate_rad_s=0.0, thrust_norm=0.0)
        self._before = self.truth
        self.truth = step(self.truth, command, self.params, TICK_S, self.wind)
        if not self.truth.landed:
            self.battery_pct = max(self.battery_pct - TICK_S / 7.2, 0.0)   # ~12 min of flight
        self.t_s += TICK_S
        self._ticks += 1
        if self._truth_file is not None and self._ticks % 2 == 0:
            self._write_truth()
        self._send_navdata()
        self._send_frame()

    def _send_frame(self) -> None:
        """The video port's next frame when one is due (the profile's camera rate), unless the Wi-Fi is cut."""
        if self.camera is None or self.t_s + 1e-9 < self._next_frame_s:
            return
        self._next_frame_s += 1.0 / self.profile.camera.rate_hz
        if self.wifi_cut:
            return
        self.camera.send(self.t_s, self.truth, euler_rates(self._before, self.truth, TICK_S),
                         floor=self.config.video_channel == 1)

    def state_bits(self) -> State:
        bits = State.ALTITUDE_CONTROL | State.CAMERA_READY | State.PIC_VERSION_OK | State.ATCODEC_THREAD | \
            State.NAVDATA_THREAD | State.VIDEO_THREAD | State.ACQUISITION_THREAD
        if not self.truth.landed and not self.emergency:
            bits |= State.FLYING
        if self.config.navdata_demo is None:
            bits |= State.NAVDATA_BOOTSTRAP | State.NAVDATA_DEMO
        elif self.config.navdata_demo:
            bits |= State.NAVDATA_DEMO
        for flag, on in ((State.COMMAND_ACK, self.ack), (State.COM_WATCHDOG, self.com_watchdog),
                         (State.COM_LOST, self.com_lost), (State.EMERGENCY, self.emergency),
                         (State.BATTERY_LOW, self.battery_pct < 20.0)):
            if on:
                bits |= flag
        return bits

    def _send_navdata(self) -> None:
        if self.client is None or self._nav is None or self.wifi_cut:
            return
        demo_mode = self.config.navdata_demo is not False
        if demo_mode and self._ticks % DEMO_EVERY:
            return
        self.sequence += 1
        options = []
        if self.config.navdata_demo is not None:
            velocity = self._odometry()
            below = self.height_m <= ULTRASOUND_MAX_M
            height = self.height_m + (self.height_noise_m if below else self.pressure_noise_m) * \
                self.rng.standard_normal()
            roll, pitch, yaw = self.attitude_error.reported(self.truth.roll_rad, self.truth.pitch_rad,
                                                            self.truth.yaw_rad)
            t = self.truth
            options.append((Tag.DEMO, encode_demo(int(self.control_state), self.minor, round(self.battery_pct),
                                                  pitch, roll, yaw,
                                                  max(height, 0.0) if below else 0.0,
                                                  (float(velocity[0]), float(velocity[1]), 0.0))))
            if demo_mode:
                options.append((Tag.VISION_DETECT, bytes(324)))
            else:
                options += [(Tag.TIME, encode_time(self.t_s)),
                            (Tag.RAW_MEASURES, encode_raw_measures(round(11000 + 16 * self.battery_pct), below,
                                                                   round(max(height, 0.0) * 1e3) if below else 0)),
                            (Tag.KALMAN_PRESSURE, encode_kalman_pressure(101325.0, float(height),
                                                                         float(-t.velocity_ned_m_s[2])))]
        packet = encode_packet(int(self.state_bits()), self.sequence, options)
        self._nav.sendto(packet, self.client)
        self.navdata_sent += 1

    async def run_lockstep(self, connection: str, duration_s: float | None = None) -> None:
        """Step in lockstep with one companion (companion/lockstep.py) instead of pacing: 10 ms steps (two
        ticks), each announced with the navdata packets sent so far; the companion's datagrams (AT commands,
        the navdata trigger) are taken at the step boundary after its DONE has counted them, so the same seed
        gives the same flight whatever the machine's load. Ends when the companion leaves; with the drone still in
        the air (its motors cut and falling, or hovering on its own watchdog), it runs on paced at ``speedup``
        until it is down, as a real one would."""
        server = LockstepServer(connection)
        self._inputs = deque()
        if self.camera is not None:
            self.camera.lockstep = True   # every frame written: the companion reads them all
        await server.accept()
        waiting = False
        try:
            while duration_s is None or self.t_s < duration_s:
                self.tick()
                self.tick()
                if waiting and not await server.done(self.received):
                    break
                while self._inputs:
                    self._deliver(*self._inputs.popleft())
                server.announce(self.t_s, self.navdata_sent, self.camera.frames_sent if self.camera is not None else 0)
                waiting = True
            else:
                return
        finally:
            server.close()
        if not self.truth.landed:
            log.warning("lockstep: the companion left at t=%.2f s with the drone in the air: running on at %gx real "
                        "time until it is down", self.t_s, self.speedup)
            self._inputs = None
            await self.run(duration_s, until=lambda: self.truth.landed)
            if self._truth_file is not None:
                self._write_truth()   # the state it came to rest in (rows are written every other tick)

    async def run(self, duration_s: float | None = None, until=None) -> None:
        """Paced at ``speedup`` on the wall clock, until ``duration_s`` (or ``until()``)."""
        loop = asyncio.get_running_loop()
        start, t0 = loop.time(), self.t_s
        while (duration_s is None or self.t_s < duration_s) and not (until is not None and until()):
            self.tick()
            delay = start + (self.t_s - t0) / self.speedup - loop.time()
            await asyncio.sleep(max(delay, 0.0))   # yields to the sockets even when late
