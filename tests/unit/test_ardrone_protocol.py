"""AR.Drone 2.0 AT commands and navdata (issue 15), against real captures and the vectors other implementations
test (tests/data/ardrone/README.md, docs/protocols.md A.2, A.3, A.7)."""

import math
import struct

import pytest

from drivers.ardrone.at import (AtEncoder, AtError, PcmdLimits, SequenceGate, datagram, float_to_int, int_to_float,
                                parse_datagram, pcmd_fractions)
from drivers.ardrone.navdata import (ControlState, NavdataError, NavdataReader, State, Tag, checksum, parse_navdata)
from tests.datafiles import data_file


def fixture(name: str) -> bytes:
    return data_file(f"ardrone/{name}").read_bytes()


# ---- AT commands -------------------------------------------------------------------------------------------
@pytest.mark.parametrize("value, bits", [(-0.8, -1085485875), (0.8, 1061997773), (0.1, 1036831949),
                                         (-0.1, -1110651699), (0.25, 1048576000), (0.5, 1056964608),
                                         (0.75, 1061158912), (1.0, 1065353216), (-1.0, -1082130432),
                                         (-0.5, -1090519040), (0.0, 0)])
def test_floats_travel_as_their_single_precision_bits(value, bits):
    # protocols.md A.2's table; -0.8 is also node-ar-drone's test-at.js and venthur's test_libardrone.py
    assert float_to_int(value) == bits
    assert int_to_float(bits) == pytest.approx(value, abs=1e-7)   # single precision: 7 digits


def test_commands_are_written_as_the_sdk_writes_them():
    at = AtEncoder()
    assert at.ref(takeoff=False) == "AT*REF=1,290717696\r"                  # land (the first command is seq 1)
    assert at.ref(takeoff=True) == "AT*REF=2,290718208\r"                   # take off
    assert at.ref(takeoff=False, emergency=True) == "AT*REF=3,290717952\r"  # emergency toggle
    at.seq = 4
    # forward 0.5 (pitch negative = nose down), up 0.25, yaw 0.75 clockwise (protocols.md A.2)
    assert at.pcmd(0.0, -0.5, 0.25, 0.75) == "AT*PCMD=5,1,0,-1090519040,1048576000,1061158912\r"
    assert at.pcmd(0, 0, 0, 0, progressive=False) == "AT*PCMD=6,0,0,0,0,0\r"   # the drone's own hover
    assert at.pcmd(0.0, 0.0, 0.1, 0.0) == "AT*PCMD=7,1,0,0,1036831949,0\r"   # gaz 0.1 (a forum vector)
    assert at.config("general:navdata_demo", True) == 'AT*CONFIG=8,"general:navdata_demo","TRUE"\r'
    assert at.config("control:altitude_max", 2000) == 'AT*CONFIG=9,"control:altitude_max","2000"\r'
    assert at.config("control:euler_angle_max", 0.2094) == 'AT*CONFIG=10,"control:euler_angle_max","0.209400"\r'
    assert at.ctrl(5) == "AT*CTRL=11,5,0\r"                                  # clear the ACK bit
    assert at.comwdg() == "AT*COMWDG=12\r" and at.ftrim() == "AT*FTRIM=13\r" and at.calib() == "AT*CALIB=14,0\r"
    assert at.config_ids("00000000", "00000000", "00000000") == \
        'AT*CONFIG_IDS=15,"00000000","00000000","00000000"\r'
    at.restart()
    assert at.comwdg() == "AT*COMWDG=1\r"   # 1 resets the drone's counter after a reconnect


def test_pcmd_fractions_scale_si_targets_by_the_drones_limits_and_saturate():
    limits = PcmdLimits(euler_angle_max_rad=0.2, control_vz_max_m_s=1.0, control_yaw_rad_s=2.0)
    # roll right 0.1 rad, pitch nose down 0.05 rad, climb 0.5 m/s, yaw rate -1 rad/s (anticlockwise)
    assert pcmd_fractions(0.1, -0.05, 0.5, -1.0, limits) == pytest.approx((0.5, -0.25, 0.5, -0.5))
    assert pcmd_fractions(1.0, -1.0, 3.0, 9.0, limits) == (1.0, -1.0, 1.0, 1.0)
    with pytest.raises(AtError, match="non-finite"):
        pcmd_fractions(math.nan, 0.0, 0.0, 0.0, limits)


