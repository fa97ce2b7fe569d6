"""A simulated AscTec AutoPilot on a pseudo-terminal (issue 16): the stock serial protocol of the HL board (route 1,
docs/protocols.md B.1, B.5), a Pelican-like vehicle behind it on the shared point-mass physics (sitl/dynamics.py),
and the down-facing camera's stream (sitl/camera.py) the companion flies on.

The serial side, as docs/protocols.md B.5's checklist has it:

- **polls** ``>*>p`` + u16 mask are answered with one frame per known bit in ascending bit order: LL_STATUS,
  IMU_CALCDATA, RC_DATA (other structures are not simulated, and get no frame); the frames go out at the line's
  rate, 57600 baud 8N1 (5760 bytes/s: a 103-byte IMU_CALCDATA takes 18 ms), queued behind each other;
- **CTRL_INPUT** ``>*>di`` with a valid checksum is acknowledged with ``>a\\x17a<`` (the descriptor byte is
  presumably 0x17: unverified) and applied only while the pilot's R/C channel-5 switch is on, to the axes whose
  ctrl bit is set; the others stay on the pilot's sticks (centred: level, no yaw, the height held). A bad
  checksum is dropped without an answer;
- **motors**: the stick gesture, thrust at about 0 and yaw at full deflection (|yaw| >= 2000 counts), held for 1 s,
  starts or stops them (LL_STATUS ``flying`` and ``motors_on``);
- the attitude follows pitch / roll = counts x 25 mdeg, the yaw rate counts x 120 mdeg/s, the collective thrust
  counts / 4095 (docs/protocols.md B.1's scaling), through the profile's ``sim`` time constants.

Axes: AscTec's, as CCNY's asctec_proc reads them into ROS (docs/protocols.md B.1): ours (FRD, NED yaw) are roll
= -AscTec roll, pitch = -AscTec nick, yaw = the AscTec heading (0..360 deg clockwise); the rates alike. The
commands' stick counts follow the measured angles (a nick command of k counts tilts the measured nick to k x 25
mdeg); the MAVwork proxy's signs for pitch and roll (``pitch = -theta``, ``roll = -phi``) agree. Its yaw command
was ``-yaw rate``, which this model does not follow (a yaw count turns the heading the way the measured yaw
counts): **the yaw command's sign is unverified** and is the first thing to check on a real Pelican (docs/drivers.md).

What the protocol's documentation does not give, this model chooses and says so:

- the AutoPilot has no documented timeout for CTRL_INPUT (B.1: none found): it keeps the last command. The R/C
  is the safety pilot (the manual requires it on): ``pilot_reaction_s`` (1 s) after the commands stop, the
  simulated pilot flips the switch off and lands the vehicle on the sticks (level against its own drift,
  descending at 0.5 m/s, motors off once down); the scenario's ``pilot_takeover`` fault flips the switch at its
  time, and the pilot then holds the vehicle where it is for ``PILOT_HOLD_S`` (5 s) and lands it;
- LL_STATUS ``flightMode``: 0x03 (the height mode, as the pilot flies it) | 0x20 while the serial switch is on
  (the HLI's bits; unverified for LL_STATUS); ``height`` (fused) is the true height with a slow drift and little
  noise, ``height_reference`` the pressure sensor's noisier one; the batteries fall from 12.4 V with the energy used.

Lockstep (companion/lockstep.py): 10 ms steps of two 5 ms ticks; the items on the line (frames and
acknowledgements out, polls and commands in) are what the channel counts; the companion's bytes are parsed as they
come and acted on at the step boundary after its DONE has counted them.
"""

from __future__ import annotations

import asyncio
import logging
import math
import os
from collections import deque
from pathlib import Path

import numpy as np

