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
import math
import re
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


class VideoFile:
    """The frames of a video file with the capture times its container gives (``CAP_PROP_POS_MSEC`` of each frame
    read); where the container has none (a time that does not advance), one frame period after the previous,
    at ``rate_hz`` or the file's own frame rate, counted in ``untimed``."""

    def __init__(self, path: str | Path, rate_hz: float | None = None):
        self.path = str(path)
        self.capture = cv2.VideoCapture(self.path)
        if not self.capture.isOpened():
            raise FrameError(f"cannot open video file {self.path!r}")
        self.rate_hz = rate_hz or self.capture.get(cv2.CAP_PROP_FPS) or 30.0
        self.frame_count = int(self.capture.get(cv2.CAP_PROP_FRAME_COUNT)) or None   # as the container says
        self.frames_read = self.untimed = 0
        self._last_t: float | None = None

    def read(self) -> Frame | None:
        """The next frame (None at the end of the file)."""
        ok, image = self.capture.read()
        if not ok:
            return None
        t = self.capture.get(cv2.CAP_PROP_POS_MSEC) / 1e3
        if self._last_t is not None and not t > self._last_t:
            t = self._last_t + 1.0 / self.rate_hz
            self.untimed += 1
        self._last_t = t
        self.frames_read += 1
        return Frame(self.frames_read, t, to_grey(image))

    def release(self) -> None:
        self.capture.release()

    def __iter__(self):
        try:
            while (frame := self.read()) is not None:
                yield frame
        finally:
            self.release()


class VideoCaptureSource:
    """Any OpenCV ``VideoCapture``: a V4L2 device (``/dev/video0`` or an index), a URL, a GStreamer
    pipeline or a video file. A live source's frames are stamped on the companion's clock when read (the
    capture call runs in a thread, so the event loop never blocks on the camera). A file's frames are
    delivered at their container timestamps relative to the first (VideoFile) and stamped with those, and
    the source ends with the file."""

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
        if Path(self.target).is_file():
            video = await loop.run_in_executor(None, VideoFile, self.target, self.rate_hz)
            start, t0 = self.clock.now_s(), None
            try:
                while (frame := await loop.run_in_executor(None, video.read)) is not None:
                    t0 = frame.vehicle_time_s if t0 is None else t0
                    t = start + (frame.vehicle_time_s - t0)
                    await self.clock.sleep_until(t)
                    self.frames_read += 1
                    yield Frame(self.frames_read, t, frame.image, companion_clock=True)
            finally:
                video.release()
            return
        capture = await loop.run_in_executor(None, self._open)
        try:
            while True:
                ok, image = await loop.run_in_executor(None, capture.read)
                if not ok:
                    raise FrameError(f"video source {self.target!r} stopped delivering frames")
                self.frames_read += 1
                yield Frame(self.frames_read, self.clock.now_s(), to_grey(image), companion_clock=True)
        finally:
            capture.release()


IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".pgm", ".tif", ".tiff")
TIMESTAMPS_FILE = "timestamps.csv"   # file,t_s[,...]: each image's capture time (written by --record-frames)
_NS_NAME = re.compile(r"^\d{16,}$")           # EuRoC / ROS bag exports: nanoseconds
_SECONDS_NAME = re.compile(r"^\d+\.\d+$")    # TUM RGB-D: seconds with a fraction


def natural_key(name: str) -> list:
    """Sort key that orders embedded numbers by value: frame2 before frame10."""
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", name)]


