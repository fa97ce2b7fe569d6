"""The SITL process: physics + sensors + the simulated autopilot, speaking MAVLink on one or more links.

Time: simulated time advances in fixed ticks of ``1 / TICK_HZ`` with ``physics_rate_hz`` integration
substeps; the clock paces it at ``speedup`` times real time. ``time_boot_ms`` in every message is
simulated time. Ground truth (never sent over MAVLink) is written to ``truth.csv`` when a path is
given, one row per tick, with the same time base.

Telemetry (system 1, component 1): HEARTBEAT 1 Hz, SYS_STATUS and EXTENDED_SYS_STATE 2 Hz,
BATTERY_STATUS 1 Hz, ATTITUDE + ATTITUDE_QUATERNION and HIGHRES_IMU at the scenario's IMU rates,
DISTANCE_SENSOR (downward) and ODOMETRY (body-frame velocity only, position NaN) at their rates,
STATUSTEXT for events. Rates can be changed with MAV_CMD_SET_MESSAGE_INTERVAL.
"""

from __future__ import annotations

import asyncio
import csv
import logging
import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from companion.clock import RealClock
from drivers.mavlink.conventions import (AUTOPILOT_COMPONENT_ID, FlightMode, custom_from_set_mode_params,
                                         euler_to_quaternion, mavlink, mode_from_custom, mode_to_custom, statustexts)
from companion.flow.frames import encode_frame
from drivers.mavlink.link import MavlinkLink, parse_connection
from profiles.schema import AutopilotKind, Profile
from sitl.autopilot import Refused, SimAutopilot
from sitl.camera import GroundCamera
from sitl.dynamics import VehicleParams, VehicleState, rotation_body_to_ned, step
from sitl.scenario import Scenario

log = logging.getLogger("companion.sitl")

TICK_HZ = 100.0
HIGHRES_IMU_FIELDS = 0b1_1010_0011_1111  # acc, gyro, abs_pressure, pressure_alt, temperature (no magnetometer)
FULL_CELL_V, EMPTY_CELL_V, CELLS = 4.2, 3.5, 4
TRUTH_COLUMNS = ["t_s", "north_m", "east_m", "down_m", "vn_m_s", "ve_m_s", "vd_m_s", "roll_rad", "pitch_rad",
                 "yaw_rad", "wind_n_m_s", "wind_e_m_s", "thrust_norm", "armed", "landed", "mode", "battery_pct"]


def ou_step(value: np.ndarray, rng: np.random.Generator, dt_s: float, std: float, tau_s: float) -> np.ndarray:
    """Exact discretisation of an Ornstein-Uhlenbeck process with stationary std ``std``."""
    a = math.exp(-dt_s / tau_s)
    return value * a + std * math.sqrt(1.0 - a * a) * rng.standard_normal(value.shape)


def euler_rates(before: VehicleState, after: VehicleState, dt_s: float) -> tuple[float, float, float]:
    """Rates of change of the ZYX Euler angles (roll, pitch, yaw) over ``dt_s``."""
    return ((after.roll_rad - before.roll_rad) / dt_s, (after.pitch_rad - before.pitch_rad) / dt_s,
            math.remainder(after.yaw_rad - before.yaw_rad, 2 * math.pi) / dt_s)


def euler_rates_to_body(before: VehicleState, after: VehicleState, dt_s: float) -> np.ndarray:
    """Body rates (p, q, r) from the change of the ZYX Euler angles over ``dt_s``."""
    roll, pitch = after.roll_rad, after.pitch_rad
    droll, dpitch, dyaw = euler_rates(before, after, dt_s)
    return np.array([droll - dyaw * math.sin(pitch),
                     dpitch * math.cos(roll) + dyaw * math.cos(pitch) * math.sin(roll),
                     -dpitch * math.sin(roll) + dyaw * math.cos(pitch) * math.cos(roll)])


