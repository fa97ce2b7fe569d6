"""PaVE, the AR.Drone 2.0's video framing on TCP 5555 (protocols.md A.4): parsing, and decoding and encoding
its payloads with PyAV.

Each frame is a PaVE header (64 bytes, or 68 on firmware 2.4.x: ``header_size`` says) followed by
``payload_size`` bytes of codec data (H.264 Annex-B by default; MPEG-4 part 2 with the MP4_360P
codec). ``PaveParser.feed(bytes)`` returns the complete frames found so far; after a bad header it
resynchronises on the next "PaVE" signature, counting what it skipped.
"""

from __future__ import annotations

import dataclasses
import logging
import struct
from dataclasses import dataclass

log = logging.getLogger("companion.flow")

SIGNATURE = b"PaVE"
_FIXED = struct.Struct("<4sBBHIHHHHIIBBBB")   # up to frame_type/control (32 bytes)
MIN_HEADER, MAX_PAYLOAD = 64, 4 * 1024 * 1024
CODECS = {1: "vlib", 2: "p264", 3: "mpeg4", 4: "h264"}
FRAME_IDR, FRAME_I, FRAME_P, FRAME_HEADERS = 1, 2, 3, 4


@dataclass(frozen=True, slots=True)
class PaveFrame:
    version: int
    codec: str
    header_size: int
    encoded_size: tuple[int, int]
    display_size: tuple[int, int]
    frame_number: int
    timestamp_ms: int
    frame_type: int
    payload: bytes


def parse_header(data: bytes) -> tuple[PaveFrame, int]:
    """Parse the header at the start of ``data``; returns the frame (payload empty) and the payload size.
    Raises ValueError naming the bad field."""
    if len(data) < _FIXED.size:
        raise ValueError("short PaVE header")
    (sig, version, codec, header_size, payload_size, ew, eh, dw, dh, number, stamp, _chunks, _chunk, frame_type,
     _control) = _FIXED.unpack_from(data)
    if sig != SIGNATURE:
        raise ValueError(f"bad PaVE signature {sig!r}")
    if header_size < MIN_HEADER or header_size > 255:
        raise ValueError(f"bad PaVE header_size {header_size}")
    if payload_size > MAX_PAYLOAD:
        raise ValueError(f"bad PaVE payload_size {payload_size}")
    return PaveFrame(version, CODECS.get(codec, f"codec {codec}"), header_size, (ew, eh), (dw, dh), number, stamp,
                     frame_type, b""), payload_size


def encode_header(frame_number: int, timestamp_ms: int, payload_size: int, frame_type: int, codec: int = 4,
                  size: tuple[int, int] = (640, 360), header_size: int = 64) -> bytes:
    """A PaVE header (for simulators and tests)."""
    fixed = _FIXED.pack(SIGNATURE, 2, codec, header_size, payload_size, size[0], size[1], size[0], size[1],
                        frame_number, timestamp_ms, 1, 0, frame_type, 0)
    return fixed + bytes(header_size - len(fixed))


class PaveParser:
    def __init__(self):
        self._buffer = bytearray()
        self.skipped_bytes = 0

    def feed(self, data: bytes) -> list[PaveFrame]:
        self._buffer += data
        frames = []
        while True:
            start = self._buffer.find(SIGNATURE)
            if start < 0:
                keep = len(SIGNATURE) - 1  # a signature may straddle the next chunk
                self.skipped_bytes += max(len(self._buffer) - keep, 0)
                del self._buffer[:max(len(self._buffer) - keep, 0)]
                return frames
            if start:
                self.skipped_bytes += start
                del self._buffer[:start]
            if len(self._buffer) < _FIXED.size:
                return frames
            try:
                header, payload_size = parse_header(bytes(self._buffer[:_FIXED.size]))
            except ValueError:
                self.skipped_bytes += 1
                del self._buffer[:1]
                continue
            end = header.header_size + payload_size
            if len(self._buffer) < end:
                return frames
            frames.append(dataclasses.replace(header, payload=bytes(self._buffer[header.header_size:end])))
            del self._buffer[:end]


