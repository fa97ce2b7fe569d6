"""The rangefinder's serial format (drivers/rangefinder.py): MaxBotix's "R" + digits + CR, parsed from any byte
stream without losing a reading that follows noise or a cut-off one; and the profile section that names it."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.config import ConfigError
from drivers.rangefinder import RangeReader, RangeReading, encode_reading


def test_readings_in_the_sensors_unit_become_metres():
    mm = RangeReader(0.001)
    assert mm.feed(b"R1234\rR0300\r") == [RangeReading(pytest.approx(1.234)), RangeReading(pytest.approx(0.3))]
    inches = RangeReader(0.0254)
    assert inches.feed(b"R100\r") == [RangeReading(pytest.approx(2.54))]
    assert encode_reading(1234) == b"R1234\r" and encode_reading(-5) == b"R0000\r"


def test_a_reading_split_over_reads_is_kept_and_noise_is_skipped_up_to_the_next_R():
    reader = RangeReader(0.001)
    assert reader.feed(b"\x00\xffR12") == []              # noise, then half a reading
    assert reader.feed(b"34\r") == [RangeReading(pytest.approx(1.234))]
    assert reader.feed(b"R12x4\rR2000\r") == [RangeReading(pytest.approx(2.0))]   # a broken one dropped, the next kept
    assert reader.feed(b"R123456\rR0500\r") == [RangeReading(pytest.approx(0.5))]  # too many digits: not a reading
    assert reader.feed(b"R\rR12R0700\r") == [RangeReading(pytest.approx(0.7))]    # empty, then cut off by the next "R"
    assert reader.problems > 0 and reader.readings == 4


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=64), st.integers(0, 99999), st.integers(1, 7))
def test_noise_then_a_reading_never_raises_and_never_loses_the_reading(noise, count, cut):
    """Any bytes, then a whole reading, fed in arbitrary pieces: the reading comes out last, as sent."""
    data = noise + b"R%d\r" % count
    reader, out = RangeReader(0.001), []
    for i in range(0, len(data), cut):
        out += reader.feed(data[i:i + cut])
    assert out and out[-1] == RangeReading(count * 0.001)


def test_the_profile_section_checks_its_range(tmp_path):
    import yaml

    from profiles import load_profile
    from tests.conftest import REPO

    data = yaml.safe_load((REPO / "profiles" / "pelican.yaml").read_text())
    data["rangefinder"] = {"device": "/dev/ttyUSB1", "min_range_m": 2.0, "max_range_m": 1.0}
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match="max_range_m"):
        load_profile(tmp_path / "bad.yaml")
    data["rangefinder"] = {"device": "/dev/ttyUSB1"}
    (tmp_path / "good.yaml").write_text(yaml.safe_dump(data))
    rf = load_profile(tmp_path / "good.yaml").rangefinder
    assert (rf.baud, rf.reading_unit_m, rf.min_range_m, rf.max_range_m) == (9600, 0.001, 0.3, 5.0)   # HRLV-MaxSonar
