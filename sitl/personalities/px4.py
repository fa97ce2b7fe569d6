"""PX4 v1.14.3 (SIH quadrotor SITL) as a companion computer on its onboard link sees it.

Every value comes from the recorded session in ``tests/data/px4-sih-sitl/`` (README: "Streams",
"Sequence", "Parameters that matter", "Attitude tracking") unless its comment names another source.
PX4 says why it refuses as EVENT messages, never STATUSTEXT: the arming checks below are the events
of that recording, with their recorded arguments and log levels (``ARMING_CHECKS``), sent as a
report whenever the set of failing checks changes, as PX4 does.
"""

from __future__ import annotations

from drivers.mavlink.conventions import FlightMode, mavlink as M
from drivers.mavlink.px4_events import CURRENT_EVENT_SEQUENCE_ID
from sitl.personalities.base import Personality, PositionSource, Reporting, ThrustField

PX4 = Personality(
    name="px4",
    mav_autopilot=M.MAV_AUTOPILOT_PX4,
    banner="PX4 v1.14.3",
    flight_sw_version=0x010E03FF,   # 1.14.3 release
    capabilities=0xECFF,
    reporting=Reporting.EVENTS,
    thrust=ThrustField.RAW,         # thrust_body[2] = -thrust (mavlink_receiver.cpp); hover ~0.49 in SIH
    parameters={"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 0.0, "MPC_THR_HOVER": 0.5, "NAV_MC_ALT_RAD": 0.8,
                "MIS_TAKEOFF_ALT": 2.5, "MPC_TKO_SPEED": 1.5, "MPC_LAND_SPEED": 0.7, "COM_DISARM_PRFLT": 10.0,
                "COM_DISARM_LAND": 2.0, "COM_SPOOLUP_TIME": 1.0, "MAV_FWDEXTSP": 1.0},
    integer_parameters=frozenset({"COM_OBL_RC_ACT", "MAV_FWDEXTSP"}),
    param_bytewise=True,            # COM_OBL_RC_ACT type INT32, value bit-cast (MAV_FWDEXTSP 1 reads 1.4e-45)
    setpoint_timeout_param="COM_OF_LOSS_T",
    takeoff_altitude_param="MIS_TAKEOFF_ALT",   # NAV_TAKEOFF with NaN: "Using minimum takeoff altitude: 3.0 m"
    unasked_hz={M.MAVLINK_MSG_ID_ATTITUDE: 100, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50,
                M.MAVLINK_MSG_ID_HIGHRES_IMU: 50, M.MAVLINK_MSG_ID_ODOMETRY: 30, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30,
                M.MAVLINK_MSG_ID_DISTANCE_SENSOR: 10, M.MAVLINK_MSG_ID_ATTITUDE_TARGET: 10, M.MAVLINK_MSG_ID_SYS_STATUS: 5,
                M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5, M.MAVLINK_MSG_ID_ESTIMATOR_STATUS: 1,
                M.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5, CURRENT_EVENT_SEQUENCE_ID: 0.2},   # the onboard-mode
    #                                                               streams this SITL can produce
    denied_streams=frozenset(),     # every SET_MESSAGE_INTERVAL was ACCEPTED within ~8 ms
    denied_stream_text=None,
    highres_imu_fields=(7167, 6719, 511, 63),   # fields_updated "changes sample to sample"; 7167/6719 carry pressure_alt
    odometry_frames=(M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_NED),   # velocity NED (checked at yaw 90 deg)
    ground_amsl_m=32.42,            # pressure_alt on the ground (= ALTITUDE.altitude_monotonic)
    baro_amsl_before_origin=True,
    local_z_ground_offset_m=0.47,   # z relative to the EKF origin set at boot: +0.47 on the ground before arming
    heartbeat_from_s=1.1,
    streams_from_s=0.16,            # HIGHRES_IMU from boot 156 ms (ATTITUDE only once the attitude is valid)
    ready_s=6.17,                   # ATTITUDE and ATTITUDE_QUATERNION absent until boot 6168 ms
    arming_refusals=(),             # PX4 refuses through its arming checks (ARMING_CHECKS), not timed texts
    arming_ok_s=8.1,                # arm 1 at 7.1 s TEMPORARILY_REJECTED (no local position), arm 2 at 8.1 s accepted
    origin_s={PositionSource.GPS: 0.76},        # GPS_GLOBAL_ORIGIN time_usec 760000
    position_s={PositionSource.GPS: 0.44},      # LOCAL_POSITION_NED/ODOMETRY from 0.44 s (arming needs 8.1 s)
    mode_before_ready_reverts=False,
    boot_mode=FlightMode.HOLD,      # AUTO.LOITER (0x03040000) at boot
    modes_needing_position=frozenset({FlightMode.HOLD, FlightMode.TAKEOFF, FlightMode.LAND}),  # check_modes_local_pos
    mode_refused_text=None,         # no STATUSTEXT: the arming-check events say why
    not_armable_text={},
    setpoints_only_in=None,         # any SET_ATTITUDE_TARGET is proof of life; used only in OFFBOARD
    mode_after_landing="user",      # disarmed after an AUTO.LAND from OFFBOARD: the heartbeat shows OFFBOARD again
    spool_up_s=1.0,                 # COM_SPOOLUP_TIME
    auto_disarm_s=10.0,             # COM_DISARM_PRFLT
    disarm_after_landing_s=2.0,     # COM_DISARM_LAND: "Landing detected" 66372 ms, "Disarmed by auto_disarm_land" 68376
    takeoff_done_within_m=0.8,      # NAV_MC_ALT_RAD: AUTO.LOITER at 2.32 m for a 3.0 m take-off
    takeoff_speed_m_s=1.5,          # MPC_TKO_SPEED
    land_speed_m_s=0.7,             # MPC_LAND_SPEED
    failsafe_after_timeout_s=0.118,  # "Failsafe activated, triggering fallback_posctrl" 1.118 s after the last setpoint
    sources={"all": "tests/data/px4-sih-sitl/README.md (measured from the recorded tlog)",
             "LOCAL_POSITION_NED only with a valid position":
                 "PX4-Autopilot src/modules/mavlink/streams/LOCAL_POSITION_NED.hpp (xy_valid && v_xy_valid)",
             "offboard loss": "COM_OF_LOSS_T then COM_OBL_RC_ACT (commander_params.yaml; mavlink-conventions.md 1.2)"},
)

