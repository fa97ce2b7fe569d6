"""The AscTec Pelican driver (issue 16): the drone interface (drivers/base.py) over the AutoPilot's stock serial
protocol (route 1, docs/protocols.md B.1; the framing in drivers/pelican/serial_protocol.py), on HL serial 0.

The line: ``pelican:DEVICE[:BAUD]`` (default 57600 8N1, the HL firmware's rate), opened raw with termios (the
standard library's own serial control: no extra package needed for a tty); the reads come through the event
loop (``add_reader``). Each ``POLL_PERIOD_S`` (30 ms, 33 Hz) the driver polls RC_DATA, then IMU_CALCDATA (and
LL_STATUS every fourth time) in a second poll, and sends one CTRL_INPUT when it commands: at 57600 baud the answers
(44 + 103 + 27 / 4 bytes, and the 5-byte acknowledgement) use 92 % of the line. RC_DATA comes first so that the
pilot's switch is seen within one poll period (behind IMU_CALCDATA it took two: 0.06 s). The AutoPilot reads what a
cycle's polls ask for as it takes them and sends it back to back, so a structure queued behind another (IMU_CALCDATA
behind RC_DATA: 7.6 ms) is older than its arrival less its own time on the line: each is stamped with the time the
first structure of its cycle's answer began to arrive (``_sampled_s``). Stamped by its own arrival, the attitude was
7.6-15 ms older than said, and the camera flights at height lost the flow's derotation (the hexagon 0.09 / 0.69 ->
1.78 / 4.91 m).

The Pelican has no hover of its own without GPS (its LL holds the attitude, and the height on its pressure
sensor, from the pilot's sticks), so take-off, hover and landing are the driver's, as in the MAVwork proxy that
flew the paper's Pelican (original-code-notes section 4.3), on the companion's own estimate (``attach_estimate``):
- hover: level against the estimated velocity (a PI, 3 deg per m/s, Ti 5 s, at most ``control.max_tilt_deg``),
  the height held at where the hover began;
- thrust always from a climb-rate PI with the hover thrust fed forward (``control.thrust``: the proxy's
  AltSpeedController, Kp 0.1, Ki 0.04, feed-forward 0.6), divided by the tilt's cosine;
- take-off: the motors started with the stick gesture (thrust 0, yaw -2047, held until LL_STATUS says they run;
  CCNY's sequence), then a climb at 0.3 m/s to 0.5 m (the proxy's), then hover: the companion climbs the rest;
- landing: a descent at 0.4 m/s; below 0.3 m (estimated) the hover thrust's 80 % for 1 s, then the motors
  stopped with the gesture.
In MOVING the companion's AttitudeTarget goes out as is: roll and pitch as stick counts (25 mdeg a count), the yaw
rate (120 mdeg/s a count), the thrust of the cascade's thrust stage (counts / 4095).

Axes (docs/protocols.md B.1, CCNY's asctec_proc): our roll = -AscTec roll, pitch = -AscTec nick, yaw = the AscTec
heading; the commands alike (the yaw command's sign is unverified: docs/drivers.md says how to check it).

Safety: the pilot's R/C channel-5 switch (RC_DATA) enables serial control. Taking off is refused while it is off;
flipped off in flight, the pilot has taken over: the driver stops sending commands at once, says so, and the mode
leaves MOVING (the executor ends the flight; a landing asked for then is refused: the pilot lands it). No answer
for ``LINK_TIMEOUT_S`` is link loss. Heights: from the rangefinder the profile names (``rangefinder``, read by the
companion on its own serial line: drivers/rangefinder.py) while it has a reading within its range, else the
AutoPilot's fused height (IMU_CALCDATA ``height``) relative to its value on the ground before take-off (a barometer
in the EKF's terms).
"""

from __future__ import annotations

import asyncio
import logging
import math
import os
import termios
import time
from collections import deque

from companion.clock import Clock
from companion.control.pid import Gains, PidState, pid_step
from companion.messages import AltitudeSample, AttitudeSample, AttitudeTarget, DroneMode, VehicleStatus
from drivers.base import Capabilities, DriverError, DroneDriver
from drivers.rangefinder import RangeReading, SerialRangefinder
from drivers.pelican.serial_protocol import (ANSWER_ORDER, STICK_MAX, THRUST_MAX, Ack, Ctrl, CtrlInput, Frame,
                                             FrameReader, ImuCalc,
                                             LlStatus, Packet, RcData, encode_ctrl_input, encode_poll)