class PaveDecoder:
    """PaVE payloads to grey images with PyAV (FFmpeg's decoders, in memory): H.264 or MPEG-4 part 2, from the
    first key frame on. A payload that does not decode is a frame with a problem, and so is every frame after it
    until the next key frame (a P-frame on a broken reference would give a smeared image, and a wrong flow): from
    the first key frame on, each frame in is a frame out, with an image or the reason it has none."""

    def __init__(self):
        self._context = None
        self._codec: str | None = None
        self.waiting_for_key = True
        self.started = False       # a key frame came on this stream (frames before it are not the stream's yet)
        self.decoded = self.errors = self.skipped_before_key = 0

    def _open(self, codec: str):
        import av
        from av.codec.context import Flags

        context = av.CodecContext.create(codec, "r")
        context.flags = int(Flags.low_delay)   # a frame out for each frame in (no reordering delay)
        context.thread_count = 1               # frame threading delays output by a frame per thread
        self._context, self._codec = context, codec
        return context

    def decode(self, frame: PaveFrame):
        """(image, problem): a grey image, or None and why not; (None, None) for a frame before the first key
        frame (not a frame of the stream yet)."""
        import av

        if frame.codec not in ("h264", "mpeg4"):
            return None, f"undecodable: PaVE codec {frame.codec} (set video:video_codec to H264_360P)"
        if self.waiting_for_key:
            if frame.frame_type not in (FRAME_IDR, FRAME_I):
                self.skipped_before_key += 1
                if not self.started:
                    return None, None   # not a frame of this stream yet
                return None, "undecodable: waiting for a key frame after an undecodable one"
            self.waiting_for_key = False
            self.started = True
        context = self._context if self._context is not None and self._codec == frame.codec else self._open(frame.codec)
        try:
            images = context.decode(av.Packet(frame.payload))
        except (av.error.FFmpegError, ValueError) as exc:
            self.errors += 1
            self.waiting_for_key = True
            self._context = None     # a fresh decoder from the next key frame
            return None, f"undecodable: {exc}"
        if not images:
            self.errors += 1
            return None, "undecodable: the decoder gave no image for the frame"
        self.decoded += 1
        return images[-1].to_ndarray(format="gray"), None

    def frame(self, frame: PaveFrame):
        """The PaVE frame as a flow frame (companion.flow.frames.Frame) stamped with its PaVE timestamp, with its image
        or why it has none; None before the first key frame."""
        from companion.flow.frames import Frame

        image, problem = self.decode(frame)
        if image is None and problem is None:
            return None
        return Frame(frame.frame_number, frame.timestamp_ms / 1000.0, image, problem=problem)


class PaveEncoder:
    """Grey images to PaVE frames of H.264 (PyAV's libx264: no B-frames, zero latency, a key frame with SPS and PPS
    every ``key_every`` frames and at a size change): what the simulated AR.Drone 2.0 streams."""

    def __init__(self, rate_hz: float, key_every: int = 30, quality_crf: int = 18):
        self.rate_hz, self.key_every, self.quality_crf = rate_hz, key_every, quality_crf
        self._context = None
        self._size: tuple[int, int] | None = None
        self._count = 0

    def _open(self, width: int, height: int):
        import fractions

        import av

        context = av.CodecContext.create("libx264", "w")
        context.width, context.height, context.pix_fmt = width, height, "yuv420p"
        context.time_base = fractions.Fraction(1, 1000)
        context.framerate = fractions.Fraction(round(self.rate_hz * 1000), 1000)
        context.gop_size, context.max_b_frames = self.key_every, 0
        # one thread: the simulator shares the machine with the companion it feeds (x264's own threads took cores
        # from it), and a frame is small
        context.options = {"preset": "ultrafast", "tune": "zerolatency", "crf": str(self.quality_crf), "threads": "1"}
        context.open()
        self._context, self._size = context, (width, height)

    def encode(self, frame_number: int, timestamp_ms: int, image) -> bytes:
        import av

        height, width = image.shape
        if self._size != (width, height):
            self._open(width, height)
        picture = av.VideoFrame.from_ndarray(image, format="gray").reformat(format="yuv420p")
        picture.pts = self._count
        self._count += 1
        packets = self._context.encode(picture)
        payload = b"".join(bytes(p) for p in packets)
        key = any(p.is_keyframe for p in packets)
        return encode_header(frame_number, timestamp_ms, len(payload), FRAME_IDR if key else FRAME_P, codec=4,
                             size=(width, height)) + payload


