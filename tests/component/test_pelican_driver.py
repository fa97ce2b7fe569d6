"""The Pelican driver against the simulated AscTec AutoPilot (issue 16), over a real pseudo-terminal: the polls
and their frames in order, the CTRL_INPUT acknowledgement (none for a bad checksum), the motor stick gesture, the
serial switch (commands ignored while it is off, take-off refused), and the axes as the driver reads them. Both
sides run paced at SPEEDUP on the wall clock in one event loop."""

import asyncio
import math
import os
import termios
import tty

import pytest

from companion.clock import RealClock
from companion.messages import StateEstimate
from drivers.base import DriverError
from drivers.pelican.driver import PelicanDriver
from drivers.pelican.serial_protocol import (Ack, CtrlInput, Descriptor, Frame, FrameReader, Packet,
                                             encode_ctrl_input, encode_poll)
from profiles import load_profile
from sitl.pelican import SimulatedPelican
from sitl.scenario import load_scenario

SPEEDUP = 4.0
PROFILE = load_profile("pelican")


async def _read_until(fd: int, reader: FrameReader, count: int, timeout_s: float = 2.0) -> list:
    items: list = []
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while len(items) < count and loop.time() < deadline:
        try:
            items += reader.feed(os.read(fd, 512))
        except BlockingIOError:
            await asyncio.sleep(0.005)
    return items


