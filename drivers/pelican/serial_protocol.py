"""The AscTec AutoPilot's stock serial protocol (route 1, the HL firmware's "scientific interface"), sans-IO.

What every Pelican speaks without custom firmware (docs/protocols.md B.1; 57600 8N1 on HL serial 0):

- **poll** (host to vehicle): ``>*>p`` + u16 LE bit mask of the structures wanted; the vehicle answers each
  with a **frame** ``>*>`` + u16 LE length + u8 descriptor + payload + u16 LE CRC of the payload alone +
  ``<#<``;
- **CTRL_INPUT** (host to vehicle): ``>*>di`` + six i16 LE (pitch, roll, yaw, thrust, ctrl bits, checksum =
  the sum of the five plus 0xAAAA, as an int16), with no length, CRC or trailer; the vehicle acknowledges it
  with ``>a`` + a descriptor byte + ``a<``.

The CRC is AscTec's: the reflected CRC-16 with polynomial 0x8408, initial value 0x00FF and no final XOR
(avr-libc's ``_crc_ccitt_update`` from 0x00FF; check value 0x9DB8 for ``b"123456789"``).

:class:`FrameReader` takes the serial stream in pieces of any size and returns the frames and the
acknowledgements in it. It never raises on what the line brings: garbage, a frame cut short, a bad CRC or a
length beyond the largest structure are counted (``problems``, ``last_problem``) and skipped, and it resumes
at the next ``>*>`` (or ``>a``) after the bad frame's start, so a valid frame right behind a broken one is
never lost. The structures decode into AscTec's own units and axes (``nick`` is pitch); the rotation into
ours is the driver's.

Not copied from CCNY's asctec_autopilot (docs/protocols.md B.1 lists its bugs): the poll mask goes out as a
real u16, each CRC covers the whole payload, and a frame whose CRC fails is dropped, not published.
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass

POLL_PREFIX = b">*>p"
CTRL_INPUT_PREFIX = b">*>di"
FRAME_START, FRAME_END = b">*>", b"<#<"
ACK_START, ACK_END = b">a", b"a<"
CRC_INIT = 0x00FF
CHECKSUM_OFFSET = 0xAAAA
STICK_MAX = 2047          # pitch, roll, yaw: -2047..+2047
THRUST_MAX = 4095         # 0..4095 = 0..100 %


class Packet(enum.IntFlag):
    """The poll mask's bits (docs/protocols.md B.1)."""

    LL_STATUS = 0x0001
    IMU_RAWDATA = 0x0002
    IMU_CALCDATA = 0x0004
    RC_DATA = 0x0008
    CONTROLLER_OUTPUT = 0x0010
    GPS_DATA = 0x0080
    CURRENT_WAY = 0x0100
    GPS_DATA_ADVANCED = 0x0200


class Descriptor(enum.IntEnum):
    """A response frame's descriptor byte: which structure its payload is."""

    IMU_RAWDATA = 0x01
    LL_STATUS = 0x02
    IMU_CALCDATA = 0x03
    CTRL_OUT = 0x11
    RC_DATA = 0x15
    CTRL_INPUT = 0x17
    CURRENT_WAY = 0x21
    GPS_DATA = 0x23
    GPS_DATA_ADVANCED = 0x29


# The structures this project polls, in the order the AutoPilot answers a poll: ascending bits (docs/protocols.md B.5)
ANSWER_ORDER = ((Packet.LL_STATUS, Descriptor.LL_STATUS), (Packet.IMU_CALCDATA, Descriptor.IMU_CALCDATA),
                (Packet.RC_DATA, Descriptor.RC_DATA))


class Ctrl(enum.IntFlag):
    """CTRL_INPUT's ctrl bits: the axes the serial command drives (the others stay on the R/C sticks)."""

    PITCH = 0x01
    ROLL = 0x02
    YAW = 0x04
    THRUST = 0x08
    ALL = 0x0F


