"""ArduCopter (V4.7.0-dev 90700977, the SITL build of 2025-05-02) as a companion computer sees it.

Every value comes from the two recorded sessions in ``tests/data/ardupilot-copter-sitl/`` (README:
"Message intervals", "Arming / mode refusals", "Take-off, thrust start, landed states, final mode",
"Sensor / frame semantics", "Attitude targets") unless its comment names another source.
"""

from __future__ import annotations

from drivers.mavlink.conventions import FlightMode, mavlink as M
from sitl.personalities.base import Personality, PositionSource, Reporting, ThrustField, TimedTexts

ARDUCOPTER = Personality(
    name="ardupilot",
    mav_autopilot=M.MAV_AUTOPILOT_ARDUPILOTMEGA,
    banner="ArduCopter V4.7.0-dev (90700977)",
    flight_sw_version=0x04070000,   # AUTOPILOT_VERSION 4.7.0, FIRMWARE_VERSION_TYPE_DEV
    capabilities=0xFBEF,
    reporting=Reporting.STATUSTEXT,
    thrust=ThrustField.CLIMB_RATE,  # GUID_OPTIONS bit 3 clear: 0.6 -> +0.53 m/s, 0.4 -> -0.32 m/s (recorded)
    parameters={"GUID_TIMEOUT": 3.0, "GUID_OPTIONS": 0.0, "WPNAV_SPEED_UP": 250.0, "WPNAV_SPEED_DN": 150.0,
                "LAND_SPEED": 50.0, "DISARM_DELAY": 10.0, "MOT_THST_HOVER": 0.387, "PILOT_TKOFF_ALT": 0.0,
                "RNGFND1_MAX": 40.0},  # values from the no-GPS log's PARAM_VALUE list
    integer_parameters=frozenset({"GUID_OPTIONS", "DISARM_DELAY"}),
    param_bytewise=False,           # ArduPilot sends integers as their float value (C cast): GUID_OPTIONS 0.0
    setpoint_timeout_param="GUID_TIMEOUT",
    takeoff_altitude_param=None,    # NAV_TAKEOFF param7 is the height (the recording sent 3 and climbed to 3 m)
    unasked_hz={},                  # nothing but HEARTBEAT and STATUSTEXT until a stream is requested
    denied_streams=frozenset({M.MAVLINK_MSG_ID_ODOMETRY, M.MAVLINK_MSG_ID_ESTIMATOR_STATUS}),
    denied_stream_text="No ap_message for mavlink id ({id})",
    highres_imu_fields=(0x1FFF,),   # every message: acc, gyro, mag, abs/diff pressure, pressure_alt, temperature
    odometry_frames=None,           # "No ap_message for mavlink id (331)": no ODOMETRY at all
    ground_amsl_m=584.09,           # "Field Elevation Set: 584m"; pressure_alt 584.09 m on the ground after it
    baro_amsl_before_origin=False,  # pressure_alt 0.0 until the origin; without GPS relative for ever (0.00 +-0.02)
    local_z_ground_offset_m=0.0,    # LOCAL_POSITION_NED z +0.012 (GPS) / -0.03..0.00 (no GPS) on the ground
    heartbeat_from_s=0.92,
    streams_from_s=2.35,            # requested at 0.9-1.3 s, first ATTITUDE at 2.35 s ("ArduPilot Ready")
    ready_s=2.35,
    arming_refusals=(
        TimedTexts(0.0, ("Arm: System not initialised",)),
        TimedTexts(2.35, ("Arm: Accels inconsistent", "Arm: EKF attitude is bad",
                          "Arm: AHRS: not using configured AHRS type")),
        TimedTexts(4.35, ("Arm: Accels inconsistent", "Arm: EKF attitude is bad", "Arm: AHRS: EKF3 still initialising")),
        TimedTexts(6.15, ("Arm: Accels inconsistent",)),
        TimedTexts(13.17, ("Arm: Gyros inconsistent",)),
    ),
    arming_ok_s=23.2,               # "Arming motors" at 23.20 s, both logs
    origin_s={PositionSource.GPS: 19.92},          # "EKF3 IMU0 origin set"; no origin without GPS
    position_s={PositionSource.GPS: 41.52, PositionSource.FLOW: 5.39},   # "is using GPS"; first LPN (relative aiding)
    mode_before_ready_reverts=True,  # GUIDED accepted at 2.19 s, STABILIZE again at 2.45 s
    boot_mode=FlightMode.STANDBY,   # custom_mode 0 STABILIZE
    modes_needing_position=frozenset({FlightMode.HOLD, FlightMode.TAKEOFF}),   # GUIDED
    mode_refused_text="Mode change to {mode} failed: requires position",
    not_armable_text={FlightMode.LAND: "Arm: LAND mode not armable"},
    setpoints_only_in=frozenset({FlightMode.HOLD, FlightMode.TAKEOFF, FlightMode.OFFBOARD}),  # in_guided_mode()
    mode_after_landing="keep",      # stays in LAND (9), disarmed
    spool_up_s=2.5,                 # servos at 1000 for ~2.0 s after the arm ACK, idle 1100 at ~2.5 s
    auto_disarm_s=10.0,             # DISARM_DELAY: armed 23.20 s in STABILIZE, "Disarming motors" 33.15 s
    disarm_after_landing_s=2.1,     # "SIM Hit ground" 101.48 s, "Disarming motors" 103.58 s
    takeoff_done_within_m=0.1,      # GUIDED take-off reaches its height (the script waited for z <= -2.85)
    takeoff_speed_m_s=2.5,          # PILOT_SPEED_UP 250 cm/s
    land_speed_m_s=0.5,             # LAND_SPEED 50 cm/s; "SIM Hit ground at 0.497 m/s"
    failsafe_after_timeout_s=0.0,   # GUID_TIMEOUT: the climb stops 3.0-3.5 s after the last target; no mode change
    boot_texts=((0.22, "Calibrating barometer", None), (1.82, "Barometer 1 calibration complete", None),
                (2.35, "ArduPilot Ready", None), (4.35, "EKF3 IMU0 initialised", None),
                (4.43, "EKF3 IMU0 fusing optical flow", PositionSource.FLOW),
                (4.58, "EKF3 IMU0 started relative aiding", PositionSource.FLOW),
                (19.92, "EKF3 IMU0 origin set", PositionSource.GPS),
                (19.95, "Field Elevation Set: 584m", PositionSource.GPS),
                (41.52, "EKF3 IMU0 is using GPS", PositionSource.GPS)),
    sources={"all": "tests/data/ardupilot-copter-sitl/README.md (measured from the recorded tlogs)",
             "thrust and GUID_TIMEOUT": "ArduCopter/mode_guided.cpp angle_control_run (mavlink-conventions.md 1.3)"},
)
