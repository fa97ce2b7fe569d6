"""The MAVLink driver against the SITL's autopilot personalities in one event loop, over real UDP sockets.

One test per behaviour the real autopilots showed in the recordings (tests/data/*/README.md):
ArduPilot's boot-time arming refusals, GUIDED refused without a position, LAND kept after a landing,
a barometer above mean sea level, ODOMETRY denied, the GUID_TIMEOUT behaviour; PX4's ODOMETRY in
LOCAL_NED, its AMSL barometer and +0.47 m local z on the ground, OFFBOARD refused before setpoints,
the offboard-loss fallback to Position mode, OFFBOARD kept after a landing, raw thrust.
Both run sped up so a take-off and a landing take a few seconds of wall time.
"""

import asyncio
import dataclasses
import logging
import math

import pytest

from companion.clock import RealClock
from companion.messages import AltitudeSample, AttitudeSample, AttitudeTarget, DroneMode, Quantity, VelocityNedSample
from drivers.base import DriverError
from drivers.mavlink.conventions import FlightMode, mavlink, mode_to_custom, set_mode_params
from drivers.mavlink.driver import MavlinkDriver
from profiles import load_profile
from profiles.schema import AutopilotKind
from sitl.scenario import (AutopilotScenario, BootState, PositionSourceSetting, RangefinderSettings,
                           load_scenario)
from sitl.server import Sitl

SPEEDUP = 4.0


def scenario(boot=BootState.WARM, position=PositionSourceSetting.DEFAULT, rangefinder=True, barometer=True):
    base = load_scenario("calm")
    return dataclasses.replace(base, autopilot=AutopilotScenario(boot=boot, position=position, barometer=barometer),
                               rangefinder=dataclasses.replace(RangefinderSettings(), enabled=rangefinder))


async def with_vehicle(profile_name, port, body, autopilot=None, world=None, speedup=SPEEDUP, links=(), **driver_kw):
    """``links``: more ports the SITL serves (its autopilot speaks on each, as on a telemetry radio and a
    companion's serial port)."""
    profile = load_profile(profile_name)
    if autopilot is not None:
        profile = dataclasses.replace(profile, sim=dataclasses.replace(profile.sim, autopilot=autopilot))
    sitl = Sitl(profile, world or scenario(), [f"udpout:127.0.0.1:{p}" for p in (port, *links)], speedup)
    clock = RealClock(speedup)
    driver = MavlinkDriver(f"udpin:127.0.0.1:{port}", clock, **driver_kw)
    sim_task = asyncio.create_task(sitl.run())
    run_task = asyncio.create_task(driver.run())
    try:
        await driver.connect(timeout_s=30.0)
        await driver.configure(uses_thrust_stage=profile.control.thrust is not None)
        return await body(sitl, driver, clock)
    finally:
        run_task.cancel()
        sim_task.cancel()
        await asyncio.gather(run_task, sim_task, return_exceptions=True)
        driver.close()


def level(thrust=None, vd=0.0, pitch_deg=0.0):
    return AttitudeTarget(stamp_s=0.0, roll_rad=0.0, pitch_rad=math.radians(pitch_deg), yaw_rate_rad_s=0.0,
                          velocity_down_m_s=vd, thrust_norm=thrust)


def drain(driver):
    samples = []
    while not driver.telemetry.empty():
        samples.append(driver.telemetry.get_nowait())
    return samples


async def fly_for(driver, clock, seconds, target):
    t_end = clock.now_s() + seconds
    while clock.now_s() < t_end:
        driver.move(target)
        await clock.sleep_until(clock.now_s() + 0.02)


async def until(clock, condition, seconds, what):
    deadline = clock.now_s() + seconds
    while not condition():
        assert clock.now_s() < deadline, f"timed out waiting for {what}"
        await clock.sleep_until(clock.now_s() + 0.05)