MAX_PAYLOAD = 92          # IMU_CALCDATA, the largest structure polled here; a longer length is line noise
_LL_STATUS = struct.Struct("<4h4b2h")             # 16 bytes
_IMU_CALCDATA = struct.Struct("<6i6h14i")   # docs/protocols.md B.1: 92 bytes
_CTRL_INPUT = struct.Struct("<hhhhhh")
_RC_DATA_HEAD = struct.Struct("<8H8HB")
ANGVEL_COUNTS_PER_DEG_S = 64.8   # IMU_CALCDATA angvel_*: 64.8 counts = 1 deg/s (CCNY's ASC_TO_ROS_ANGVEL)
ACC_COUNTS_PER_G = 10000.0
GRAVITY_M_S2 = 9.81              # AscTec's own conversion (CCNY asctec_proc, the ETH HL firmware)


def crc16(data: bytes, crc: int = CRC_INIT) -> int:
    """AscTec's CRC-16 of ``data`` (reflected, polynomial 0x8408, from 0x00FF, no final XOR)."""
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0x8408 if crc & 1 else crc >> 1
    return crc


def encode_poll(mask: int) -> bytes:
    """``>*>p`` + the u16 mask: the vehicle answers one frame per bit set."""
    if not 0 < mask <= 0xFFFF:
        raise ValueError(f"poll mask {mask:#x}: must be 1..0xFFFF")
    return POLL_PREFIX + struct.pack("<H", mask)


def encode_frame(descriptor: int, payload: bytes) -> bytes:
    """A response frame as the vehicle sends it (for the simulated AutoPilot and the tests)."""
    return FRAME_START + struct.pack("<HB", len(payload), descriptor) + payload + struct.pack("<H", crc16(payload)) \
        + FRAME_END


def _int16(value: int) -> int:
    return (value + 0x8000) % 0x10000 - 0x8000


def ctrl_checksum(pitch: int, roll: int, yaw: int, thrust: int, ctrl: int) -> int:
    """CTRL_INPUT's checksum: the int16 sum of the fields and 0xAAAA."""
    return _int16(pitch + roll + yaw + thrust + ctrl + CHECKSUM_OFFSET)


@dataclass(frozen=True, slots=True)
class CtrlInput:
    """One CTRL_INPUT: stick counts (pitch, roll, yaw -2047..2047; thrust 0..4095) and the axes it drives."""

    pitch: int
    roll: int
    yaw: int
    thrust: int
    ctrl: int


def encode_ctrl_input(command: CtrlInput) -> bytes:
    """``>*>di`` + CTRL_INPUT with its checksum. ValueError for a count out of its range (a command scaled
    wrongly must not go out saturated silently)."""
    for name, value, low, high in (("pitch", command.pitch, -STICK_MAX, STICK_MAX),
                                   ("roll", command.roll, -STICK_MAX, STICK_MAX),
                                   ("yaw", command.yaw, -STICK_MAX, STICK_MAX),
                                   ("thrust", command.thrust, 0, THRUST_MAX), ("ctrl", command.ctrl, 0, 0x0F)):
        if not isinstance(value, int) or not low <= value <= high:
            raise ValueError(f"CTRL_INPUT {name} {value!r}: must be an integer in {low}..{high}")
    fields = (command.pitch, command.roll, command.yaw, command.thrust, command.ctrl)
    return CTRL_INPUT_PREFIX + _CTRL_INPUT.pack(*fields, ctrl_checksum(*fields))


def decode_ctrl_input(data: bytes) -> CtrlInput:
    """The 12 bytes after ``>*>di`` (the simulated AutoPilot's side); ValueError when the checksum fails."""
    if len(data) != _CTRL_INPUT.size:
        raise ValueError(f"CTRL_INPUT is {_CTRL_INPUT.size} bytes, got {len(data)}")
    *fields, checksum = _CTRL_INPUT.unpack(data)
    if ctrl_checksum(*fields) != checksum:
        raise ValueError(f"CTRL_INPUT checksum {checksum} (expected {ctrl_checksum(*fields)})")
    return CtrlInput(*fields)


@dataclass(frozen=True, slots=True)
class LlStatus:
    battery_1_v: float
    battery_2_v: float
    cpu_load_hz: int        # control cycles per second (about 1000)
    compass_enabled: bool
    checksum_errors: int
    flying: bool            # CCNY reads this as "motors on"
    motors_on: bool
    flight_mode: int        # bits as the HLI's (unverified for LL_STATUS): serial interface enabled 0x20
    up_time_s: int          # time the motors have run


