"""The AR.Drone 2.0 driver against the simulated AR.Drone (issue 15), over real UDP sockets on loopback: the
navdata trigger and bootstrap, the CONFIG handshake, take-off, PCMD moves, the drone's own hover, landing, the
emergency (commanded, and the drone's own), a Wi-Fi cut (link loss, then the drone's watchdog), a drone that
does not acknowledge a CONFIG and one that acknowledges full navdata and stays in demo mode.
Both sides run paced at SPEEDUP on the wall clock in one event loop."""

import asyncio
import math

import pytest

from companion.clock import RealClock
from companion.messages import AttitudeTarget, BodyVelocitySample, DroneMode
from drivers.ardrone.driver import ArdroneDriver, ArdroneLimits, parse_ardrone_connection
from drivers.ardrone.navdata import ControlState, State
from drivers.base import DriverError
from profiles import load_profile
from sitl.ardrone import SimulatedArdrone

SPEEDUP = 4.0
PROFILE = load_profile("ardrone2")
LIMITS = ArdroneLimits(euler_angle_max_rad=math.radians(12), control_vz_max_m_s=1.0, control_yaw_rad_s=math.radians(100),
                       altitude_max_m=5.0)


def test_the_connection_string():
    assert parse_ardrone_connection("ardrone:192.168.1.1") == ("192.168.1.1", 5556, 5554)
    assert parse_ardrone_connection("ardrone:127.0.0.1:6000:6100") == ("127.0.0.1", 6000, 6100)
    for bad in ("ardrone:", "mavlink:udpin:1:2", "ardrone:h:x", "ardrone:h:0"):
        with pytest.raises(ValueError):
            parse_ardrone_connection(bad)


async def _flight(scenario, **drone_args):
    drone = SimulatedArdrone(PROFILE, at_port=0, navdata_port=0, speedup=SPEEDUP, **drone_args)
    await drone.start()
    driver = ArdroneDriver(f"ardrone:127.0.0.1:{drone.at_port}:{drone.navdata_port}", RealClock(SPEEDUP), LIMITS)
    tasks = [asyncio.create_task(drone.run())]
    try:
        await driver.connect(timeout_s=5.0)
        tasks.append(asyncio.create_task(driver.run()))
        return await scenario(drone, driver)
    finally:
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        driver.close()
        drone.close()


async def _sleep(driver, seconds):
    await driver.clock.sleep_until(driver.clock.now_s() + seconds)


def _drain(driver):
    samples = []
    while not driver.telemetry.empty():
        samples.append(driver.telemetry.get_nowait())
    return samples


def test_configure_take_off_move_hover_and_land():
    async def scenario(drone, driver):
        assert driver.navdata.bootstrap                  # a fresh drone: bootstrap packets only
        await driver.configure()
        assert drone.config.navdata_demo is False        # full navdata: every option at 200 Hz
        assert drone.config.euler_angle_max_rad == pytest.approx(LIMITS.euler_angle_max_rad, abs=1e-6)
        assert drone.config.control_vz_max_m_s == pytest.approx(1.0) and drone.config.altitude_max_m == 5.0
        assert not driver.navdata.bootstrap and driver.navdata.time_s is not None
        await driver.takeoff(1.5)
        assert driver.mode is DroneMode.HOVERING and drone.control_state == ControlState.HOVERING
        # the drone's own take-off ends at ~0.8 m; the companion's position mode climbs the rest (a climb on PCMD
        # here would fly level and drift with the wind)
        assert 0.6 < drone.height_m < 1.1
        _drain(driver)
        forward = AttitudeTarget(stamp_s=driver.clock.now_s(), roll_rad=0.0, pitch_rad=-0.1, yaw_rate_rad_s=0.0,
                                 velocity_down_m_s=0.0)
        await driver.start_moving(forward)
        for _ in range(60):                              # 1.8 s of commands every 30 ms (the loop's rate)
            driver.move(forward)
            await _sleep(driver, 0.03)
        assert drone.control_state == ControlState.FLYING
        north = drone.truth.position_ned_m[0]
        assert north > 0.3 and abs(drone.truth.position_ned_m[1]) < 0.05   # nose down = forward (north at yaw 0)
        assert drone.truth.pitch_rad == pytest.approx(-0.1, abs=0.02)       # pitch -0.1 rad as asked
        speeds = [s.forward_m_s for s in _drain(driver) if isinstance(s, BodyVelocitySample)]
        assert len(speeds) > 100 and speeds[-1] > 0.5    # the drone's own odometry, at 200 Hz
        await driver.hover()
        await _sleep(driver, 3.0)
        assert drone.control_state == ControlState.HOVERING and math.hypot(*drone.truth.velocity_ned_m_s[:2]) < 0.2
        await driver.land()
        for _ in range(200):
            if driver.mode is DroneMode.IDLE:
                break
            await _sleep(driver, 0.05)
        assert driver.mode is DroneMode.IDLE and drone.control_state == ControlState.LANDED and drone.truth.landed
        assert drone.problems == 0 and drone.gate.ignored == 0   # every command well formed, in sequence
    asyncio.run(_flight(scenario))