async def land_and_wait(driver, clock):
    await driver.land()
    await until(clock, lambda: driver.mode is DroneMode.IDLE, 60.0, "touchdown and disarm")


@pytest.mark.parametrize("autopilot", [AutopilotKind.PX4, AutopilotKind.ARDUPILOT])
def test_a_restarted_companion_never_takes_control_of_a_flying_vehicle(free_port, autopilot):
    """A companion killed mid-flight leaves the vehicle to the autopilot; one started again on a second link (as a
    restarted service would) finds it in the air and refuses to take off: no mode change, no arming, no command."""
    async def body(sitl, driver, clock):
        await driver.takeoff(2.0)
        mode = sitl.autopilot.mode
        second = MavlinkDriver(f"udpin:127.0.0.1:{second_port}", clock)
        task = asyncio.create_task(second.run())
        try:
            await second.connect(timeout_s=30.0)
            await second.configure(uses_thrust_stage=sitl.profile.control.thrust is not None)
            await until(clock, lambda: not second.landed, 5.0, "the landed state")
            with pytest.raises(DriverError, match="refusing to take off: the autopilot says the vehicle is in the air"):
                await second.takeoff(2.0)
            assert second.mode is DroneMode.IDLE and sitl.autopilot.mode is mode and not sitl.truth.landed
        finally:
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
            second.close()
        await land_and_wait(driver, clock)

    from companion.flight import free_port as another_port
    second_port = another_port()
    asyncio.run(with_vehicle("sitl-quad", free_port, body, autopilot=autopilot, links=[second_port]))


# ---- PX4 -----------------------------------------------------------------------------------------

def test_px4_take_off_odometry_in_local_ned_and_amsl_barometer(free_port):
    async def body(sitl, driver, clock):
        assert not driver.is_ardupilot and driver.capabilities.takes_thrust
        assert driver.sources()[Quantity.VELOCITY].startswith("ODOMETRY")   # PX4 streams it unasked, LOCAL_NED
        assert driver.telemetry_decoder.local_z.last == pytest.approx(-0.47, abs=0.05)  # z +0.47 m on the ground
        assert driver.telemetry_decoder.baro.last == pytest.approx(32.42, abs=0.5)       # pressure_alt AMSL
        on_ground = [s for s in drain(driver) if isinstance(s, AltitudeSample)]
        assert on_ground and all(abs(s.altitude_m) < 0.35 for s in on_ground)           # heights, not AMSL
        with pytest.raises(DriverError, match="move refused in mode idle"):
            driver.move(level(0.5))
        assert driver.hover_thrust_norm() is None   # on the ground PX4's thrust holds nothing up
        await driver.takeoff(2.0)
        # PX4 ends its take-off within NAV_MC_ALT_RAD (0.8 m) of MIS_TAKEOFF_ALT (recorded: 2.32 m for 3.0 m):
        # the driver asks for 2.8 m, the vehicle stops near 2.0 m
        assert sitl.autopilot.params["MIS_TAKEOFF_ALT"] == pytest.approx(2.8)
        assert driver.mode is DroneMode.HOVERING and -2.3 <= sitl.truth.position_ned_m[2] <= -1.8
        kinds = {type(s) for s in drain(driver)}
        assert {AttitudeSample, AltitudeSample, VelocityNedSample} <= kinds
        # Holding by itself, PX4 says in ATTITUDE_TARGET what thrust holds the vehicle up (recorded in AUTO.LOITER:
        # 0.492 for a physical 0.490); the thrust stage starts from it. Within 0.05: PX4's hold still brakes the
        # take-off climb over the averaged second.
        await clock.sleep_until(clock.now_s() + 1.5)
        assert driver.hover_thrust_norm() == pytest.approx(sitl.profile.sim.hover_thrust_norm, abs=0.05)
        await land_and_wait(driver, clock)

    asyncio.run(with_vehicle("sitl-quad", free_port, body))