@dataclass(frozen=True, slots=True)
class ImuCalc:
    """IMU_CALCDATA in SI units, in AscTec's axes (nick = pitch)."""

    nick_rad: float
    roll_rad: float
    yaw_rad: float            # 0..2 pi
    nick_rate_rad_s: float
    roll_rate_rad_s: float
    yaw_rate_rad_s: float
    acc_calib_m_s2: tuple[float, float, float]
    height_m: float           # fused
    climb_m_s: float          # fused (dheight)
    pressure_height_m: float  # height_reference, from the pressure sensor
    pressure_climb_m_s: float
    mag_heading_rad: float


@dataclass(frozen=True, slots=True)
class RcData:
    """RC_DATA: the R/C receiver's channels (raw in, and out bias-free and remapped to 0..4095) and the lock."""

    channels_in: tuple[int, ...]
    channels_out: tuple[int, ...]
    lock: bool               # valid R/C reception

    @property
    def serial_enabled(self) -> bool:
        """The pilot's channel-5 switch: serial commands act only while it is on (docs/protocols.md B.1)."""
        return self.lock and self.channels_out[SERIAL_SWITCH_CHANNEL] > SERIAL_SWITCH_THRESHOLD


SERIAL_SWITCH_CHANNEL = 4        # R/C channel 5, 0-based
SERIAL_SWITCH_THRESHOLD = 2048   # channels_out runs 0..4095: the switch's upper half is on


def decode_rc_data(payload: bytes) -> RcData:
    """33 bytes packed, or 34 with the C struct's padding (the length field says which)."""
    if len(payload) not in (_RC_DATA_HEAD.size, _RC_DATA_HEAD.size + 1):
        raise ValueError(f"RC_DATA is {_RC_DATA_HEAD.size} or {_RC_DATA_HEAD.size + 1} bytes, got {len(payload)}")
    f = _RC_DATA_HEAD.unpack_from(payload)
    return RcData(tuple(f[:8]), tuple(f[8:16]), bool(f[16]))


def encode_rc_data(rc: RcData) -> bytes:
    return _RC_DATA_HEAD.pack(*rc.channels_in, *rc.channels_out, int(rc.lock))


def encode_ll_status(status: LlStatus) -> bytes:
    """LL_STATUS as the AutoPilot sends it (the simulated AutoPilot's side)."""
    return _LL_STATUS.pack(round(status.battery_1_v * 1e3), round(status.battery_2_v * 1e3), 0, status.cpu_load_hz,
                           int(status.compass_enabled), max(-128, min(127, status.checksum_errors)),
                           int(status.flying), int(status.motors_on), status.flight_mode, min(status.up_time_s, 32767))


def encode_imu_calcdata(imu: ImuCalc) -> bytes:
    """IMU_CALCDATA in AscTec's units and axes (the simulated AutoPilot's side); the fields this module does not
    decode (the accelerations besides the calibrated ones, the magnetometer, the pseudo speeds) are zero."""
    mdeg = 1e3 / math.radians(1.0)
    rate = ANGVEL_COUNTS_PER_DEG_S / math.radians(1.0)
    g = ACC_COUNTS_PER_G / GRAVITY_M_S2
    yaw = math.degrees(imu.yaw_rad) % 360.0
    fields = [round(imu.nick_rad * mdeg), round(imu.roll_rad * mdeg), round(yaw * 1e3) % 360000,
              round(imu.nick_rate_rad_s * rate), round(imu.roll_rate_rad_s * rate), round(imu.yaw_rate_rad_s * rate),
              *(max(-32768, min(32767, round(a * g))) for a in imu.acc_calib_m_s2), 0, 0, 0,
              0, 0, 0, 0, 0, 0, round(math.degrees(imu.mag_heading_rad) % 360.0 * 1e3) % 360000, 0, 0, 0,
              round(imu.height_m * 1e3), round(imu.climb_m_s * 1e3), round(imu.pressure_climb_m_s * 1e3),
              round(imu.pressure_height_m * 1e3)]
    return _IMU_CALCDATA.pack(*fields)


