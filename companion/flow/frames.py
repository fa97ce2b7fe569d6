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

A frame whose header is sound but whose content is not (a format this reader does not know, a length
that is not width * height) is read past and yielded without an image (``Frame.problem`` says why):
the flow node rejects it and the stream goes on. A reader that finds a bad magic or a length beyond
any frame raises FrameError naming what was wrong; the stream cannot be resynchronised, so the source
reconnects.
"""

from __future__ import annotations

import asyncio
import logging
import struct
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

log = logging.getLogger("companion.flow")

MAGIC = b"CFRM"
HEADER = struct.Struct("<4sIdHHBI")
FORMAT_GREY8 = 0
MAX_PIXELS = 4096 * 4096


class FrameError(Exception):
    pass


@dataclass(frozen=True, slots=True)
class Frame:
    seq: int
    vehicle_time_s: float  # capture time; on the companion's clock instead when ``companion_clock``
    image: np.ndarray | None   # (height, width) uint8; None for an unreadable frame
    companion_clock: bool = False
    problem: str | None = None  # why the frame has no image


def encode_frame(seq: int, vehicle_time_s: float, image: np.ndarray) -> bytes:
    if image.dtype != np.uint8 or image.ndim != 2:
        raise ValueError("frames are 8-bit grey images")
    h, w = image.shape
    return HEADER.pack(MAGIC, seq & 0xFFFFFFFF, vehicle_time_s, w, h, FORMAT_GREY8, w * h) + image.tobytes()


def decode_header(header: bytes) -> tuple[int, float, int, int, int, str | None]:
    """(seq, stamp, width, height, payload length, what is wrong with the frame or None); FrameError when the
    stream itself is lost (bad magic, a length no frame has)."""
    magic, seq, stamp, w, h, fmt, length = HEADER.unpack(header)
    if magic != MAGIC:
        raise FrameError(f"bad frame magic {magic!r} (expected {MAGIC!r})")
    if length > MAX_PIXELS:
        raise FrameError(f"frame of {length} bytes: beyond any frame ({MAX_PIXELS} pixels)")
    problem = None
    if fmt != FORMAT_GREY8:
        problem = f"unreadable: unsupported frame format {fmt}"
    elif w == 0 or h == 0 or length != w * h:
        problem = f"unreadable: frame size {w}x{h} with {length} bytes"
    return seq, stamp, w, h, length, problem


async def read_frame(reader: asyncio.StreamReader) -> Frame:
    seq, stamp, w, h, length, problem = decode_header(await reader.readexactly(HEADER.size))
    payload = await reader.readexactly(length)
    if problem is not None:
        return Frame(seq, stamp, None, problem=problem)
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


def to_grey(image: np.ndarray) -> np.ndarray:
    if image.ndim == 2:
        return image if image.dtype == np.uint8 else np.clip(image, 0, 255).astype(np.uint8)
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)


class VideoCaptureSource:
    """Any OpenCV ``VideoCapture``: a V4L2 device (``/dev/video0`` or an index), a URL, a GStreamer
    pipeline or a video file. Frames are stamped on the companion's clock when read (the capture call
    runs in a thread, so the event loop never blocks on the camera). A file is paced at ``rate_hz``
    (its own frame rate if not given) and ends; a live device runs at its own pace."""

    def __init__(self, target: str, clock, rate_hz: float | None = None):
        self.target, self.clock, self.rate_hz = target, clock, rate_hz
        self.frames_read = 0

    def _open(self):
        target = int(self.target) if self.target.isdigit() else self.target
        capture = cv2.VideoCapture(target)
        if not capture.isOpened():
            raise FrameError(f"cannot open video source {self.target!r}")
        return capture

    async def frames(self):
        loop = asyncio.get_running_loop()
        capture = await loop.run_in_executor(None, self._open)
        is_file = Path(self.target).is_file()
        rate = self.rate_hz or (capture.get(cv2.CAP_PROP_FPS) if is_file else None) or None
        next_t = self.clock.now_s()
        try:
            while True:
                ok, image = await loop.run_in_executor(None, capture.read)
                if not ok:
                    if is_file:
                        return
                    raise FrameError(f"video source {self.target!r} stopped delivering frames")
                if rate and is_file:
                    next_t += 1.0 / rate
                    await self.clock.sleep_until(next_t)
                self.frames_read += 1
                yield Frame(self.frames_read, self.clock.now_s(), to_grey(image), companion_clock=True)
        finally:
            capture.release()


class DirectorySource:
    """Image files of a directory (PNG, JPEG, ...), in name order, paced at ``rate_hz`` (replays, datasets)."""

    def __init__(self, directory: str | Path, clock, rate_hz: float):
        self.directory, self.clock, self.rate_hz = Path(directory), clock, rate_hz
        files = sorted(p for p in self.directory.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg", ".bmp", ".pgm"))
        if not files:
            raise FrameError(f"{self.directory}: no image files")
        self.files = files
        self.unreadable = 0

    async def frames(self):
        loop = asyncio.get_running_loop()
        next_t = self.clock.now_s()
        for seq, path in enumerate(self.files):
            image = await loop.run_in_executor(None, cv2.imread, str(path), cv2.IMREAD_GRAYSCALE)
            if image is None:  # one bad file is a missing frame, not the end of the flight
                self.unreadable += 1
                log.warning("%s: not a readable image, skipped", path)
                continue
            next_t += 1.0 / self.rate_hz
            await self.clock.sleep_until(next_t)
            yield Frame(seq, self.clock.now_s(), image, companion_clock=True)


def open_frame_source(spec: str, clock, rate_hz: float):
    """A frame source from a ``--camera`` value:

    - ``tcp:HOST:PORT``: the SITL camera stream (frames stamped on the vehicle's clock);
    - ``v4l2:/dev/video0`` or ``v4l2:0``: a V4L2 device; ``video:FILE``: a video file;
      ``cv:ANYTHING``: any OpenCV VideoCapture URL or GStreamer pipeline;
    - ``dir:PATH``: the images of a directory, at the profile's camera rate;
    - ``ardrone:HOST[:PORT]``: the AR.Drone 2.0's video on TCP 5555: PaVE parsed by ``companion.flow.pave``,
      the H.264 (or MPEG-4) payloads decoded by OpenCV's FFmpeg from the first key frame on.
    """
    kind, _, rest = spec.partition(":")
    if kind == "tcp":
        from drivers.mavlink.link import parse_connection  # the project's one connection-string parser

        endpoint = parse_connection(spec)
        return TcpFrameSource(endpoint.host, endpoint.port)
    if kind in ("v4l2", "video", "cv"):
        if not rest:
            raise ValueError(f"--camera {spec!r}: nothing after '{kind}:'")
        if kind == "video" and not Path(rest).is_file():
            raise ValueError(f"--camera {spec!r}: no such video file")
        return VideoCaptureSource(rest, clock, rate_hz if kind == "video" else None)
    if kind == "ardrone":
        if not rest:
            raise ValueError(f"--camera {spec!r}: give the drone's address, e.g. ardrone:192.168.1.1")
        from companion.flow.pave import PaveSource
        host, _, port = rest.partition(":")
        if port and not port.isdigit():
            raise ValueError(f"--camera {spec!r}: port {port!r} is not a number")
        return PaveSource(host, int(port) if port else 5555, clock)
    if kind == "dir":
        if not Path(rest).is_dir():
            raise ValueError(f"--camera {spec!r}: no such directory")
        return DirectorySource(rest, clock, rate_hz)
    raise ValueError(f"--camera {spec!r}: unknown source kind {kind!r}; use tcp:, v4l2:, video:, cv:, dir: or ardrone:")