def test_px4_refuses_offboard_before_setpoints_then_flies_raw_thrust(free_port):
    async def body(sitl, driver, clock):
        await driver.takeoff(2.5)
        offboard = mode_to_custom(driver.autopilot, FlightMode.OFFBOARD)
        answer = await driver.command(mavlink.MAV_CMD_DO_SET_MODE, *set_mode_params(driver.autopilot, FlightMode.OFFBOARD),
                                      required=False, custom_mode=offboard)
        assert answer.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        assert answer.reasons == "No offboard signal"   # from PX4's arming-check EVENT, as recorded
        await driver.start_moving(level(0.5))            # streams first, then OFFBOARD is accepted
        assert sitl.autopilot.mode is FlightMode.OFFBOARD and driver.mode is DroneMode.MOVING
        # raw thrust: hover + 0.05 keeps accelerating upwards (a climb-rate field would settle at a rate)
        hover = sitl.params.hover_thrust_norm
        await fly_for(driver, clock, 1.0, level(hover + 0.05))
        v1 = -sitl.truth.velocity_ned_m_s[2]
        await fly_for(driver, clock, 1.0, level(hover + 0.05))
        v2 = -sitl.truth.velocity_ned_m_s[2]
        assert 0.3 < v1 < v2   # about 1 m/s^2 up (g x 0.05 / 0.5, less drag)
        await fly_for(driver, clock, 2.0, level(hover - 0.05))
        await land_and_wait(driver, clock)

    asyncio.run(with_vehicle("sitl-quad", free_port, body))


def test_px4_offboard_loss_falls_back_to_position_mode(free_port, caplog):
    async def body(sitl, driver, clock):
        await driver.takeoff(2.5)
        await driver.start_moving(level(sitl.params.hover_thrust_norm))
        await fly_for(driver, clock, 1.0, level(sitl.params.hover_thrust_norm))
        stopped = clock.now_s()
        await until(clock, lambda: driver.vehicle_mode is FlightMode.POSITION, 5.0, "Position mode")
        # recorded: "Failsafe activated, triggering fallback_posctrl" 1.118 s after the last setpoint
        assert 1.1 <= clock.now_s() - stopped <= 2.6   # + up to one 1 Hz heartbeat
        assert driver.mode is DroneMode.HOVERING      # the driver followed the autopilot out of offboard
        assert sitl.autopilot.failsafe == "position" and not sitl.truth.landed
        await land_and_wait(driver, clock)

    with caplog.at_level(logging.INFO, logger="companion.driver.mavlink"):
        # no command timeout of the driver's own: the autopilot's failsafe is what is tested
        asyncio.run(with_vehicle("sitl-quad", free_port, body, command_timeout_s=30.0))
    assert "autopilot event: Failsafe activated, triggering fallback_posctrl" in caplog.text


def test_a_land_right_after_the_command_timeout_hover_is_the_last_word(free_port):
    """Issue 12: a stalled companion's driver hovered on its command timeout and, in the same millisecond, the
    app's NAV_LAND went out; the hover's mode change then overrode the land and the vehicle held for ever.
    The land now waits for that hover to be done, so the vehicle lands."""
    async def body(sitl, driver, clock):
        await driver.takeoff(2.5)
        hover = sitl.params.hover_thrust_norm
        await driver.start_moving(level(hover))
        await fly_for(driver, clock, 1.0, level(hover))
        deadline = clock.now_s() + 5.0
        while driver.timeouts == 0:  # the land goes out the moment the timeout fires, as when the app stalled
            assert clock.now_s() < deadline, "no command timeout"
            await asyncio.sleep(0)
        await land_and_wait(driver, clock)
        assert sitl.truth.landed and sitl.autopilot.mode is not FlightMode.POSITION

    asyncio.run(with_vehicle("sitl-quad", free_port, body))


