"""Fuzzing the AR.Drone parsers (issue 15): truncated, corrupted, random and oversized input never raises anything
but the parser's own error, and nothing non-finite or out of range is ever published."""

import math
import struct

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.ardrone.at import parse_datagram
from drivers.ardrone.navdata import NavdataError, NavdataReader, checksum, parse_navdata
from tests.datafiles import data_file

SETTINGS = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
REAL = data_file("ardrone/node-ar-drone_navdata.bin").read_bytes()


def _sound(packet) -> None:
    """What a decoded packet publishes is finite and within the drone's physical ranges."""
    d = packet.demo
    if d is not None:
        values = (d.pitch_rad, d.roll_rad, d.yaw_rad, d.height_m, *d.velocity_body_m_s)
        assert all(math.isfinite(v) for v in values)
        assert abs(d.pitch_rad) <= math.pi and abs(d.roll_rad) <= math.pi and abs(d.yaw_rad) <= 2 * math.pi
        assert max(abs(v) for v in d.velocity_body_m_s) <= 50.0 and 0 <= d.battery_pct <= 100
    if packet.kalman_pressure is not None:
        assert math.isfinite(packet.kalman_pressure.est_z_m)


def _decode(data: bytes) -> None:
    try:
        packet = parse_navdata(data)
    except NavdataError:
        return
    _sound(packet)


@SETTINGS
@given(st.binary(max_size=3000))
def test_random_bytes(data):
    _decode(data)
    _decode(struct.pack("<I", 0x55667788) + data)   # past the magic, into the option walk
    reader = NavdataReader()                        # the driver's entry: never raises, counts what it drops
    packet = reader.feed(data)
    assert (packet is None) == (reader.rejected == 1)
    if packet is not None:
        _sound(packet)


@SETTINGS
@given(st.integers(0, len(REAL)), st.lists(st.tuples(st.integers(0, len(REAL) - 1), st.integers(0, 255)), max_size=8),
       st.booleans())
def test_truncated_and_corrupted_real_packets(cut, changes, fix_checksum):
    data = bytearray(REAL[:cut])
    for at, value in changes:
        if at < len(data):
            data[at] = value
    if fix_checksum and len(data) >= 8:   # a corruption with a valid checksum: the option walk and the ranges decide
        struct.pack_into("<I", data, len(data) - 4, checksum(data[:-8]))
    _decode(bytes(data))


@SETTINGS
@given(st.lists(st.tuples(st.integers(0, 30), st.binary(max_size=400), st.integers(-8, 8)), max_size=12))
def test_packets_of_random_options_with_a_valid_checksum(options):
    """Options of any tag and content, their size fields off by a few bytes either way (oversized, undersized,
    below the 4-byte minimum), closed by a correct checksum."""
    body = bytearray(struct.pack("<IIII", 0x55667788, 0, 1, 0))
    for tag, content, error in options:
        size = max(0, min(0xFFFF, len(content) + 4 + error))
        body += struct.pack("<HH", tag, size) + content
    packet = bytes(body) + struct.pack("<HHI", 0xFFFF, 8, checksum(body))
    _decode(packet)


@SETTINGS
@given(st.binary(max_size=1200))
def test_at_datagrams_never_raise(data):
    commands, problems = parse_datagram(data)
    assert all(0 < c.seq < 2**32 for c in commands)
    assert isinstance(problems, list)