from companion.lockstep import LockstepServer, Tally
from drivers.pelican.serial_protocol import (ANSWER_ORDER, THRUST_MAX, Ctrl, CtrlInput, Descriptor, HostReader, ImuCalc,
                                             LlStatus, Packet, Poll, RcData, encode_ack, encode_frame,
                                             encode_imu_calcdata, encode_ll_status, encode_rc_data)
from drivers.rangefinder import encode_reading
from drivers.serial_port import make_raw
from sitl.camera import CameraServer
from sitl.dynamics import VehicleCommand, VehicleParams, VehicleState, step
from sitl.scenario import FaultKind
from sitl.server import AttitudeError, euler_rates, euler_rates_to_body, ou_step
from sitl.truth import TruthLog

log = logging.getLogger("sitl.pelican")

TICK_S = 0.005
STEP_TICKS = 2                      # a lockstep step: 10 ms
BAUD = 57600
LINE_BYTES_PER_S = BAUD / 10.0      # 8N1: ten bits a byte
STICK_ANGLE_RAD = math.radians(25e-3)        # K_stick: 25 mdeg a count
STICK_YAW_RATE_RAD_S = math.radians(120e-3)  # K_stick_yaw: 120 mdeg/s a count
GESTURE_THRUST_MAX = 50             # "thrust at about 0"
GESTURE_YAW_MIN = 2000              # "|yaw| >= about 2000"
GESTURE_HOLD_S = 1.0
PILOT_REACTION_S = 1.0
LISTEN_AGAIN_S = 0.005              # wall time: a pty nobody has open reads EIO at once, so it is polled
PILOT_HOLD_S = 5.0                  # after taking over, the pilot holds the vehicle this long, then lands it
PILOT_DESCENT_M_S = 0.5
PILOT_BRAKE_RAD_PER_M_S = 0.25      # the pilot's sticks against the drift he sees
SWITCH_ON, SWITCH_OFF = 4095, 0     # channel 5 (channels_out 0..4095)
FLIGHT_MODE_HEIGHT, FLIGHT_MODE_SERIAL = 0x03, 0x20
CELLS, CELL_FULL_V, CELL_EMPTY_V = 3, 4.13, 3.5
HEIGHT_DRIFT_STD_M, HEIGHT_DRIFT_TAU_S, HEIGHT_NOISE_M, PRESSURE_NOISE_M = 0.05, 10.0, 0.01, 0.15


def open_pty(link: str | Path | None = None, baud: int = BAUD) -> tuple[int, str]:
    """A pseudo-terminal pair in raw mode at ``baud`` (the AutoPilot's 57600): (the simulator's end, the path the
    companion opens). ``link``: also a symbolic link to that path (as socat's ``link=``), replaced if it exists."""
    master, slave = os.openpty()
    path = os.ttyname(slave)
    make_raw(slave, baud)
    os.close(slave)   # the companion opens it by its path; the master keeps the pair alive
    os.set_blocking(master, False)
    if link is not None:
        link = Path(link)
        link.unlink(missing_ok=True)
        link.symlink_to(path)
    return master, path


