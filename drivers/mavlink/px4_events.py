"""PX4's events protocol: EVENT (410) and CURRENT_EVENT_SEQUENCE (411), decoded, encoded and described.

PX4 1.14 reports why it refuses to arm or to change mode as EVENT messages, not STATUSTEXT
(``tests/data/px4-sih-sitl/README.md``: "No STATUSTEXT at all in the log"). pymavlink 2.4.x has
neither message in any dialect (it parses them as ``MAVLink_unknown``), so this module decodes them
from the raw frame, with the field layout of the MAVLink ``common.xml`` revision PX4 1.14.3 pins
(mavlink/mavlink 18955a04)::

    EVENT (410): uint32 id, uint32 event_time_boot_ms, uint16 sequence, uint8 destination_component,
                 uint8 destination_system, uint8 log_levels, uint8 arguments[40]   (wire order)
    CURRENT_EVENT_SEQUENCE (411): uint16 sequence, uint8 flags

The CRC extra bytes are computed from those definitions with MAVLink's own algorithm (pymavlink's
``x25crc``), so a frame whose CRC does not match is rejected like any other bad packet.

What an event means comes from the event metadata PX4's build generates (``events/all_events.json``;
the copy here, ``px4-1.14.3-all_events.json.xz``, is the one the v1.14.3 build that recorded the
fixture produced, BSD-3-Clause, the PX4 project). An event id is ``namespace << 24 | sub_id``;
its message template takes the arguments ``{1}``, ``{2:.1m}`` (1-based, optional precision and
unit); enum arguments are shown by their entry names ("Failsafe activated, triggering
fallback_posctrl").
"""

from __future__ import annotations

import functools
import json
import lzma
import re
import struct
from dataclasses import dataclass
from pathlib import Path

from pymavlink.generator.mavcrc import x25crc

EVENT_ID = 410
CURRENT_EVENT_SEQUENCE_ID = 411
ARGUMENTS_LEN = 40
_EVENT = struct.Struct("<IIHBBB40s")           # wire order
_SEQUENCE = struct.Struct("<HB")
_HEADER = struct.Struct("<BBBBBBBHB")          # magic, len, incompat, compat, seq, sys, comp, msgid low 16, high 8
CATALOG_PATH = Path(__file__).resolve().parent / "px4-1.14.3-all_events.json.xz"
LOG_LEVELS = ("emergency", "alert", "critical", "error", "warning", "notice", "info", "debug", "protocol", "disabled")


def crc_extra(name: str, fields: list[tuple[str, str, int]]) -> int:
    """MAVLink's CRC extra byte for a message definition (fields in wire order: type, name, array length)."""
    crc = x25crc((name + " ").encode())
    for kind, field, array in fields:
        crc.accumulate_str(kind + " ")
        crc.accumulate_str(field + " ")
        if array:
            crc.accumulate([array])
    return (crc.crc & 0xFF) ^ (crc.crc >> 8)


EVENT_CRC_EXTRA = crc_extra("EVENT", [("uint32_t", "id", 0), ("uint32_t", "event_time_boot_ms", 0),
                                      ("uint16_t", "sequence", 0), ("uint8_t", "destination_component", 0),
                                      ("uint8_t", "destination_system", 0), ("uint8_t", "log_levels", 0),
                                      ("uint8_t", "arguments", ARGUMENTS_LEN)])
SEQUENCE_CRC_EXTRA = crc_extra("CURRENT_EVENT_SEQUENCE", [("uint16_t", "sequence", 0), ("uint8_t", "flags", 0)])


@dataclass(frozen=True, slots=True)
class Px4Event:
    """One EVENT message (PX4's events protocol)."""

    event_id: int
    time_boot_ms: int
    sequence: int
    log_levels: int
    arguments: bytes
    src_system: int = 1
    src_component: int = 1

    @property
    def external_level(self) -> str:
        """The level shown to users (the low 4 bits of ``log_levels``)."""
        level = self.log_levels & 0x0F
        return LOG_LEVELS[level] if level < len(LOG_LEVELS) else str(level)


def _frame_payload(msgbuf: bytes, expected_id: int, extra: int) -> tuple[bytes, int, int, int] | None:
    """The payload, seq, system and component of a MAVLink 2 frame of ``expected_id`` with a valid CRC."""
    if len(msgbuf) < 12 or msgbuf[0] != 0xFD:
        return None
    _, length, incompat, _, seq, system, component, low, high = _HEADER.unpack_from(msgbuf)
    if low | high << 16 != expected_id:
        return None
    signed = 13 if incompat & 0x01 else 0
    if len(msgbuf) != 10 + length + 2 + signed:
        return None
    crc = x25crc(bytes(msgbuf[1:10 + length]))
    crc.accumulate([extra])
    if struct.unpack_from("<H", msgbuf, 10 + length)[0] != crc.crc:
        return None
    return bytes(msgbuf[10:10 + length]), seq, system, component