def test_the_simulated_autopilot_answers_polls_acknowledges_commands_and_starts_its_motors(tmp_path):
    async def main():
        sim = SimulatedPelican(PROFILE, load_scenario("calm"), link=tmp_path / "pelican.tty", speedup=SPEEDUP)
        await sim.start()
        run = asyncio.create_task(sim.run())
        fd = os.open(tmp_path / "pelican.tty", os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        tty.setraw(fd)
        assert termios.tcgetattr(fd)[4] == termios.B57600   # the AutoPilot's rate, set on its pty
        reader = FrameReader()
        try:
            os.write(fd, encode_poll(Packet.RC_DATA | Packet.IMU_CALCDATA | Packet.LL_STATUS))
            frames = await _read_until(fd, reader, 3)
            # one frame per bit, in ascending bit order (docs/protocols.md B.5)
            assert [f.descriptor for f in frames] == [Descriptor.LL_STATUS, Descriptor.IMU_CALCDATA, Descriptor.RC_DATA]
            ll, imu, rc = (f.decode() for f in frames)
            assert not ll.motors_on and ll.flight_mode & 0x20 and rc.serial_enabled
            assert imu.height_m == pytest.approx(0.0, abs=0.2) and reader.problems == 0
            bad = bytearray(encode_ctrl_input(CtrlInput(0, 0, 0, 0, 0x0F)))
            bad[-1] ^= 0x01   # the checksum broken: dropped, no acknowledgement
            os.write(fd, bytes(bad) + encode_ctrl_input(CtrlInput(0, 0, 0, 0, 0x0F)))
            (ack,) = await _read_until(fd, reader, 1)
            assert ack == Ack(Descriptor.CTRL_INPUT) and sim.reader.rejected == 1
            # the motor gesture: thrust 0, yaw -2047, held for 1 s of the vehicle's time
            gesture = encode_ctrl_input(CtrlInput(0, 0, -2047, 0, 0x0C))
            start = sim.t_s
            while not sim.motors_on and sim.t_s - start < 3.0:
                os.write(fd, gesture)
                await asyncio.sleep(0.03 / SPEEDUP)
            assert sim.motors_on and 1.0 <= sim.t_s - start < 1.5
            await _read_until(fd, reader, 10_000, timeout_s=0.2)   # the acknowledgements
            os.write(fd, encode_poll(Packet.LL_STATUS))
            (status,) = [i for i in await _read_until(fd, reader, 1) if isinstance(i, Frame)]
            assert status.decode().motors_on and status.decode().flying
        finally:
            os.close(fd)
            run.cancel()
            sim.close()
        assert not (tmp_path / "pelican.tty").exists()   # the link goes with the simulated AutoPilot

    asyncio.run(main())


def test_the_axes_the_simulated_autopilot_sends_are_ours_again_in_the_driver():
    # docs/protocols.md B.1 (CCNY's asctec_proc): our roll = -AscTec roll, pitch = -nick, yaw = the heading; the
    # simulated AutoPilot writes its truth that way, the driver reads it back (a vehicle banked right, nose down,
    # heading 300 deg, turning right)
    import dataclasses
    sim = SimulatedPelican(PROFILE, dataclasses.replace(load_scenario("calm"), seed=3))
    sim.truth = dataclasses.replace(sim.truth, roll_rad=math.radians(4.0), pitch_rad=math.radians(-3.0),
                                    yaw_rad=math.radians(300.0))
    sim.body_rates = (0.0, 0.0, math.radians(20.0))
    payload = sim._structure(Descriptor.IMU_CALCDATA)
    nick, roll, yaw = (v / 1000.0 for v in __import__("struct").unpack_from("<3i", payload))
    assert roll < 0.0 and nick > 0.0 and yaw == pytest.approx(300.0, abs=0.05)   # AscTec's own signs
    driver = PelicanDriver("pelican:/dev/null", RealClock(), PROFILE)
    driver._on_item(Frame(Descriptor.IMU_CALCDATA, payload))
    attitude = driver.telemetry.get_nowait()
    noise = math.degrees(sim.scenario.imu.attitude_noise_rad) * 4 + 1e-3   # 4 sigma of the IMU, and 1 mdeg
    assert math.degrees(attitude.roll_rad) == pytest.approx(4.0, abs=noise)
    assert math.degrees(attitude.pitch_rad) == pytest.approx(-3.0, abs=noise)
    assert math.degrees(attitude.yaw_rad) == pytest.approx(-60.0, abs=0.05)
    assert math.degrees(attitude.yaw_rate_rad_s) == pytest.approx(20.0, abs=4 * math.degrees(
        sim.scenario.imu.gyro_noise_rad_s) + 1 / 64.8)


def test_the_driver_refuses_to_take_off_while_the_serial_switch_is_off(tmp_path):
    async def main():
        sim = SimulatedPelican(PROFILE, load_scenario("calm"), link=tmp_path / "pelican.tty", speedup=SPEEDUP)
        sim.switch_on = False
        await sim.start()
        run = asyncio.create_task(sim.run())
        driver = PelicanDriver(f"pelican:{tmp_path / 'pelican.tty'}:57600", RealClock(SPEEDUP), PROFILE)
        driver.attach_estimate(lambda: StateEstimate(stamp_s=0.0, position_ned_m=(0.0, 0.0, 0.0),
                                                     velocity_ned_m_s=(0.0, 0.0, 0.0), roll_rad=0.0, pitch_rad=0.0,
                                                     yaw_rad=0.0))
        io = None
        try:
            await driver.connect(timeout_s=5.0)
            io = asyncio.create_task(driver.run())
            assert driver.serial_enabled is False and driver.link_ok
            with pytest.raises(DriverError, match="serial control is off"):
                await driver.takeoff(1.0)
            await asyncio.sleep(0.2 / SPEEDUP)
            assert not sim.motors_on and sim.reader.commands == 0   # nothing was sent, only polls
            assert sim.reader.polls > 2
        finally:
            if io is not None:
                io.cancel()
            driver.close()
            run.cancel()
            sim.close()

    asyncio.run(main())


def test_a_structure_queued_behind_another_of_the_same_answer_is_stamped_when_the_answer_began():
    """RC_DATA, then IMU_CALCDATA (and LL_STATUS) in a second poll: the AutoPilot reads them together and sends them
    back to back, so the attitude is as old as the answer's first frame's start, not its own arrival's; a frame lost
    on the line is skipped (the next one is still matched to its own answer) and one nobody asked for keeps its own."""
    driver = PelicanDriver("pelican:/dev/null:57600", RealClock(), PROFILE)   # not opened: the polls go nowhere
    driver._poll_cycle(Packet.RC_DATA, Packet.IMU_CALCDATA | Packet.LL_STATUS)
    driver._poll_cycle(Packet.RC_DATA, Packet.IMU_CALCDATA)
    rc, ll, imu = Descriptor.RC_DATA, Descriptor.LL_STATUS, Descriptor.IMU_CALCDATA
    assert driver._sampled_s(rc, 1.000) == 1.000
    assert driver._sampled_s(ll, 1.008) == 1.000      # queued behind RC_DATA
    assert driver._sampled_s(imu, 1.013) == 1.000     # ... and behind LL_STATUS
    # the second cycle's RC_DATA was lost: its IMU_CALCDATA opens that answer
    assert driver._sampled_s(imu, 1.040) == 1.040
    assert driver._sampled_s(rc, 1.090) == 1.090      # nothing asked for it any more: its own start
