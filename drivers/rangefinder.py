"""A down-facing rangefinder the companion reads itself, on its own serial line (profile ``rangefinder``): the
height for a vehicle whose autopilot reports none (the AscTec Pelican, drivers/pelican/driver.py).

The format is MaxBotix's serial output (HRLV-MaxSonar-EZ and LV-MaxSonar-EZ data sheets: "RS232 or TTL serial,
9600 baud, 8 data bits, no parity, one stop bit"): an ASCII "R", the reading in three to five digits, a carriage
return, about ten times a second; the unit is the model's (millimetres on the HRLV, inches on the LV: profile
``rangefinder.reading_unit_m``), and the HRLV reports its maximum (5000) when it hears no echo. ``RangeReader``
parses a byte stream of it, resynchronising on the next "R" after anything else (line noise, a partial reading at
the start); ``SerialRangefinder`` reads a device through the event loop and hands each reading on.
"""

from __future__ import annotations

import asyncio
import logging
import os
import termios
from dataclasses import dataclass

from drivers.base import DriverError
from drivers.serial_port import BAUDS, make_raw, release

log = logging.getLogger("companion.driver.rangefinder")

MAX_DIGITS = 5


@dataclass(frozen=True, slots=True)
class RangeReading:
    """One reading, in metres (before any tilt correction or range check)."""

    distance_m: float


class RangeReader:
    """Bytes in, readings out: "R" + 1-5 digits + CR; anything else is skipped up to the next "R" (counted in
    ``problems``), so a reading that follows noise or a cut-off one is never lost."""

    def __init__(self, reading_unit_m: float):
        self.unit_m = reading_unit_m
        self._digits: bytearray | None = None   # inside a reading: the digits so far
        self.problems = 0
        self.readings = 0

    def feed(self, data: bytes) -> list[RangeReading]:
        out = []
        for byte in data:
            if byte == 0x52:   # "R": a reading starts (an unfinished one before it is dropped)
                if self._digits:
                    self.problems += 1
                self._digits = bytearray()
            elif self._digits is None:
                self.problems += 1           # noise between readings
            elif byte == 0x0D:               # CR: the reading ends
                if self._digits:
                    out.append(RangeReading(int(self._digits) * self.unit_m))
                    self.readings += 1
                else:
                    self.problems += 1
                self._digits = None
            elif 0x30 <= byte <= 0x39 and len(self._digits) < MAX_DIGITS:
                self._digits.append(byte)
            else:                            # not a digit, or too many: not a reading
                self.problems += 1
                self._digits = None
        return out


def encode_reading(count: int) -> bytes:
    """A reading as the sensor sends it (the simulated one, tests)."""
    return b"R%04d\r" % max(0, min(count, 10 ** MAX_DIGITS - 1))


class SerialRangefinder:
    """The rangefinder on ``device`` at ``baud``, read through the event loop: each reading goes to ``deliver``. A
    device that is missing or goes away is reported once and tried again by ``reopen()`` (the owner calls it from
    its own loop); meanwhile there are no readings, and the owner's height falls back to its other source."""

    def __init__(self, device: str, baud: int, reading_unit_m: float, deliver):
        if baud not in BAUDS:
            raise DriverError(f"rangefinder.baud {baud}: not one of {', '.join(map(str, BAUDS))}")
        self.device, self.baud, self.deliver = device, baud, deliver
        self.reader = RangeReader(reading_unit_m)
        self.fd: int | None = None
        self._missing_said = False

    def reopen(self) -> bool:
        """Open the device if it is not open; True when it is."""
        if self.fd is not None:
            return True
        try:
            fd = os.open(self.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            if not self._missing_said:
                log.error("rangefinder %s: %s; the height comes from the autopilot until it is there", self.device,
                          exc.strerror or exc)
                self._missing_said = True
            return False
        try:
            make_raw(fd, self.baud, local=True)
        except termios.error:
            os.close(fd)
            raise DriverError(f"rangefinder {self.device}: not a serial device") from None
        self.fd = fd
        self.reader = RangeReader(self.reader.unit_m)   # a partial reading from before is gone
        asyncio.get_running_loop().add_reader(fd, self._readable)
        log.info("rangefinder on %s at %d baud", self.device, self.baud)
        self._missing_said = False
        return True

    def _readable(self) -> None:
        try:
            data = os.read(self.fd, 1024)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            data, reason = b"", exc.strerror or str(exc)
        else:
            reason = "end of file"
        if not data:
            log.error("rangefinder %s gone (%s): the height comes from the autopilot until it is back", self.device,
                      reason)
            self.close()
            return
        for reading in self.reader.feed(data):
            self.deliver(reading)

    def close(self) -> None:
        if self.fd is not None:
            release(self.fd)
            self.fd = None