def decode_event(msgbuf: bytes) -> Px4Event | None:
    """An EVENT from its raw frame, or None when it is not one or its CRC is wrong (MAVLink 2 trims
    trailing zero bytes of the payload; they are restored here)."""
    parsed = _frame_payload(msgbuf, EVENT_ID, EVENT_CRC_EXTRA)
    if parsed is None:
        return None
    payload, _, system, component = parsed
    if len(payload) > _EVENT.size:
        return None
    event_id, boot_ms, sequence, _, _, levels, arguments = _EVENT.unpack(payload.ljust(_EVENT.size, b"\0"))
    return Px4Event(event_id, boot_ms, sequence, levels, arguments, system, component)


def decode_current_sequence(msgbuf: bytes) -> int | None:
    parsed = _frame_payload(msgbuf, CURRENT_EVENT_SEQUENCE_ID, SEQUENCE_CRC_EXTRA)
    if parsed is None or len(parsed[0]) > _SEQUENCE.size:
        return None
    return _SEQUENCE.unpack(parsed[0].ljust(_SEQUENCE.size, b"\0"))[0]


def _frame(message_id: int, payload: bytes, extra: int, seq: int, system: int, component: int) -> bytes:
    payload = payload.rstrip(b"\0") or b"\0"  # MAVLink 2 payload truncation (one byte at least)
    header = _HEADER.pack(0xFD, len(payload), 0, 0, seq & 0xFF, system, component, message_id & 0xFFFF,
                          message_id >> 16)
    crc = x25crc(header[1:] + payload)
    crc.accumulate([extra])
    return header + payload + struct.pack("<H", crc.crc)


def encode_event(event: Px4Event, seq: int, destination_system: int = 0, destination_component: int = 0) -> bytes:
    """The raw MAVLink 2 frame of ``event`` (used by the SITL's PX4 personality)."""
    payload = _EVENT.pack(event.event_id, event.time_boot_ms & 0xFFFFFFFF, event.sequence & 0xFFFF,
                          destination_component, destination_system, event.log_levels,
                          event.arguments.ljust(ARGUMENTS_LEN, b"\0")[:ARGUMENTS_LEN])
    return _frame(EVENT_ID, payload, EVENT_CRC_EXTRA, seq, event.src_system, event.src_component)


def encode_current_sequence(sequence: int, seq: int, system: int = 1, component: int = 1) -> bytes:
    return _frame(CURRENT_EVENT_SEQUENCE_ID, _SEQUENCE.pack(sequence & 0xFFFF, 0), SEQUENCE_CRC_EXTRA, seq, system,
                  component)


_BASE_TYPES = {"uint8_t": "B", "int8_t": "b", "uint16_t": "H", "int16_t": "h", "uint32_t": "I", "int32_t": "i",
               "uint64_t": "Q", "int64_t": "q", "float": "f"}
_PLACEHOLDER = re.compile(r"\{(\d+)(?::\.(\d+))?([a-zA-Z/_]*)\}")
_TAG = re.compile(r"</?[a-zA-Z][^>]*>")


@dataclass(frozen=True, slots=True)
class EventDefinition:
    event_id: int
    name: str
    group: str          # arming_check, health, default, calibration
    message: str
    argument_types: tuple[str, ...]