class SimulatedPelican:
    """``start()`` opens the pty (and the camera server); ``await run(duration_s)`` flies paced on the wall clock
    at ``speedup``, ``await run_lockstep(connection, duration_s)`` in lockstep with one companion."""

    def __init__(self, profile, scenario, link: str | Path | None = None, camera_connection: str | None = None,
                 truth_path=None, speedup: float = 1.0, lockstep: bool = False):
        self.profile, self.scenario, self.link, self.speedup = profile, scenario, link, speedup
        self.params = VehicleParams.from_sim(profile.sim, scenario.payload_kg)
        self.truth = VehicleState(position_ned_m=np.zeros(3), velocity_ned_m_s=np.zeros(3), landed=True)
        self.rng = np.random.default_rng(scenario.seed)
        self.attitude_error = AttitudeError(scenario.imu, self.rng)
        self.wind = np.array(scenario.wind.mean_ned_m_s, dtype=float)
        self.gust = np.zeros(2)
        self.height_drift_m = 0.0
        self.t_s = 0.0
        self._ticks = 0
        self.motors_on = False
        self.up_time_s = 0.0
        self.switch_on = True                   # the pilot's channel-5 switch
        self.pilot = False                      # the pilot flies the vehicle (the switch is off)
        self.pilot_landing = False
        self.command: CtrlInput | None = None   # the last valid CTRL_INPUT
        self.last_command_s: float | None = None
        self._gesture_s: float | None = None
        self._rest_s: float | None = None       # the pilot's landing: on the ground since
        self.energy_used_wh = 0.0
        self.reader = HostReader()
        self.received = Tally()                 # polls and commands (valid or not) parsed from the line
        self._rejected_seen = 0
        self.lost_items = 0                     # to a cut cable (link_cut), both ways
        self.items_sent = 0                     # frames and acknowledgements put on the line
        self._line: deque = deque()             # (when the last byte is out, bytes)
        self._line_free_s = 0.0
        self._inputs: deque | None = deque() if lockstep else None
        self.fd: int | None = None
        self.path: str | None = None
        self._euler_rates = (0.0, 0.0, 0.0)
        self.body_rates = (0.0, 0.0, 0.0)
        self.garbage_rng = np.random.default_rng(scenario.seed + 2)   # serial_garbage, camera_unreadable: their own
        self.garbage_bytes = 0
        self.commands_while_off: list[float] = []   # when CTRL_INPUTs came with the serial switch off
        self.switched_off_s: float | None = None
        self.camera = CameraServer(profile, scenario, camera_connection, self._fault, self.garbage_rng,
                                   lockstep) if camera_connection else None
        self._next_frame_s = 0.0
        self._unplug_due = False
        self._listening = False
        self._truth_file = TruthLog(truth_path) if truth_path is not None else None
        # the profile's rangefinder (drivers/rangefinder.py), on a pty of its own linked beside the AutoPilot's
        self.rangefinder_link = (Path(link).with_name("rangefinder.tty") if link is not None else None) \
            if profile.rangefinder is not None else None
        self.rangefinder_path: str | None = None
        self._range_fd: int | None = None
        self._next_range_s = 0.0
        self._range_rng = np.random.default_rng(scenario.seed + 3)   # its own: flights without one stay the same
        self.range_readings = 0

    # ---- the serial line -------------------------------------------------------------------------------------
    async def start(self) -> None:
        if self.profile.rangefinder is not None:   # before the AutoPilot's: there when the companion finds that one
            self._range_fd, self.rangefinder_path = open_pty(self.rangefinder_link, self.profile.rangefinder.baud)
            log.info("simulated rangefinder (MaxBotix serial, %g Hz) on %s%s", self.profile.rangefinder.rate_hz,
                     self.rangefinder_path, f" (link {self.rangefinder_link})" if self.rangefinder_link else "")
        self._plug()
        if self.camera is not None:
            await self.camera.open()
        log.info("simulated AscTec AutoPilot (Pelican) on %s%s at %d baud, serial switch %s", self.path,
                 f" (link {self.link})" if self.link else "", BAUD, "on" if self.switch_on else "off")

    def _plug(self) -> None:
        self.fd, self.path = open_pty(self.link)
        asyncio.get_running_loop().add_reader(self.fd, self._readable)
        self._listening = True

    def _listen(self) -> None:
        if self.fd is not None and not self._listening:
            asyncio.get_event_loop().add_reader(self.fd, self._readable)
            self._listening = True

    def _unplug(self) -> None:
        if self.fd is not None:
            if self._listening:
                asyncio.get_event_loop().remove_reader(self.fd)
                self._listening = False
            os.close(self.fd)
            self.fd = None
        if self.link is not None:
            Path(self.link).unlink(missing_ok=True)

    def _apply_plug(self, lockstep: bool = False) -> None:
        """The scenario's serial_unplugged: the pty closed while it lasts, a new one (the link to it renewed) after.
        In lockstep this runs at a step boundary, after the companion's DONE, and closes the pty one step after the
        fault began: nothing has gone out since (the line drops it), and the DONE says the companion has read all
        that went out before, so nothing the lockstep counted is lost with the pty."""
        unplugged = self._fault(FaultKind.SERIAL_UNPLUGGED) is not None
        if unplugged and self.fd is not None and lockstep and not self._unplug_due:
            self._unplug_due = True   # next boundary
            return
        self._unplug_due = False
        if unplugged and self.fd is not None:
            log.warning("t=%.2f s: the serial cable is pulled (the pty %s closed)", self.t_s, self.path)
            self._unplug()
        elif not unplugged and self.fd is None:
            self._plug()
            log.warning("t=%.2f s: the serial cable is back (a new pty, %s)", self.t_s, self.path)

    def close(self) -> None:
        self._unplug()
        if self._range_fd is not None:
            os.close(self._range_fd)
            self._range_fd = None
            if self.rangefinder_link is not None:
                Path(self.rangefinder_link).unlink(missing_ok=True)
        if self.camera is not None:
            self.camera.close()
        if self._truth_file is not None:
            self._truth_file.close()
            self._truth_file = None

    def _readable(self) -> None:
        try:
            data = os.read(self.fd, 4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:   # EIO: no process has the other end open (the companion is not there)
            data = b""
        if not data:   # until the other end is open again the pty reads EIO at once: listen again in 5 ms
            loop = asyncio.get_event_loop()
            loop.remove_reader(self.fd)
            self._listening = False
            loop.call_later(LISTEN_AGAIN_S, self._listen)
            return
        cut = self._fault(FaultKind.LINK_CUT) is not None   # the cable is cut: what the companion sends is lost
        for item in self.reader.feed(data):
            self.received.add()   # counted either way: the lockstep counts what the companion sent
            if cut:
                self.lost_items += 1
            elif self._inputs is not None:
                self._inputs.append(item)
            else:
                self._handle(item)
        rejected = self.reader.rejected - self._rejected_seen
        if rejected:
            self.received.add(rejected)   # a command with a bad checksum is an item the companion sent, dropped
            self._rejected_seen = self.reader.rejected

    def _handle(self, item) -> None:
        if isinstance(item, Poll):
            for bit, descriptor in ANSWER_ORDER:
                if item.mask & bit:
                    self._transmit(encode_frame(descriptor, self._structure(descriptor)))
        elif isinstance(item, CtrlInput):
            self.command, self.last_command_s = item, self.t_s
            if not self.switch_on:
                self.commands_while_off.append(self.t_s)
            self._transmit(encode_ack(Descriptor.CTRL_INPUT))

    def _transmit(self, data: bytes) -> None:
        """Onto the line: out when its last byte would be, behind what is already going out."""
        start = max(self.t_s, self._line_free_s)
        self._line_free_s = start + len(data) / LINE_BYTES_PER_S
        self._line.append((self._line_free_s, data))

    def _flush_line(self) -> None:
        while self._line and self._line[0][0] <= self.t_s + 1e-9:
            _, data = self._line.popleft()
            if self._fault(FaultKind.LINK_CUT) is not None or self._fault(FaultKind.SERIAL_UNPLUGGED) is not None \
                    or self.fd is None:
                self.lost_items += 1
                continue   # lost on the cut cable: not sent, so the lockstep does not wait for it
            if (garbage := self._fault(FaultKind.SERIAL_GARBAGE)) is not None and garbage.value > 0:
                data = self.garbage_rng.bytes(int(garbage.value)) + data   # noise on the line before the frame
                self.garbage_bytes += int(garbage.value)
            try:
                os.write(self.fd, data)
                self.items_sent += 1
            except (BlockingIOError, OSError):
                self.lost_items += 1   # nobody reads (the cable is out): lost, as on a real line

    def _send_range(self) -> None:
        """One reading of the down-facing rangefinder: the slant range to the floor along the body's down axis, with
        its noise, held to its range as the HRLV-MaxSonar does (its minimum when closer, its maximum without an echo)."""
        rf, t = self.profile.rangefinder, self.truth
        tilt = max(math.cos(t.roll_rad) * math.cos(t.pitch_rad), 0.1)
        distance = self.height_m / tilt + rf.std_m * self._range_rng.standard_normal()
        distance = min(max(distance, rf.min_range_m), rf.max_range_m)
        try:
            os.write(self._range_fd, encode_reading(round(distance / rf.reading_unit_m)))
        except (BlockingIOError, OSError):
            return   # nobody reads it: lost, as on a real line
        self.items_sent += 1   # the lockstep counts it with the AutoPilot's items (the driver holds both)
        self.range_readings += 1

    # ---- the structures -------------------------------------------------------------------------------------
    def _structure(self, descriptor: int) -> bytes:
        t = self.truth
        if descriptor == Descriptor.LL_STATUS:
            full = CELLS * CELL_FULL_V
            used = min(self.energy_used_wh / self.profile.sim.battery_capacity_wh, 1.0)
            volts = full - used * CELLS * (CELL_FULL_V - CELL_EMPTY_V)
            mode = FLIGHT_MODE_HEIGHT | (FLIGHT_MODE_SERIAL if self.switch_on else 0)
            return encode_ll_status(LlStatus(volts, volts, 1000, True, 0, self.motors_on, self.motors_on, mode,
                                             int(self.up_time_s)))
        if descriptor == Descriptor.IMU_CALCDATA:
            p, q, r = self.body_rates
            roll, pitch, yaw = self.attitude_error.reported(t.roll_rad, t.pitch_rad, t.yaw_rad)
            gyro = self.scenario.imu.gyro_noise_rad_s
            height = -float(t.position_ned_m[2])
            climb = -float(t.velocity_ned_m_s[2])
            return encode_imu_calcdata(ImuCalc(
                nick_rad=-pitch, roll_rad=-roll, yaw_rad=yaw % (2 * math.pi),
                nick_rate_rad_s=-(q + gyro * self.rng.standard_normal()),
                roll_rate_rad_s=-(p + gyro * self.rng.standard_normal()),
                yaw_rate_rad_s=r + gyro * self.rng.standard_normal(),
                acc_calib_m_s2=(0.0, 0.0, -9.81), height_m=height + self.height_drift_m + HEIGHT_NOISE_M *
                self.rng.standard_normal(), climb_m_s=climb, pressure_climb_m_s=climb,
                pressure_height_m=height + PRESSURE_NOISE_M * self.rng.standard_normal(), mag_heading_rad=t.yaw_rad))
        switch = SWITCH_ON if self.switch_on else SWITCH_OFF
        channels = (2048, 2048, 0, 2048, switch, 2048, 2048, 2048)
        return encode_rc_data(RcData(channels, channels, True))

    # ---- flight ----------------------------------------------------------------------------------------------
    def _fault(self, kind: FaultKind):
        return self.scenario.fault(kind, self.t_s) if self.scenario.faults else None

    @property
    def height_m(self) -> float:
        return -float(self.truth.position_ned_m[2])

    def _pilot_hold(self, descend: bool) -> VehicleCommand:
        """The safety pilot on the sticks: level against the drift he sees, the height held (or a descent)."""
        yaw = self.truth.yaw_rad
        vn, ve = self.truth.velocity_ned_m_s[:2]
        forward, right = math.cos(yaw) * vn + math.sin(yaw) * ve, -math.sin(yaw) * vn + math.cos(yaw) * ve
        return VehicleCommand(roll_rad=-PILOT_BRAKE_RAD_PER_M_S * right, pitch_rad=PILOT_BRAKE_RAD_PER_M_S * forward,
                              yaw_rate_rad_s=0.0, velocity_down_m_s=PILOT_DESCENT_M_S if descend else 0.0)

    def _update_switch(self) -> None:
        if self._fault(FaultKind.PILOT_TAKEOVER) is not None and self.switch_on:
            log.warning("t=%.2f s: the pilot flips the serial switch off (the scenario's pilot_takeover) and holds "
                        "the vehicle", self.t_s)
            self.switch_on, self.pilot, self.switched_off_s = False, True, self.t_s
        if self.pilot and not self.pilot_landing and self.t_s - self.switched_off_s >= PILOT_HOLD_S:
            log.info("t=%.2f s: the pilot lands the vehicle", self.t_s)
            self.pilot_landing = True
        silent = self.last_command_s is None or self.t_s - self.last_command_s > PILOT_REACTION_S
        if self.switch_on and self.motors_on and not self.truth.landed and silent:
            log.warning("t=%.2f s: no serial command for %.1f s with the vehicle in the air: the safety pilot flips "
                        "the serial switch off and lands it", self.t_s, PILOT_REACTION_S)
            self.switch_on, self.pilot, self.pilot_landing, self.switched_off_s = False, True, True, self.t_s

    def _motor_gesture(self, c: CtrlInput) -> None:
        gesture = c.ctrl & Ctrl.THRUST and c.ctrl & Ctrl.YAW and c.thrust <= GESTURE_THRUST_MAX and \
            abs(c.yaw) >= GESTURE_YAW_MIN
        if not gesture:
            self._gesture_s = None
            return
        if self._gesture_s is None:
            self._gesture_s = self.t_s
        elif self.t_s - self._gesture_s >= GESTURE_HOLD_S:
            self.motors_on = not self.motors_on
            self._gesture_s = None
            log.info("t=%.2f s: motors %s (stick gesture)", self.t_s, "on" if self.motors_on else "off")

    def _vehicle_command(self) -> VehicleCommand:
        off = VehicleCommand(roll_rad=0.0, pitch_rad=0.0, yaw_rate_rad_s=0.0, thrust_norm=0.0)
        serial = self.switch_on and self.command is not None
        if serial:
            self._motor_gesture(self.command)
        if not self.motors_on:
            return off
        if self.pilot:
            if self.pilot_landing and self.truth.landed:
                self._rest_s = self._rest_s if self._rest_s is not None else self.t_s
                if self.t_s - self._rest_s >= 1.0:
                    self.motors_on = False
                    log.info("t=%.2f s: the pilot stopped the motors on the ground", self.t_s)
                return off
            return self._pilot_hold(self.pilot_landing)
        if not serial:
            return off if self.truth.landed else self._pilot_hold(False)
        c, sticks = self.command, self._pilot_hold(False)
        roll = -c.roll * STICK_ANGLE_RAD if c.ctrl & Ctrl.ROLL else sticks.roll_rad
        pitch = -c.pitch * STICK_ANGLE_RAD if c.ctrl & Ctrl.PITCH else sticks.pitch_rad
        yaw_rate = c.yaw * STICK_YAW_RATE_RAD_S if c.ctrl & Ctrl.YAW else 0.0
        if c.ctrl & Ctrl.THRUST:
            if c.thrust <= GESTURE_THRUST_MAX and abs(c.yaw) >= GESTURE_YAW_MIN:
                yaw_rate = 0.0   # the gesture's yaw turns nothing: the LL takes it as the motor switch
            return VehicleCommand(roll_rad=roll, pitch_rad=pitch, yaw_rate_rad_s=yaw_rate,
                                  thrust_norm=max(0, min(THRUST_MAX, c.thrust)) / THRUST_MAX)
        return VehicleCommand(roll_rad=roll, pitch_rad=pitch, yaw_rate_rad_s=yaw_rate, velocity_down_m_s=0.0)

    def tick(self) -> None:
        """One 5 ms step: the switch, the motors, the physics, the line, the camera."""
        w = self.scenario.wind
        if w.gust_std_m_s > 0.0:
            self.gust = ou_step(self.gust, self.rng, TICK_S, w.gust_std_m_s, w.gust_tau_s)
        self.wind = np.array(w.mean_ned_m_s, dtype=float) + np.array([self.gust[0], self.gust[1], 0.0])
        self.attitude_error.step(TICK_S)
        self.height_drift_m = float(ou_step(np.array([self.height_drift_m]), self.rng, TICK_S, HEIGHT_DRIFT_STD_M,
                                            HEIGHT_DRIFT_TAU_S)[0])
        self._update_switch()
        before = self.truth
        self.truth = step(self.truth, self._vehicle_command(), self.params, TICK_S, self.wind)
        self._euler_rates = euler_rates(before, self.truth, TICK_S)
        self.body_rates = tuple(float(v) for v in euler_rates_to_body(before, self.truth, TICK_S))
        if self.motors_on:
            self.up_time_s += TICK_S
            ratio = max(self.truth.thrust_norm, 0.0) / self.profile.sim.hover_thrust_norm
            self.energy_used_wh += self.profile.sim.hover_power_w * ratio ** 1.5 * TICK_S / 3600.0
        self.t_s += TICK_S
        self._ticks += 1
        if self._truth_file is not None and self._ticks % 2 == 0:
            self._truth_file.row(self.t_s, self.truth, self.wind, self.motors_on,
                                 "pilot" if self.pilot else "serial", 100.0 * (1.0 - min(
                                     self.energy_used_wh / self.profile.sim.battery_capacity_wh, 1.0)))
        self._flush_line()
        if self._range_fd is not None and self.t_s + 1e-9 >= self._next_range_s:
            self._next_range_s += 1.0 / self.profile.rangefinder.rate_hz
            self._send_range()
        if self.camera is not None and self.t_s + 1e-9 >= self._next_frame_s:
            self._next_frame_s += 1.0 / self.profile.camera.rate_hz
            self.camera.send(self.t_s, self.truth, self._euler_rates)

    async def run_lockstep(self, connection: str, duration_s: float | None = None) -> None:
        """Step in lockstep with one companion (companion/lockstep.py): each step announces the items put on the
        line and the camera frames so far; the companion's polls and commands act at the step boundary after its
        DONE counted them. When the companion leaves with the vehicle in the air, the safety pilot lands it, paced
        at ``speedup``."""
        server = LockstepServer(connection)
        await server.accept()
        if self.camera is not None:
            while not self.camera.clients:   # its frames count from the first tick
                await asyncio.sleep(0.01)
        waiting = False
        try:
            while duration_s is None or self.t_s < duration_s:
                for _ in range(STEP_TICKS):
                    self.tick()
                if waiting and not await server.done(self.received):
                    break
                while self._inputs:
                    self._handle(self._inputs.popleft())
                self._apply_plug(lockstep=True)
                server.announce(self.t_s, self.items_sent, self.camera.frames_written if self.camera is not None else 0)
                waiting = True
            else:
                return
        finally:
            server.close()
        self._inputs = None
        if self.motors_on:
            log.warning("lockstep: the companion left at t=%.2f s with the motors on: running on at %gx real time "
                        "until the safety pilot has it down", self.t_s, self.speedup)
            await self.run(duration_s, until=lambda: not self.motors_on)

    async def run(self, duration_s: float | None = None, until=None) -> None:
        """Paced at ``speedup`` on the wall clock, until ``duration_s`` (or ``until()``)."""
        loop = asyncio.get_running_loop()
        start, t0 = loop.time(), self.t_s
        while (duration_s is None or self.t_s < duration_s) and not (until is not None and until()):
            self.tick()
            self._apply_plug()
            delay = start + (self.t_s - t0) / self.speedup - loop.time()
            await asyncio.sleep(max(delay, 0.0))   # yields to the line even when late