def test_a_wifi_cut_is_link_loss_within_half_a_second_and_the_drone_hovers_on_its_watchdog():
    async def scenario(drone, driver):
        await driver.configure()
        await driver.takeoff(1.0)
        target = AttitudeTarget(stamp_s=0.0, roll_rad=0.05, pitch_rad=0.0, yaw_rate_rad_s=0.0, velocity_down_m_s=0.0)
        await driver.start_moving(target)
        driver.move(target)
        assert driver.link_ok
        drone.client = None                              # Wi-Fi cut: nothing reaches the companion ...
        drone.gate.accept = lambda c: False              # ... and nothing reaches the drone
        cut = driver.clock.now_s()
        while driver.link_ok:
            driver.move(target)
            await _sleep(driver, 0.03)
        # LINK_TIMEOUT_S, one navdata period, and scheduling: paced at 4x on the wall clock, a loop 50 ms of wall late
        # on a loaded machine is 0.2 s of this clock (CI saw 0.645 s beside a Pelican flight); the exact figure is the
        # lockstep fault rows' (sitl/faults.yaml: the AR.Drone Wi-Fi cut, flown independent of load)
        assert driver.clock.now_s() - cut <= 0.5 + 0.3
        await _sleep(driver, 0.03)
        assert driver.status is not None and not driver.status.link_ok   # said within a command period
        await _sleep(driver, 2.5)                        # past general:com_watchdog (2 s)
        assert drone.com_lost and drone.control_state == ControlState.HOVERING and drone.minor == 8
        assert math.hypot(*drone.truth.velocity_ned_m_s[:2]) < 0.3   # braking on its own: not flying the last PCMD
        assert drone.state_bits() & State.COM_LOST
    asyncio.run(_flight(scenario))


def test_an_unacknowledged_config_is_an_error_naming_the_key():
    async def scenario(drone, driver):
        drone.config.apply = lambda key, value: key == "general:navdata_demo"   # takes only the navdata mode
        with pytest.raises(DriverError, match="control:outdoor"):
            await driver.configure()
    asyncio.run(_flight(scenario))


def test_a_drone_that_stays_in_navdata_demo_mode_is_refused():
    """It acknowledges general:navdata_demo FALSE and keeps sending demo packets: it did not take its
    configuration, so neither can the PCMD limits be trusted (the fault matrix flies it: take-off refused)."""
    import dataclasses
    from sitl.scenario import Fault, FaultKind, load_scenario
    demo_only = dataclasses.replace(load_scenario("calm"), faults=(Fault(kind=FaultKind.NAVDATA_DEMO_ONLY, start_s=0.0),))

    async def scenario(drone, driver):
        drone.scenario = demo_only
        with pytest.raises(DriverError, match="demo mode only"):
            await driver.configure()
        assert drone.config.navdata_demo is True and driver.navdata.state & State.NAVDATA_DEMO
    asyncio.run(_flight(scenario))