class PaveSource:
    """Frames from an AR.Drone 2.0 video port (TCP 5555): PaVE parsed here, the payloads decoded by PyAV
    (PaveDecoder) in a worker thread, from the first key frame on. Each frame is stamped with its PaVE timestamp
    (milliseconds of the drone's clock, the base of its navdata time, so derotation finds the attitude at capture);
    a frame that does not decode is yielded without an image (the flow node counts and skips it). A stream that
    goes quiet for ``timeout_s`` (node-ar-drone's 1 s) of the flight's clock or breaks is reconnected, the decoder
    restarted. (On the wall clock, a lockstep flight starved for a second at its start reconnected and lost the
    frame the SITL had announced: "1 camera frames announced but never received".)"""

    def __init__(self, host: str, port: int, clock, timeout_s: float = 1.0):
        self.host, self.port, self.clock, self.timeout_s = host, port, clock, timeout_s
        self.decoder = PaveDecoder()
        self.parser = PaveParser()
        self.reconnects = 0

    async def frames(self):
        import asyncio

        loop = asyncio.get_running_loop()
        while True:
            try:
                reader, writer = await asyncio.open_connection(self.host, self.port)
            except OSError:
                await asyncio.sleep(0.2)
                continue
            self.parser, self.decoder.waiting_for_key, self.decoder.started = PaveParser(), True, False
            try:
                while True:   # quiet for timeout_s of the flight's clock (in lockstep: simulated, not wall time)
                    data = await self.clock.wait_for(reader.read(65536), self.timeout_s)
                    if not data:
                        break
                    for pave_frame in self.parser.feed(data):
                        frame = await loop.run_in_executor(None, self.decoder.frame, pave_frame)
                        if frame is not None:   # None: before the first key frame
                            yield frame
            except (TimeoutError, ConnectionError):
                pass
            finally:
                writer.close()
            self.reconnects += 1
            log.warning("AR.Drone video %s:%d: the stream stopped; reconnecting", self.host, self.port)
            await asyncio.sleep(0.2)


MAX_CAPTURE_BYTES = 1024 ** 3   # the whole capture is held in memory while it is replayed


class PaveFile:
    """A recorded AR.Drone 2.0 video stream: the bytes of TCP 5555 as they came (``nc 192.168.1.1 5555 >
    flight.pave``), for ``companion flow pave:FILE``. Its frames, decoded as in flight (PaveDecoder: from the first
    key frame on, an undecodable one and those until the next key frame without an image), stamped with their
    PaVE timestamps (the drone's clock, in ms). Raises ValueError naming the file when it holds no PaVE frame or
    no key frame."""

    def __init__(self, path):
        from pathlib import Path

        import stat

        self.path = Path(path)
        info = self.path.stat()
        if not stat.S_ISREG(info.st_mode):   # a device or a FIFO could be read for ever
            raise ValueError(f"{self.path}: not a regular file")
        size = info.st_size
        if size > MAX_CAPTURE_BYTES:
            raise ValueError(f"{self.path}: {size} bytes, over the {MAX_CAPTURE_BYTES} a capture may have")
        parser = PaveParser()
        with open(self.path, "rb") as f:
            frames = []
            while chunk := f.read(1 << 20):
                frames += parser.feed(chunk)
        if not frames:
            raise ValueError(f"{self.path}: no PaVE frame in {size} bytes (a capture of the AR.Drone's TCP 5555?)")
        first_key = next((i for i, frame in enumerate(frames) if frame.frame_type in (FRAME_IDR, FRAME_I)), None)
        if first_key is None:
            raise ValueError(f"{self.path}: {len(frames)} PaVE frames and no key frame: nothing can be decoded")
        self.frames, self.skipped_bytes, self.before_key = frames, parser.skipped_bytes, first_key
        self.frame_count = len(frames) - first_key

    def __iter__(self):
        decoder = PaveDecoder()
        for pave_frame in self.frames:
            frame = decoder.frame(pave_frame)
            if frame is not None:   # None: before the first key frame
                yield frame