# The arming checks of the recording: (event name, log_levels byte, recorded argument bytes, what makes it fail).
# The first argument is the set of navigation modes the check blocks.
ARMING_CHECKS = (
    ("check_modes_attitude", 0x22, bytes.fromhex("3ed07e0014"), "no_attitude"),
    ("check_modes_local_pos", 0x33, bytes.fromhex("3c007e0014"), "no_position"),
    ("check_modes_global_pos", 0x33, bytes.fromhex("3800000014"), "no_position"),
    ("check_modes_mission", 0x66, bytes.fromhex("0800000014"), "always"),          # no mission uploaded to PX4
    ("check_modes_offboard_signal", 0x33, bytes.fromhex("0040000014"), "no_offboard_signal"),
    ("check_modes_manual_control", 0x44, bytes.fromhex("ffffffff07"), "always"),   # no RC in the SITL
    ("check_rc_dl_no_dllink", 0x66, bytes.fromhex("ffffffff0c"), "always"),        # no ground station heartbeat
)
REPORT_LEVELS = 0x88                # the summary events' log_levels (protocol)
HEALTH_SUMMARY_ARGS = bytes.fromhex("0002080228")
# Other events, as recorded: (name, log_levels, arguments)
ARMED_EVENT = ("commander_armed_by", 0x66, bytes.fromhex("04"))                 # command_external
TAKEOFF_ALTITUDE_EVENT = ("navigator_takeoff_min_alt", 0x66)                      # float argument: the height
TAKEOFF_DETECTED_EVENT = ("commander_takeoff_detected", 0x66, b"")
FAILSAFE_EVENT = ("commander_failsafe_enter_generic", 0x42)                       # uint32 cause, uint8 action
LANDING_EVENT = ("commander_landing_current_pos", 0x66, b"")
LANDED_EVENT = ("commander_landing_detected", 0x66, b"")
DISARMED_LANDING_EVENT = ("commander_disarmed_by", 0x66, bytes.fromhex("06"))   # auto_disarm_land
# COM_OBL_RC_ACT -> (failsafe_action_t value for the event, what the SITL does) (commander_params.yaml)
OFFBOARD_LOSS_ACTIONS = {0: (2, "position"), 1: (3, "altitude"), 2: (4, "stabilized"), 3: (6, "return"),
                         4: (7, "land"), 5: (5, "hold"), 6: (10, "terminate"), 7: (9, "disarm")}
