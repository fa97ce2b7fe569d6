"""PaVE parsing on the real AR.Drone 2.0 captures in tests/data/ardrone (protocols.md A.4)."""

import pytest

from companion.flow.pave import FRAME_IDR, FRAME_P, PaveParser, encode_header, parse_header
from tests.datafiles import DATA

FIXTURES = DATA / "ardrone"


def test_real_64_byte_header():
    header, payload = parse_header((FIXTURES / "pave_first_header_64B.bin").read_bytes())
    assert header.version == 2 and header.codec == "h264" and header.header_size == 64
    assert header.encoded_size == (640, 368) and header.display_size == (640, 360)
    assert payload == 2632 and header.frame_type == FRAME_P


def test_real_68_byte_header_of_an_idr_frame():
    header, _ = parse_header((FIXTURES / "pave68_first_header_68B.bin").read_bytes())
    assert header.header_size == 68 and header.frame_type == FRAME_IDR and header.codec == "h264"


def test_parser_splits_the_real_first_frame_fed_in_pieces_with_noise_around():
    frame = (FIXTURES / "pave_first_frame_2696B.bin").read_bytes()
    parser = PaveParser()
    stream = b"\x00junk" + frame + frame[:100]
    out = []
    for i in range(0, len(stream), 333):
        out += parser.feed(stream[i:i + 333])
    assert len(out) == 1 and len(out[0].payload) == 2632
    assert out[0].payload[:4] == b"\x00\x00\x00\x01"  # H.264 Annex-B start code
    assert parser.skipped_bytes == 5
    rest = parser.feed(frame[100:])
    assert len(rest) == 1 and rest[0].payload == out[0].payload


def test_bad_headers_are_named():
    with pytest.raises(ValueError, match="bad PaVE signature"):
        parse_header(b"XXXX" + bytes(60))
    with pytest.raises(ValueError, match="header_size"):
        parse_header(encode_header(1, 0, 10, FRAME_P, header_size=64)[:6] + b"\x10\x00" + bytes(56))


# ---- a live stream through PaveSource: an AR.Drone-like video server on loopback --------------------------
# This OpenCV build encodes MPEG-4 part 2 (the AR.Drone 2.0's MP4_360P codec) but not H.264, so the stream
# is MPEG-4; the PaVE parsing, key-frame wait, FIFO and FFmpeg decoding are the same as for H.264.

def _mp4_samples(mp4: bytes) -> tuple[bytes, list[bytes]]:
    """The decoder config (VOS/VOL) and the samples of the single video track of an MP4 file."""
    import struct

    def find(path, start, end):
        i = start
        while i + 8 <= end:
            size, kind = struct.unpack(">I4s", mp4[i:i + 8])
            if size < 8:
                return None
            if kind.decode("latin1") == path[0]:
                if len(path) == 1:
                    return i + 8, i + size
                skip = {"stsd": 8, "mp4v": 78}.get(path[0], 0)
                found = find(path[1:], i + 8 + skip, i + size)
                if found:
                    return found
            i += size
        return None

    stbl = find(["moov", "trak", "mdia", "minf", "stbl"], 0, len(mp4))
    s, _ = find(["stsz"], *stbl)
    fixed, count = struct.unpack(">4xII", mp4[s:s + 12])
    sizes = [fixed] * count if fixed else list(struct.unpack(f">{count}I", mp4[s + 12:s + 12 + 4 * count]))
    s, _ = find(["stco"], *stbl)
    n = struct.unpack(">4xI", mp4[s:s + 8])[0]
    offsets = struct.unpack(f">{n}I", mp4[s + 8:s + 8 + 4 * n])
    s, _ = find(["stsc"], *stbl)
    m = struct.unpack(">4xI", mp4[s:s + 8])[0]
    stsc = [struct.unpack(">III", mp4[s + 8 + 12 * k:s + 20 + 12 * k]) for k in range(m)]
    samples, k = [], 0
    for chunk, offset in enumerate(offsets, start=1):
        per_chunk = [spc for first, spc, _ in stsc if first <= chunk][-1]
        for _ in range(per_chunk):
            samples.append(mp4[offset:offset + sizes[k]])
            offset += sizes[k]
            k += 1
    s, e = find(["stsd", "mp4v", "esds"], *stbl)
    esds = mp4[s:e]
    q = esds.find(b"\x05") + 1  # DecoderSpecificInfo
    length = 0
    while True:
        b = esds[q]
        q += 1
        length = (length << 7) | (b & 0x7F)
        if not b & 0x80:
            break
    return esds[q:q + length], samples


def test_pave_source_decodes_a_live_stream(tmp_path):
    import asyncio

    import cv2
    import numpy as np

    from companion.clock import RealClock
    from companion.flow.frames import open_frame_source
    from companion.flow.velocity import FlowEstimator, FrameMotion
    from profiles import load_profile
    from sitl.camera import GroundCamera

    profile = load_profile("sitl-quad")
    dt = 1.0 / profile.camera.rate_hz
    renderer = GroundCamera(profile.camera, "gravel", seed=2, noise_std=2.0)
    images = [renderer.render(np.array([1.0 * k * dt, 0.0, -3.0]), 0.0, 0.0, 0.0) for k in range(40)]
    path = tmp_path / "clip.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), profile.camera.rate_hz,
                             (profile.camera.width_px, profile.camera.height_px), False)
    writer.set(cv2.VIDEOWRITER_PROP_QUALITY, 100)
    for image in images:
        writer.write(image)
    writer.release()
    config, samples = _mp4_samples(path.read_bytes())
    # PaVE framing as the drone sends it: 68-byte headers; two P-frames before the first key frame
    # (dropped by the source), the decoder config in front of the key frame.
    stream = b"".join(encode_header(i, 0, len(s), FRAME_P, codec=3, size=(320, 240), header_size=68) + s
                      for i, s in enumerate(samples[1:3]))
    for i, sample in enumerate(samples):
        payload = (config + sample) if i == 0 else sample
        stream += encode_header(i, int(i * dt * 1000), len(payload), FRAME_IDR if i == 0 else FRAME_P, codec=3,
                                size=(320, 240), header_size=68) + payload

    async def run():
        async def serve(reader, writer):
            for i in range(0, len(stream), 1400):  # in TCP-sized pieces
                writer.write(stream[i:i + 1400])
                await writer.drain()
            writer.close()

        server = await asyncio.start_server(serve, "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        source = open_frame_source(f"ardrone:127.0.0.1:{port}", RealClock(), 30.0)
        source.queue_frames = 64  # keep every decoded frame for this check
        estimator, velocities, decoded = FlowEstimator(profile.camera, profile.flow), [], []
        async with asyncio.timeout(30):
            async for frame in source.frames():
                decoded.append(frame.image)
        server.close()
        for k, image in enumerate(decoded):
            s = estimator.process(image, k * dt, FrameMotion(0.0, 0.0, (0.0, 0.0, 0.0), 3.0, 3.0))
            if s is not None:
                velocities.append((s.forward_m_s, s.right_m_s))
        return source, decoded, velocities

    source, decoded, velocities = asyncio.run(run())
    assert source.skipped_before_key == 2
    assert len(decoded) == len(samples)
    assert np.abs(decoded[5].astype(int) - images[5]).mean() < 6.0  # the same picture, after MPEG-4 coding
    errors = np.array(velocities) - [1.0, 0.0]
    assert np.sqrt(np.mean(np.sum(errors ** 2, axis=1))) <= 0.05