def test_px4_keeps_offboard_after_landing_and_the_driver_makes_it_armable(free_port):
    async def body(sitl, driver, clock):
        await driver.takeoff(2.0)
        await driver.start_moving(level(sitl.params.hover_thrust_norm))
        await fly_for(driver, clock, 0.5, level(sitl.params.hover_thrust_norm))
        await land_and_wait(driver, clock)
        await until(clock, lambda: driver.vehicle_mode is FlightMode.OFFBOARD, 3.0, "the heartbeat's mode")
        answer = await driver.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, required=False)
        assert answer.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED and "No offboard signal" in answer.reasons
        await driver.rest()   # what the companion does after every landing
        assert driver.vehicle_mode is FlightMode.HOLD
        await driver.takeoff(1.5)   # armable again
        await land_and_wait(driver, clock)

    asyncio.run(with_vehicle("sitl-quad", free_port, body))


def test_a_take_off_that_fails_after_arming_leaves_the_vehicle_disarmed(free_port):
    async def body(sitl, driver, clock):
        # PX4 accepts MIS_TAKEOFF_ALT 200.8 but refuses NAV_TAKEOFF to it (SITL: 0.3..100 m): armed by then
        with pytest.raises(DriverError, match="NAV_TAKEOFF FAILED"):
            await driver.takeoff(200.0)
        await until(clock, lambda: not driver.armed, 3.0, "the disarm")
        assert not sitl.autopilot.armed and sitl.truth.landed and driver.mode is DroneMode.IDLE

    asyncio.run(with_vehicle("sitl-quad", free_port, body))


# ---- ArduPilot -----------------------------------------------------------------------------------

def test_ardupilot_climb_rate_semantics_denied_odometry_and_parameters(free_port):
    async def body(sitl, driver, clock):
        assert driver.is_ardupilot and not driver.capabilities.takes_thrust
        assert driver.params["WPNAV_SPEED_UP"] == 100.0 and driver.params["WPNAV_SPEED_DN"] == 100.0  # read back
        odometry = driver.streams[mavlink.MAVLINK_MSG_ID_ODOMETRY]
        assert odometry.result == mavlink.MAV_RESULT_DENIED
        assert odometry.reason == "No ap_message for mavlink id (331)"
        assert driver.sources()[Quantity.VELOCITY].startswith("LOCAL_POSITION_NED")
        await driver.takeoff(2.0)
        await driver.start_moving(level())
        assert sitl.autopilot.mode is FlightMode.OFFBOARD
        await fly_for(driver, clock, 3.0, level(vd=-0.5))  # climb 0.5 m/s: thrust field 0.75 with WPNAV_SPEED_UP 1 m/s
        assert sitl.truth.velocity_ned_m_s[2] == pytest.approx(-0.5, abs=0.05)
        await land_and_wait(driver, clock)

    asyncio.run(with_vehicle("ardrone2", free_port, body))


def test_ardupilot_cold_boot_refuses_arming_for_23_s_and_the_driver_waits(free_port, caplog):
    async def body(sitl, driver, clock):
        start_boot = sitl.boot_s
        await driver.takeoff(2.0)
        assert sitl.autopilot.boot_s(sitl.t_s) - start_boot > 20.0 and driver.mode is DroneMode.HOVERING
        await land_and_wait(driver, clock)

    with caplog.at_level(logging.WARNING, logger="companion.driver.mavlink"):
        asyncio.run(with_vehicle("sitl-quad", free_port, body, autopilot=AutopilotKind.ARDUPILOT,
                                 world=scenario(boot=BootState.COLD), speedup=10.0))
    # each new reason once, in ArduPilot's own words
    assert "arming refused: COMPONENT_ARM_DISARM FAILED: Arm: Accels inconsistent" in caplog.text
    assert "arming refused: COMPONENT_ARM_DISARM FAILED: Arm: Gyros inconsistent" in caplog.text
    assert caplog.text.count("Arm: Gyros inconsistent (retrying") == 1