class EventCatalog:
    """The event metadata of one PX4 build: id -> definition, and how to render an event as text."""

    def __init__(self, metadata: dict):
        self._events: dict[int, EventDefinition] = {}
        self._enums: dict[str, dict] = {}
        self._mode_groups: dict[int, int] = {}  # custom_mode -> navigation_mode_group bit
        for namespace, component in metadata.get("components", {}).items():
            groups = component.get("navigation_mode_groups", {}).get("groups", {})
            for bit, modes in groups.items():
                for custom_mode in modes:
                    self._mode_groups[int(custom_mode)] = 1 << int(bit)
            for enum_name, enum in component.get("enums", {}).items():
                self._enums[enum_name] = enum
                self._enums[f"{component.get('namespace', '')}::{enum_name}"] = enum
            for group, content in component.get("event_groups", {}).items():
                for sub_id, event in content.get("events", {}).items():
                    event_id = int(namespace) << 24 | int(sub_id)
                    self._events[event_id] = EventDefinition(
                        event_id, event.get("name", ""), group, event.get("message", ""),
                        tuple(a["type"] for a in event.get("arguments", [])))

    @classmethod
    def load(cls, path: Path = CATALOG_PATH) -> "EventCatalog":
        return cls(json.loads(lzma.decompress(path.read_bytes())))

    def definition(self, event_id: int) -> EventDefinition | None:
        return self._events.get(event_id)

    def mode_group_bit(self, custom_mode: int) -> int | None:
        """The navigation-mode-group bit the arming checks use for a heartbeat ``custom_mode``."""
        return self._mode_groups.get(custom_mode)

    def find(self, name: str) -> EventDefinition:
        """The definition named ``name`` (e.g. "check_modes_local_pos"); KeyError if there is none."""
        for definition in self._events.values():
            if definition.name == name:
                return definition
        raise KeyError(name)

    def arguments(self, definition: EventDefinition, raw: bytes) -> list:
        """The argument values, each decoded with its (base or enum) type."""
        values, offset = [], 0
        for kind in definition.argument_types:
            enum = self._enums.get(kind)
            code = _BASE_TYPES.get(enum["type"] if enum else kind)
            if code is None:
                break
            size = struct.calcsize("<" + code)
            if offset + size > len(raw):
                break
            value = struct.unpack_from("<" + code, raw, offset)[0]
            offset += size
            values.append(self._enum_text(enum, value) if enum else value)
        return values

    @staticmethod
    def _enum_text(enum: dict, value: int) -> str:
        entries = enum.get("entries", {})
        if str(value) in entries:
            return entries[str(value)].get("name", str(value))
        if enum.get("is_bitfield"):
            names = [e.get("name", k) for k, e in entries.items() if int(k) & value]
            return ", ".join(names) if names else "none"
        return str(value)

    def describe(self, event: Px4Event) -> str:
        """The event's message with its arguments filled in (markup removed); unknown ids say so."""
        definition = self.definition(event.event_id)
        if definition is None:
            return f"event {event.event_id:#x} (not in the PX4 1.14.3 event metadata)"
        values = self.arguments(definition, event.arguments)

        def fill(match: re.Match) -> str:
            index = int(match.group(1)) - 1
            if not 0 <= index < len(values):
                return match.group(0)
            value, unit = values[index], match.group(3).replace("_v", "")
            if isinstance(value, float) and match.group(2) is not None:
                text = f"{value:.{int(match.group(2))}f}"
            else:
                text = f"{value:g}" if isinstance(value, float) else str(value)
            return f"{text} {unit}" if unit else text

        return _TAG.sub("", _PLACEHOLDER.sub(fill, definition.message)).strip()


@functools.cache
def catalog() -> EventCatalog:
    """The PX4 1.14.3 catalog shipped with the driver (loaded once)."""
    return EventCatalog.load()


ERROR_LEVEL = 3  # external log level at or below which an arming check blocks the modes it names


class ArmingReport:
    """PX4's latest health-and-arming-check report, assembled from its events.

    PX4 sends a report whenever the checks change: a ``commander_arming_check_summary`` event, one
    event per failing check (its first argument: the navigation mode groups it affects), then a
    ``commander_health_summary``. ``reasons(custom_mode)`` is why arming or running in that mode is
    refused: the failing checks at error level or worse that affect the mode's group.
    """

    def __init__(self, events_catalog: EventCatalog | None = None):
        self.catalog = events_catalog or catalog()
        self._building: list[tuple[int, int, str]] | None = None
        self.checks: list[tuple[int, int, str]] = []   # (modes mask, level, text) of the last complete report

    def feed(self, event: Px4Event) -> None:
        definition = self.catalog.definition(event.event_id)
        if definition is None:
            return
        if definition.name == "commander_arming_check_summary":
            self._building = []
        elif definition.name == "commander_health_summary":
            if self._building is not None:
                self.checks, self._building = self._building, None
        elif definition.group == "arming_check" and self._building is not None:
            modes = int.from_bytes(event.arguments[:4], "little") if definition.argument_types[:1] and \
                definition.argument_types[0].endswith("navigation_mode_group_t") else 0
            self._building.append((modes, event.log_levels & 0x0F, self.catalog.describe(event)))

    def reasons(self, custom_mode: int | None) -> list[str]:
        bit = self.catalog.mode_group_bit(custom_mode) if custom_mode is not None else None
        return [text for modes, level, text in self.checks
                if level <= ERROR_LEVEL and (bit is None or modes & bit)]
