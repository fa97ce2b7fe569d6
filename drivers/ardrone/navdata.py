"""Navdata, the AR.Drone 2.0's telemetry on UDP 5554 (docs/protocols.md A.3). Pure decoding.

A packet is a 16-byte header (magic 0x55667788, state bits, sequence, vision flag), then options
``{u16 tag, u16 size, data[size - 4]}`` where ``size`` counts its own 4 header bytes, ending with the
checksum option (tag 0xFFFF, size 8, u32 = the byte sum of everything before it). Options are skipped by
their ``size``, never by a struct's size (firmware 2.4.8's GPS option is 216 bytes where older ones were
12, and every option but demo may grow at its end); a size below 4 or past the end rejects the packet.

``parse_navdata`` decodes one packet or raises ``NavdataError`` naming what is wrong (never another
exception: tests/property fuzzes it); ``NavdataReader`` adds the sequence rule (packets not newer than the
last are dropped; the drone restarts its count after a communication-watchdog event) and never raises.

Units and frames of the decoded blocks: SI, angles in radians, the body FRD frame used inside the
companion. The demo block's theta, phi and psi are FRD pitch (nose up > 0), roll (right side down > 0)
and yaw (clockwise from above > 0): ardrone_autonomy publishes them in ROS's FLU frame as
(phi, -theta, -psi). Its vx, vy are the drone's body-frame velocity estimate, forward and right (the
original MAVwork proxy reports them as speedX forward, speedY right: original-code-notes.md 4.2). The
altitude is a height above the floor (positive up) from the ultrasound, in mm.
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass, field

MAGIC = 0x55667788
MAGIC_ALT = 0x55667789          # also accepted by node-ar-drone
HEADER = struct.Struct("<IIII")
OPTION = struct.Struct("<HH")
TAG_CHECKSUM = 0xFFFF
MAX_PACKET = 65507              # one UDP datagram


class Tag(enum.IntEnum):
    DEMO = 0
    TIME = 1
    RAW_MEASURES = 2
    PHYS_MEASURES = 3
    ALTITUDE = 10
    VISION_DETECT = 16
    WATCHDOG = 17
    PRESSURE_RAW = 21
    MAGNETO = 22
    WIND_SPEED = 23
    KALMAN_PRESSURE = 24
    WIFI = 26


class State(enum.IntFlag):
    """The header's ardrone_state bits (SDK config.h)."""
    FLYING = 1 << 0
    VIDEO = 1 << 1
    VISION = 1 << 2
    ANGULAR_SPEED_CONTROL = 1 << 3
    ALTITUDE_CONTROL = 1 << 4
    USER_FEEDBACK_START = 1 << 5
    COMMAND_ACK = 1 << 6
    CAMERA_READY = 1 << 7
    TRAVELLING = 1 << 8
    USB_READY = 1 << 9
    NAVDATA_DEMO = 1 << 10
    NAVDATA_BOOTSTRAP = 1 << 11
    MOTORS_PROBLEM = 1 << 12
    COM_LOST = 1 << 13
    SOFTWARE_FAULT = 1 << 14
    BATTERY_LOW = 1 << 15
    USER_EMERGENCY_LANDING = 1 << 16
    TIMER_ELAPSED = 1 << 17
    MAGNETO_NEEDS_CALIBRATION = 1 << 18
    ANGLES_OUT_OF_RANGE = 1 << 19
    TOO_MUCH_WIND = 1 << 20
    ULTRASOUND_DEAF = 1 << 21
    CUTOUT = 1 << 22
    PIC_VERSION_OK = 1 << 23
    ATCODEC_THREAD = 1 << 24
    NAVDATA_THREAD = 1 << 25
    VIDEO_THREAD = 1 << 26
    ACQUISITION_THREAD = 1 << 27
    CONTROL_WATCHDOG = 1 << 28
    ADC_WATCHDOG = 1 << 29
    COM_WATCHDOG = 1 << 30
    EMERGENCY = 1 << 31


