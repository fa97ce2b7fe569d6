"""Every command the SITL reads, with NaN in every field it reads: answered, never an exception.

Real autopilots read NaN as "unset" (MAVSDK 4.1 sends MAV_CMD_COMPONENT_ARM_DISARM with param2 = NaN and
MAV_CMD_NAV_TAKEOFF / NAV_LAND with all seven parameters NaN; an ``int(NaN)`` once raised in the SITL and
MAVSDK's arm timed out without a COMMAND_ACK).
"""

import itertools
import math

import pytest

from drivers.mavlink.conventions import mavlink
from profiles import load_profile
from profiles.schema import AutopilotKind
from sitl.scenario import load_scenario
from sitl.server import Sitl

M = mavlink
COMMANDS = [M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LAND, M.MAV_CMD_DO_SET_MODE,
            M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
            M.MAV_CMD_DO_SET_HOME]   # the last one is not simulated: UNSUPPORTED
RESULTS = {M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_TEMPORARILY_REJECTED, M.MAV_RESULT_DENIED, M.MAV_RESULT_UNSUPPORTED,
           M.MAV_RESULT_FAILED}


def sitl(kind: AutopilotKind) -> Sitl:
    import dataclasses
    profile = load_profile("sitl-quad")
    profile = dataclasses.replace(profile, sim=dataclasses.replace(profile.sim, autopilot=kind))
    return Sitl(profile, load_scenario("calm"), [])


def command_long(command, params):
    msg = M.MAVLink_command_long_message(1, 1, command, 0, *params)
    msg.pack(M.MAVLink(None, 255, 190))   # sets the header fields a received message has
    return msg


def command_int(command, params):
    msg = M.MAVLink_command_int_message(1, 1, M.MAV_FRAME_LOCAL_NED, command, 0, 0, *params[:4], 0, 0, params[6])
    msg.pack(M.MAVLink(None, 255, 190))
    return msg


@pytest.mark.parametrize("kind", [AutopilotKind.PX4, AutopilotKind.ARDUPILOT], ids=lambda k: k.value)
@pytest.mark.parametrize("command", COMMANDS, ids=lambda c: M.enums["MAV_CMD"][c].name)
def test_nan_in_any_parameter_is_answered(kind, command):
    vehicle = sitl(kind)
    for nan_at in itertools.chain(range(7), [None]):   # one NaN at a time, then all of them
        params = [1.0, 33.0, 0.0, 0.0, 0.0, 0.0, 2.0]
        params = [math.nan] * 7 if nan_at is None else [math.nan if i == nan_at else p for i, p in enumerate(params)]
        for build in (command_long, command_int):
            assert vehicle.command(build(command, params)) in RESULTS


def test_mavsdk_style_arm_with_nan_param2_arms():
    vehicle = sitl(AutopilotKind.PX4)
    assert vehicle.command(command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, [1.0] + [math.nan] * 6)) == M.MAV_RESULT_ACCEPTED
    assert vehicle.autopilot.armed
    # a NaN take-off altitude is MIS_TAKEOFF_ALT on PX4 (recorded: "Using minimum takeoff altitude: 3.0 m")
    assert vehicle.command(command_long(M.MAV_CMD_NAV_TAKEOFF, [math.nan] * 7)) == M.MAV_RESULT_ACCEPTED
    assert vehicle.autopilot.takeoff_altitude_m == vehicle.autopilot.params["MIS_TAKEOFF_ALT"]