def decode_ll_status(payload: bytes) -> LlStatus:
    (v1, v2, _status, cpu, compass, chksum_errors, flying, motors, mode, up_time) = _LL_STATUS.unpack(payload)
    return LlStatus(v1 / 1e3, v2 / 1e3, cpu, bool(compass), chksum_errors, bool(flying), bool(motors), mode, up_time)


def decode_imu_calcdata(payload: bytes) -> ImuCalc:
    f = _IMU_CALCDATA.unpack(payload)
    mdeg, rate = math.radians(1e-3), math.radians(1.0) / ANGVEL_COUNTS_PER_DEG_S
    g = GRAVITY_M_S2 / ACC_COUNTS_PER_G
    return ImuCalc(nick_rad=f[0] * mdeg, roll_rad=f[1] * mdeg, yaw_rad=f[2] * mdeg,
                   nick_rate_rad_s=f[3] * rate, roll_rate_rad_s=f[4] * rate, yaw_rate_rad_s=f[5] * rate,
                   acc_calib_m_s2=(f[6] * g, f[7] * g, f[8] * g), mag_heading_rad=f[18] * mdeg,
                   height_m=f[22] / 1e3, climb_m_s=f[23] / 1e3, pressure_climb_m_s=f[24] / 1e3,
                   pressure_height_m=f[25] / 1e3)


SIZES = {Descriptor.LL_STATUS: _LL_STATUS.size, Descriptor.IMU_CALCDATA: _IMU_CALCDATA.size}   # RC_DATA: 33 or 34
DECODERS = {Descriptor.LL_STATUS: decode_ll_status, Descriptor.IMU_CALCDATA: decode_imu_calcdata,
            Descriptor.RC_DATA: decode_rc_data}


@dataclass(frozen=True, slots=True)
class Frame:
    descriptor: int
    payload: bytes

    def decode(self):
        """The structure (LlStatus, ImuCalc), or None for one this module does not decode."""
        decoder = DECODERS.get(self.descriptor)
        return decoder(self.payload) if decoder is not None else None


@dataclass(frozen=True, slots=True)
class Ack:
    descriptor: int


def _drop_all_but_a_cut_start(buf: bytearray) -> int:
    """With no start marker in ``buf``: drop it all but a ``>`` or ``>*`` at its end (a marker cut in two by the
    read, completed by the next one); returns how many bytes went."""
    keep = 2 if buf.endswith(b">*") else 1 if buf.endswith(b">") else 0
    dropped = len(buf) - keep
    del buf[:dropped]
    return dropped


