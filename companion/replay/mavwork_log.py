"""Reader for the MAVwork ``events.txt`` logs written by the paper's original controller (2013).

Each line is ``<microsecond epoch> [tag] key:value key: value ...`` (original-code-notes section 6).
Tags used here:

* ``[info]``: MAVwork feedback. Angles in degrees, ``z`` altitude in metres (positive up in the
  PreTest01 flight), ``Vx``/``Vy`` body-frame (forward, right) speeds in m/s.
* ``[EKF]``: the original EKF's estimate. Angles in rad, ``Z`` down, ``X``/``Y`` world metres,
  ``Vx``/``Vy`` world m/s, ``Vxm``/``Vym`` body m/s.
* ``[Control]``: controller references; ``mode`` is one of speed, position, tc_straight, tc_turn,
  tc_position; ``vxfi``/``vyfi`` the feed-forward (planned) speed. ``vzfi`` and ``dyawfi`` are swapped
  in the original logger.

Records keep the file's own units; conversion to the internal conventions is the caller's job.
A malformed line raises ``ValueError`` naming the line number.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True, slots=True)
class LogRecord:
    """One line: wall-clock stamp (s since the first line), tag and its key/value fields."""

    line: int
    stamp_s: float
    tag: str
    fields: dict[str, str]

    def number(self, key: str) -> float:
        return float(self.fields[key])


def _parse_fields(tokens: list[str]) -> dict[str, str]:
    result: dict[str, str] = {}
    i = 0
    while i < len(tokens):
        token = tokens[i]
        if token.endswith(":"):
            value = tokens[i + 1] if i + 1 < len(tokens) else ""
            result[token[:-1]] = value
            i += 2
        elif ":" in token:
            key, value = token.split(":", 1)
            result[key] = value
            i += 1
        else:
            raise ValueError(f"unexpected token {token!r}")
    return result


def read_mavwork_log(path: str | Path) -> list[LogRecord]:
    """Parse a whole log; records are in file order."""
    records: list[LogRecord] = []
    first_us: int | None = None
    with open(path, encoding="utf-8") as handle:
        for number, text in enumerate(handle, start=1):
            text = text.strip()
            if not text:
                continue
            try:
                stamp_text, rest = text.split(None, 1)
                tag_end = rest.index("]")
                tag = rest[1:tag_end]
                stamp_us = int(stamp_text)
                fields = _parse_fields(rest[tag_end + 1:].split())
            except ValueError as exc:
                raise ValueError(f"{path}:{number}: malformed log line: {exc}") from exc
            if first_us is None:
                first_us = stamp_us
            records.append(LogRecord(number, (stamp_us - first_us) * 1e-6, tag, fields))
    return records