def test_ardupilot_refuses_guided_without_a_position_and_the_vehicle_stays_disarmed(free_port):
    async def body(sitl, driver, clock):
        with pytest.raises(DriverError, match="requires position"):
            await driver.takeoff(2.0)
        assert not sitl.autopilot.armed and driver.mode is DroneMode.IDLE

    asyncio.run(with_vehicle("sitl-quad", free_port, body, autopilot=AutopilotKind.ARDUPILOT,
                             world=scenario(position=PositionSourceSetting.NONE), arm_timeout_s=3.0))


def test_ardupilot_gps_barometer_is_amsl_and_heights_stay_relative(free_port):
    async def body(sitl, driver, clock):
        assert driver.telemetry_decoder.baro.last == pytest.approx(584.09, abs=0.5)   # "Field Elevation Set: 584m"
        assert driver.altitude_m == pytest.approx(0.0, abs=0.3)
        await driver.takeoff(2.0)
        assert driver.altitude_m == pytest.approx(-sitl.truth.position_ned_m[2], abs=0.3)
        # take LOCAL_POSITION_NED away: the height comes from the barometer, relative to the ground
        await driver.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, -1)
        await clock.sleep_until(clock.now_s() + 1.0)
        drain(driver)
        await clock.sleep_until(clock.now_s() + 0.5)
        baro = [s for s in drain(driver) if isinstance(s, AltitudeSample) and s.source == "baro"]
        assert baro and all(abs(s.altitude_m + sitl.truth.position_ned_m[2]) < 0.6 for s in baro)
        await land_and_wait(driver, clock)

    asyncio.run(with_vehicle("sitl-quad", free_port, body, autopilot=AutopilotKind.ARDUPILOT,
                             world=scenario(position=PositionSourceSetting.GPS, rangefinder=False)))


def test_ardupilot_keeps_land_after_landing_until_the_driver_rests_it(free_port):
    async def body(sitl, driver, clock):
        await driver.takeoff(1.5)
        await land_and_wait(driver, clock)
        assert sitl.autopilot.mode is FlightMode.LAND and not sitl.autopilot.armed
        answer = await driver.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, required=False)
        assert answer.result == mavlink.MAV_RESULT_FAILED and answer.reasons == "Arm: LAND mode not armable"
        await driver.rest()
        assert sitl.autopilot.mode is FlightMode.STANDBY   # STABILIZE, the mode it boots in
        await driver.takeoff(1.5)   # the next flight arms (GUIDED first)
        await land_and_wait(driver, clock)

    asyncio.run(with_vehicle("sitl-quad", free_port, body, autopilot=AutopilotKind.ARDUPILOT))


def test_ardupilot_attitude_target_timeout_levels_and_stops_the_climb_silently(free_port, caplog):
    async def body(sitl, driver, clock):
        await driver.takeoff(2.0)
        await driver.start_moving(level())
        await fly_for(driver, clock, 2.0, level(vd=-0.3))
        stopped = clock.now_s()
        await clock.sleep_until(stopped + 2.5)     # within GUID_TIMEOUT (3 s): the climb goes on
        assert -sitl.truth.velocity_ned_m_s[2] == pytest.approx(0.3, abs=0.05)
        await clock.sleep_until(stopped + 4.5)     # after it: level, climb rate 0, still GUIDED_NOGPS
        assert abs(sitl.truth.velocity_ned_m_s[2]) < 0.05
        assert sitl.autopilot.mode is FlightMode.OFFBOARD and driver.vehicle_mode is FlightMode.OFFBOARD
        await land_and_wait(driver, clock)

    with caplog.at_level(logging.INFO, logger="companion.driver.mavlink"):
        asyncio.run(with_vehicle("sitl-quad", free_port, body, autopilot=AutopilotKind.ARDUPILOT,
                                 command_timeout_s=30.0))
    assert "autopilot left offboard control" not in caplog.text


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
