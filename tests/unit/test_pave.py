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
# H.264 as the drone streams it (H264_360P, its default), encoded by PaveEncoder (PyAV's libx264), in PaVE
# frames with 68-byte headers as firmware 2.4 sends them.

def _stream(images, dt, header_size=68, corrupt=None):
    from companion.flow.pave import PaveEncoder, PaveParser

    encoder = PaveEncoder(1.0 / dt, key_every=10)
    frames = PaveParser().feed(b"".join(encoder.encode(i, round(i * dt * 1000), image)
                                        for i, image in enumerate(images)))
    out = b""
    for frame in frames:
        payload = frame.payload
        if corrupt is not None and frame.frame_number == corrupt:
            payload = bytes(len(payload))   # zeroed: no start code, nothing the decoder can use
        out += encode_header(frame.frame_number, frame.timestamp_ms, len(payload), frame.frame_type,
                             size=frame.encoded_size, header_size=header_size) + payload
    return out


def test_pave_source_decodes_h264_reconnects_and_skips_a_corrupt_frame_to_the_next_key_frame():
    import asyncio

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
    # first connection: a real P-frame of an AR.Drone (no key frame before it: skipped), the 40 frames with
    # frame 15 corrupted; then the server hangs up. Second connection: the stream again, from its key frame.
    real_p_frame = (FIXTURES / "pave_first_frame_2696B.bin").read_bytes()
    first, second = real_p_frame + _stream(images, dt, corrupt=15), _stream(images[:10], dt)

    async def run():
        connections = [first, second]

        async def serve(reader, writer):
            stream = connections.pop(0) if connections else b""
            for i in range(0, len(stream), 1400):  # in TCP-sized pieces
                writer.write(stream[i:i + 1400])
                await writer.drain()
            writer.close()

        server = await asyncio.start_server(serve, "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        source = open_frame_source(f"ardrone:127.0.0.1:{port}", RealClock(), 30.0)
        got = []
        async with asyncio.timeout(30):
            async for frame in source.frames():
                got.append(frame)
                if len(got) == 40 + 10:
                    break
        server.close()
        return source, got

    source, got = asyncio.run(run())
    assert source.reconnects == 1
    numbers = [f.seq for f in got]
    assert numbers == list(range(40)) + list(range(10)), numbers   # the real P-frame before any key frame: not one
    bad = [f for f in got if f.image is None]
    # frame 15 does not decode; 16-19 wait for the key frame at 20 (each yielded without an image, and why)
    assert [f.seq for f in bad] == [15, 16, 17, 18, 19], bad
    assert all(f.problem.startswith("undecodable") for f in bad) and "waiting for a key frame" in bad[1].problem
    # stamped with the PaVE timestamps (ms of the drone's clock), not on arrival
    assert [f.vehicle_time_s for f in got[:3]] == [0.0, round(dt * 1000) / 1000, round(2 * dt * 1000) / 1000]
    good = [f for f in got[:35] if f.image is not None]
    assert np.abs(good[5].image.astype(int) - images[good[5].seq]).mean() < 3.0  # the same picture, after H.264
    estimator, velocities = FlowEstimator(profile.camera, profile.flow), []
    for f in got[:15]:
        s = estimator.process(f.image, f.vehicle_time_s, FrameMotion(0.0, 0.0, (0.0, 0.0, 0.0), 3.0, 3.0))
        if s is not None:
            velocities.append((s.forward_m_s, s.right_m_s))
    errors = np.array(velocities) - [1.0, 0.0]
    # the flow through the codec as without it on these renders (benchmarks/flow.py: 0.01-0.02 m/s RMS), and
    # the millisecond stamps: at most 0.5 ms in 33 ms, 1.5 % of 1 m/s
    assert np.sqrt(np.mean(np.sum(errors ** 2, axis=1))) <= 0.05
