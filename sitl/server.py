"""The SITL process: physics + sensors + the simulated autopilot, speaking MAVLink on one or more links.

Time: simulated time advances in fixed ticks of ``1 / TICK_HZ`` with ``physics_rate_hz`` integration
substeps; the clock paces it at ``speedup`` times real time. ``time_boot_ms`` in every message is
the autopilot's time since power-on: simulated time plus the boot offset (a warm start begins
``WARM_BOOT_S`` after power-on). Ground truth (never sent over MAVLink) is written to
``truth.csv`` when a path is given, one row per tick, stamped with the autopilot's time since power-on
(the ``time_boot_ms`` base), as the camera frames are.

What goes out, and in which units and frames, is the autopilot personality's (``sitl/personalities/``,
from recordings of a real ArduCopter and a real PX4): ArduPilot streams nothing but HEARTBEAT until
asked, DENIES ODOMETRY with "No ap_message for mavlink id (331)", sends LOCAL_POSITION_NED only
while its EKF has a position, and a barometer above mean sea level once it has an origin; PX4
streams its onboard set unasked, ODOMETRY in LOCAL_NED, pressure_alt above mean sea level, local z
+0.47 m on the ground, and says why it refuses as EVENT messages. What the autopilot's own
estimate gets wrong (noise, drift, bias, scale) is the scenario's ``odometry`` section.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import struct
import time
from pathlib import Path

import numpy as np

from companion.clock import RealClock
from companion.geometry import euler_rates_to_body as body_rates_of_euler
from companion.lockstep import LockstepServer, Tally
from drivers.mavlink.conventions import (AUTOPILOT_COMPONENT_ID, FlightMode, custom_from_set_mode_params,
                                         euler_to_quaternion, mavlink, mode_from_custom, mode_to_custom, statustexts)
from drivers.mavlink.link import MavlinkLink
from drivers.mavlink.px4_events import (CURRENT_EVENT_SEQUENCE_ID, Px4Event, catalog, encode_current_sequence,
                                        encode_event)
from profiles.schema import Profile
from sitl.autopilot import WARM_BOOT_S, Refused, SimAutopilot
from sitl.personalities import DEFAULT_POSITION, personality, px4 as px4_data
from sitl.personalities.base import PositionSource, Reporting
from sitl.scenario import BootState, FaultKind, PositionSourceSetting
from sitl.camera import CameraServer
from sitl.dynamics import VehicleParams, VehicleState, rotation_body_to_ned, step
from sitl.scenario import Scenario
from sitl.truth import TruthLog

log = logging.getLogger("companion.sitl")

TICK_HZ = 100.0
PRESSURE_FIELDS = (1 << 9) | (1 << 10) | (1 << 11)   # HIGHRES_IMU abs_pressure, diff_pressure, pressure_alt bits
M = mavlink
FULL_CELL_V, EMPTY_CELL_V, CELLS = 4.2, 3.5, 4


def malformed_packet(rng: np.random.Generator, frame: bytes) -> bytes:
    """One malformed MAVLink datagram (mavlink_flood), of the kinds a noisy radio or a broken sender makes: noise;
    a real frame (``frame``, MAVLink 2) with a payload byte flipped (bad CRC); a header promising 255 bytes with
    a few behind it (truncated); a frame of a message id no dialect has; a frame with an unknown incompatibility
    flag."""
    kind = int(rng.integers(5))
    if kind == 0:
        return rng.bytes(int(rng.integers(1, 300)))
    if kind == 1:
        buf = bytearray(frame)
        buf[10 + int(rng.integers(len(frame) - 12))] ^= 0xFF
        return bytes(buf)
    if kind == 2:
        return bytes([0xFD, 255, 0, 0, 0, 1, 1]) + rng.bytes(int(rng.integers(0, 40)))
    if kind == 3:
        payload = rng.bytes(int(rng.integers(1, 60)))
        return bytes([0xFD, len(payload), 0, 0, 0, 1, 1, 0xEF, 0xBE, 0xAD]) + payload + rng.bytes(2)
    buf = bytearray(frame)
    buf[2] |= 0x80
    return bytes(buf)


def deliverable(buf: bytes) -> int:
    """How many messages a MAVLink parser delivers from the datagram ``buf`` (not BAD_DATA): frames of an id the
    dialect does not know carry no checkable CRC and come through as MAVLink_unknown."""
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    try:
        return sum(m.get_type() != "BAD_DATA" for m in parser.parse_buffer(buf) or [])
    except mavlink.MAVError:
        return 0


def ou_step(value: np.ndarray, rng: np.random.Generator, dt_s: float, std: float, tau_s: float) -> np.ndarray:
    """Exact discretisation of an Ornstein-Uhlenbeck process with stationary std ``std``."""
    a = math.exp(-dt_s / tau_s)
    return value * a + std * math.sqrt(1.0 - a * a) * rng.standard_normal(value.shape)


class AttitudeError:
    """The error of the attitude an autopilot reports (scenario.imu), as the recorded logs show it: a slowly
    varying error with the stationary std ``attitude_error_deg`` and correlation time ``attitude_error_tau_s``,
    smooth (white noise through two first-order lags, so that the attitude's change between two samples still
    follows the gyro: in tests/data/px4-sih-sitl and tests/data/ardupilot-copter-sitl successive ATTITUDE
    samples differ from their own rates times dt by 0.3-0.6 and 0.05 mrad RMS), and white noise of
    ``attitude_noise_deg`` on each sample. Measured in those logs against the simulators' truth
    (HIL_STATE_QUATERNION, SIMSTATE): PX4 SIH 0.85 deg with 4-10 s, ArduCopter SITL 0.05-0.07 deg with about
    10 s (roll and pitch; docs/sitl.md)."""

    def __init__(self, imu, rng: np.random.Generator):
        self.imu, self.rng = imu, rng
        self._drive = np.zeros(3)   # the first lag's output (std sqrt(2) times the error's)
        self.error_rad = np.zeros(3)   # roll, pitch, yaw

    def step(self, dt_s: float) -> None:
        std, tau = self.imu.attitude_error_rad, self.imu.attitude_error_tau_s
        if std > 0.0:
            self._drive = ou_step(self._drive, self.rng, dt_s, std * math.sqrt(2.0), tau)
            self.error_rad = self.error_rad + (self._drive - self.error_rad) * (1.0 - math.exp(-dt_s / tau))

    def reported(self, roll_rad: float, pitch_rad: float, yaw_rad: float) -> tuple[float, float, float]:
        """The attitude as reported: the truth, the slow error and one sample's white noise (always drawn, so
        that a scenario without attitude noise draws the same random numbers as before)."""
        white = self.imu.attitude_noise_rad * self.rng.standard_normal(3)
        e = self.error_rad
        return (roll_rad + float(e[0] + white[0]), pitch_rad + float(e[1] + white[1]),
                math.remainder(yaw_rad + float(e[2] + white[2]), 2 * math.pi))


def euler_rates(before: VehicleState, after: VehicleState, dt_s: float) -> tuple[float, float, float]:
    """Rates of change of the ZYX Euler angles (roll, pitch, yaw) over ``dt_s``."""
    return ((after.roll_rad - before.roll_rad) / dt_s, (after.pitch_rad - before.pitch_rad) / dt_s,
            math.remainder(after.yaw_rad - before.yaw_rad, 2 * math.pi) / dt_s)


def euler_rates_to_body(before: VehicleState, after: VehicleState, dt_s: float) -> np.ndarray:
    """Body rates (p, q, r) from the change of the ZYX Euler angles over ``dt_s``."""
    return np.array(body_rates_of_euler(after.roll_rad, after.pitch_rad, *euler_rates(before, after, dt_s)))


class Sitl:
    def __init__(self, profile: Profile, scenario: Scenario, connections: list[str], speedup: float | None = None,
                 truth_path: Path | None = None, system_id: int = 1, camera_connection: str | None = None,
                 lockstep_connection: str | None = None):
        """``speedup``: paced, simulated seconds per wall second (default 1); in lockstep, the most it may go
        (default: as fast as the companion and this process can go)."""
        self.profile, self.scenario, self.sim = profile, scenario, profile.sim
        self.personality = personality(self.sim.autopilot)
        self.params = VehicleParams.from_sim(profile.sim, scenario.payload_kg)
        setting = scenario.autopilot.position
        source = DEFAULT_POSITION[self.sim.autopilot] if setting is PositionSourceSetting.DEFAULT \
            else PositionSource(setting.value)
        unknown = [p.name for p in self.sim.autopilot_params if p.name not in self.personality.parameters]
        if unknown:
            raise ValueError(f"sim.autopilot_params: {', '.join(unknown)} not among the {self.personality.name} "
                             f"parameters the SITL simulates ({', '.join(sorted(self.personality.parameters))})")
        self.autopilot = SimAutopilot(self.personality, profile.sim, source,
                                      WARM_BOOT_S if scenario.autopilot.boot is BootState.WARM else 0.0,
                                      {p.name: p.value for p in self.sim.autopilot_params})
        self.kind = self.personality.mav_autopilot
        self.connections = connections
        self.system_id = system_id
        self.clock = RealClock(speedup or 1.0)
        self.lockstep_max_speedup = speedup   # None: unbounded
        self.truth_path = truth_path
        self.rng = np.random.default_rng(scenario.seed)
        self.attitude_error = AttitudeError(scenario.imu, self.rng)
        start = np.array(scenario.start_ned_m, dtype=float)
        self.truth = VehicleState(position_ned_m=start, velocity_ned_m_s=np.zeros(3), yaw_rad=scenario.start_yaw_rad,
                                  landed=start[2] >= 0.0)
        self.gust = np.zeros(2)
        self._pilot_took_over = False   # the scenario's pilot_takeover fault, applied once
        self.wind = np.array(scenario.wind.mean_ned_m_s, dtype=float)
        self.energy_used_wh = (1.0 - scenario.battery_initial_pct / 100.0) * self.sim.battery_capacity_wh
        self.t_s = 0.0
        self.body_rates = np.zeros(3)  # true body rates p, q, r at the end of the tick (the gyro's truth)
        self._euler_rates = (0.0, 0.0, 0.0)
        self.links: list[MavlinkLink] = []
        # message id -> period (s); <= 0 disables. HEARTBEAT always; the rest as the personality streams them
        self.intervals_s = {M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
                            **{mid: 1.0 / hz for mid, hz in self.personality.unasked_hz.items()}}
        self._next_send_s: dict[int, float] = {}
        self.achieved_speedup = 0.0
        self.setpoints_received = 0
        # the autopilot's own estimate as it reports it (its errors: scenario.odometry)
        self.velocity_drift = np.zeros(2)
        self.estimated_ne_m = start[:2].copy()
        self.position_noise = np.zeros(2)
        self._highres_cycle = 0
        self._reported_checks: tuple | None = None
        self._event_sequence = 0
        self._boot_texts_sent = 0
        self.camera_connection = camera_connection
        self.lockstep_connection = lockstep_connection
        self.handled = [Tally() for _ in connections]   # messages handled per link (lockstep waits on the first)
        self._stuck_distance = None    # rangefinder_stuck: the reading repeated
        self._flood_rng = np.random.default_rng(scenario.seed + 2)   # mavlink_flood: its own stream of garbage
        self.camera = CameraServer(profile, scenario, camera_connection, self._fault, self._flood_rng,
                                   lockstep=bool(lockstep_connection)) if camera_connection else None
        self._next_frame_s = 0.0
        self._flood_due = 0.0          # packets owed (the rate is per second, the ticks 10 ms)
        self.malformed_sent = 0

    def _fault(self, kind: FaultKind):
        """The scenario's fault of this kind active now (None: none)."""
        return self.scenario.fault(kind, self.t_s) if self.scenario.faults else None

    @property
    def boot_s(self) -> float:
        return self.autopilot.boot_s(self.t_s)

    # ---- running --------------------------------------------------------------------------------
    async def run(self, duration_s: float | None = None, ready: asyncio.Event | None = None) -> None:
        for connection in self.connections:
            link = MavlinkLink(connection, self.system_id, AUTOPILOT_COMPONENT_ID)
            await link.open()
            self.links.append(link)
        if self.camera is not None:
            await self.camera.open()
            log.info("camera %dx%d at %g Hz on %s (floor %s)", self.profile.camera.width_px,
                     self.profile.camera.height_px, self.profile.camera.rate_hz, self.camera_connection,
                     self.scenario.camera.floor.value)
        writer = TruthLog(self.truth_path) if self.truth_path else None
        ap = self.autopilot
        log.info("SITL %s as %s (%s start, position from %s) on %s, speedup %g", self.profile.name,
                 self.personality.banner, self.scenario.autopilot.boot.value, ap.position_source.value,
                 ", ".join(self.connections), self.clock.speedup)
        self._skip_past_boot_texts()
        if ready is not None:
            ready.set()
        try:
            async with asyncio.TaskGroup() as tg:
                for link in self.links:
                    tg.create_task(self._receive(link))
                if self.lockstep_connection:
                    await self._run_lockstep(duration_s, writer)
                else:
                    await self._run_paced(duration_s, writer)
                raise _Done
        except* _Done:
            pass
        finally:
            if writer:
                writer.close()
            for link in self.links:
                link.close()
            if self.camera is not None:
                self.camera.close()

    def _step(self, writer) -> None:
        """One tick: physics, truth row, telemetry (one datagram per link), camera frame."""
        self._tick(1.0 / TICK_HZ, max(1, round(self.scenario.physics_rate_hz / TICK_HZ)))
        if writer:
            self._write_truth(writer)
        if self._fault(FaultKind.LINK_CUT) is None:
            with contextlib.ExitStack() as batches:
                for link in self.links:
                    batches.enter_context(link.batch())
                self._say_what_happened()
                self._publish()
            if (flood := self._fault(FaultKind.MAVLINK_FLOOD)) is not None:
                self._flood(flood.value / TICK_HZ)
        if self.camera is not None and self.t_s + 1e-9 >= self._next_frame_s:
            self._next_frame_s += 1.0 / self.profile.camera.rate_hz
            self.camera.send(self.boot_s, self.truth, self._euler_rates)

    async def _run_paced(self, duration_s: float | None, writer, until=None) -> None:
        """Real-time pacing at ``speedup``: for tools that do not speak the lockstep protocol. From the current
        simulated time, until ``duration_s`` or ``until()``."""
        tick_s = 1.0 / TICK_HZ
        wall0, t0 = self.clock.now_s(), self.t_s
        behind_warned = False
        while (duration_s is None or self.t_s < duration_s) and not (until is not None and until()):
            await self.clock.sleep_until(wall0 + self.t_s - t0 + tick_s)   # yields to I/O even when late
            lag = self.clock.now_s() - wall0 - (self.t_s - t0)
            if lag > 0.5 and not behind_warned:
                log.warning("SITL running slower than speedup %g (%.2f s behind)", self.clock.speedup, lag)
                behind_warned = True
            self._step(writer)
            elapsed = self.clock.now_s() - wall0
            self.achieved_speedup = self.clock.speedup * (self.t_s - t0) / elapsed if elapsed > 0 else 0.0

    async def _run_lockstep(self, duration_s: float | None, writer) -> None:
        """Lockstep (companion/lockstep.py): each STEP waits for the companion's DONE of the previous one, and for
        every MAVLink message it says it sent; as fast as the two can go."""
        server = LockstepServer(self.lockstep_connection)
        await server.accept()
        if self.camera is not None:
            while not self.camera.clients:   # its frames count from the first tick
                await asyncio.sleep(0.01)
        link = self.links[0]
        wall0 = pace0 = time.monotonic()
        waiting = False   # the companion is working on the previous step
        try:
            while duration_s is None or self.t_s < duration_s:
                # Pipelined: this tick is integrated while the companion works on the previous step; what it
                # sent for that step is handled at the end of this tick, so it acts on the next one (a fixed
                # 10 ms transport delay, as over a real link).
                self._step(writer)
                if waiting and not await server.done(self.handled[0]):
                    log.info("lockstep: the companion left at t=%.2f s", self.t_s)
                    break
                server.announce(self.t_s, link.sent, self.frames_written)
                waiting = True
                if self.lockstep_max_speedup is not None:   # never ahead of the cap; behind it, never catches up
                    ahead_s = pace0 + self.t_s / self.lockstep_max_speedup - time.monotonic()
                    if ahead_s > 0.0:
                        await asyncio.sleep(ahead_s)
                    else:
                        pace0 -= ahead_s
                self.achieved_speedup = self.t_s / max(time.monotonic() - wall0, 1e-9)
            else:
                return
        finally:
            server.close()
        if self._at_rest():
            return
        # A real vehicle flies on when its companion computer dies: the autopilot's own failsafe decides (PX4's
        # COM_OBL_RC_ACT, ArduPilot's GUID_TIMEOUT), paced on the wall clock, until it is down and disarmed.
        log.warning("lockstep: the companion left at t=%.2f s with the vehicle in the air: running on at %gx real "
                    "time until it is landed and disarmed (the autopilot's failsafe decides)", self.t_s,
                    self.clock.speedup)
        await self._run_paced(duration_s, writer, until=self._at_rest)

    def _flood(self, packets: float) -> None:
        """mavlink_flood: this tick's share of malformed packets, one datagram each, on every link (after the
        tick's telemetry; not frames of the link: not logged, and counted as sent only for what a parser will
        deliver from them, for the lockstep)."""
        self._flood_due += packets
        while self._flood_due >= 1.0:
            self._flood_due -= 1.0
            buf = malformed_packet(self._flood_rng, self.heartbeat().pack(self.links[0].mav))
            delivered = deliverable(buf)   # in lockstep the companion counts what its parser delivers
            for link in self.links:
                link.inject(buf, frames=delivered)
            self.malformed_sent += 1

    def _at_rest(self) -> bool:
        return self.truth.landed and not self.autopilot.armed

    async def _receive(self, link: MavlinkLink) -> None:
        index = self.links.index(link)
        while True:
            msg = await link.recv()
            try:
                if self._fault(FaultKind.LINK_CUT) is None:
                    self.handle(msg, link)
            except Exception:  # a bad message must never stop the vehicle
                log.exception("error handling %s", msg.get_type())
            self.handled[index].add()

    # ---- the down-facing camera (sitl/camera.py) ----------------------------------------------------
    @property
    def frames_sent(self) -> int:
        return self.camera.frames_sent if self.camera is not None else 0

    @property
    def frames_written(self) -> int:
        return self.camera.frames_written if self.camera is not None else 0

    @property
    def frames_dropped(self) -> int:
        return self.camera.frames_dropped if self.camera is not None else 0

    # ---- physics and sensors --------------------------------------------------------------------
    def _tick(self, tick_s: float, substeps: int) -> None:
        ap, dt = self.autopilot, tick_s / substeps
        w = self.scenario.wind
        if w.gust_std_m_s > 0.0:
            self.gust = ou_step(self.gust, self.rng, tick_s, w.gust_std_m_s, w.gust_tau_s)
        self.wind = np.array(w.mean_ned_m_s, dtype=float) + np.array([self.gust[0], self.gust[1], 0.0])
        if (gust := self._fault(FaultKind.WIND_GUST)) is not None:
            self.wind = self.wind + np.array([gust.value, 0.0, 0.0])
        if self._fault(FaultKind.PILOT_TAKEOVER) is not None and not self._pilot_took_over and ap.armed:
            self._pilot_took_over = True   # once: the switch is flipped, the pilot has the vehicle from now on
            ap.set_mode(FlightMode.POSITION, self.truth, self.t_s)
        command = ap.command(self.truth, self.t_s)
        for _ in range(substeps):
            before = self.truth
            self.truth = step(self.truth, command, self.params, dt, self.wind)
        # over the last substep: ~instantaneous rates for the gyro and the camera's motion blur
        self._euler_rates = euler_rates(before, self.truth, dt)
        self.body_rates = euler_rates_to_body(before, self.truth, dt)
        if ap.armed:
            ratio = max(self.truth.thrust_norm, 0.0) / self.sim.hover_thrust_norm
            self.energy_used_wh += self.sim.hover_power_w * ratio ** 1.5 * tick_s / 3600.0
        self.t_s += tick_s
        self._update_estimate(tick_s)

    # ---- what the autopilot says ----------------------------------------------------------------------
    def _skip_past_boot_texts(self) -> None:
        """A warm start: the boot messages were sent long before the companion connected."""
        texts = self.personality.boot_texts
        while self._boot_texts_sent < len(texts) and texts[self._boot_texts_sent][0] <= self.boot_s:
            self._boot_texts_sent += 1

    def _say_what_happened(self) -> None:
        ap, p = self.autopilot, self.personality
        texts = p.boot_texts
        while self._boot_texts_sent < len(texts) and texts[self._boot_texts_sent][0] <= self.boot_s:
            _, text, source = texts[self._boot_texts_sent]
            self._boot_texts_sent += 1
            if source is None or source is ap.position_source:
                ap.texts.append((M.MAV_SEVERITY_INFO, text))
        for line in ap.log:
            log.info("t=%.2f s: %s", self.t_s, line)
        ap.log.clear()
        if p.reporting is Reporting.STATUSTEXT:
            for severity, text in ap.texts:
                self.statustext(text, severity)
        ap.texts.clear()
        if p.reporting is Reporting.EVENTS:
            checks = tuple(ap.failing_checks(self.t_s))
            if checks != self._reported_checks:   # PX4 reports its checks whenever they change
                self._reported_checks = checks
                ap.events.extend([("commander_arming_check_summary", px4_data.REPORT_LEVELS, self._summary_args(checks)),
                                  *checks,
                                  ("commander_health_summary", px4_data.REPORT_LEVELS, px4_data.HEALTH_SUMMARY_ARGS)])
            for name, levels, args in ap.events:
                self._send_event(name, levels, args)
        ap.events.clear()

    @staticmethod
    def _summary_args(checks) -> bytes:
        """A summary event: chunk 0, error/warning components, and the mode groups that can arm and run."""
        blocked = 0
        for _, levels, args in checks:
            if levels & 0x0F <= 3:
                blocked |= int.from_bytes(args[:4], "little")
        can = (~blocked) & 0xFFFFFFFF
        return bytes([0]) + (0).to_bytes(4, "little") + (0x8000).to_bytes(4, "little") + \
            can.to_bytes(4, "little") + can.to_bytes(4, "little")

    def _send_event(self, name: str, levels: int, args: bytes) -> None:
        event = Px4Event(catalog().find(name).event_id, int(self.boot_s * 1000), self._event_sequence, levels, args,
                         self.system_id, AUTOPILOT_COMPONENT_ID)
        self._event_sequence = (self._event_sequence + 1) % 65536
        log.info("t=%.2f s: event %s", self.t_s, catalog().describe(event))
        for link in self.links:
            link.send_frame(lambda seq: encode_event(event, seq))

    # ---- the autopilot's own estimate, as it reports it -------------------------------------------
    def _update_estimate(self, tick_s: float) -> None:
        """Its velocity error drifts (Ornstein-Uhlenbeck, scenario.odometry); with flow its position is the
        integral of its velocity estimate (relative aiding drifts); with GPS it is the truth plus noise."""
        od = self.scenario.odometry
        if od.drift_std_m_s > 0.0:
            self.velocity_drift = ou_step(self.velocity_drift, self.rng, tick_s, od.drift_std_m_s, od.drift_tau_s)
        self.attitude_error.step(tick_s)
        if self.autopilot.position_source is PositionSource.FLOW:
            self.estimated_ne_m = self.estimated_ne_m + self.estimated_velocity_ned()[:2] * tick_s

    def estimated_velocity_ned(self) -> np.ndarray:
        """The autopilot's velocity estimate: truth with the scenario's scale error and bias (body axes),
        slow drift and white noise."""
        t, od = self.truth, self.scenario.odometry
        rot = rotation_body_to_ned(t.roll_rad, t.pitch_rad, t.yaw_rad)
        body = rot.T @ t.velocity_ned_m_s
        body[:2] = body[:2] * (1.0 + od.scale_error_pct / 100.0) + np.array(od.bias_frd_m_s) + self.velocity_drift
        velocity = rot @ body
        if (glitch := self._fault(FaultKind.ODOMETRY_GLITCH)) is not None:
            velocity = velocity + np.array([glitch.value, 0.0, 0.0])
        return velocity

    def estimated_position_ned(self, velocity_noise: np.ndarray) -> np.ndarray:
        ap, t = self.autopilot, self.truth
        if ap.position_source is PositionSource.FLOW:
            north, east = self.estimated_ne_m
        else:
            north, east = t.position_ned_m[:2] + self.scenario.autopilot.position_noise_m * self.rng.standard_normal(2)
        return np.array([north, east, t.position_ned_m[2] + self.personality.local_z_ground_offset_m])

    @property
    def battery_fraction(self) -> float:
        return max(0.0, 1.0 - self.energy_used_wh / self.sim.battery_capacity_wh)

    @property
    def reported_battery_pct(self) -> int:
        """What the autopilot says is left (battery_remaining): the charge, or the scenario's battery_drop."""
        drop = self._fault(FaultKind.BATTERY_DROP)
        return int(drop.value) if drop is not None else int(100 * self.battery_fraction)

    def _write_truth(self, writer: TruthLog) -> None:
        writer.row(self.boot_s, self.truth, self.wind, self.autopilot.armed, self.autopilot.mode.value,
                   100 * self.battery_fraction)

    def _due(self, message_id: int) -> bool:
        period = self.intervals_s.get(message_id, 0.0)
        next_s = self._next_send_s.get(message_id, 0.0)
        if period <= 0.0 or self.t_s + 1e-9 < next_s:
            return False
        self._next_send_s[message_id] = max(next_s + period, self.t_s)
        return True

    def broadcast(self, msg) -> None:
        for link in self.links:
            link.send(msg)

    def statustext(self, text: str, severity: int = M.MAV_SEVERITY_INFO) -> None:
        for msg in statustexts(severity, text):
            self.broadcast(msg)

    def _publish(self) -> None:
        ap, p, t, sc, rng = self.autopilot, self.personality, self.truth, self.scenario, self.rng
        boot = self.boot_s
        boot_ms = int(boot * 1000)
        if boot >= p.heartbeat_from_s and self._due(M.MAVLINK_MSG_ID_HEARTBEAT):
            self.broadcast(self.heartbeat())
        if boot < p.streams_from_s:
            return
        if self._due(M.MAVLINK_MSG_ID_SYS_STATUS):
            sensors = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                       | M.MAV_SYS_STATUS_SENSOR_LASER_POSITION | M.MAV_SYS_STATUS_SENSOR_OPTICAL_FLOW)
            self.broadcast(M.MAVLink_sys_status_message(sensors, sensors, sensors, 200, int(self.voltage_v * 1000), -1,
                                                        self.reported_battery_pct, 0, 0, 0, 0, 0, 0))
        if self._due(M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE):
            self.broadcast(M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, self.landed_state()))
        if self._due(M.MAVLINK_MSG_ID_BATTERY_STATUS):
            cell_mv = int(self.voltage_v / CELLS * 1000)
            voltages = [cell_mv] * CELLS + [65535] * 6
            self.broadcast(M.MAVLink_battery_status_message(0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO,
                                                            32767, voltages, -1, -1,
                                                            int(self.energy_used_wh * 36.0), self.reported_battery_pct))
        if self._due(CURRENT_EVENT_SEQUENCE_ID) and p.reporting is Reporting.EVENTS:
            sequence = (self._event_sequence - 1) % 65536
            for link in self.links:
                link.send_frame(lambda seq: encode_current_sequence(sequence, seq, self.system_id))
        roll, pitch, yaw = self.attitude_error.reported(t.roll_rad, t.pitch_rad, t.yaw_rad)
        if self._fault(FaultKind.ATTITUDE_NAN) is not None:
            roll = math.nan
        elif (bad := self._fault(FaultKind.ATTITUDE_OUT_OF_RANGE)) is not None:
            roll = bad.value
        gyro = self.body_rates + sc.imu.gyro_noise_rad_s * rng.standard_normal(3)
        attitude_valid = ap.ready(self.t_s)
        if attitude_valid and self._due(M.MAVLINK_MSG_ID_ATTITUDE):
            self.broadcast(M.MAVLink_attitude_message(boot_ms, roll, pitch, yaw, *gyro))
        if attitude_valid and self._due(M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION):
            self.broadcast(M.MAVLink_attitude_quaternion_message(boot_ms, *euler_to_quaternion(roll, pitch, yaw), *gyro))
        if attitude_valid and self._due(M.MAVLINK_MSG_ID_ATTITUDE_TARGET):
            self.broadcast(self._attitude_target(boot_ms))
        rot = rotation_body_to_ned(t.roll_rad, t.pitch_rad, t.yaw_rad)
        if self._due(M.MAVLINK_MSG_ID_HIGHRES_IMU):
            self.broadcast(self._highres_imu(rot, gyro))
        rf = sc.rangefinder
        if rf.enabled and self._due(M.MAVLINK_MSG_ID_DISTANCE_SENSOR) and \
                self._fault(FaultKind.RANGEFINDER_DROPOUT) is None:
            tilt_cos = max(math.cos(t.roll_rad) * math.cos(t.pitch_rad), 0.3)
            distance = -t.position_ned_m[2] / tilt_cos + rf.noise_m * rng.standard_normal()
            if distance > rf.max_range_m:
                distance = rf.max_range_m + 1.0  # out of range, as sensors report it
            distance = max(distance, rf.min_range_m)
            if self._fault(FaultKind.RANGEFINDER_STUCK) is not None:
                if self._stuck_distance is None:
                    self._stuck_distance = distance
                distance = self._stuck_distance
            else:
                self._stuck_distance = None
            self.broadcast(M.MAVLink_distance_sensor_message(boot_ms, int(rf.min_range_m * 100), int(rf.max_range_m * 100),
                                                             int(round(distance * 100)), M.MAV_DISTANCE_SENSOR_LASER, 0,
                                                             M.MAV_SENSOR_ROTATION_PITCH_270, int(rf.noise_m ** 2 * 1e4) or 1))
        position_valid = ap.position_valid(self.t_s)
        local_due = self._due(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED) and position_valid
        odometry_due = p.odometry_frames is not None and self._due(M.MAVLINK_MSG_ID_ODOMETRY)
        if self._fault(FaultKind.ODOMETRY_DROPOUT) is not None:
            local_due = odometry_due = False
        if local_due or odometry_due:
            noise = sc.odometry.noise_m_s * rng.standard_normal(3)
            velocity = self.estimated_velocity_ned() + noise
            position = self.estimated_position_ned(noise)
            if local_due:
                self.broadcast(M.MAVLink_local_position_ned_message(boot_ms, *position, *velocity))
            if odometry_due:
                self.broadcast(self._odometry(position, velocity, (roll, pitch, yaw), gyro, position_valid))
        if self._due(M.MAVLINK_MSG_ID_EKF_STATUS_REPORT):
            self.broadcast(M.MAVLink_ekf_status_report_message(self._estimator_flags(), 0.1, 0.1, 0.1, 0.1, 0.1))
        if self._due(M.MAVLINK_MSG_ID_ESTIMATOR_STATUS):
            self.broadcast(M.MAVLink_estimator_status_message(int(boot * 1e6), self._estimator_flags(),
                                                              0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.0, 0.0))

    def _attitude_target(self, boot_ms: int):
        """PX4's ATTITUDE_TARGET (tests/data/px4-sih-sitl/README.md, "Attitude tracking"): in OFFBOARD the commanded
        q and thrust echoed exactly; in its own modes its controller's attitude and thrust (AUTO.LOITER: its
        hover-thrust estimate, 0.492 for a physical 0.490) -- here the simulated vehicle's own."""
        ap, t = self.autopilot, self.truth
        sp = ap.setpoint
        if ap.mode is FlightMode.OFFBOARD and sp is not None and sp.thrust_norm is not None:
            roll, pitch, yaw, thrust = sp.roll_rad, sp.pitch_rad, sp.yaw_rad if sp.yaw_rad is not None else t.yaw_rad, \
                sp.thrust_norm
        else:
            roll, pitch, yaw, thrust = t.roll_rad, t.pitch_rad, t.yaw_rad, t.thrust_norm
        ignore_rates = 0b111
        return M.MAVLink_attitude_target_message(boot_ms, ignore_rates, euler_to_quaternion(roll, pitch, yaw),
                                                 0.0, 0.0, 0.0, float(thrust))

    def _highres_imu(self, rot: np.ndarray, gyro: np.ndarray):
        t, sc, ap, p = self.truth, self.scenario, self.autopilot, self.personality
        accel = t.acceleration_ned_m_s2 if t.acceleration_ned_m_s2 is not None else np.zeros(3)
        specific = rot.T @ (accel - np.array([0.0, 0.0, 9.80665]))  # accelerometers measure a - g, body frame
        specific = specific + sc.imu.accel_noise_m_s2 * self.rng.standard_normal(3)
        baro_alt = float(-t.position_ned_m[2]) + ap.baro_offset_m(self.t_s) + sc.imu.baro_noise_m * self.rng.standard_normal()
        fields = p.highres_imu_fields[self._highres_cycle % len(p.highres_imu_fields)]
        self._highres_cycle += 1
        if not sc.autopilot.barometer:
            fields &= ~PRESSURE_FIELDS
            baro_alt = 0.0
        return M.MAVLink_highres_imu_message(int(self.boot_s * 1e6), *specific, *gyro, 0.0, 0.0, 0.0,
                                             1013.25, 0.0, baro_alt, 20.0, fields)

    def _odometry(self, position, velocity, attitude, gyro, valid: bool):
        """PX4's ODOMETRY (frames from the personality). Before the estimate is valid its covariances were
        25 (velocity) and 100 (pose) in the recording; then about the noise."""
        od, frame, child = self.scenario.odometry, *self.personality.odometry_frames
        nan = float("nan")
        velocity_var = max(od.noise_m_s ** 2 + od.drift_std_m_s ** 2, 1e-4) if valid else 25.0
        pose_var = max(self.scenario.autopilot.position_noise_m ** 2, 1e-4) if valid else 100.0
        if child == M.MAV_FRAME_BODY_FRD:
            t = self.truth
            velocity = rotation_body_to_ned(t.roll_rad, t.pitch_rad, t.yaw_rad).T @ velocity
        if frame != M.MAV_FRAME_LOCAL_NED:
            position = (nan, nan, nan)
        return M.MAVLink_odometry_message(int(self.boot_s * 1e6), frame, child, *position,
                                          euler_to_quaternion(*attitude), *velocity, *gyro,
                                          [pose_var] + [nan] * 20, [velocity_var] + [nan] * 20, 0,
                                          M.MAV_ESTIMATOR_TYPE_AUTOPILOT, 0)

    def _estimator_flags(self) -> int:
        """ESTIMATOR_STATUS_FLAGS as recorded: ArduPilot 0x33f with GPS, 0x16f on flow, 0xa7 with no position
        (constant-position mode); PX4 likewise when valid."""
        if self.autopilot.position_valid(self.t_s):
            flags = 0x33F if self.autopilot.position_source is PositionSource.GPS else 0x16F
        else:
            flags = 0xA7
        if not self.scenario.autopilot.barometer:   # nothing gives its height: no vertical position (common.xml's
            flags &= ~0x60                          # POS_VERT_ABS, POS_VERT_AGL; not from a recording)
        return flags

    @property
    def voltage_v(self) -> float:
        return CELLS * (EMPTY_CELL_V + (FULL_CELL_V - EMPTY_CELL_V) * self.battery_fraction)

    def landed_state(self) -> int:
        ap = self.autopilot
        if self.truth.landed:
            return M.MAV_LANDED_STATE_ON_GROUND
        if ap.mode is FlightMode.TAKEOFF:
            return M.MAV_LANDED_STATE_TAKEOFF
        if ap.mode is FlightMode.LAND:
            return M.MAV_LANDED_STATE_LANDING
        return M.MAV_LANDED_STATE_IN_AIR

    def heartbeat(self):
        ap = self.autopilot
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED
        if ap.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        if not ap.ready(self.t_s):
            status = M.MAV_STATE_BOOT   # ArduPilot: system_status 1 until "ArduPilot Ready"
        elif ap.failsafe:
            status = M.MAV_STATE_CRITICAL
        else:
            status = M.MAV_STATE_ACTIVE if ap.armed else M.MAV_STATE_STANDBY
        return M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, self.kind, base, mode_to_custom(self.kind, ap.mode),
                                           status, 3)

    # ---- incoming -------------------------------------------------------------------------------
    def _for_us(self, msg) -> bool:
        target_system = getattr(msg, "target_system", 0)
        target_component = getattr(msg, "target_component", 0)
        return target_system in (0, self.system_id) and target_component in (0, AUTOPILOT_COMPONENT_ID)

    def handle(self, msg, link: MavlinkLink) -> None:
        kind = msg.get_type()
        if kind == "SET_ATTITUDE_TARGET":
            if self._for_us(msg) and self.autopilot.set_attitude_target(msg.type_mask, msg.q, msg.body_yaw_rate,
                                                                        msg.thrust, self.t_s):
                self.setpoints_received += 1
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            if self._for_us(msg):
                result = self.command(msg)
                link.send(M.MAVLink_command_ack_message(msg.command, result, 0, 0, msg.get_srcSystem(),
                                                        msg.get_srcComponent()))
                self._say_what_happened()   # the refusal's text right after its ACK, as ArduPilot does
        elif kind == "SET_MODE":
            if msg.target_system in (0, self.system_id):
                try:
                    self._set_mode_custom(msg.custom_mode)
                except Refused:
                    pass  # SET_MODE has no answer
        elif kind == "PARAM_REQUEST_LIST":
            for index, name in enumerate(self.autopilot.params):
                link.send(self._param_value(name, index))
        elif kind in ("PARAM_REQUEST_READ", "PARAM_SET"):
            if self._for_us(msg):
                self._param_request(msg, link)

    # ---- parameters -----------------------------------------------------------------------------
    def _param_request(self, msg, link: MavlinkLink) -> None:
        params = self.autopilot.params
        names = list(params)
        name = (msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")).rstrip("\x00")
        if msg.get_type() == "PARAM_REQUEST_READ" and 0 <= msg.param_index < len(names):
            name = names[msg.param_index]
        if name not in params:
            return   # both autopilots stay silent for an unknown name
        if msg.get_type() == "PARAM_SET":
            value = self._decode_param(name, msg.param_value)
            if value is not None and math.isfinite(value):
                params[name] = value
                log.info("t=%.2f s: parameter %s = %g", self.t_s, name, value)
        link.send(self._param_value(name, names.index(name)))

    def _is_integer(self, name: str) -> bool:
        return name in self.personality.integer_parameters

    def _decode_param(self, name: str, raw: float) -> float | None:
        """A PARAM_SET value: PX4 bit-casts integers into the float field, ArduPilot sends their value."""
        if self._is_integer(name) and self.personality.param_bytewise:
            return float(struct.unpack("<i", struct.pack("<f", raw))[0])
        return float(raw)

    def _param_value(self, name: str, index: int):
        value = float(self.autopilot.params[name])
        if self._is_integer(name):
            kind = M.MAV_PARAM_TYPE_INT32
            if self.personality.param_bytewise:
                value = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        else:
            kind = M.MAV_PARAM_TYPE_REAL32
        return M.MAVLink_param_value_message(name.encode(), value, kind, len(self.autopilot.params), index)

    # ---- commands -------------------------------------------------------------------------------
    def _set_mode_custom(self, custom_mode: int) -> None:
        mode = mode_from_custom(self.kind, custom_mode)
        if mode is None:
            raise Refused(f"mode {custom_mode} not supported by this SITL", M.MAV_RESULT_UNSUPPORTED)
        if mode is FlightMode.LAND:
            self.autopilot.land(self.truth, self.t_s)
        else:
            self.autopilot.set_mode(mode, self.truth, self.t_s)

    def command(self, msg) -> int:
        """Execute a COMMAND_LONG or COMMAND_INT; returns the MAV_RESULT (refusal texts go out as the
        personality says them). NaN in a parameter means "unset", as both autopilots read it; COMMAND_INT's
        x and y are integers, z is param7."""
        ap = self.autopilot
        p1, p2, p3, p7 = (float(msg.param1), float(msg.param2), float(msg.param3),
                          float(msg.param7 if msg.get_type() == "COMMAND_LONG" else msg.z))
        command = msg.command
        try:
            if command == M.MAV_CMD_COMPONENT_ARM_DISARM:
                if not math.isfinite(p1):
                    return M.MAV_RESULT_DENIED
                ap.arm(p1 >= 0.5, self.truth, self.t_s, force=math.isfinite(p2) and int(p2) == 21196)
            elif command == M.MAV_CMD_NAV_TAKEOFF:
                ap.takeoff(p7, self.truth, self.t_s)
            elif command == M.MAV_CMD_NAV_LAND:
                ap.land(self.truth, self.t_s)
            elif command == M.MAV_CMD_DO_SET_MODE:
                if not math.isfinite(p2):
                    return M.MAV_RESULT_DENIED
                self._set_mode_custom(custom_from_set_mode_params(self.kind, p2, p3))
            elif command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
                return self._set_interval(p1, p2)
            elif command in (M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
                wanted = p1 if command == M.MAV_CMD_REQUEST_MESSAGE else M.MAVLINK_MSG_ID_AUTOPILOT_VERSION
                if not math.isfinite(wanted):
                    return M.MAV_RESULT_DENIED
                if int(wanted) == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                    self.broadcast(self.autopilot_version())
                elif int(wanted) == M.MAVLINK_MSG_ID_HEARTBEAT:
                    self.broadcast(self.heartbeat())
                else:
                    return M.MAV_RESULT_UNSUPPORTED
            else:
                return M.MAV_RESULT_UNSUPPORTED
        except Refused as exc:
            log.info("t=%.2f s: %s refused: %s", self.t_s, M.enums["MAV_CMD"].get(command, command), exc)
            return exc.result
        return M.MAV_RESULT_ACCEPTED

    def _set_interval(self, message_id: float, interval_us: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL: 0 = the default rate, -1 = off (NaN: the default too)."""
        p = self.personality
        if not math.isfinite(message_id):
            return M.MAV_RESULT_DENIED
        message_id = int(message_id)
        if message_id in p.denied_streams:
            if p.denied_stream_text:
                self.autopilot.texts.append((M.MAV_SEVERITY_INFO, p.denied_stream_text.format(id=message_id)))
            return M.MAV_RESULT_DENIED
        if not math.isfinite(interval_us) or interval_us == 0:
            default = 1.0 if message_id == M.MAVLINK_MSG_ID_HEARTBEAT else p.unasked_hz.get(message_id)
            self.intervals_s[message_id] = 1.0 / default if default else -1.0
        else:
            self.intervals_s[message_id] = -1.0 if interval_us < 0 else interval_us / 1e6
        return M.MAV_RESULT_ACCEPTED

    def autopilot_version(self):
        p = self.personality
        return M.MAVLink_autopilot_version_message(p.capabilities, p.flight_sw_version, 0, 0, 0, [0] * 8, [0] * 8,
                                                   [0] * 8, 0, 0, 1)


class _Done(Exception):
    pass