class ImageSequence:
    """The image files of a directory in capture order, with their capture times and where those came from.

    Capture times, the first that applies (docs/flow.md):

    1. ``timestamps.csv`` in the directory, with a header naming the columns ``file`` and ``t_s`` (seconds;
       other columns are ignored): the files it lists, in its order, at its times;
    2. EuRoC's layout: the directory is ``.../cam0/data`` and ``.../cam0/data.csv`` holds
       ``#timestamp [ns],filename``;
    3. the file names themselves, when every name is a time: 16 or more digits are nanoseconds
       (``1403636579763555584.png``), digits with a decimal point are seconds (``1305031102.175304.png``);
    4. otherwise one frame every ``1 / rate_hz`` seconds, the files in natural order (2 before 10).

    Times must increase strictly; anything else is a FrameError naming the file and line."""

    def __init__(self, directory: str | Path, rate_hz: float | None = None):
        self.directory = Path(directory)
        if not self.directory.is_dir():
            raise FrameError(f"{self.directory}: no such directory")
        images = sorted((p for p in self.directory.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES),
                        key=lambda p: natural_key(p.name))
        self.restarted: set[int] = set()   # frames before which the recorded flight restarted the tracks
        listed = self._listed()
        if listed is not None:
            self.files, self.times_s, self.origin = listed
        else:
            stems = [p.stem for p in images]
            if stems and all(_NS_NAME.match(s) for s in stems):
                times, self.origin = [int(s) * 1e-9 for s in stems], "file names (nanoseconds)"
            elif stems and all(_SECONDS_NAME.match(s) for s in stems):
                times, self.origin = [float(s) for s in stems], "file names (seconds)"
            elif rate_hz is not None and rate_hz > 0:
                times, self.origin = [k / rate_hz for k in range(len(images))], f"{rate_hz:g} Hz (no timestamps)"
            else:
                raise FrameError(f"{self.directory}: no {TIMESTAMPS_FILE} and no times in the file names; give a rate")
            order = sorted(range(len(images)), key=lambda k: times[k])
            self.files, self.times_s = [images[k] for k in order], [times[k] for k in order]
            for k in range(1, len(self.times_s)):
                if self.times_s[k] <= self.times_s[k - 1]:
                    raise FrameError(f"{self.files[k]}: the same capture time as {self.files[k - 1].name}")
        if not self.files:
            raise FrameError(f"{self.directory}: no image files ({', '.join(IMAGE_SUFFIXES)})")

    def _listed(self):
        """(files, times, origin) from a timestamps file beside the images, or None."""
        own = self.directory / TIMESTAMPS_FILE
        euroc = self.directory.parent / "data.csv"
        if own.is_file():
            path, file_column, time_column, scale = own, "file", "t_s", 1.0
        elif self.directory.name == "data" and euroc.is_file():
            path, file_column, time_column, scale = euroc, "filename", "#timestamp [ns]", 1e-9
        else:
            return None
        import csv

        files, times = [], []
        with open(path, newline="", errors="replace") as f:
            reader = csv.reader(f)
            header = [h.strip() for h in next(reader, [])]
            if file_column not in header or time_column not in header:
                raise FrameError(f"{path}:1: the header must name the columns {file_column!r} and {time_column!r}")
            fi, ti = header.index(file_column), header.index(time_column)
            ri = header.index("restarted") if "restarted" in header else None
            for line_no, row in enumerate(reader, start=2):
                if not row or row[0].startswith("#"):
                    continue
                where = f"{path}:{line_no}"
                try:
                    name, t = row[fi].strip(), float(row[ti]) * scale
                except (IndexError, ValueError):
                    raise FrameError(f"{where}: expected {file_column},{time_column} values, got {','.join(row)!r}") from None
                if not math.isfinite(t):
                    raise FrameError(f"{where}: capture time {row[ti]!r} is not a number")
                if times and t <= times[-1]:
                    raise FrameError(f"{where}: capture time {t:.6f} s is not after the previous {times[-1]:.6f} s")
                if not (self.directory / name).is_file():
                    raise FrameError(f"{where}: no image file {name!r} in {self.directory}")
                if ri is not None and ri < len(row) and row[ri].strip() == "1":
                    self.restarted.add(len(files))
                files.append(self.directory / name)
                times.append(t)
        return files, times, path.name

    def __len__(self) -> int:
        return len(self.files)

    def __iter__(self):
        for k in range(len(self.files)):
            yield self.load(k)

    def load(self, index: int) -> Frame:
        """Frame ``index`` stamped with its capture time; an unreadable file gives a frame without an image."""
        path = self.files[index]
        image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        problem = None if image is not None else f"unreadable: {path} is not an image OpenCV can read"
        return Frame(index, self.times_s[index], image, problem=problem)


