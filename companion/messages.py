"""Every message that crosses a stage boundary: the project's contract.

Frozen dataclasses; every message carries ``stamp_s`` (the injected clock, seconds) and ``source``.
Frames and units are in the field names: world NED (``_ned``), body FRD (``_frd``), SI units.
"Not controlled" is an explicit mode or ``None``, never NaN; constructors reject non-finite values.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, fields

from companion.geometry import Vec3


_FIELD_NAMES: dict[type, tuple[str, ...]] = {}


def _check_finite(message: object) -> None:
    names = _FIELD_NAMES.get(type(message))
    if names is None:   # a message type's fields, looked up once (this runs for every message built)
        names = _FIELD_NAMES[type(message)] = tuple(f.name for f in fields(message))  # type: ignore[arg-type]
    isfinite = math.isfinite
    for name in names:
        value = getattr(message, name)
        if isinstance(value, float):
            if not isfinite(value):
                raise ValueError(f"{type(message).__name__}.{name} must be finite, got {value!r}")
        elif isinstance(value, tuple):
            for item in value:
                if isinstance(item, float) and not isfinite(item):
                    raise ValueError(f"{type(message).__name__}.{name} must be finite, got {value!r}")


class ControlMode(enum.Enum):
    """Mid-level controller mode (original: TRAJECTORY_CONTROL, POSITION_CONTROL, SPEED_CONTROL)."""

    TRAJECTORY = "trajectory"
    POSITION = "position"
    SPEED = "speed"


class FsmState(enum.Enum):
    """High-level state machine state (original log names: tc_straight, tc_turn, tc_position, position, speed)."""

    STRAIGHT = "straight"
    TURN = "turn"
    HOVER = "hover"
    POSITION = "position"
    SPEED = "speed"


@dataclass(frozen=True, slots=True, kw_only=True)
class StateEstimate:
    """Output of the estimator: where the vehicle is, in the local NED frame of the odometry origin."""

    stamp_s: float
    position_ned_m: Vec3
    velocity_ned_m_s: Vec3
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    position_std_m: float = 0.0
    velocity_std_m_s: float = 0.0
    wind_ne_m_s: tuple[float, float] = (0.0, 0.0)   # the horizontal wind (where the air goes), north and east
    wind_std_m_s: float = 0.0
    source: str = "ekf"

    def __post_init__(self) -> None:
        _check_finite(self)


@dataclass(frozen=True, slots=True, kw_only=True)
class Setpoint:
    """Output of the planner: references for the mid-level controller.

    ``position_ned_m`` is the position reference (in SPEED mode only its altitude is used);
    ``velocity_ff_ned_m_s`` the along-track feed-forward (TRAJECTORY) or the commanded velocity (SPEED);
    ``tilt_ff_pitch_rad``/``tilt_ff_roll_rad`` the body-frame tilt feed-forward; ``speed_limit_m_s`` an
    extra horizontal speed cap (the odometry envelope, a reduced envelope), ``None`` when only the profile limits
    apply; ``climb_limit_m_s`` likewise a vertical one, up and down (a reduced envelope).
    """

    stamp_s: float
    mode: ControlMode
    fsm_state: FsmState
    position_ned_m: Vec3
    velocity_ff_ned_m_s: Vec3
    yaw_rad: float
    tilt_ff_pitch_rad: float = 0.0
    tilt_ff_roll_rad: float = 0.0
    planned_speed_m_s: float = 0.0
    target_waypoint: int | None = None
    speed_limit_m_s: float | None = None
    climb_limit_m_s: float | None = None
    source: str = "planner"

    def __post_init__(self) -> None:
        _check_finite(self)


@dataclass(frozen=True, slots=True, kw_only=True)
class AttitudeTarget:
    """Output of the mid-level controller: what the vehicle's attitude loop should track.

    Roll and pitch are absolute body angles (FRD, roll right-wing-down positive, pitch nose-up positive),
    ``velocity_down_m_s`` the vertical speed command (positive = descend), and ``thrust_norm`` (0..1) the
    collective thrust for vehicles that take thrust, else ``None``.
    """

    stamp_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rate_rad_s: float
    velocity_down_m_s: float
    thrust_norm: float | None = None
    source: str = "controller"

    def __post_init__(self) -> None:
        _check_finite(self)


# ---- vehicle telemetry, as every driver reports it (drivers/base.py) ---------------------------------

class Quantity:
    """What a flight needs measured (the names drivers report sources under and the monitor checks)."""

    ATTITUDE = "attitude"
    ALTITUDE = "altitude"
    VELOCITY = "horizontal velocity"
    POSITION = "horizontal position"
    ALL = (ATTITUDE, ALTITUDE, VELOCITY, POSITION)


class DroneMode(enum.Enum):
    """The drone interface's modes (MAVwork's, paper section 3.2)."""

    IDLE = "idle"              # on the ground (armed or not)
    TAKING_OFF = "taking_off"
    HOVERING = "hovering"      # the vehicle holds on its own
    MOVING = "moving"          # following the companion's attitude commands
    LANDING = "landing"
    EMERGENCY = "emergency"    # motors stopped


@dataclass(frozen=True, slots=True, kw_only=True)
class AttitudeSample:
    """Measured attitude and body rates. ``vehicle_time_s`` is the vehicle's own clock, for log alignment."""

    stamp_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    roll_rate_rad_s: float = 0.0
    pitch_rate_rad_s: float = 0.0
    yaw_rate_rad_s: float = 0.0
    vehicle_time_s: float | None = None
    source: str = "vehicle"

    def __post_init__(self) -> None:
        _check_finite(self)