class ControlState(enum.IntEnum):
    """The demo block's major control state (``ctrl_state >> 16``, SDK control_states.h)."""
    DEFAULT = 0
    INIT = 1
    LANDED = 2
    FLYING = 3
    HOVERING = 4
    TEST = 5
    TAKING_OFF = 6
    GOTO_FIX = 7
    LANDING = 8
    LOOPING = 9


class NavdataError(ValueError):
    """A packet the parser rejects; the message says what and where (byte offset)."""


@dataclass(frozen=True, slots=True)
class Demo:
    """NAVDATA_DEMO (tag 0), in SI units and the body FRD frame."""
    control_state: int               # major state (ControlState, or an unknown value as sent)
    control_minor: int
    battery_pct: int
    pitch_rad: float
    roll_rad: float
    yaw_rad: float
    height_m: float                  # ultrasound altitude above the floor (positive up)
    velocity_body_m_s: tuple[float, float, float]   # forward, right, and vz as sent (its sign is unverified)


@dataclass(frozen=True, slots=True)
class RawMeasures:
    """The ultrasound's echo from raw_measures (tag 2): whether the altitude it gives is an echo at all."""
    battery_mv: int
    us_association_echo: int
    flag_echo_ini: int
    nb_echo: int
    sum_echo: int
    alt_temp_raw_mm: int


@dataclass(frozen=True, slots=True)
class PressureRaw:
    """pressure_raw (tag 21): the barometer's compensated reading."""
    up: int
    ut: int
    temperature_raw: int             # 0.1 degC
    pressure_pa: int


@dataclass(frozen=True, slots=True)
class KalmanPressure:
    """kalman_pressure (tag 24): the drone's fused pressure altitude (used above the 6 m ultrasound range)."""
    offset_pressure_pa: float
    est_z_m: float                   # the drone's pressure-altitude estimate (unit as its SDK's est_z)
    est_zdot_m_s: float
    cov_alt: float
    cov_pwm: float
    cov_vitesse: float
    ground_effect: bool


@dataclass(frozen=True, slots=True)
class Navdata:
    state: State
    sequence: int
    vision_flag: int
    checksum: int
    options: dict[int, bytes] = field(default_factory=dict)     # every option's data (after its 4-byte header)
    offsets: dict[int, int] = field(default_factory=dict)       # every option's byte offset in the packet
    demo: Demo | None = None
    time_s: float | None = None
    raw: RawMeasures | None = None
    pressure: PressureRaw | None = None
    kalman_pressure: KalmanPressure | None = None

    @property
    def bootstrap(self) -> bool:
        return bool(self.state & State.NAVDATA_BOOTSTRAP)


def checksum(data: bytes) -> int:
    """The SDK's navdata checksum: the byte sum as a u32."""
    return sum(data) & 0xFFFFFFFF


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


_DEMO = struct.Struct("<IIfffifff")                 # ctrl_state .. vz (the deprecated matrices follow)
_RAW = struct.Struct("<3H3h2hI9HIih")               # acc, gyro, gyro_110, vbat_raw, 9 us_*, sum_echo, alt_temp, gradient
_PRESSURE = struct.Struct("<ihii")
_KALMAN = struct.Struct("<10fI")


def _demo(data: bytes, at: int) -> Demo:
    if len(data) < _DEMO.size:
        raise NavdataError(f"byte {at}: demo option of {len(data) + 4} bytes, needs at least {_DEMO.size + 4}")
    ctrl, battery, theta, phi, psi, altitude, vx, vy, vz = _DEMO.unpack_from(data)
    if not _finite(theta, phi, psi, vx, vy, vz):
        raise NavdataError(f"byte {at}: demo option with non-finite attitude or velocity")
    if abs(theta) > 180e3 or abs(phi) > 180e3 or abs(psi) > 360e3 or max(abs(vx), abs(vy), abs(vz)) > 50e3:
        raise NavdataError(f"byte {at}: demo option out of range (attitude {theta:g}/{phi:g}/{psi:g} mdeg, "
                           f"velocity {vx:g}/{vy:g}/{vz:g} mm/s)")
    if battery > 100:
        raise NavdataError(f"byte {at}: demo battery {battery} % over 100")
    mdeg = math.radians(1e-3)
    return Demo(ctrl >> 16, ctrl & 0xFFFF, battery, theta * mdeg, phi * mdeg, psi * mdeg, altitude * 1e-3,
                (vx * 1e-3, vy * 1e-3, vz * 1e-3))


