"""The MAVLink driver against the SITL endpoint in one event loop, over real UDP sockets.

Both run sped up (clock x4) so a take-off and landing take a few seconds of wall time.
"""

import asyncio
import math

import pytest

from companion.clock import RealClock
from companion.messages import AltitudeSample, AttitudeSample, AttitudeTarget, BodyVelocitySample, DroneMode
from drivers.base import DriverError
from drivers.mavlink.conventions import FlightMode
from drivers.mavlink.driver import MavlinkDriver
from profiles import load_profile
from sitl.scenario import load_scenario
from sitl.server import Sitl

SPEEDUP = 4.0


async def with_vehicle(profile_name, port, body):
    profile = load_profile(profile_name)
    sitl = Sitl(profile, load_scenario("calm"), [f"udpout:127.0.0.1:{port}"], SPEEDUP)
    clock = RealClock(SPEEDUP)
    driver = MavlinkDriver(f"udpin:127.0.0.1:{port}", clock)
    sim_task = asyncio.create_task(sitl.run())
    run_task = asyncio.create_task(driver.run())
    try:
        await driver.connect(timeout_s=10.0)
        await driver.configure()
        return await body(sitl, driver, clock)
    finally:
        run_task.cancel()
        sim_task.cancel()
        await asyncio.gather(run_task, sim_task, return_exceptions=True)
        driver.close()


def level(thrust=None, vd=0.0):
    return AttitudeTarget(stamp_s=0.0, roll_rad=0.0, pitch_rad=0.0, yaw_rate_rad_s=0.0, velocity_down_m_s=vd,
                          thrust_norm=thrust)


def drain(driver):
    samples = []
    while not driver.telemetry.empty():
        samples.append(driver.telemetry.get_nowait())
    return samples


def test_px4_take_off_move_timeout_and_land(free_port):
    async def body(sitl, driver, clock):
        assert not driver.is_ardupilot and driver.capabilities.takes_thrust
        with pytest.raises(DriverError, match="move refused in mode idle"):
            driver.move(level(0.5))
        await driver.takeoff(2.0)
        assert driver.mode is DroneMode.HOVERING and sitl.truth.position_ned_m[2] < -1.7
        samples = drain(driver)
        kinds = {type(s) for s in samples}
        assert {AttitudeSample, AltitudeSample, BodyVelocitySample} <= kinds
        await driver.start_moving(level(0.5))
        assert sitl.autopilot.mode is FlightMode.OFFBOARD and driver.mode is DroneMode.MOVING
        # pitch forward through SET_ATTITUDE_TARGET for 1 s: the true vehicle accelerates north
        t_end = clock.now_s() + 1.0
        while clock.now_s() < t_end:
            driver.move(AttitudeTarget(stamp_s=0.0, roll_rad=0.0, pitch_rad=math.radians(-10), yaw_rate_rad_s=0.0,
                                       velocity_down_m_s=0.0, thrust_norm=0.5 / math.cos(math.radians(10))))
            await clock.sleep_until(clock.now_s() + 0.02)
        assert sitl.truth.velocity_ned_m_s[0] > 0.8
        assert sitl.truth.pitch_rad == pytest.approx(math.radians(-10), abs=math.radians(1.5))
        # commands stop: the driver's command timeout (0.5 s) hovers the vehicle before the autopilot's 1 s
        await clock.sleep_until(clock.now_s() + 0.8)
        assert driver.mode is DroneMode.HOVERING and driver.timeouts == 1
        assert sitl.autopilot.mode is FlightMode.HOLD and not sitl.autopilot.failsafe
        await driver.land()
        deadline = clock.now_s() + 30.0
        while driver.mode is not DroneMode.IDLE and clock.now_s() < deadline:
            await clock.sleep_until(clock.now_s() + 0.1)
        assert driver.mode is DroneMode.IDLE and sitl.truth.landed and not sitl.autopilot.armed

    asyncio.run(with_vehicle("sitl-quad", free_port, body))


def test_ardupilot_climb_rate_semantics_and_parameters(free_port):
    async def body(sitl, driver, clock):
        assert driver.is_ardupilot and not driver.capabilities.takes_thrust
        assert driver.params == {"WPNAV_SPEED_UP": 100.0, "WPNAV_SPEED_DN": 100.0}  # read from the autopilot
        await driver.takeoff(2.0)
        await driver.start_moving(level())
        assert sitl.autopilot.mode is FlightMode.OFFBOARD
        t_end = clock.now_s() + 3.0
        while clock.now_s() < t_end:  # climb at 0.5 m/s: thrust field 0.75 with WPNAV_SPEED_UP 1 m/s
            driver.move(level(vd=-0.5))
            await clock.sleep_until(clock.now_s() + 0.03)
        assert sitl.truth.velocity_ned_m_s[2] == pytest.approx(-0.5, abs=0.05)
        await driver.land()

    asyncio.run(with_vehicle("ardrone2", free_port, body))


def test_no_autopilot_is_a_clear_error(free_port):
    async def run():
        driver = MavlinkDriver(f"udpin:127.0.0.1:{free_port}", RealClock(10.0))
        task = asyncio.create_task(driver.run())
        try:
            await driver.connect(timeout_s=2.0)
        finally:
            task.cancel()
            driver.close()

    with pytest.raises(DriverError, match="no autopilot heartbeat"):
        asyncio.run(run())