@dataclass(frozen=True, slots=True, kw_only=True)
class BodyVelocitySample:
    """Horizontal velocity in the heading frame (forward, right; level), as the EKF's body-velocity model takes it."""

    stamp_s: float
    forward_m_s: float
    right_m_s: float
    std_m_s: float | None = None   # None: the profile's body_velocity_std_m_s
    quality_norm: float = 1.0      # 0..1; the EKF widens the noise as it falls
    source: str = "odometry"

    def __post_init__(self) -> None:
        _check_finite(self)


@dataclass(frozen=True, slots=True, kw_only=True)
class VelocityNedSample:
    """Horizontal velocity in the world frame (north, east), as an autopilot's own estimator reports it."""

    stamp_s: float
    north_m_s: float
    east_m_s: float
    std_m_s: float | None = None   # None: the profile's body_velocity_std_m_s
    source: str = "autopilot"

    def __post_init__(self) -> None:
        _check_finite(self)


@dataclass(frozen=True, slots=True, kw_only=True)
class PositionNeSample:
    """Horizontal position (north, east) relative to where the vehicle stood at take-off, from an autopilot's
    own estimator (its local position minus its value on the ground)."""

    stamp_s: float
    north_m: float
    east_m: float
    std_m: float | None = None     # None: the profile's position_std_m
    source: str = "autopilot"

    def __post_init__(self) -> None:
        _check_finite(self)


@dataclass(frozen=True, slots=True, kw_only=True)
class AltitudeSample:
    """Height above the ground (m, up positive) from a rangefinder (tilt-corrected) or a barometer."""

    stamp_s: float
    altitude_m: float
    std_m: float | None = None
    source: str = "rangefinder"

    def __post_init__(self) -> None:
        _check_finite(self)


@dataclass(frozen=True, slots=True, kw_only=True)
class VehicleStatus:
    stamp_s: float
    mode: DroneMode
    armed: bool
    landed: bool
    battery_pct: float | None = None
    battery_v: float | None = None
    link_ok: bool = True
    source: str = "vehicle"


@dataclass(frozen=True, slots=True, kw_only=True)
class FlowSample:
    """Optical-flow velocity over one frame interval, in the heading frame (forward, right; level).

    ``std_m_s`` is the spread of the per-feature estimates over sqrt(inliers); ``quality_norm`` falls
    with few inliers, a large outlier share, low texture, darkness or blur. ``stamp_s`` is the
    middle of the frame interval.
    """

    stamp_s: float
    forward_m_s: float
    right_m_s: float
    std_m_s: float
    quality_norm: float
    inliers: int
    features: int
    source: str = "flow"

    def __post_init__(self) -> None:
        _check_finite(self)