from drivers.serial_port import make_raw, release

log = logging.getLogger("companion.driver.pelican")

DEFAULT_BAUD = 57600
BAUD_RATES = (9600, 19200, 38400, 57600, 115200, 230400)   # the host side of HL serial 0 (the firmware: 57600)
POLL_PERIOD_S = 0.03
STATUS_EVERY = 4                 # LL_STATUS every fourth poll
RANGE_FRESH_PERIODS = 2.5        # the rangefinder's height stands while its last reading is this many periods old
LINK_TIMEOUT_S = 0.5
OPEN_TIMEOUT_S = 10.0
STICK_ANGLE_RAD = math.radians(25e-3)
STICK_YAW_RATE_RAD_S = math.radians(120e-3)
MOTOR_GESTURE = CtrlInput(0, 0, -STICK_MAX, 0, int(Ctrl.YAW | Ctrl.THRUST))
MOTOR_TIMEOUT_S = 3.0            # CCNY: up to 15 gestures 0.2 s apart
TAKEOFF_CLIMB_M_S, TAKEOFF_HEIGHT_M = 0.3, 0.5
LANDING_DESCENT_M_S, LANDING_FLARE_M, FLARE_S, FLARE_THRUST_SHARE = 0.4, 0.3, 1.0, 0.8
HOVER_GAINS = Gains(math.radians(3.0), math.radians(3.0) / 5.0, 0.0)   # per m/s: the proxy's Kp, Ti 5 s
HEIGHT_GAIN_PER_S, HEIGHT_CLIMB_MAX_M_S = 0.8, 0.3
STATE_TIMEOUT_S = 20.0
HEIGHT_STD_M = 0.1               # the fused height's noise as the EKF takes it (its drift is slower)


def parse_pelican_connection(text: str) -> tuple[str, int]:
    """``pelican:DEVICE[:BAUD]`` (``pelican:/dev/ttyUSB0:57600``) -> device and baud rate."""
    if not text.startswith("pelican:") or len(text) <= len("pelican:"):
        raise ValueError(f"{text!r}: expected pelican:DEVICE[:BAUD], e.g. pelican:/dev/ttyUSB0:57600")
    rest = text[len("pelican:"):]
    device, _, baud_text = rest.rpartition(":")
    if not device or not baud_text.isdigit():
        device, baud = rest, DEFAULT_BAUD
    else:
        baud = int(baud_text)
    if baud not in BAUD_RATES:
        raise ValueError(f"{text!r}: baud rate {baud} is not one of {', '.join(map(str, BAUD_RATES))} (the AutoPilot's "
                         "HL serial 0 runs at 57600)")
    return device, baud


def _clamp_count(value: float, limit: int) -> int:
    return int(max(-limit, min(limit, round(value))))