def parse_navdata(data: bytes) -> Navdata:
    """One navdata packet, decoded; raises NavdataError (only) naming what is wrong and at which byte."""
    if len(data) < HEADER.size + OPTION.size + 4:
        raise NavdataError(f"packet of {len(data)} bytes: shorter than a header and a checksum option")
    if len(data) > MAX_PACKET:
        raise NavdataError(f"packet of {len(data)} bytes: longer than a UDP datagram")
    magic, state, sequence, vision = HEADER.unpack_from(data)
    if magic not in (MAGIC, MAGIC_ALT):
        raise NavdataError(f"byte 0: header 0x{magic:08X}, expected 0x{MAGIC:08X}")
    options: dict[int, bytes] = {}
    offsets: dict[int, int] = {}
    at = HEADER.size
    while True:
        if at + OPTION.size > len(data):
            raise NavdataError(f"byte {at}: options run beyond the packet's {len(data)} bytes (no checksum option)")
        tag, size = OPTION.unpack_from(data, at)
        if size < OPTION.size:
            raise NavdataError(f"byte {at}: option {tag} with size {size} (at least 4)")
        if at + size > len(data):
            raise NavdataError(f"byte {at}: option {tag} of {size} bytes runs beyond the packet's {len(data)}")
        if tag == TAG_CHECKSUM:
            if size != 8:
                raise NavdataError(f"byte {at}: checksum option of size {size} (8)")
            (sent,) = struct.unpack_from("<I", data, at + 4)
            computed = checksum(data[:at])
            if sent != computed:
                raise NavdataError(f"byte {at}: bad checksum {sent}, computed {computed}")
            break
        if tag in options:
            raise NavdataError(f"byte {at}: option {tag} twice")
        options[tag] = data[at + OPTION.size:at + size]
        offsets[tag] = at
        at += size
    demo = _demo(options[Tag.DEMO], offsets[Tag.DEMO]) if Tag.DEMO in options else None
    time_s = raw = pressure = kalman = None
    if len(options.get(Tag.TIME, b"")) >= 4:
        (stamp,) = struct.unpack_from("<I", options[Tag.TIME])
        time_s = (stamp >> 21) + (stamp & 0x1FFFFF) * 1e-6
    if len(options.get(Tag.RAW_MEASURES, b"")) >= _RAW.size:
        f = _RAW.unpack_from(options[Tag.RAW_MEASURES])
        # f: acc[3] 0-2, gyro[3] 3-5, gyro_110[2] 6-7, vbat 8, us_debut 9, us_fin 10, us_association 11,
        #    us_distance 12, us_courbe_temps 13, us_courbe_valeur 14, us_courbe_ref 15, flag_echo_ini 16,
        #    nb_echo 17, sum_echo 18, alt_temp_raw 19, gradient 20
        raw = RawMeasures(f[8], f[11], f[16], f[17], f[18], f[19])
    if len(options.get(Tag.PRESSURE_RAW, b"")) >= _PRESSURE.size:
        pressure = PressureRaw(*_PRESSURE.unpack_from(options[Tag.PRESSURE_RAW]))
    if len(options.get(Tag.KALMAN_PRESSURE, b"")) >= _KALMAN.size:
        k = _KALMAN.unpack_from(options[Tag.KALMAN_PRESSURE])
        # offset_pressure, est_z, est_zdot, est_bias_PWM, est_biais_pression, offset_US, prediction_US, cov_alt,
        # cov_PWM, cov_vitesse, bool_effet_sol (bool_t: 4 bytes, as the SDK's struct)
        if _finite(k[0], k[1], k[2], k[7], k[8], k[9]):
            kalman = KalmanPressure(k[0], k[1], k[2], k[7], k[8], k[9], bool(k[10]))
    return Navdata(State(state), sequence, vision, computed, options, offsets, demo, time_s, raw, pressure, kalman)


