"""PaVE, the AR.Drone 2.0's video framing on TCP 5555 (protocols.md A.4). Pure parsing.

Each frame is a PaVE header (64 bytes, or 68 on firmware 2.4.x: ``header_size`` says) followed by
``payload_size`` bytes of codec data (H.264 Annex-B by default; MPEG-4 part 2 with the MP4_360P
codec). ``PaveParser.feed(bytes)`` returns the complete frames found so far; after a bad header it
resynchronises on the next "PaVE" signature, counting what it skipped.
"""

from __future__ import annotations

import dataclasses
import struct
from dataclasses import dataclass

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


class PaveSource:
    """Frames from an AR.Drone 2.0 video port (TCP 5555): PaVE parsed here, the codec payloads (from the first
    key frame on) piped through a FIFO into OpenCV's FFmpeg decoder, which runs in its own thread. Frames are
    stamped on the companion's clock when decoded; only the newest few wait (older ones are dropped)."""

    def __init__(self, host: str, port: int, clock, queue_frames: int = 2):
        self.host, self.port, self.clock = host, port, clock
        self.parser = PaveParser()
        self.decoded = self.dropped = self.skipped_before_key = 0
        self.queue_frames = queue_frames

    async def frames(self):
        import asyncio
        import os
        import queue
        import shutil
        import tempfile
        import threading

        import cv2

        from companion.flow.frames import Frame, to_grey

        loop = asyncio.get_running_loop()
        directory = tempfile.mkdtemp(prefix="pave-")
        fifo = os.path.join(directory, "video")
        os.mkfifo(fifo)
        payloads: queue.Queue = queue.Queue(maxsize=256)
        out: asyncio.Queue = asyncio.Queue(maxsize=self.queue_frames)

        def put_latest(item):
            if out.full():
                out.get_nowait()
                self.dropped += 1
            out.put_nowait(item)

        def write_fifo():
            with open(fifo, "wb") as f:
                while (chunk := payloads.get()) is not None:
                    try:
                        f.write(chunk)
                        f.flush()
                    except BrokenPipeError:
                        return

        def decode():
            capture = cv2.VideoCapture(fifo, cv2.CAP_FFMPEG)
            try:
                while capture.isOpened():
                    ok, image = capture.read()
                    if not ok:
                        break
                    loop.call_soon_threadsafe(put_latest, to_grey(image))
            finally:
                capture.release()
                loop.call_soon_threadsafe(put_latest, None)

        async def receive():
            reader, writer = await asyncio.open_connection(self.host, self.port)
            started = False
            try:
                while data := await reader.read(65536):
                    for frame in self.parser.feed(data):
                        if not started and frame.frame_type not in (FRAME_IDR, FRAME_I):
                            self.skipped_before_key += 1
                            continue
                        started = True
                        await loop.run_in_executor(None, payloads.put, frame.payload)
            finally:
                writer.close()
                payloads.put(None)

        threads = [threading.Thread(target=write_fifo, daemon=True), threading.Thread(target=decode, daemon=True)]
        for t in threads:
            t.start()
        receiving = loop.create_task(receive())
        try:
            while (image := await out.get()) is not None:
                self.decoded += 1
                yield Frame(self.decoded, self.clock.now_s(), image, companion_clock=True)
        finally:
            receiving.cancel()
            try:
                payloads.put_nowait(None)
            except queue.Full:
                pass
            shutil.rmtree(directory, ignore_errors=True)