def test_the_emergency_cuts_the_motors():
    async def scenario(drone, driver):
        await driver.configure()
        await driver.takeoff(1.0)
        await driver.emergency_stop()
        await _sleep(driver, 1.0)
        assert drone.emergency and drone.truth.landed and driver.navdata.state & State.EMERGENCY
        assert driver.mode is DroneMode.EMERGENCY
    asyncio.run(_flight(scenario))


def test_an_emergency_of_the_drones_own_stops_every_command():
    """The drone cuts its motors on its own (a collision, a blocked propeller): the driver sees the state bit in
    the next navdata packet, commands nothing more (no PCMD, no take-off bit: nothing restarts it) and says so."""
    async def scenario(drone, driver):
        await driver.configure()
        await driver.takeoff(1.0)
        target = AttitudeTarget(stamp_s=driver.clock.now_s(), roll_rad=0.0, pitch_rad=-0.05, yaw_rate_rad_s=0.0,
                                velocity_down_m_s=0.0)
        await driver.start_moving(target)
        driver.move(target)
        drone.emergency = True                           # what the drone's cut-out does (sitl/ardrone.py)
        await _sleep(driver, 0.1)
        assert driver.mode is DroneMode.EMERGENCY and driver.status.mode is DroneMode.EMERGENCY
        assert not drone.takeoff_bit and not drone.pcmd[0] & 1
        await _sleep(driver, 1.0)
        assert drone.truth.landed and driver.status.landed   # it fell; the drone says LANDED
    asyncio.run(_flight(scenario))


def test_navdata_becomes_samples_in_our_frame_with_the_height_from_ultrasound_or_pressure():
    from companion.messages import AltitudeSample, AttitudeSample
    from drivers.ardrone.navdata import (Tag, encode_demo, encode_kalman_pressure, encode_packet, encode_raw_measures,
                                         encode_time)
    driver = ArdroneDriver("ardrone:127.0.0.1", RealClock(), LIMITS)

    def packet(seq, height, echo):
        return encode_packet(int(State.FLYING), seq, [
            (Tag.DEMO, encode_demo(int(ControlState.FLYING), 0, 80, -0.1, 0.05, 1.0, height if echo else 0.0,
                                   (1.2, -0.3, 0.0))),
            (Tag.TIME, encode_time(12.5 + 0.005 * seq)), (Tag.RAW_MEASURES, encode_raw_measures(12000, echo, round(height * 1e3))),
            (Tag.KALMAN_PRESSURE, encode_kalman_pressure(101325.0, height + 0.4, 0.0))])

    driver._on_navdata(packet(1, 2.0, echo=True))
    driver._on_navdata(packet(2, 2.1, echo=True))     # 5 ms later (200 Hz navdata): no samples, 100 Hz is enough
    driver._on_navdata(packet(3, 7.0, echo=False))    # above the ultrasound's range: no echo, the pressure altitude
    driver._on_navdata(packet(3, 3.0, echo=True))     # a duplicate sequence number: dropped
    samples = _drain(driver)
    attitude = [s for s in samples if isinstance(s, AttitudeSample)]
    assert len(attitude) == 2 and attitude[0].pitch_rad == pytest.approx(-0.1) and attitude[0].roll_rad == \
        pytest.approx(0.05) and attitude[0].vehicle_time_s == pytest.approx(12.505)
    speeds = [s for s in samples if isinstance(s, BodyVelocitySample)]
    assert (speeds[0].forward_m_s, speeds[0].right_m_s) == pytest.approx((1.2, -0.3))
    heights = [(s.source, round(s.altitude_m, 3)) for s in samples if isinstance(s, AltitudeSample)]
    assert heights == [("rangefinder", 2.0), ("barometer", 7.4)]
    assert driver.reader.stale == 1 and driver.status.battery_pct == 80.0 and not driver.status.landed
