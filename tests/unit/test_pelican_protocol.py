"""The AscTec AutoPilot's stock serial protocol (drivers/pelican/serial_protocol.py) against the vendored
frames of tests/data/pelican/ and their expected decodes (its README; docs/protocols.md B.1 and B.4)."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.pelican.serial_protocol import (Ack, CtrlInput, Descriptor, Frame, FrameReader, Packet, crc16,
                                             ctrl_checksum, decode_ctrl_input, encode_ctrl_input, encode_frame,
                                             encode_poll)
from tests.conftest import REPO

DATA = REPO / "tests" / "data" / "pelican"


def fixture(name: str) -> bytes:
    return (DATA / name).read_bytes()


def test_the_asctec_crc_matches_its_check_values():
    # tests/data/pelican/README.md: check value 0x9DB8; "" 0x00FF; one zero byte 0x0F78; 16 zero bytes 0xBA19
    assert crc16(b"123456789") == 0x9DB8
    assert crc16(b"") == 0x00FF and crc16(b"\x00") == 0x0F78 and crc16(bytes(16)) == 0xBA19
    assert crc16(b"123456789", crc=0) == 0x2189   # the same algorithm from 0: CRC-16/KERMIT


def test_the_poll_is_a_real_u16_mask():
    assert encode_poll(Packet.LL_STATUS | Packet.IMU_CALCDATA) == fixture("poll_llstatus_imucalc.bin")
    assert encode_poll(Packet.GPS_DATA_ADVANCED) == b">*>p\x00\x02"   # CCNY's sprintf sent 0x00 0x00 for it
    with pytest.raises(ValueError):
        encode_poll(0)


def test_ll_status_decodes_as_the_readme_says():
    frames = FrameReader().feed(fixture("resp_ll_status.bin"))
    assert len(frames) == 1 and frames[0].descriptor == Descriptor.LL_STATUS
    status = frames[0].decode()
    assert status.battery_1_v == pytest.approx(11.85) and status.battery_2_v == 0.0
    assert status.cpu_load_hz == 1000 and status.compass_enabled and status.checksum_errors == 0
    assert not status.flying and not status.motors_on and status.flight_mode == 0x0001 and status.up_time_s == 0


def test_imu_calcdata_decodes_into_si_units():
    (frame,) = FrameReader().feed(fixture("resp_imu_calcdata.bin"))
    imu = frame.decode()
    assert math.degrees(imu.nick_rad) == pytest.approx(1.5) and math.degrees(imu.roll_rad) == pytest.approx(-2.5)
    assert math.degrees(imu.yaw_rad) == pytest.approx(90.0)
    assert math.degrees(imu.nick_rate_rad_s) == pytest.approx(10.0)    # 648 counts at 64.8 per deg/s
    assert math.degrees(imu.roll_rate_rad_s) == pytest.approx(-5.0) and imu.yaw_rate_rad_s == 0.0
    assert imu.acc_calib_m_s2 == pytest.approx((0.0, 0.0, -9.81))      # -10000 = -1 g
    assert imu.height_m == pytest.approx(1.234) and imu.climb_m_s == pytest.approx(-0.056)
    assert imu.pressure_height_m == pytest.approx(1.2) and imu.pressure_climb_m_s == pytest.approx(-0.05)
    assert math.degrees(imu.mag_heading_rad) == pytest.approx(90.5)


def test_a_polled_stream_in_pieces_of_any_size():
    stream = fixture("resp_poll_0x0005_stream.bin")
    for size in (1, 2, 7, 50, len(stream)):
        reader, out = FrameReader(), []
        for i in range(0, len(stream), size):
            out += reader.feed(stream[i:i + size])
        assert [f.descriptor for f in out] == [Descriptor.LL_STATUS, Descriptor.IMU_CALCDATA], size
        assert reader.problems == 0


def test_garbage_a_cut_frame_and_a_bad_crc_lose_only_themselves():
    good = fixture("resp_ll_status.bin")
    bad_crc = bytearray(good)
    bad_crc[8] ^= 0xFF                     # a payload byte flipped: the CRC fails
    cut = fixture("resp_imu_calcdata.bin")[:40]
    reader = FrameReader()
    out = reader.feed(b"\x00\x13noise>*" + bytes(bad_crc) + cut + good + b">a\x17a<" + good)
    assert [type(x) for x in out] == [Frame, Ack, Frame] and out[1] == Ack(0x17)
    assert all(f.decode().battery_1_v == pytest.approx(11.85) for f in out if isinstance(f, Frame))
    assert reader.problems >= 3 and reader.frames == 2 and reader.acks == 1   # the noise, the bad CRC, the cut frame


def test_ctrl_input_as_the_fixtures_have_it():
    command = CtrlInput(pitch=100, roll=-50, yaw=0, thrust=2048, ctrl=0x0F)
    assert encode_ctrl_input(command) == fixture("cmd_di_ctrl_input.bin")
    assert ctrl_checksum(100, -50, 0, 2048, 0x0F) == -19733
    toggle = CtrlInput(pitch=0, roll=0, yaw=-2047, thrust=0, ctrl=0x0C)   # CCNY's motor start/stop gesture
    assert encode_ctrl_input(toggle) == fixture("cmd_di_motor_toggle_ccny.bin")
    assert ctrl_checksum(0, 0, 0, 0, 0x0C) == -21834
    assert decode_ctrl_input(fixture("cmd_di_ctrl_input.bin")[5:]) == command
    corrupt = bytearray(fixture("cmd_di_ctrl_input.bin")[5:])
    corrupt[0] ^= 1
    with pytest.raises(ValueError, match="checksum"):
        decode_ctrl_input(bytes(corrupt))


@pytest.mark.parametrize("field, value", [("pitch", 2048), ("roll", -2048), ("thrust", -1), ("thrust", 4096),
                                          ("ctrl", 0x10), ("yaw", 1.5)])
def test_a_ctrl_input_out_of_range_is_refused_not_saturated(field, value):
    fields = dict(pitch=0, roll=0, yaw=0, thrust=0, ctrl=0x0F) | {field: value}
    with pytest.raises(ValueError, match=field):
        encode_ctrl_input(CtrlInput(**fields))


@settings(max_examples=300, deadline=None)
@given(st.lists(st.one_of(st.binary(max_size=40), st.sampled_from([b">*>", b">a", b"<#<", b"a<"])), max_size=30),
       st.integers(1, 64))
def test_the_reader_never_raises_and_always_finds_the_frame_after_noise(noise, piece):
    """Whatever comes first on the line, a valid frame behind it is found (the reader resumes one byte after a
    bad start, so noise never swallows the next good frame)."""
    good = encode_frame(Descriptor.LL_STATUS, fixture("resp_ll_status.bin")[6:22])
    stream = b"".join(noise) + good
    reader, out = FrameReader(), []
    for i in range(0, len(stream), piece):
        out += reader.feed(stream[i:i + piece])
    assert any(isinstance(f, Frame) and f.payload == good[6:22] for f in out)


def test_the_vehicle_side_reads_polls_and_commands_and_drops_a_bad_checksum():
    from drivers.pelican.serial_protocol import HostReader, Poll
    command = fixture("cmd_di_ctrl_input.bin")
    corrupt = bytearray(command)
    corrupt[6] ^= 1
    reader, out = HostReader(), []
    stream = b"junk" + fixture("poll_llstatus_imucalc.bin") + bytes(corrupt) + command + b">*>x"
    for i in range(0, len(stream), 3):
        out += reader.feed(stream[i:i + 3])
    assert out == [Poll(0x0005), CtrlInput(100, -50, 0, 2048, 0x0F)]
    assert reader.rejected == 1 and reader.polls == 1 and reader.commands == 1


def test_the_protocol_over_a_real_pty_at_57600_8n1():
    """Both directions through a pseudo-terminal in raw mode at the AutoPilot's 57600 8N1 (docs/protocols.md
    B.0): what the driver and the simulated AutoPilot will speak over."""
    import os
    import termios
    import tty
    from drivers.pelican.serial_protocol import HostReader, Poll, encode_ack
    vehicle, host = os.openpty()
    try:
        for fd in (vehicle, host):
            tty.setraw(fd)
            attrs = termios.tcgetattr(fd)
            attrs[4] = attrs[5] = termios.B57600
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        os.write(host, encode_poll(Packet.LL_STATUS | Packet.IMU_CALCDATA) + fixture("cmd_di_ctrl_input.bin"))
        device = HostReader()
        got = []
        while len(got) < 2:
            got += device.feed(os.read(vehicle, 64))
        assert got == [Poll(0x0005), CtrlInput(100, -50, 0, 2048, 0x0F)]
        os.write(vehicle, fixture("resp_poll_0x0005_stream.bin") + encode_ack())
        reader, answers = FrameReader(), []
        while len(answers) < 3:
            answers += reader.feed(os.read(host, 64))
        assert [type(a) for a in answers] == [Frame, Frame, Ack] and reader.problems == 0
        assert answers[1].decode().height_m == pytest.approx(1.234)
    finally:
        os.close(vehicle)
        os.close(host)


def test_what_the_simulated_autopilot_encodes_decodes_back_to_the_same_values():
    from drivers.pelican.serial_protocol import (ImuCalc, RcData, decode_imu_calcdata, decode_ll_status,
                                                 decode_rc_data, encode_imu_calcdata, encode_ll_status, encode_rc_data)
    # the fixture's LL_STATUS payload is what the encoder writes for its decode
    ll_payload = fixture("resp_ll_status.bin")[6:22]
    assert encode_ll_status(decode_ll_status(ll_payload)) == ll_payload
    imu = ImuCalc(nick_rad=math.radians(-3.2), roll_rad=math.radians(1.1), yaw_rad=math.radians(350.25),
                  nick_rate_rad_s=math.radians(-12.0), roll_rate_rad_s=math.radians(4.5), yaw_rate_rad_s=math.radians(30.0),
                  acc_calib_m_s2=(0.1, -0.2, -9.81), height_m=2.345, climb_m_s=-0.3, pressure_height_m=2.2,
                  pressure_climb_m_s=-0.25, mag_heading_rad=math.radians(350.25))
    back = decode_imu_calcdata(encode_imu_calcdata(imu))
    # the wire's resolution: 1 mdeg for angles, 1/64.8 deg/s for rates, 1 mm and 1 mm/s, 1e-4 g
    for name in ("nick_rad", "roll_rad", "yaw_rad", "mag_heading_rad"):
        assert getattr(back, name) == pytest.approx(getattr(imu, name), abs=math.radians(1e-3)), name
    for name in ("nick_rate_rad_s", "roll_rate_rad_s", "yaw_rate_rad_s"):
        assert getattr(back, name) == pytest.approx(getattr(imu, name), abs=math.radians(1 / 64.8)), name
    for name in ("height_m", "climb_m_s", "pressure_height_m", "pressure_climb_m_s"):
        assert getattr(back, name) == pytest.approx(getattr(imu, name), abs=1e-3), name
    assert back.acc_calib_m_s2 == pytest.approx(imu.acc_calib_m_s2, abs=1e-3)
    rc = RcData(tuple(range(8)), (2048, 2048, 0, 2048, 4095, 2048, 2048, 2048), True)
    assert decode_rc_data(encode_rc_data(rc)) == rc and rc.serial_enabled
    assert decode_rc_data(encode_rc_data(rc) + b"\x00") == rc            # the padded 34-byte struct
    off = RcData(rc.channels_in, (2048, 2048, 0, 2048, 0, 2048, 2048, 2048), True)
    assert not off.serial_enabled and not RcData(rc.channels_in, rc.channels_out, False).serial_enabled   # no lock
    (frame,) = FrameReader().feed(encode_frame(Descriptor.RC_DATA, encode_rc_data(rc)))
    assert frame.decode() == rc


@pytest.mark.parametrize("text, expected", [("pelican:/dev/ttyUSB0:57600", ("/dev/ttyUSB0", 57600)),
                                            ("pelican:/dev/ttyUSB0", ("/dev/ttyUSB0", 57600)),
                                            ("pelican:/tmp/log dir/pelican.tty:115200", ("/tmp/log dir/pelican.tty", 115200))])
def test_a_pelican_connection_names_the_device_and_the_baud_rate(text, expected):
    from drivers.pelican.driver import parse_pelican_connection
    assert parse_pelican_connection(text) == expected


@pytest.mark.parametrize("text, says", [("pelican:", "expected pelican:DEVICE"),
                                        ("pelican:/dev/ttyUSB0:56000", "56000 is not one of")])
def test_a_bad_pelican_connection_says_what_is_wrong(text, says):
    from drivers import connection_kind
    with pytest.raises(ValueError, match=says):
        connection_kind(text)