class PelicanDriver(DroneDriver):
    capabilities = Capabilities(takes_thrust=True, reports_body_velocity=False, reports_range=False, has_camera=False,
                                min_command_rate_hz=1.0 / POLL_PERIOD_S)
    link_timeout_s = LINK_TIMEOUT_S

    def __init__(self, connection: str, clock: Clock, profile, *, command_timeout_s: float = 0.5):
        super().__init__(clock, command_timeout_s)
        self.device, self.baud = parse_pelican_connection(connection)
        self.profile = profile
        thrust = profile.control.thrust
        if thrust is None:
            raise DriverError(f"profile {profile.name}: the Pelican takes thrust, so the profile needs control.thrust "
                              "(its hover thrust and climb-rate gains)")
        self.thrust = thrust
        self.max_tilt_rad = profile.control.max_tilt_rad
        self.reader = FrameReader()
        self.fd: int | None = None
        self.held = None                    # companion.lockstep.Held in lockstep
        self.sent_items = 0                 # polls and commands written (the lockstep's count)
        self.imu: ImuCalc | None = None
        self.ll: LlStatus | None = None
        self.rc: RcData | None = None
        self.ground_height_m: float | None = None   # the fused height while on the ground (the height's zero)
        self.estimate = None                # the companion's estimate (attach_estimate)
        self.commanding = False             # CTRL_INPUT goes out
        self.pilot_has_it = False
        self._target: AttitudeTarget | None = None   # MOVING: the companion's command
        self._own: str | None = None        # the driver's own flight: "gesture", "climb", "hover", "descend", "flare"
        self._hold_height_m: float | None = None
        self._climb_ref_m_s = 0.0
        self._vx = self._vy = self._climb = PidState()
        self._last_own_s: float | None = None
        self._flare_since_s: float | None = None
        self._polls = 0
        self._answers: deque = deque()      # per poll: [when the AutoPilot read it, the structures still to come]
        self.acks = 0
        self.unplugs = 0
        self.stopped = False                # the driver's run has ended (the flight is over)
        rf = profile.rangefinder
        self.rangefinder = None if rf is None else SerialRangefinder(rf.device, rf.baud, rf.reading_unit_m,
                                                                     self._deliver)
        self._range_s: float | None = None  # the last reading within the rangefinder's range

    # ---- the line ----------------------------------------------------------------------------------------
    def attach_estimate(self, estimate) -> None:
        """The companion's estimate (a callable returning a StateEstimate or None): the Pelican's take-off, hover
        and landing are flown on it."""
        self.estimate = estimate

    def sources(self) -> dict[str, str]:
        return {"attitude": "IMU_CALCDATA (AscTec AutoPilot)",
                "altitude": (f"the rangefinder on {self.rangefinder.device} within its range, else " if self.rangefinder
                             else "") + "IMU_CALCDATA fused height, relative to the ground before take-off",
                "horizontal velocity": "none: the companion's camera flow"}

    @property
    def serial_enabled(self) -> bool | None:
        return None if self.rc is None else self.rc.serial_enabled

    def hold(self):
        """Lockstep: hold what the lines bring (frames and acknowledgements, each an item, and the rangefinder's
        readings) until released."""
        from companion.lockstep import Held

        self.held = Held(self._on_item)
        return self.held

    def _deliver(self, item) -> None:
        if self.held is not None:
            self.held.put(item)
        else:
            self._on_item(item)

    def _open_device(self) -> None:
        """Open the device raw at the baud rate: FileNotFoundError while it is not there, DriverError when it is not
        a serial port or cannot be opened."""
        try:
            fd = os.open(self.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except FileNotFoundError:
            raise
        except OSError as exc:
            raise DriverError(f"{self.device}: cannot open it: {exc.strerror}") from None
        try:
            make_raw(fd, self.baud, local=True)   # no modem lines, no RTS/CTS
        except termios.error as exc:
            os.close(fd)
            raise DriverError(f"{self.device}: not a serial port ({exc})") from None
        self.fd = fd
        asyncio.get_running_loop().add_reader(fd, self._readable)

    async def open(self) -> None:
        """Open the serial device (it may not exist yet: a simulated AutoPilot starting, a USB adapter enumerating)."""
        deadline = time.monotonic() + OPEN_TIMEOUT_S
        while True:
            try:
                self._open_device()
                if self.rangefinder is not None:
                    self.rangefinder.reopen()
                return
            except FileNotFoundError:
                if time.monotonic() > deadline:
                    raise DriverError(f"{self.device}: no such serial device (is the AutoPilot's cable plugged "
                                      "in?)") from None
                await asyncio.sleep(0.05)

    def close(self) -> None:
        if self.rangefinder is not None:
            self.rangefinder.close()
        if self.fd is not None:
            release(self.fd)
            self.fd = None

    def _unplugged(self, exc: OSError) -> None:
        """The device went away (a USB adapter unplugged, the pty closed): closed here, reopened by the run loop when
        it is back; meanwhile nothing is heard, which is link loss after LINK_TIMEOUT_S."""
        if self.stopped:
            log.info("serial device %s closed after the flight (%s)", self.device, exc.strerror or exc)
            self.close()
            return
        log.error("serial device %s gone (%s): the cable is out; reopening it when it is back", self.device,
                  exc.strerror or exc)
        self.close()
        self.unplugs += 1

    def _replug(self) -> None:
        try:
            self._open_device()
        except (FileNotFoundError, DriverError):
            return
        self.reader = FrameReader()   # a partial frame from before is gone with the old line
        log.warning("serial device %s back: polling the AutoPilot again", self.device)

    def _readable(self) -> None:
        try:
            data = os.read(self.fd, 4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:   # EIO: the other end went away (the cable, the simulated AutoPilot)
            self._unplugged(exc)
            return
        if not data:   # end of file: the same (a raw tty reads at least a byte otherwise)
            self._unplugged(OSError("end of file"))
            return
        problems = self.reader.problems
        for item in self.reader.feed(data):
            if self.held is not None:
                self.held.put(item)
            else:
                self._on_item(item)
        if self.reader.problems > problems and (problems == 0 or self.reader.problems // 100 > problems // 100):
            log.warning("serial line: %s (%d problems so far; the frames behind them are kept)",
                        self.reader.last_problem, self.reader.problems)

    def _write(self, data: bytes) -> None:
        if self.fd is None:
            return
        try:
            os.write(self.fd, data)
        except BlockingIOError:
            log.debug("serial write: the line is full, %d bytes dropped", len(data))
            return
        except OSError as exc:
            self._unplugged(exc)
            return
        self.sent_items += 1   # what reached the line (the lockstep's peer counts what it reads)

    def _poll_cycle(self, *masks: Packet) -> None:
        """This cycle's polls, written back to back: the AutoPilot reads what they ask for as it takes them and
        sends it back to back, each poll's structures in ascending bits (``_sampled_s``)."""
        for mask in masks:
            self._write(encode_poll(int(mask)))
        self._answers.append([None, [d for mask in masks for bit, d in ANSWER_ORDER if mask & bit]])

    def _sampled_s(self, descriptor: int, started_s: float) -> float:
        """When the AutoPilot read a structure that began to arrive at ``started_s``: with the first structure of the
        same cycle's answer, when that one began to arrive (the others were queued behind it). The answers come in
        the order of the polls, so the frame is the next one expected (the ones skipped were lost on the line)."""
        answers = self._answers
        while answers:
            entry = answers[0]
            expected = entry[1]
            while expected and expected[0] != descriptor:
                expected.pop(0)
            if expected:
                expected.pop(0)
                if entry[0] is None:
                    entry[0] = started_s
                if not expected:
                    answers.popleft()
                return entry[0]
            answers.popleft()
        return started_s

    # ---- what the AutoPilot says -------------------------------------------------------------------------
    def _on_item(self, item) -> None:
        now = self.clock.now_s()
        if isinstance(item, RangeReading):   # not the AutoPilot's: its link's health is not in it
            self._on_range(item, now)
            return
        self.last_heard_s = now
        if isinstance(item, Ack):
            self.acks += 1
            return
        if not isinstance(item, Frame):
            return
        wire_s = (len(item.payload) + 11) * 10.0 / self.baud   # the frame's time on the line
        sampled_s = self._sampled_s(item.descriptor, now - wire_s)
        try:
            value = item.decode()
        except ValueError as exc:
            log.warning("serial line: frame %#04x not decoded: %s", item.descriptor, exc)
            return
        if isinstance(value, ImuCalc):
            self.imu = value
            self.publish(AttitudeSample(stamp_s=now, roll_rad=-value.roll_rad, pitch_rad=-value.nick_rad,
                                        yaw_rad=math.remainder(value.yaw_rad, 2 * math.pi),
                                        roll_rate_rad_s=-value.roll_rate_rad_s, pitch_rate_rad_s=-value.nick_rate_rad_s,
                                        yaw_rate_rad_s=value.yaw_rate_rad_s, vehicle_time_s=sampled_s,
                                        source="asctec"))
            if self.ground_height_m is None or self._on_ground():
                self.ground_height_m = value.height_m
            if not self._range_fresh(now):   # the rangefinder's height when it has one, else the AutoPilot's
                self.publish(AltitudeSample(stamp_s=now, altitude_m=value.height_m - self.ground_height_m,
                                            std_m=HEIGHT_STD_M, source="barometer"))
        elif isinstance(value, LlStatus):
            self.ll = value
            if not value.motors_on and self.mode not in (DroneMode.IDLE, DroneMode.EMERGENCY) and \
                    (self.pilot_has_it or self.mode is DroneMode.LANDING) and self._own != "gesture":
                log.info("the Pelican's motors are off: landed")
                self._own, self.commanding = None, False
                self._set_mode(DroneMode.LANDING)
                self.vehicle_landed()
            self._publish_status()
        elif isinstance(value, RcData):
            was = self.rc.serial_enabled if self.rc is not None else None
            self.rc = value
            if was and not value.serial_enabled:
                self._pilot_took_over()

    def _on_range(self, reading: RangeReading, now: float) -> None:
        """A rangefinder reading within its range is the height, tilt-corrected with the latest attitude; one outside
        it (too close, no echo) is none, and the AutoPilot's height stands in until readings come back."""
        rf = self.profile.rangefinder
        if not rf.min_range_m < reading.distance_m < rf.max_range_m:   # at its minimum: closer (or on the ground)
            return
        tilt = 1.0 if self.imu is None else math.cos(self.imu.roll_rad) * math.cos(self.imu.nick_rad)
        self._range_s = now
        self.publish(AltitudeSample(stamp_s=now, altitude_m=reading.distance_m * tilt, std_m=rf.std_m,
                                    source="rangefinder"))

    def _range_fresh(self, now: float) -> bool:
        return self._range_s is not None and now - self._range_s <= RANGE_FRESH_PERIODS / self.profile.rangefinder.rate_hz

    def _on_ground(self) -> bool:
        return self.ll is None or not self.ll.motors_on

    def _publish_status(self) -> None:
        ll = self.ll
        landed = self._on_ground()
        volts = ll.battery_1_v if ll is not None else None
        pct = None if volts is None else max(0.0, min(100.0, 100.0 * (volts - 10.5) / (12.4 - 10.5)))
        self.status = VehicleStatus(stamp_s=self.clock.now_s(), mode=self.mode, armed=not landed, landed=landed,
                                    battery_pct=pct, battery_v=volts, link_ok=self.link_ok, source="asctec")
        self.publish(self.status)

    def _pilot_took_over(self) -> None:
        """The serial switch went off: the pilot has the vehicle. Nothing more is commanded, at once."""
        self.commanding = False
        self._own = None
        if self.mode in (DroneMode.IDLE, DroneMode.EMERGENCY):
            log.warning("the pilot's serial switch (R/C channel 5) is off")
            return
        self.pilot_has_it = True
        log.error("the pilot flipped the serial switch (R/C channel 5) off in flight: the pilot has the vehicle, "
                  "the companion stopped commanding it")
        self._set_mode(DroneMode.HOVERING)   # the vehicle is flown by someone else: MOVING is over

    def left_control_reason(self) -> str | None:
        if self.pilot_has_it:
            return ("the pilot took over: the serial switch (R/C channel 5) went off in flight, and the companion "
                    "stopped commanding")
        return None

    def in_the_air(self) -> str | None:
        if self.ll is not None and self.ll.motors_on:
            return "the AscTec AutoPilot reports its motors running"
        return None

    # ---- connecting ---------------------------------------------------------------------------------------
    async def _first_step(self) -> None:
        """In lockstep, nothing goes out before the first step (the simulated AutoPilot's pty may not be read)."""
        if self.held is not None:
            await self.clock.sleep_until(1e-6)

    async def connect(self, timeout_s: float = 15.0) -> None:
        if self.fd is None:
            await self.open()
        await self._first_step()
        deadline = self.clock.now_s() + timeout_s
        while self.imu is None or self.ll is None or self.rc is None:
            if self.clock.now_s() > deadline:
                missing = [n for n, v in (("IMU_CALCDATA", self.imu), ("LL_STATUS", self.ll), ("RC_DATA", self.rc))
                           if v is None]
                raise DriverError(f"no answer from the AscTec AutoPilot on {self.device} at {self.baud} baud within "
                                  f"{timeout_s:g} s (missing {', '.join(missing)}; {self.reader.problems} bytes or "
                                  "frames unreadable): is HL serial 0 wired, 57600 8N1?")
            self._poll_cycle(Packet.LL_STATUS | Packet.IMU_CALCDATA | Packet.RC_DATA)
            await self.clock.sleep_until(self.clock.now_s() + 0.1)
        log.info("AscTec AutoPilot on %s at %d baud: battery %.1f V, motors %s, serial switch %s", self.device,
                 self.baud, self.ll.battery_1_v, "on" if self.ll.motors_on else "off",
                 "on" if self.rc.serial_enabled else "OFF")

    async def run(self) -> None:
        """Every 30 ms: the poll, and the command while commanding; link loss and the command timeout."""
        await self._first_step()
        try:
            await self._poll_loop()
        finally:
            self.stopped = True   # the flight is over: the line closing now (the SITL exits) is no cable pulled
            if self.rangefinder is not None:
                self.rangefinder.close()

    async def _poll_loop(self) -> None:
        while True:
            if self.fd is None:
                self._replug()
            if self.rangefinder is not None and self.rangefinder.fd is None:
                self.rangefinder.reopen()
            mask = Packet.IMU_CALCDATA
            if self._polls % STATUS_EVERY == 0:
                mask |= Packet.LL_STATUS
            self._polls += 1
            self._poll_cycle(Packet.RC_DATA, mask)   # the switch first: seen within one poll period
            if self.commanding and not self.pilot_has_it and self.serial_enabled:
                command = self._command()
                if command is not None:
                    self._write(encode_ctrl_input(command))
            if self.last_heard_s is not None and not self.link_ok and self.status is not None and self.status.link_ok:
                log.error("no answer from the AscTec AutoPilot for %.2f s: link lost", LINK_TIMEOUT_S)
                self._publish_status()
            self.check_command_timeout()
            await self.clock.sleep_until(self.clock.now_s() + POLL_PERIOD_S)

    # ---- commands --------------------------------------------------------------------------------------------
    def _counts(self, roll_rad: float, pitch_rad: float, yaw_rate_rad_s: float, thrust_norm: float) -> CtrlInput:
        return CtrlInput(pitch=_clamp_count(-pitch_rad / STICK_ANGLE_RAD, STICK_MAX),
                         roll=_clamp_count(-roll_rad / STICK_ANGLE_RAD, STICK_MAX),
                         yaw=_clamp_count(yaw_rate_rad_s / STICK_YAW_RATE_RAD_S, STICK_MAX),
                         thrust=int(max(0, min(THRUST_MAX, round(thrust_norm * THRUST_MAX)))), ctrl=int(Ctrl.ALL))

    def _command(self) -> CtrlInput | None:
        if self._own == "gesture":
            return MOTOR_GESTURE
        if self.mode is DroneMode.MOVING and self._target is not None:
            t = self._target
            if t.thrust_norm is None:
                raise DriverError("the Pelican takes thrust: the controller's thrust stage must be on")
            return self._counts(t.roll_rad, t.pitch_rad, t.yaw_rate_rad_s, t.thrust_norm)
        if self._own is not None:
            return self._own_command()
        return None

    def _own_command(self) -> CtrlInput:
        """The driver's own flight (take-off, hover, landing) on the companion's estimate."""
        now = self.clock.now_s()
        dt = min(max(now - self._last_own_s, 1e-3), 0.1) if self._last_own_s is not None else POLL_PERIOD_S
        self._last_own_s = now
        est = self.estimate() if self.estimate is not None else None
        hover = self.thrust.hover_thrust_norm
        if est is None:
            return self._counts(0.0, 0.0, 0.0, 0.0 if self._own in ("descend", "flare") else hover)
        height, climb = -est.position_ned_m[2], -est.velocity_ned_m_s[2]
        # level against the estimated velocity (world frame), then into the body frame
        self._vx, tn = pid_step(HOVER_GAINS, self.max_tilt_rad, self._vx, -est.velocity_ned_m_s[0], dt)
        self._vy, te = pid_step(HOVER_GAINS, self.max_tilt_rad, self._vy, -est.velocity_ned_m_s[1], dt)
        c, s = math.cos(est.yaw_rad), math.sin(est.yaw_rad)
        forward, right = c * tn + s * te, -s * tn + c * te
        pitch, roll = -forward, right
        if self._own == "climb":
            climb_ref = TAKEOFF_CLIMB_M_S
        elif self._own == "descend":
            climb_ref = -LANDING_DESCENT_M_S
            if height < LANDING_FLARE_M:
                self._own, self._flare_since_s = "flare", now
        else:
            if self._hold_height_m is None:
                self._hold_height_m = height
            climb_ref = max(-HEIGHT_CLIMB_MAX_M_S, min(HEIGHT_CLIMB_MAX_M_S,
                                                       HEIGHT_GAIN_PER_S * (self._hold_height_m - height)))
        if self._own == "flare":
            return self._counts(roll, pitch, 0.0, FLARE_THRUST_SHARE * hover)
        t = self.thrust
        limit = max(t.thrust_max_norm - hover, hover - t.thrust_min_norm)
        self._climb, delta = pid_step(Gains(t.kp_per_m_s, t.ki_per_m, 0.0), limit, self._climb, climb_ref - climb, dt)
        tilt_cos = max(math.cos(roll) * math.cos(pitch), 0.5)
        thrust = max(t.thrust_min_norm, min(t.thrust_max_norm, (hover + delta) / tilt_cos))
        return self._counts(roll, pitch, 0.0, thrust)

    def _refuse_without_serial(self, action: str, need_link: bool = True) -> None:
        if self.pilot_has_it:
            raise DriverError(f"{action} refused: the pilot has the vehicle (the serial switch went off in flight)")
        if not need_link:
            return   # a landing is sent whatever the line: it goes out when the line is back
        if not self.link_ok:
            raise DriverError(f"{action} refused: no answer from the AscTec AutoPilot")
        if not self.serial_enabled:
            raise DriverError(f"{action} refused: serial control is off (the pilot's R/C channel-5 switch); the "
                              "AutoPilot ignores every command until it is on")

    async def _until(self, condition, what: str, timeout_s: float = STATE_TIMEOUT_S) -> None:
        deadline = self.clock.now_s() + timeout_s
        while not condition():
            if self.pilot_has_it:
                raise DriverError(f"{what}: the pilot has the vehicle (the serial switch went off)")
            if self.clock.now_s() > deadline:
                raise DriverError(f"{what}: not done after {timeout_s:g} s")
            await self.clock.sleep_until(self.clock.now_s() + POLL_PERIOD_S)

    def _height(self) -> float | None:
        est = self.estimate() if self.estimate is not None else None
        return None if est is None else -est.position_ned_m[2]

    async def _takeoff(self, altitude_m: float) -> None:
        self._refuse_without_serial("take-off")
        if self.estimate is None:
            raise DriverError("take-off refused: the Pelican's take-off is flown on the companion's estimate, and "
                              "none is attached")
        self._vx = self._vy = self._climb = PidState()
        self._own, self.commanding = "gesture", True
        await self._until(lambda: self.ll is not None and self.ll.motors_on, "motor start (stick gesture)",
                          MOTOR_TIMEOUT_S)
        self._hold_height_m, self._last_own_s = None, None
        self._own = "climb"
        target = min(altitude_m, TAKEOFF_HEIGHT_M)
        await self._until(lambda: (self._height() or 0.0) >= target, f"the climb to {target:.1f} m")
        self._own = "hover"
        log.info("Pelican take-off done at %.2f m (asked %.2f m: the companion climbs the rest)", self._height(),
                 altitude_m)

    async def _hover(self) -> None:
        self._target, self._hold_height_m = None, None
        self._vx = self._vy = PidState()
        self._own = "hover"

    async def _start_moving(self, first: AttitudeTarget, latest) -> None:
        self._refuse_without_serial("moving")
        self._target = latest() or first
        self._own = None

    def _move(self, target: AttitudeTarget) -> None:
        self._target = target

    async def _land(self) -> None:
        if self.pilot_has_it:
            log.warning("the pilot has the vehicle: its landing is the pilot's (nothing is commanded); waiting for its "
                        "motors to stop")
            return
        self._refuse_without_serial("landing", need_link=False)
        self._target, self._own = None, "descend"
        self._vx = self._vy = PidState()
        self.commanding = True
        await self._until(lambda: self._own == "flare" and self.clock.now_s() - self._flare_since_s >= FLARE_S,
                          "the landing's descent")
        self._own = "gesture"
        await self._until(lambda: self.ll is not None and not self.ll.motors_on, "motor stop (stick gesture)",
                          MOTOR_TIMEOUT_S)
        self._own, self.commanding = None, False
        self.vehicle_landed()
        self._publish_status()
        log.info("Pelican landed, motors stopped")

    async def _emergency(self) -> None:
        """Motors off at once: the stick gesture held until the AutoPilot says they stopped (the vehicle falls)."""
        self._target, self._own, self.commanding = None, "gesture", True
        try:
            await self._until(lambda: self.ll is not None and not self.ll.motors_on, "motor stop", MOTOR_TIMEOUT_S)
        finally:
            self._own, self.commanding = None, False