class Sitl:
    def __init__(self, profile: Profile, scenario: Scenario, connections: list[str], speedup: float = 1.0,
                 truth_path: Path | None = None, system_id: int = 1, camera_connection: str | None = None):
        self.profile, self.scenario, self.sim = profile, scenario, profile.sim
        self.params = VehicleParams.from_sim(profile.sim, scenario.payload_kg)
        self.autopilot = SimAutopilot(profile.sim)
        self.kind = mavlink.MAV_AUTOPILOT_PX4 if self.sim.autopilot is AutopilotKind.PX4 else mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        self.connections = connections
        self.system_id = system_id
        self.clock = RealClock(speedup)
        self.truth_path = truth_path
        self.rng = np.random.default_rng(scenario.seed)
        start = np.array(scenario.start_ned_m, dtype=float)
        self.truth = VehicleState(position_ned_m=start, velocity_ned_m_s=np.zeros(3), yaw_rad=scenario.start_yaw_rad,
                                  landed=start[2] >= 0.0)
        self.gust = np.zeros(2)
        self.wind = np.array(scenario.wind.mean_ned_m_s, dtype=float)
        self.energy_used_wh = (1.0 - scenario.battery_initial_pct / 100.0) * self.sim.battery_capacity_wh
        self.t_s = 0.0
        self.body_rates = np.zeros(3)  # true body rates p, q, r at the end of the tick (the gyro's truth)
        self._euler_rates = (0.0, 0.0, 0.0)
        self.links: list[MavlinkLink] = []
        self.intervals_s = {  # message id -> period (s); <= 0 disables
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0, mavlink.MAVLINK_MSG_ID_SYS_STATUS: 0.5,
            mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 0.5, mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
            mavlink.MAVLINK_MSG_ID_ATTITUDE: 1.0 / scenario.imu.attitude_rate_hz,
            mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 1.0 / scenario.imu.attitude_rate_hz,
            mavlink.MAVLINK_MSG_ID_HIGHRES_IMU: 1.0 / scenario.imu.imu_rate_hz,
            mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR: 1.0 / scenario.rangefinder.rate_hz,
            mavlink.MAVLINK_MSG_ID_ODOMETRY: 1.0 / scenario.odometry.rate_hz,
        }
        self._next_send_s = {mid: 0.0 for mid in self.intervals_s}
        self.params_table = self._parameters()
        self.achieved_speedup = 0.0
        self.setpoints_received = 0
        self.camera_connection = camera_connection
        self.camera: GroundCamera | None = None
        self._camera_clients: list[asyncio.StreamWriter] = []
        self._camera_server = None
        self._next_frame_s = 0.0
        self.frames_sent = self.frames_dropped = 0

    # ---- parameters the autopilot exposes (read-only) -----------------------------------------
    def _parameters(self) -> dict[str, float]:
        s = self.sim
        if self.sim.autopilot is AutopilotKind.PX4:
            return {"COM_OF_LOSS_T": s.offboard_timeout_s, "MPC_THR_HOVER": s.hover_thrust_norm,
                    "MPC_TKO_SPEED": s.takeoff_speed_m_s, "MPC_LAND_SPEED": s.land_speed_m_s}
        return {"GUID_TIMEOUT": s.offboard_timeout_s, "GUID_OPTIONS": 0.0, "MOT_THST_HOVER": s.hover_thrust_norm,
                "WPNAV_SPEED_UP": s.climb_speed_up_m_s * 100.0, "WPNAV_SPEED_DN": s.climb_speed_down_m_s * 100.0,
                "LAND_SPEED": s.land_speed_m_s * 100.0}

    # ---- running --------------------------------------------------------------------------------
    async def run(self, duration_s: float | None = None, ready: asyncio.Event | None = None) -> None:
        for connection in self.connections:
            link = MavlinkLink(connection, self.system_id, AUTOPILOT_COMPONENT_ID)
            await link.open()
            self.links.append(link)
        if self.camera_connection:
            await self._open_camera()
        truth_file = open(self.truth_path, "w", newline="") if self.truth_path else None
        writer = csv.writer(truth_file) if truth_file else None
        if writer:
            writer.writerow(TRUTH_COLUMNS)
        log.info("SITL %s (%s semantics) on %s, speedup %g", self.profile.name, self.sim.autopilot.value,
                 ", ".join(self.connections), self.clock.speedup)
        if ready is not None:
            ready.set()
        tick_s = 1.0 / TICK_HZ
        substeps = max(1, round(self.scenario.physics_rate_hz / TICK_HZ))
        wall0 = self.clock.now_s()
        behind_warned = False
        try:
            async with asyncio.TaskGroup() as tg:
                for link in self.links:
                    tg.create_task(self._receive(link))
                while duration_s is None or self.t_s < duration_s:
                    await self.clock.sleep_until(wall0 + self.t_s + tick_s)
                    lag = self.clock.now_s() - wall0 - self.t_s
                    if lag > 0.5 and not behind_warned:
                        log.warning("SITL running slower than speedup %g (%.2f s behind)", self.clock.speedup, lag)
                        behind_warned = True
                    self._tick(tick_s, substeps)
                    if writer:
                        self._write_truth(writer)
                    self._publish()
                    if self.camera is not None and self.t_s + 1e-9 >= self._next_frame_s:
                        self._next_frame_s += 1.0 / self.profile.camera.rate_hz
                        self._send_frame()
                    elapsed = self.clock.now_s() - wall0
                    self.achieved_speedup = self.clock.speedup * self.t_s / elapsed if elapsed > 0 else 0.0
                raise _Done
        except* _Done:
            pass
        finally:
            if truth_file:
                truth_file.close()
            for link in self.links:
                link.close()
            if self._camera_server is not None:
                self._camera_server.close()
            for client in self._camera_clients:
                client.close()

    async def _receive(self, link: MavlinkLink) -> None:
        while True:
            msg = await link.recv()
            try:
                self.handle(msg, link)
            except Exception:  # a bad message must never stop the vehicle
                log.exception("error handling %s", msg.get_type())

    # ---- the down-facing camera -----------------------------------------------------------------
    async def _open_camera(self) -> None:
        endpoint = parse_connection(self.camera_connection)
        if endpoint.kind != "tcpin":
            raise ValueError(f"--camera {self.camera_connection!r}: the camera stream is served over TCP (tcpin:HOST:PORT)")
        cam = self.scenario.camera
        self.camera = GroundCamera(self.profile.camera, cam.floor.value, cam.floor_seed, cam.noise_grey,
                                   np.random.default_rng(self.scenario.seed + 1), cam.zones)

        async def client(reader, writer):
            self._camera_clients.append(writer)
            try:
                await reader.read()  # until the client goes away
            except ConnectionError:
                pass
            finally:
                self._camera_clients.remove(writer)
                writer.close()

        self._camera_server = await asyncio.start_server(client, endpoint.host, endpoint.port)
        log.info("camera %dx%d at %g Hz on %s (floor %s)", self.profile.camera.width_px, self.profile.camera.height_px,
                 self.profile.camera.rate_hz, self.camera_connection, cam.floor.value)

    def _send_frame(self) -> None:
        if not self._camera_clients:
            return
        t = self.truth
        cam = self.scenario.camera
        rates = (self._euler_rates if cam.exposure_s > 0 else (0.0, 0.0, 0.0))
        image = self.camera.render_exposure(t.position_ned_m, t.velocity_ned_m_s, t.roll_rad, t.pitch_rad, t.yaw_rad,
                                            rates, cam.exposure_s, cam.gain)
        packet = encode_frame(self.frames_sent, self.t_s, image)
        for writer in list(self._camera_clients):
            if writer.is_closing():
                continue
            if writer.transport.get_write_buffer_size() > 4 * len(packet):  # a slow reader: drop, never queue
                self.frames_dropped += 1
                continue
            writer.write(packet)
        self.frames_sent += 1

    # ---- physics and sensors --------------------------------------------------------------------
    def _tick(self, tick_s: float, substeps: int) -> None:
        ap, dt = self.autopilot, tick_s / substeps
        w = self.scenario.wind
        if w.gust_std_m_s > 0.0:
            self.gust = ou_step(self.gust, self.rng, tick_s, w.gust_std_m_s, w.gust_tau_s)
        self.wind = np.array(w.mean_ned_m_s, dtype=float) + np.array([self.gust[0], self.gust[1], 0.0])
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
        for text in ap.events:
            log.info("t=%.2f s: %s", self.t_s, text)
            self.statustext(text)
        ap.events.clear()

    @property
    def battery_fraction(self) -> float:
        return max(0.0, 1.0 - self.energy_used_wh / self.sim.battery_capacity_wh)

    def _write_truth(self, writer) -> None:
        t = self.truth
        writer.writerow([f"{self.t_s:.3f}", *(f"{v:.4f}" for v in t.position_ned_m), *(f"{v:.4f}" for v in t.velocity_ned_m_s),
                         f"{t.roll_rad:.5f}", f"{t.pitch_rad:.5f}", f"{t.yaw_rad:.5f}", f"{self.wind[0]:.3f}",
                         f"{self.wind[1]:.3f}", f"{t.thrust_norm:.4f}", int(self.autopilot.armed), int(t.landed),
                         self.autopilot.mode.value, f"{100 * self.battery_fraction:.2f}"])

    def _due(self, message_id: int) -> bool:
        period = self.intervals_s.get(message_id, 0.0)
        if period <= 0.0 or self.t_s + 1e-9 < self._next_send_s[message_id]:
            return False
        self._next_send_s[message_id] = max(self._next_send_s[message_id] + period, self.t_s)
        return True

    def broadcast(self, msg) -> None:
        for link in self.links:
            link.send(msg)

    def statustext(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        for msg in statustexts(severity, text):
            self.broadcast(msg)

    def _publish(self) -> None:
        m, t, sc, rng = mavlink, self.truth, self.scenario, self.rng
        boot_ms = int(self.t_s * 1000)
        if self._due(m.MAVLINK_MSG_ID_HEARTBEAT):
            self.broadcast(self.heartbeat())
        if self._due(m.MAVLINK_MSG_ID_SYS_STATUS):
            sensors = (m.MAV_SYS_STATUS_SENSOR_3D_GYRO | m.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                       | m.MAV_SYS_STATUS_SENSOR_LASER_POSITION | m.MAV_SYS_STATUS_SENSOR_OPTICAL_FLOW)
            self.broadcast(m.MAVLink_sys_status_message(sensors, sensors, sensors, 200, int(self.voltage_v * 1000), -1,
                                                        int(100 * self.battery_fraction), 0, 0, 0, 0, 0, 0))
        if self._due(m.MAVLINK_MSG_ID_EXTENDED_SYS_STATE):
            self.broadcast(m.MAVLink_extended_sys_state_message(m.MAV_VTOL_STATE_UNDEFINED, self.landed_state()))
        if self._due(m.MAVLINK_MSG_ID_BATTERY_STATUS):
            cell_mv = int(self.voltage_v / CELLS * 1000)
            voltages = [cell_mv] * CELLS + [65535] * 6
            self.broadcast(m.MAVLink_battery_status_message(0, m.MAV_BATTERY_FUNCTION_ALL, m.MAV_BATTERY_TYPE_LIPO,
                                                            32767, voltages, -1, -1,
                                                            int(self.energy_used_wh * 36.0), int(100 * self.battery_fraction)))
        noise_att = sc.imu.attitude_noise_rad
        roll = t.roll_rad + noise_att * rng.standard_normal()
        pitch = t.pitch_rad + noise_att * rng.standard_normal()
        yaw = math.remainder(t.yaw_rad + noise_att * rng.standard_normal(), 2 * math.pi)
        gyro = self.body_rates + sc.imu.gyro_noise_rad_s * rng.standard_normal(3)
        if self._due(m.MAVLINK_MSG_ID_ATTITUDE):
            self.broadcast(m.MAVLink_attitude_message(boot_ms, roll, pitch, yaw, *gyro))
        if self._due(m.MAVLINK_MSG_ID_ATTITUDE_QUATERNION):
            self.broadcast(m.MAVLink_attitude_quaternion_message(boot_ms, *euler_to_quaternion(roll, pitch, yaw), *gyro))
        rot = rotation_body_to_ned(t.roll_rad, t.pitch_rad, t.yaw_rad)
        if self._due(m.MAVLINK_MSG_ID_HIGHRES_IMU):
            accel = t.acceleration_ned_m_s2 if t.acceleration_ned_m_s2 is not None else np.zeros(3)
            specific = rot.T @ (accel - np.array([0.0, 0.0, 9.80665]))  # accelerometers measure a - g, body frame
            specific = specific + sc.imu.accel_noise_m_s2 * rng.standard_normal(3)
            baro_alt = float(-t.position_ned_m[2]) + sc.imu.baro_noise_m * rng.standard_normal()
            self.broadcast(m.MAVLink_highres_imu_message(int(self.t_s * 1e6), *specific, *gyro, 0.0, 0.0, 0.0,
                                                         1013.25, 0.0, baro_alt, 20.0, HIGHRES_IMU_FIELDS))
        rf = sc.rangefinder
        if self._due(m.MAVLINK_MSG_ID_DISTANCE_SENSOR):
            tilt_cos = max(math.cos(t.roll_rad) * math.cos(t.pitch_rad), 0.3)
            distance = -t.position_ned_m[2] / tilt_cos + rf.noise_m * rng.standard_normal()
            if distance > rf.max_range_m:
                distance = rf.max_range_m + 1.0  # out of range, as sensors report it
            distance = max(distance, rf.min_range_m)
            self.broadcast(m.MAVLink_distance_sensor_message(boot_ms, int(rf.min_range_m * 100), int(rf.max_range_m * 100),
                                                             int(round(distance * 100)), m.MAV_DISTANCE_SENSOR_LASER, 0,
                                                             m.MAV_SENSOR_ROTATION_PITCH_270, int(rf.noise_m ** 2 * 1e4) or 1))
        od = sc.odometry
        if self._due(m.MAVLINK_MSG_ID_ODOMETRY):
            body = rot.T @ t.velocity_ned_m_s
            body[:2] = body[:2] * (1.0 + od.scale_error_pct / 100.0) + np.array(od.bias_frd_m_s)
            body = body + od.noise_m_s * rng.standard_normal(3)
            nan = float("nan")
            cov = [nan] * 21
            vcov = [od.noise_m_s ** 2] + [nan] * 20
            q = euler_to_quaternion(roll, pitch, yaw)
            self.broadcast(m.MAVLink_odometry_message(int(self.t_s * 1e6), m.MAV_FRAME_LOCAL_FRD, m.MAV_FRAME_BODY_FRD,
                                                      nan, nan, nan, q, *body, *gyro, cov, vcov, 0,
                                                      m.MAV_ESTIMATOR_TYPE_VISION, 100))

    @property
    def voltage_v(self) -> float:
        return CELLS * (EMPTY_CELL_V + (FULL_CELL_V - EMPTY_CELL_V) * self.battery_fraction)

    def landed_state(self) -> int:
        ap, m = self.autopilot, mavlink
        if self.truth.landed:
            return m.MAV_LANDED_STATE_ON_GROUND
        if ap.mode is FlightMode.TAKEOFF:
            return m.MAV_LANDED_STATE_TAKEOFF
        if ap.mode is FlightMode.LAND:
            return m.MAV_LANDED_STATE_LANDING
        return m.MAV_LANDED_STATE_IN_AIR

    def heartbeat(self):
        m, ap = mavlink, self.autopilot
        base = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | m.MAV_MODE_FLAG_STABILIZE_ENABLED | m.MAV_MODE_FLAG_GUIDED_ENABLED
        if ap.armed:
            base |= m.MAV_MODE_FLAG_SAFETY_ARMED
        status = m.MAV_STATE_CRITICAL if ap.failsafe else (m.MAV_STATE_ACTIVE if ap.armed else m.MAV_STATE_STANDBY)
        return m.MAVLink_heartbeat_message(m.MAV_TYPE_QUADROTOR, self.kind, base, mode_to_custom(self.kind, ap.mode), status, 3)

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
        elif kind == "COMMAND_LONG":
            if self._for_us(msg):
                result, text = self.command(msg)
                link.send(mavlink.MAVLink_command_ack_message(msg.command, result, 0, 0, msg.get_srcSystem(),
                                                              msg.get_srcComponent()))
                if text:
                    self.statustext(text, mavlink.MAV_SEVERITY_WARNING)
        elif kind == "SET_MODE":
            if msg.target_system in (0, self.system_id):
                self._set_mode_custom(msg.custom_mode)
        elif kind == "PARAM_REQUEST_LIST":
            for index, name in enumerate(self.params_table):
                link.send(self._param_value(name, index))
        elif kind in ("PARAM_REQUEST_READ", "PARAM_SET"):
            if not self._for_us(msg):
                return
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
            names = list(self.params_table)
            if kind == "PARAM_REQUEST_READ" and msg.param_index >= 0 and msg.param_index < len(names):
                name = names[msg.param_index]
            if name in self.params_table:  # read-only: a set answers with the unchanged value
                link.send(self._param_value(name, names.index(name)))

    def _param_value(self, name: str, index: int):
        return mavlink.MAVLink_param_value_message(name.encode(), float(self.params_table[name]),
                                                   mavlink.MAV_PARAM_TYPE_REAL32, len(self.params_table), index)

    def _set_mode_custom(self, custom_mode: int) -> str | None:
        mode = mode_from_custom(self.kind, custom_mode)
        if mode is None:
            raise Refused(f"mode {custom_mode} not supported by this SITL")
        if mode is FlightMode.LAND:
            self.autopilot.land()
        else:
            self.autopilot.set_mode(mode, self.truth, self.t_s)
        return None

    def command(self, msg) -> tuple[int, str | None]:
        """Execute a COMMAND_LONG; returns (MAV_RESULT, text for a refusal)."""
        m, ap = mavlink, self.autopilot
        try:
            if msg.command == m.MAV_CMD_COMPONENT_ARM_DISARM:
                ap.arm(msg.param1 >= 0.5, self.truth, force=int(msg.param2) == 21196)
            elif msg.command == m.MAV_CMD_NAV_TAKEOFF:
                altitude = msg.param7 if math.isfinite(msg.param7) else ap.takeoff_altitude_m
                ap.takeoff(altitude, self.truth)
            elif msg.command == m.MAV_CMD_NAV_LAND:
                ap.land()
            elif msg.command == m.MAV_CMD_DO_SET_MODE:
                self._set_mode_custom(custom_from_set_mode_params(self.kind, msg.param2, msg.param3))
            elif msg.command == m.MAV_CMD_SET_MESSAGE_INTERVAL:
                message_id, interval_us = int(msg.param1), msg.param2
                if message_id not in self.intervals_s:
                    return m.MAV_RESULT_UNSUPPORTED, None
                default = 1.0 if message_id == m.MAVLINK_MSG_ID_HEARTBEAT else self.intervals_s[message_id]
                self.intervals_s[message_id] = default if interval_us == 0 else (-1.0 if interval_us < 0 else interval_us / 1e6)
            elif msg.command in (m.MAV_CMD_REQUEST_MESSAGE, m.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
                wanted = int(msg.param1) if msg.command == m.MAV_CMD_REQUEST_MESSAGE else m.MAVLINK_MSG_ID_AUTOPILOT_VERSION
                if wanted == m.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                    self.broadcast(self.autopilot_version())
                elif wanted == m.MAVLINK_MSG_ID_HEARTBEAT:
                    self.broadcast(self.heartbeat())
                else:
                    return m.MAV_RESULT_UNSUPPORTED, None
            else:
                return m.MAV_RESULT_UNSUPPORTED, None
        except Refused as exc:
            return m.MAV_RESULT_DENIED, str(exc)
        return m.MAV_RESULT_ACCEPTED, None

    def autopilot_version(self):
        m = mavlink
        caps = (m.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | m.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | m.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | m.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT)
        return m.MAVLink_autopilot_version_message(caps, 0x01000000, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 1)


class _Done(Exception):
    pass