# ---- encoding (the simulated drone's side) -------------------------------------------------------------
def encode_packet(state: int, sequence: int, options: list[tuple[int, bytes]], vision_flag: int = 0) -> bytes:
    """A packet as the drone sends it: header, the options (each with its tag and size), the checksum option."""
    body = bytearray(HEADER.pack(MAGIC, state & 0xFFFFFFFF, sequence & 0xFFFFFFFF, vision_flag))
    for tag, data in options:
        body += OPTION.pack(tag, len(data) + OPTION.size) + data
    return bytes(body) + struct.pack("<HHI", TAG_CHECKSUM, 8, checksum(body))


def encode_demo(control_state: int, control_minor: int, battery_pct: int, pitch_rad: float, roll_rad: float,
                yaw_rad: float, height_m: float, velocity_body_m_s: tuple[float, float, float]) -> bytes:
    """The demo option's data (144 bytes), from SI values in body FRD: the inverse of ``Demo``."""
    mdeg = 1e3 * 180.0 / math.pi
    head = _DEMO.pack((control_state << 16) | control_minor, battery_pct, pitch_rad * mdeg, roll_rad * mdeg,
                      yaw_rad * mdeg, round(height_m * 1e3), *(v * 1e3 for v in velocity_body_m_s))
    return head + bytes(144 - len(head))   # num_frames and the deprecated detection fields: zero


def encode_time(t_s: float) -> bytes:
    seconds = int(t_s)
    return struct.pack("<I", ((seconds & 0x7FF) << 21) | min(int((t_s - seconds) * 1e6), 0x1FFFFF))


def encode_raw_measures(battery_mv: int, echo: bool, alt_temp_raw_mm: int) -> bytes:
    """raw_measures with the ultrasound echo fields the driver reads (an echo: association, one echo)."""
    return _RAW.pack(0, 0, 0, 0, 0, 0, 0, 0, battery_mv, 0, 0, 3758 if echo else 0, 0, 0, 0, 0,
                     1 if echo else 0, 1 if echo else 0, 3539193 if echo else 0, alt_temp_raw_mm, 0)


def encode_kalman_pressure(offset_pressure_pa: float, est_z_m: float, est_zdot_m_s: float) -> bytes:
    return _KALMAN.pack(offset_pressure_pa, est_z_m, est_zdot_m_s, 0, 0, 0, 0, 0.0005, 0.68, 0.025, 0) + bytes(20)


class NavdataReader:
    """Packets in arrival order to the ones to use: rejected packets and packets not newer than the last
    (duplicated or reordered by Wi-Fi) are counted and dropped. The drone restarts its sequence after a
    communication-watchdog event (state bit 30), so a packet with that bit set is always taken and restarts
    the count. Never raises."""

    def __init__(self) -> None:
        self.last_sequence: int | None = None
        self.accepted = 0
        self.rejected = 0
        self.stale = 0
        self.last_problem: str | None = None

    def feed(self, data: bytes) -> Navdata | None:
        try:
            packet = parse_navdata(data)
        except NavdataError as exc:
            self.rejected += 1
            self.last_problem = str(exc)
            return None
        restart = bool(packet.state & State.COM_WATCHDOG)
        if not restart and self.last_sequence is not None and packet.sequence <= self.last_sequence:
            self.stale += 1
            return None
        self.last_sequence = packet.sequence
        self.accepted += 1
        return packet
