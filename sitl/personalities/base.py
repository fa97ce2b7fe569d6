"""What an autopilot personality of the SITL is: data, each item with its source.

A personality says how one real autopilot behaves as far as a companion computer can see: the
messages it sends unasked and the ones it refuses to stream, units and frames (a barometer above
mean sea level, ODOMETRY in LOCAL_NED), how it says no (STATUSTEXT, or PX4's EVENT messages), its
boot timeline (arming refused for ~23 s after a cold start), which modes need its own position
estimate, how SET_ATTITUDE_TARGET's thrust is read, what it does when setpoints stop, and the mode
it is left in after a landing. The simulated autopilot (``sitl/autopilot.py``) and the MAVLink
endpoint (``sitl/server.py``) read nothing autopilot-specific except this; a third autopilot is a
new file beside ``ardupilot.py`` and ``px4.py``.

Sources are named next to each value: the recorded sessions in ``tests/data/`` (their READMEs hold
the measurements), the autopilots' own source files, or their documentation.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

from drivers.mavlink.conventions import FlightMode


class PositionSource(enum.Enum):
    """What the autopilot's own estimator uses for horizontal position (a scenario setting)."""

    GPS = "gps"      # GNSS: position and velocity close to the truth
    FLOW = "flow"    # its own optical flow + rangefinder: relative position that drifts (ArduPilot EKF3)
    NONE = "none"    # nothing: no local position, modes that need one are refused


class Reporting(enum.Enum):
    STATUSTEXT = "statustext"   # ArduPilot: "Arm: Gyros inconsistent"
    EVENTS = "events"           # PX4 1.14: EVENT messages (events protocol), no STATUSTEXT


class ThrustField(enum.Enum):
    CLIMB_RATE = "climb_rate"   # ArduPilot GUIDED_NOGPS: 0.5 holds altitude (unless GUID_OPTIONS bit 3)
    RAW = "raw"                 # PX4: collective thrust 0..1 written straight to the motors' mixer


@dataclass(frozen=True)
class TimedTexts:
    """From ``start_s`` after boot on (until the next entry), arming is refused with these texts."""

    start_s: float
    texts: tuple[str, ...]


@dataclass(frozen=True)
class Personality:
    name: str
    mav_autopilot: int
    banner: str                                   # STATUSTEXT / log name with version
    flight_sw_version: int                        # AUTOPILOT_VERSION
    capabilities: int
    reporting: Reporting
    thrust: ThrustField

    # parameters the SITL exposes (PARAM_REQUEST_*, PARAM_SET), with the firmware defaults
    parameters: dict[str, float]
    integer_parameters: frozenset[str]            # sent as MAV_PARAM_TYPE_INT32 (the rest REAL32)
    param_bytewise: bool                          # PX4: integer values bit-cast into the float field
    setpoint_timeout_param: str                   # GUID_TIMEOUT / COM_OF_LOSS_T
    takeoff_altitude_param: str | None            # PX4: MIS_TAKEOFF_ALT is used when NAV_TAKEOFF's altitude is NaN

    # telemetry
    unasked_hz: dict[int, float]                  # streamed to a new link without any request
    denied_streams: frozenset[int]                # SET_MESSAGE_INTERVAL answered DENIED
    denied_stream_text: str | None                # STATUSTEXT sent with that denial ("{id}" filled in)
    highres_imu_fields: tuple[int, ...]           # HIGHRES_IMU.fields_updated, cycled message by message
    odometry_frames: tuple[int, int] | None       # (frame_id, child_frame_id) of its ODOMETRY, None: none sent
    ground_amsl_m: float                          # barometric altitude of the ground, once an origin is set
    baro_amsl_before_origin: bool                 # PX4: AMSL from boot; ArduPilot: 0-based until the EKF origin
    local_z_ground_offset_m: float                # local z on the ground, relative to the EKF origin

    # boot: seconds after power-on
    heartbeat_from_s: float
    streams_from_s: float                         # requested streams flow from here
    ready_s: float                                # system_status leaves BOOT; modes and arming can be decided
    arming_refusals: tuple[TimedTexts, ...]       # boot-time arming refusals, the last one ends the refusals
    arming_ok_s: float                            # first successful arm after a cold boot
    origin_s: dict[PositionSource, float]         # when the EKF gets an origin (barometer becomes AMSL)
    position_s: dict[PositionSource, float]       # when the local position becomes valid

    # modes
    boot_mode: FlightMode
    mode_before_ready_reverts: bool               # a mode set during boot is accepted, then reverts at ready
    modes_needing_position: frozenset[FlightMode]
    mode_refused_text: str | None                 # "{mode}" filled in
    not_armable_text: dict[FlightMode, str]       # arming refused in these modes, with this text
    setpoints_only_in: frozenset[FlightMode] | None   # ArduPilot: guided modes only; PX4: any (None)
    mode_after_landing: str                       # "keep": stays in LAND (ArduPilot); "user": back to the last
    #                                               mode commanded (PX4 shows OFFBOARD again)
    spool_up_s: float                             # after arming, before the motors can lift
    auto_disarm_s: float                          # armed on the ground without a take-off
    disarm_after_landing_s: float
    takeoff_done_within_m: float                  # the take-off ends this far below its height
    takeoff_speed_m_s: float
    land_speed_m_s: float
    failsafe_after_timeout_s: float               # extra delay between the setpoint timeout and the failsafe
    boot_texts: tuple[tuple[float, str, PositionSource | None], ...] = ()   # STATUSTEXT during boot (None: always)
    sources: dict[str, str] = field(default_factory=dict)   # what each group of values above comes from