class FrameRecorder:
    """``--record-frames``: every frame the flow processes, written losslessly as ``NNNNNN.png`` into a directory
    with its capture time on the vehicle's clock in ``timestamps.csv`` (``file,t_s,restarted``; ``restarted`` = 1
    where the flight restarted the tracks before the frame, after a rejected one). ImageSequence reads it back,
    so ``companion flow LOGDIR`` replays exactly the frames the flight used. The PNG encoding runs in a thread
    of its own, off the event loop and off the flow worker."""

    def __init__(self, directory: str | Path):
        from concurrent.futures import ThreadPoolExecutor

        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self._index = open(self.directory / TIMESTAMPS_FILE, "w", buffering=64 * 1024)
        self._index.write("file,t_s,restarted\n")
        self._writer = ThreadPoolExecutor(max_workers=1, thread_name_prefix="record")
        self.written = 0
        self.failed: str | None = None

    def write(self, vehicle_time_s: float, image: np.ndarray, restarted: bool = False) -> None:
        name = f"{self.written:06d}.png"
        self.written += 1
        self._writer.submit(self._write, name, vehicle_time_s, image, restarted)

    def _write(self, name: str, vehicle_time_s: float, image: np.ndarray, restarted: bool) -> None:
        if self.failed is not None:
            return
        try:
            if not cv2.imwrite(str(self.directory / name), image, [cv2.IMWRITE_PNG_COMPRESSION, 1]):
                raise OSError("cv2.imwrite failed")
            self._index.write(f"{name},{vehicle_time_s:.6f},{int(restarted)}\n")
        except (OSError, cv2.error) as exc:   # a full disk ends the recording, never the flight
            self.failed = f"{self.directory / name}: {exc}"
            log.error("frame recording stopped: %s", self.failed)

    def close(self) -> None:
        self._writer.shutdown(wait=True)
        self._index.close()
        log.info("recorded %d camera frames in %s", self.written, self.directory)


class DirectorySource:
    """The image files of a directory (PNG, JPEG, ...) as a live camera (``--camera dir:PATH``): each frame
    is delivered at its capture time relative to the first (ImageSequence: a timestamps file, times in the
    names, or ``rate_hz``), stamped with that time on the companion's clock, never with the time it was
    read. An unreadable file is skipped and counted: a missing frame, measured over its real interval."""

    def __init__(self, directory: str | Path, clock, rate_hz: float):
        self.sequence = ImageSequence(directory, rate_hz)
        self.clock = clock
        self.unreadable = 0
        log.info("%s: %d frames, capture times from %s", self.sequence.directory, len(self.sequence),
                 self.sequence.origin)

    async def frames(self):
        loop = asyncio.get_running_loop()
        start, t0 = self.clock.now_s(), self.sequence.times_s[0]
        for k in range(len(self.sequence)):
            frame = await loop.run_in_executor(None, self.sequence.load, k)
            if frame.image is None:  # one bad file is a missing frame, not the end of the flight
                self.unreadable += 1
                log.warning("%s, skipped", frame.problem)
                continue
            t = start + (frame.vehicle_time_s - t0)
            await self.clock.sleep_until(t)
            yield Frame(frame.seq, t, frame.image, companion_clock=True)


def open_frame_source(spec: str, clock, rate_hz: float):
    """A frame source from a ``--camera`` value:

    - ``tcp:HOST:PORT``: the SITL camera stream (frames stamped on the vehicle's clock);
    - ``v4l2:/dev/video0`` or ``v4l2:0``: a V4L2 device; ``video:FILE``: a video file;
      ``cv:ANYTHING``: any OpenCV VideoCapture URL or GStreamer pipeline;
    - ``dir:PATH``: the images of a directory at their capture times (ImageSequence), else at the camera rate;
    - ``ardrone:HOST[:PORT]``: the AR.Drone 2.0's video on TCP 5555: PaVE parsed by ``companion.flow.pave``,
      the H.264 (or MPEG-4) payloads decoded by PyAV from the first key frame on, stamped with the drone's clock.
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
        return VideoCaptureSource(rest, clock)   # a file: its own timestamps (VideoFile)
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
        try:
            return DirectorySource(rest, clock, rate_hz)
        except FrameError as exc:
            raise ValueError(f"--camera {spec!r}: {exc}") from None
    raise ValueError(f"--camera {spec!r}: unknown source kind {kind!r}; use tcp:, v4l2:, video:, cv:, dir: or ardrone:")