@pytest.mark.parametrize("call, says", [
    (lambda at: at.pcmd(1.5, 0, 0, 0), "outside"),
    (lambda at: at.pcmd(math.inf, 0, 0, 0), "outside"),
    (lambda at: at.config("general:navdata_demo", 'TRUE"'), "no quotes"),
    (lambda at: at.config("bad key", 1), "section:name"),
    (lambda at: at.config("control:euler_angle_max", math.nan), "non-finite"),
    (lambda at: at.config_ids("0000000", "00000000", "00000000"), "8 hexadecimal"),
])
def test_bad_arguments_are_refused_before_anything_is_sent(call, says):
    at = AtEncoder()
    with pytest.raises(AtError, match=says):
        call(at)
    assert at.seq in (0, 1)   # nothing half-built: the counter moved at most for the refused command


def test_a_datagram_holds_several_commands_up_to_1024_characters():
    at = AtEncoder()
    both = datagram([at.pcmd(0, 0, 0, 0, progressive=False), at.ref(takeoff=True)])
    assert both == b"AT*PCMD=1,0,0,0,0,0\rAT*REF=2,290718208\r"
    with pytest.raises(AtError, match="1024"):
        datagram([at.config("control:flight_anim", "8," + "0" * 1024)])


def test_the_drone_side_parses_splits_and_keeps_only_newer_sequence_numbers():
    commands, problems = parse_datagram(b'AT*PCMD=5,1,0,-1090519040,1048576000,1061158912\r'
                                        b'AT*CONFIG=6,"general:navdata_demo","TRUE"\nAT*REF=4,290718208\r\n'
                                        b'AT*BAD\rAT*REF=x,1\r')
    assert [(c.name, c.seq) for c in commands] == [("PCMD", 5), ("CONFIG", 6), ("REF", 4)]
    assert commands[0].float_arg(2) == -0.5 and commands[0].float_arg(3) == 0.25
    assert commands[1].args == ("general:navdata_demo", "TRUE")
    assert len(problems) == 2 and "malformed" in problems[0]
    gate = SequenceGate()
    assert [gate.accept(c) for c in commands] == [True, True, False]   # 4 after 6: ignored
    assert gate.accept(parse_datagram(b"AT*COMWDG=1\r")[0][0])          # 1 resets
    assert parse_datagram(b"A" * 1025)[0] == [] and parse_datagram(b"AT*REF=1,\xff\r")[0] == []


# ---- navdata ----------------------------------------------------------------------------------------------
def test_the_node_ar_drone_capture_decodes_to_what_its_tests_expect():
    packet = parse_navdata(fixture("node-ar-drone_navdata.bin"))
    assert packet.state == State(0x4F8000D0) and packet.sequence == 300711 and packet.vision_flag == 1
    on = {b for b in range(32) if packet.state & (1 << b)}
    assert on == {4, 6, 7, 23, 24, 25, 26, 27, 30}
    assert not packet.state & (State.FLYING | State.NAVDATA_DEMO | State.EMERGENCY)
    assert packet.checksum == 46179
    expected_offsets = {0: 16, 1: 164, 2: 172, 3: 224, 4: 270, 5: 286, 6: 298, 7: 386, 8: 402, 9: 426, 10: 502,
                        11: 558, 12: 574, 13: 618, 14: 710, 15: 818, 16: 1182, 17: 1510, 18: 1518, 19: 1558,
                        20: 1623, 21: 1635, 22: 1653, 23: 1728, 24: 1784, 25: 1856, 26: 1888, 27: 1896}
    assert packet.offsets == expected_offsets
    assert len(packet.options[27]) + 4 == 216          # firmware 2.4.8's GPS block: skipped by its size
    demo = packet.demo
    assert demo.control_state == ControlState.LANDED and demo.control_minor == 0 and demo.battery_pct == 50
    assert math.degrees(demo.pitch_rad) == pytest.approx(2.974) and math.degrees(demo.roll_rad) == pytest.approx(0.55)
    assert math.degrees(demo.yaw_rad) == pytest.approx(1.933) and demo.height_m == 0.0
    assert demo.velocity_body_m_s == pytest.approx((0.0585307739675045e-3, -0.8817979097366333e-3, 0.0))
    assert packet.time_s == pytest.approx(362.979125)
    raw = packet.raw
    assert (raw.battery_mv, raw.us_association_echo, raw.flag_echo_ini, raw.nb_echo, raw.sum_echo,
            raw.alt_temp_raw_mm) == (11686, 3758, 1, 1, 3539193, 243)
    p = packet.pressure
    assert (p.up, p.ut, p.temperature_raw, p.pressure_pa) == (39148, 32556, 435, 101586)
    k = packet.kalman_pressure
    assert k.offset_pressure_pa == 101580 and k.ground_effect
    assert (k.cov_alt, k.cov_pwm, k.cov_vitesse) == pytest.approx((0.0005193915567360818, 0.6806257367134094,
                                                                   0.025059189647436142))


