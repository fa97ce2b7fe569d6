"""AT commands, the AR.Drone 2.0's control protocol on UDP 5556 (docs/protocols.md A.2). Pure encoding and
parsing: the driver sends what ``AtEncoder`` builds, the simulated drone reads what ``parse_datagram`` finds.

A command is ``AT*NAME=<seq>[,<arg>...]`` ended by ``\\r``; one datagram may carry several, never more than
1024 characters. Integers are decimal; floats travel as the decimal value of their IEEE-754 single-precision
bit pattern read as int32 (``-0.8`` is ``-1085485875``); strings are double-quoted. One sequence counter
serves every command; the drone runs a command only if its number is above the last one it ran, and 1
resets its counter (the SDK's first command is 1).

Frames: PCMD's four arguments are fractions of the drone's configured limits (``control:euler_angle_max``
rad, ``control:control_vz_max`` mm/s, ``control:control_yaw`` rad/s). Their signs are those of the body
FRD frame used inside the companion: roll > 0 tilts right, pitch < 0 is nose down (forward), yaw > 0 turns
clockwise seen from above; only the vertical axis flips (gaz > 0 is up, velocity_down_m_s > 0 is down).
"""

from __future__ import annotations

import math
import re
import struct
from dataclasses import dataclass

MAX_DATAGRAM_CHARS = 1024            # the drone drops a longer line whole (protocols.md A.2)

REF_BASE = 0x11540000                # bits 18, 20, 22, 24 and 28, "should be set" since SDK 1.5
REF_EMERGENCY = 1 << 8               # select: toggles normal <-> emergency (motors cut)
REF_TAKEOFF = 1 << 9                 # start: 1 take off / keep flying, 0 land

PCMD_PROGRESSIVE = 1 << 0            # 0: the drone ignores the arguments and hovers on its own
PCMD_COMBINED_YAW = 1 << 1
PCMD_ABSOLUTE = 1 << 2               # magneto (absolute) control, with PCMD_MAG

CTRL_CFG_GET = 4                     # the configuration file on TCP 5559
CTRL_ACK = 5                         # clear the command-ACK state bit after a CONFIG
CTRL_CUSTOM_CFG_GET = 6

_INT32 = struct.Struct("<i")
_FLOAT32 = struct.Struct("<f")


def float_to_int(value: float) -> int:
    """The int32 whose bits are ``value`` as an IEEE-754 single (how AT commands carry floats)."""
    return _INT32.unpack(_FLOAT32.pack(value))[0]


def int_to_float(value: int) -> float:
    """The inverse of ``float_to_int``, rounding to single precision as the drone does."""
    return _FLOAT32.unpack(_INT32.pack(value))[0]


class AtError(ValueError):
    """A command that cannot be encoded (a bad argument) or a datagram the drone would reject."""


def _argument(value) -> str:
    if isinstance(value, bool):
        raise AtError("a boolean argument: pass 'TRUE'/'FALSE' as a string or an int")
    if isinstance(value, int):
        if not -2**31 <= value < 2**32:
            raise AtError(f"integer argument {value} does not fit 32 bits")
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise AtError(f"float argument {value} is not finite")
        return str(float_to_int(value))
    if isinstance(value, str):
        if '"' in value or "\r" in value or "\n" in value or not value.isprintable():
            raise AtError(f"string argument {value!r}: no quotes, line breaks or control characters")
        return f'"{value}"'
    raise AtError(f"argument {value!r} of type {type(value).__name__}")


def encode(name: str, seq: int, *args) -> str:
    """One command, e.g. ``encode("REF", 1, 290718208) == "AT*REF=1,290718208\\r"``."""
    if not re.fullmatch(r"[A-Z_]+", name):
        raise AtError(f"command name {name!r}")
    if not 0 < seq < 2**32:
        raise AtError(f"sequence number {seq} outside 1..2^32-1")
    return "AT*" + name + "=" + ",".join([str(seq), *(_argument(a) for a in args)]) + "\r"


@dataclass(frozen=True, slots=True)
class PcmdLimits:
    """The drone's configured limits that PCMD's fractions scale (SI units)."""
    euler_angle_max_rad: float       # control:euler_angle_max
    control_vz_max_m_s: float        # control:control_vz_max (sent in mm/s)
    control_yaw_rad_s: float         # control:control_yaw


def pcmd_fractions(roll_rad: float, pitch_rad: float, climb_m_s: float, yaw_rate_rad_s: float,
                   limits: PcmdLimits) -> tuple[float, float, float, float]:
    """SI targets (FRD roll and pitch, climb rate up, FRD yaw rate) as PCMD's (roll, pitch, gaz, yaw) in
    [-1, 1], saturated at the drone's limits. Non-finite targets raise: a command is never sent on NaN."""
    values = (roll_rad, pitch_rad, climb_m_s, yaw_rate_rad_s)
    if not all(math.isfinite(v) for v in values):
        raise AtError(f"non-finite PCMD target {values}")
    scale = (limits.euler_angle_max_rad, limits.euler_angle_max_rad, limits.control_vz_max_m_s,
             limits.control_yaw_rad_s)
    return tuple(max(-1.0, min(1.0, v / s)) for v, s in zip(values, scale))


