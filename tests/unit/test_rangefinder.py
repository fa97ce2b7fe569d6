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


def _pelican_with_a_rangefinder(clock):
    import dataclasses

    from drivers.pelican.driver import PelicanDriver
    from profiles import load_profile
    from profiles.schema import RangefinderSettings

    profile = dataclasses.replace(load_profile("pelican"), rangefinder=RangefinderSettings(device="/dev/null"))
    return PelicanDriver("pelican:/dev/null:57600", clock, profile)   # not opened: items are fed by hand


def test_the_height_is_the_rangefinders_within_its_range_else_the_autopilots():
    """docs/drivers.md: a reading strictly inside the range, tilt-corrected, is the height; at its minimum (on the
    ground) or maximum (no echo), or 2.5 periods after the last good one, the AutoPilot's fused height is."""
    import asyncio
    import math

    from companion.clock import SimClock
    from drivers.pelican.serial_protocol import (Descriptor, Frame, ImuCalc, LlStatus, encode_imu_calcdata,
                                                 encode_ll_status)

    motors_on = Frame(Descriptor.LL_STATUS, encode_ll_status(LlStatus(12.0, 12.0, 1000, True, 0, True, True, 0x23, 5)))

    def imu(height_m, roll_rad=0.0):
        return Frame(Descriptor.IMU_CALCDATA, encode_imu_calcdata(ImuCalc(
            nick_rad=0.0, roll_rad=roll_rad, yaw_rad=0.0, nick_rate_rad_s=0.0, roll_rate_rad_s=0.0, yaw_rate_rad_s=0.0,
            acc_calib_m_s2=(0.0, 0.0, -9.81), height_m=height_m, climb_m_s=0.0, pressure_height_m=height_m,
            pressure_climb_m_s=0.0, mag_heading_rad=0.0)))

    async def main():
        clock = SimClock()
        driver = _pelican_with_a_rangefinder(clock)
        heights = []

        def at(t_s, item):
            clock._now = t_s
            driver._on_item(item)
            while not driver.telemetry.empty():
                sample = driver.telemetry.get_nowait()
                if hasattr(sample, "altitude_m"):
                    heights.append((t_s, sample.source, round(sample.altitude_m, 3)))

        at(0.00, imu(10.0))                     # on the ground: its fused height is the zero
        at(0.01, RangeReading(0.3))             # the sensor's minimum: no height
        at(0.03, imu(10.0))
        at(0.05, motors_on)                     # flying: the zero stays
        at(0.10, imu(12.0, roll_rad=math.radians(10)))   # climbing
        at(0.11, RangeReading(2.1))             # a reading inside the range: the height, corrected for the tilt
        at(0.13, imu(12.0))                     # ... and the AutoPilot's is not used while it is fresh
        at(0.40, imu(12.1))                     # 0.29 s without a reading (2.5 periods at 10 Hz = 0.25 s): back to it
        at(0.41, RangeReading(5.0))             # the maximum: no echo, no height
        return heights

    heights = asyncio.run(main())
    assert heights == [(0.0, "barometer", 0.0), (0.03, "barometer", 0.0), (0.1, "barometer", 2.0),
                       (0.11, "rangefinder", round(2.1 * math.cos(math.radians(10)), 3)), (0.4, "barometer", 2.1)]


def test_the_rangefinder_unplugged_is_said_and_read_again_once_it_is_back(tmp_path, caplog):
    """Its pty closed (the cable out): reported once, no readings; a new one at the same path is opened by
    reopen() (the Pelican driver calls it each poll) and read."""
    import asyncio
    import os

    from drivers.rangefinder import SerialRangefinder
    from sitl.pelican import open_pty

    link = tmp_path / "rangefinder.tty"

    async def read(sensor, readings, master, count):
        os.write(master, encode_reading(count))
        for _ in range(100):
            await asyncio.sleep(0.005)
            if readings and readings[-1] == RangeReading(count * 0.001):
                return True
        return False

    async def main():
        readings = []
        master, _ = open_pty(link, 9600)
        sensor = SerialRangefinder(str(link), 9600, 0.001, readings.append)
        assert sensor.reopen()
        assert await read(sensor, readings, master, 1500)
        os.close(master)                      # unplugged
        link.unlink()
        for _ in range(100):
            await asyncio.sleep(0.005)
            if sensor.fd is None:
                break
        assert sensor.fd is None and not sensor.reopen() and not sensor.reopen()   # gone, said once
        master, _ = open_pty(link, 9600)      # plugged back
        assert sensor.reopen()
        assert await read(sensor, readings, master, 2500)
        sensor.close()
        os.close(master)

    asyncio.run(main())
    gone = [r for r in caplog.records if "rangefinder" in r.getMessage() and r.levelname == "ERROR"]
    assert len(gone) == 2, [r.getMessage() for r in gone]   # "gone" when it closed, "no such file" once after