class FrameReader:
    """The vehicle-to-host stream, fed in pieces: ``feed(data)`` returns the frames and acknowledgements that
    completed. Never raises: what is not a valid frame is counted and skipped."""

    def __init__(self, max_payload: int = MAX_PAYLOAD):
        self.max_payload = max_payload
        self._buffer = bytearray()
        self.frames = self.acks = self.problems = 0
        self.last_problem = ""

    def _problem(self, what: str) -> None:
        self.problems += 1
        self.last_problem = what

    def _item_at(self, i: int) -> tuple[Frame | Ack | None, int, str]:
        """What starts at ``self._buffer[i]`` (a start marker): (the frame or acknowledgement, its length, "") when
        it is complete and valid; (None, 0, "") when it may still be, but more bytes are needed; (None, 0, why)
        when it cannot be one."""
        buf = self._buffer
        if buf.startswith(ACK_START, i):
            if len(buf) - i < 5:
                return None, 0, ""
            if buf[i + 3:i + 5] != ACK_END:
                return None, 0, "an acknowledgement without its a< end"
            return Ack(buf[i + 2]), 5, ""
        if len(buf) - i < 6:
            return None, 0, ""
        length, descriptor = struct.unpack_from("<HB", buf, i + 3)
        expected = SIZES.get(descriptor)
        if length > self.max_payload or (expected is not None and length != expected):
            return None, 0, f"a frame of descriptor {descriptor:#04x} with length {length}"
        total = 6 + length + 2 + 3
        if len(buf) - i < total:
            return None, 0, ""
        payload = bytes(buf[i + 6:i + 6 + length])
        crc, = struct.unpack_from("<H", buf, i + 6 + length)
        if buf[i + total - 3:i + total] != FRAME_END:
            return None, 0, f"a frame of descriptor {descriptor:#04x} without its <#< end"
        if crc != crc16(payload):
            return None, 0, f"a frame of descriptor {descriptor:#04x} with a bad CRC ({crc:#06x}, computed " \
                            f"{crc16(payload):#06x})"
        return Frame(descriptor, payload), total, ""

    def _next_start(self, after: int) -> int:
        starts = [i for i in (self._buffer.find(FRAME_START, after), self._buffer.find(ACK_START, after)) if i >= 0]
        return min(starts) if starts else -1

    def feed(self, data: bytes) -> list[Frame | Ack]:
        buf = self._buffer
        buf += data
        out: list[Frame | Ack] = []
        while True:
            start = self._next_start(0)
            if start < 0:
                dropped = _drop_all_but_a_cut_start(buf)
                if dropped:
                    self._problem(f"{dropped} bytes outside any frame")
                return out
            if start:
                self._problem(f"{start} bytes outside any frame")
                del buf[:start]
            item, size, why = self._item_at(0)
            if item is None and not why:
                # incomplete: a frame cut short, whose length now covers the frames behind it, must not hold them
                # back until enough bytes have come to prove it wrong; a complete valid one behind it wins
                later = self._next_start(1)
                while later >= 0 and self._item_at(later)[0] is None:
                    later = self._next_start(later + 1)
                if later < 0:
                    return out
                why = "a frame cut short"
                del buf[:later]
                self._problem(why)
                continue
            if item is None:
                self._problem(why)
                del buf[:1]
                continue
            out.append(item)
            if isinstance(item, Frame):
                self.frames += 1
            else:
                self.acks += 1
            del buf[:size]


@dataclass(frozen=True, slots=True)
class Poll:
    mask: int


class HostReader:
    """The host-to-vehicle stream, as the AutoPilot reads it (for the simulated AutoPilot): ``feed(data)``
    returns the polls and the CTRL_INPUTs that completed. A CTRL_INPUT whose checksum fails is counted and
    dropped (``rejected``), as the vehicle ignores it; bytes that start nothing are skipped. Never raises."""

    def __init__(self) -> None:
        self._buffer = bytearray()
        self.polls = self.commands = self.rejected = self.skipped = 0

    def feed(self, data: bytes) -> list[Poll | CtrlInput]:
        buf = self._buffer
        buf += data
        out: list[Poll | CtrlInput] = []
        while True:
            start = buf.find(FRAME_START)
            if start < 0:
                self.skipped += _drop_all_but_a_cut_start(buf)
                return out
            self.skipped += start
            del buf[:start]
            if len(buf) < 4:
                return out
            if buf.startswith(POLL_PREFIX):
                if len(buf) < 6:
                    return out
                mask, = struct.unpack_from("<H", buf, 4)
                out.append(Poll(mask))
                self.polls += 1
                del buf[:6]
            elif buf.startswith(b">*>d"):
                if len(buf) < 5:
                    return out
                if buf[4:5] != b"i":
                    self.skipped += 1
                    del buf[:1]
                    continue
                if len(buf) < 5 + _CTRL_INPUT.size:
                    return out
                try:
                    out.append(decode_ctrl_input(bytes(buf[5:5 + _CTRL_INPUT.size])))
                    self.commands += 1
                    del buf[:5 + _CTRL_INPUT.size]
                except ValueError:
                    self.rejected += 1
                    del buf[:1]
            else:
                self.skipped += 1
                del buf[:1]


def encode_ack(descriptor: int = Descriptor.CTRL_INPUT) -> bytes:
    """The vehicle's acknowledgement of a command: ``>a`` + descriptor + ``a<`` (CTRL_INPUT's is presumably
    0x17: docs/protocols.md B.1, unverified)."""
    return ACK_START + bytes([descriptor]) + ACK_END