class AtEncoder:
    """Builds commands with one strictly increasing sequence number (1 first, as the SDK)."""

    def __init__(self) -> None:
        self.seq = 0

    def restart(self) -> None:
        """The next command carries 1, which resets the drone's counter (after a reconnect)."""
        self.seq = 0

    def _next(self) -> int:
        self.seq = self.seq + 1 if self.seq < 2**32 - 1 else 1
        return self.seq

    def command(self, name: str, *args) -> str:
        return encode(name, self._next(), *args)

    def ref(self, takeoff: bool, emergency: bool = False) -> str:
        return self.command("REF", REF_BASE | (REF_TAKEOFF if takeoff else 0) | (REF_EMERGENCY if emergency else 0))

    def pcmd(self, roll: float, pitch: float, gaz: float, yaw: float, progressive: bool = True) -> str:
        """Fractions in [-1, 1] (``pcmd_fractions``); ``progressive=False`` is the drone's own hover."""
        if not progressive:
            return self.command("PCMD", 0, 0, 0, 0, 0)
        args = [float(a) for a in (roll, pitch, gaz, yaw)]
        if not all(math.isfinite(a) and -1.0 <= a <= 1.0 for a in args):
            raise AtError(f"PCMD arguments {args} outside [-1, 1]")
        return self.command("PCMD", PCMD_PROGRESSIVE, *args)

    def pcmd_mag(self, roll: float, pitch: float, gaz: float, yaw: float, psi: float, psi_accuracy: float) -> str:
        args = [float(a) for a in (roll, pitch, gaz, yaw, psi, psi_accuracy)]
        if not all(math.isfinite(a) and -1.0 <= a <= 1.0 for a in args[:4]):
            raise AtError(f"PCMD_MAG arguments {args[:4]} outside [-1, 1]")
        return self.command("PCMD_MAG", PCMD_PROGRESSIVE | PCMD_ABSOLUTE, *args)

    def ftrim(self) -> str:
        return self.command("FTRIM")

    def calib(self, device: int = 0) -> str:
        return self.command("CALIB", device)

    def config(self, key: str, value) -> str:
        """``AT*CONFIG=seq,"key","value"``: booleans as TRUE/FALSE, floats with %f as the SDK formats them."""
        if not re.fullmatch(r"[a-z_0-9]+:[a-z_0-9]+", key):
            raise AtError(f"configuration key {key!r} (section:name)")
        if isinstance(value, bool):
            text = "TRUE" if value else "FALSE"
        elif isinstance(value, float):
            if not math.isfinite(value):
                raise AtError(f"{key}: non-finite value {value}")
            text = f"{value:f}"
        else:
            text = str(value)
        return self.command("CONFIG", key, text)

    def config_ids(self, session: str, profile: str, application: str) -> str:
        for ident in (session, profile, application):
            if not re.fullmatch(r"[0-9a-fA-F]{8}", ident):
                raise AtError(f"multiconfig id {ident!r}: 8 hexadecimal characters")
        return self.command("CONFIG_IDS", session, profile, application)

    def comwdg(self) -> str:
        return self.command("COMWDG")

    def ctrl(self, mode: int) -> str:
        return self.command("CTRL", mode, 0)


def datagram(commands: list[str]) -> bytes:
    """Commands batched into one datagram; longer than the drone takes raises (it would drop it whole)."""
    text = "".join(commands)
    if len(text) > MAX_DATAGRAM_CHARS:
        raise AtError(f"datagram of {len(text)} characters (the drone takes at most {MAX_DATAGRAM_CHARS})")
    return text.encode("ascii")


# ---- the drone's side ----------------------------------------------------------------------------------
_COMMAND = re.compile(r"AT\*([A-Z_]+)=(\d+)((?:,(?:-?\d+|\"[^\"]*\"))*)")
_ARGUMENT = re.compile(r",(-?\d+|\"[^\"]*\")")


@dataclass(frozen=True, slots=True)
class AtCommand:
    name: str
    seq: int
    args: tuple      # ints, and strings without their quotes

    def float_arg(self, index: int) -> float:
        """Argument ``index`` read as an AT float (the int32 bit pattern)."""
        value = self.args[index]
        if not isinstance(value, int):
            raise AtError(f"AT*{self.name} argument {index} is a string, not a float")
        return int_to_float(value)


def parse_datagram(data: bytes) -> tuple[list[AtCommand], list[str]]:
    """The commands in one datagram and what was wrong with the rest (as the drone: a datagram longer than
    1024 characters or not ASCII is dropped whole; a malformed command is skipped, the others still run).
    Lines end with ``\\r``, ``\\n`` or ``\\r\\n``. Never raises."""
    if len(data) > MAX_DATAGRAM_CHARS:
        return [], [f"datagram of {len(data)} bytes, over {MAX_DATAGRAM_CHARS}: dropped"]
    try:
        text = data.decode("ascii")
    except UnicodeDecodeError:
        return [], ["not ASCII: dropped"]
    commands, problems = [], []
    for line in re.split(r"[\r\n]+", text):
        if not line:
            continue
        match = _COMMAND.fullmatch(line)
        if match is None:
            problems.append(f"malformed command {line[:40]!r}")
            continue
        seq = int(match.group(2))
        args = []
        for raw in _ARGUMENT.findall(match.group(3)):
            if raw.startswith('"'):
                args.append(raw[1:-1])
            else:
                number = int(raw)
                if not -2**31 <= number < 2**32:
                    break
                args.append(number)
        else:
            if 0 < seq < 2**32:
                commands.append(AtCommand(match.group(1), seq, tuple(args)))
                continue
        problems.append(f"out-of-range number in {line[:40]!r}")
    return commands, problems


class SequenceGate:
    """The drone's rule: run a command only if its sequence number is above the last one run; 1 resets."""

    def __init__(self) -> None:
        self.last = 0
        self.ignored = 0

    def accept(self, command: AtCommand) -> bool:
        if command.seq == 1 or command.seq > self.last:
            self.last = command.seq
            return True
        self.ignored += 1
        return False
