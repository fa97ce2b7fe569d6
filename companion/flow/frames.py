"""Frames over a byte stream: the SITL camera's wire format, and the frame sources of the flow node.

Wire format (TCP, little-endian), one frame after another:

    magic   4 bytes  b"CFRM"
    seq     uint32   frame counter
    stamp   float64  capture time in the vehicle's clock (seconds since boot; the MAVLink time_boot_ms base)
    width   uint16
    height  uint16
    format  uint8    0 = 8-bit grey
    length  uint32   payload bytes (width * height for grey)
    payload

A reader that finds a bad magic or an impossible size raises FrameError naming what was wrong; the
stream cannot be resynchronised, so the source reconnects.
"""

from __future__ import annotations

import asyncio
import struct
from dataclasses import dataclass

import numpy as np

MAGIC = b"CFRM"
HEADER = struct.Struct("<4sIdHHBI")
FORMAT_GREY8 = 0
MAX_PIXELS = 4096 * 4096


class FrameError(Exception):
    pass


@dataclass(frozen=True, slots=True)
class Frame:
    seq: int
    vehicle_time_s: float
    image: np.ndarray  # (height, width) uint8


def encode_frame(seq: int, vehicle_time_s: float, image: np.ndarray) -> bytes:
    if image.dtype != np.uint8 or image.ndim != 2:
        raise ValueError("frames are 8-bit grey images")
    h, w = image.shape
    return HEADER.pack(MAGIC, seq & 0xFFFFFFFF, vehicle_time_s, w, h, FORMAT_GREY8, w * h) + image.tobytes()


def decode_header(header: bytes) -> tuple[int, float, int, int, int]:
    magic, seq, stamp, w, h, fmt, length = HEADER.unpack(header)
    if magic != MAGIC:
        raise FrameError(f"bad frame magic {magic!r} (expected {MAGIC!r})")
    if fmt != FORMAT_GREY8:
        raise FrameError(f"unsupported frame format {fmt}")
    if w == 0 or h == 0 or w * h > MAX_PIXELS or length != w * h:
        raise FrameError(f"bad frame size {w}x{h} with {length} bytes")
    return seq, stamp, w, h, length


async def read_frame(reader: asyncio.StreamReader) -> Frame:
    seq, stamp, w, h, length = decode_header(await reader.readexactly(HEADER.size))
    payload = await reader.readexactly(length)
    return Frame(seq, stamp, np.frombuffer(payload, dtype=np.uint8).reshape(h, w))


class TcpFrameSource:
    """Frames from a TCP frame server (the SITL camera: ``companion sitl --camera tcpin:HOST:PORT``)."""

    def __init__(self, host: str, port: int):
        self.host, self.port = host, port
        self.errors = 0

    async def frames(self):
        """Yields frames for ever, reconnecting after errors (with a short pause)."""
        while True:
            try:
                reader, writer = await asyncio.open_connection(self.host, self.port)
            except OSError:
                await asyncio.sleep(0.2)
                continue
            try:
                while True:
                    yield await read_frame(reader)
            except (asyncio.IncompleteReadError, ConnectionError, FrameError):
                self.errors += 1
            finally:
                writer.close()
            await asyncio.sleep(0.2)