def test_the_go_ardrone_capture_and_the_bootstrap_packet():
    go = parse_navdata(fixture("go-ardrone_decoder_fixture.bin"))
    assert go.state == State(1333788880) and go.sequence == 300711 and go.checksum == 36358
    assert (go.demo.control_minor, go.demo.control_state, go.demo.battery_pct, go.demo.height_m) == (0, 2, 50, 0.0)
    assert go.offsets[27] == 1896 and len(go.options[27]) + 4 == 12   # the old zimmu_3000 block
    boot = parse_navdata(fixture("forum_bootstrap_24B.bin"))
    assert boot.bootstrap and boot.state == State(0x4F800C10) and boot.sequence == 1 and boot.vision_flag == 0
    assert boot.options == {} and boot.demo is None and boot.checksum == 678


def test_the_synthetic_demo_packets():
    hover = parse_navdata(fixture("synthetic_demo_hovering.bin"))
    assert len(fixture("synthetic_demo_hovering.bin")) == 500 and hover.checksum == 3086
    assert hover.state & State.FLYING and hover.state & State.NAVDATA_DEMO and hover.sequence == 1234
    d = hover.demo
    assert (d.control_state, d.control_minor, d.battery_pct) == (ControlState.HOVERING, 0, 87)
    assert (math.degrees(d.pitch_rad), math.degrees(d.roll_rad), math.degrees(d.yaw_rad)) == \
        pytest.approx((-0.665, -2.111, 21.597))
    assert d.height_m == 1.0 and d.velocity_body_m_s == pytest.approx((0.0125, -0.00325, 0.0))
    assert set(hover.options) == {Tag.DEMO, Tag.VISION_DETECT}
    landed = parse_navdata(fixture("synthetic_demo_landed_ack.bin"))
    assert landed.state & State.COMMAND_ACK and landed.sequence == 77 and landed.checksum == 2098
    assert landed.demo.control_state == ControlState.LANDED


def test_bad_packets_are_rejected_naming_what_and_where():
    real = bytearray(fixture("node-ar-drone_navdata.bin"))
    with pytest.raises(NavdataError, match="header 0x04030201"):
        parse_navdata(bytes([1, 2, 3, 4]) + bytes(real[4:]))
    with pytest.raises(NavdataError, match="shorter"):
        parse_navdata(bytes([1, 2, 3, 4]))
    bumped = bytearray(real)
    bumped[23] += 1   # node's test: a changed byte is a bad checksum
    with pytest.raises(NavdataError, match="byte 2112: bad checksum 46179, computed 46180"):
        parse_navdata(bytes(bumped))
    with pytest.raises(NavdataError, match="beyond"):   # node's test: no checksum option: it ran off the end
        parse_navdata(bytes(real[:-8]))
    zero = bytearray(real)
    struct.pack_into("<H", zero, 166, 0)   # the time option's size set to 0 (pyardrone loops for ever on it)
    with pytest.raises(NavdataError, match="byte 164: option 1 with size 0"):
        parse_navdata(bytes(zero))


def _packet(state: int, sequence: int) -> bytes:
    body = struct.pack("<IIII", 0x55667788, state, sequence, 0)
    return body + struct.pack("<HHI", 0xFFFF, 8, checksum(body))


def test_the_reader_drops_old_and_duplicated_packets_and_follows_a_restart():
    reader = NavdataReader()
    got = [reader.feed(_packet(0, s)) for s in (10, 11, 11, 9, 12)]
    assert [p.sequence if p else None for p in got] == [10, 11, None, None, 12]
    assert reader.stale == 2
    restarted = reader.feed(_packet(State.COM_WATCHDOG, 1))   # the drone restarts its count after bit 30
    assert restarted is not None and reader.feed(_packet(0, 2)).sequence == 2
    assert reader.feed(b"\x88\x77\x66\x55") is None and reader.rejected == 1 and "shorter" in reader.last_problem
