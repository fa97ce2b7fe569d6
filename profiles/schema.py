"""The one typed vehicle profile: the paper's configurable parameter set plus gains, limits and models.

Every key carries its unit in its name; angles are written in degrees in the YAML file
(``max_tilt_deg``) and held in radians here (``max_tilt_rad``), see ``companion.config.schema``.
Ranges are enforced at load; cross-field rules live in each section's ``problems()``.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from companion.config.schema import spec
from companion.units import GRAVITY_M_S2, deg_to_rad, rad_to_deg

PROFILE_VERSION = 1


@dataclass(frozen=True, slots=True, kw_only=True)
class Envelope:
    """The speed envelope of the paper (section 4.5): where the odometry stays trustworthy."""

    v_xy_max_m_s: float = spec(unit="m/s", minimum=0.0, maximum=20.0, exclusive_minimum=True,
                               doc="maximum horizontal speed reference sent to the speed loop")
    v_at_max_m_s: float = spec(unit="m/s", minimum=0.0, maximum=20.0, exclusive_minimum=True,
                               doc="along-track (feed-forward) speed saturation, v_at_max")
    v_ct_max_m_s: float = spec(unit="m/s", minimum=0.0, maximum=20.0, exclusive_minimum=True,
                               doc="cross-track (position loop) speed saturation in trajectory mode, v_ct_max")
    v_z_max_m_s: float = spec(unit="m/s", minimum=0.0, maximum=10.0, exclusive_minimum=True,
                              doc="maximum vertical speed command")
    v_at_z_max_m_s: float = spec(unit="m/s", minimum=0.0, maximum=10.0, exclusive_minimum=True,
                                 doc="along-track vertical speed saturation, v_at_z_max")
    v_ct_z_max_m_s: float = spec(unit="m/s", minimum=0.0, maximum=10.0, exclusive_minimum=True,
                                 doc="cross-track vertical speed saturation, v_ct_z_max")
    r_conf_m: float = spec(unit="m", minimum=0.01, maximum=10.0,
                           doc="R_conf: turns pass R_conf/2 from the waypoint; closer waypoints are merged")
    v_stall_turn_m_s: float = spec(unit="m/s", minimum=0.0, maximum=5.0, exclusive_minimum=True,
                                   doc="speed at a stall turn (the vehicle stops at the waypoint)")
    t_rv_max_s: float = spec(unit="s", minimum=0.0, maximum=10.0,
                             doc="response time of the speed loop, braking margin of the speed planner")
    a_xy_max_m_s2: float = spec(unit="m/s^2", minimum=0.0, maximum=20.0, exclusive_minimum=True,
                                doc="along-track acceleration and braking limit of the speed planner")
    a_turn_max_m_s2: float | None = spec(None, unit="m/s^2", minimum=0.0, maximum=20.0, exclusive_minimum=True,
                                         doc="centripetal acceleration limit in turns; defaults to a_xy_max")

    @property
    def a_turn_m_s2(self) -> float:
        """Effective centripetal limit (the paper's conclusions ask for it separately from a_xy_max)."""
        return self.a_turn_max_m_s2 if self.a_turn_max_m_s2 is not None else self.a_xy_max_m_s2

    def problems(self) -> list[tuple[str, str]]:
        out = []
        if self.v_at_max_m_s + self.v_ct_max_m_s > self.v_xy_max_m_s + 1e-9:
            out.append(("v_at_max_m_s", f"v_at_max_m_s + v_ct_max_m_s = {self.v_at_max_m_s + self.v_ct_max_m_s:g} "
                                        f"exceeds v_xy_max_m_s = {self.v_xy_max_m_s:g} (paper section 4.2)"))
        if self.v_at_z_max_m_s + self.v_ct_z_max_m_s > self.v_z_max_m_s + 1e-9:
            out.append(("v_at_z_max_m_s", f"v_at_z_max_m_s + v_ct_z_max_m_s = {self.v_at_z_max_m_s + self.v_ct_z_max_m_s:g} "
                                          f"exceeds v_z_max_m_s = {self.v_z_max_m_s:g}"))
        if self.v_stall_turn_m_s > self.v_at_max_m_s:
            out.append(("v_stall_turn_m_s", "must not exceed v_at_max_m_s"))
        return out


class BrakingMargin(enum.Enum):
    """How far ahead of a turn the speed planner starts braking, beyond the braking distance itself."""

    NONE = "none"                    # the planned deceleration itself: for a speed loop led by the tilt feed-forward
                                     # whose reference follows a deceleration at once (control.speed_reference_tr_s)
    LAG = "lag"                      # t_rv_max / 3 x v: the lag of the speed loop behind the planned deceleration
    RESPONSE_TIME = "response_time"  # t_rv_max x v: the paper's (and the original code's) whole response time


class AccelerationLead(enum.Enum):
    """How far ahead the speed planner's backward pass (accelerating away from a turn) takes the planned speed."""

    NONE = "none"                    # at the vehicle's own position: the paper's
    REFERENCE = "reference"          # speed_reference_tr_s / 3 x v ahead: the lag the speed reference model puts
                                     # behind a planned acceleration, by design (control.speed_reference_tr_s)


@dataclass(frozen=True, slots=True, kw_only=True)
class PlannerSettings:
    """Trajectory state machine settings (original code: Controller_SM_Trajectory_v2)."""

    checkpoint_clearance_m: float = spec(0.5, unit="m", minimum=0.01, maximum=10.0,
                                         doc="a waypoint counts as physically reached within this distance")
    turn_alpha_min_rad: float = spec(deg_to_rad(75.0), unit="deg", minimum=1.0, maximum=179.0,
                                     doc="inner angles below this are flown as stall turns (stop at the waypoint)")
    turn_alpha_max_rad: float = spec(deg_to_rad(171.0), unit="deg", minimum=1.0, maximum=179.99,
                                     doc="inner angles above this are flown straight through (no arc)")
    lookahead_waypoints: int = spec(5, minimum=1, maximum=50,
                                    doc="waypoints considered by each pass of the speed planner (each takes a "
                                        "waypoint's whole-route entry or exit speed)")
    braking_margin: BrakingMargin = spec(BrakingMargin.LAG,
                                         doc="none: brake where the planned uniform deceleration at a_xy_max "
                                             "must start (a speed loop whose reference follows decelerations at once, "
                                             "control.speed_reference_tr_s, led by the tilt feed-forward); lag: brake "
                                             "t_rv_max / 3 x v early, the lag of a speed loop with the 95 % response "
                                             "time t_rv_max behind the planned uniform deceleration; response_time: "
                                             "t_rv_max x v, the paper's margin")
    acceleration_lead: AccelerationLead = spec(AccelerationLead.NONE,
                                               doc="none: the planned acceleration away from a turn at the "
                                                   "vehicle's position (the paper's); reference: "
                                                   "control.speed_reference_tr_s / 3 x v ahead of it, the lag of "
                                                   "the speed reference model behind a ramp, which it adds by "
                                                   "design (a plan that depends on position asks a lagging vehicle "
                                                   "for less, and it falls further behind)")
    straight_safety_cross_track_m: float = spec(1.0, unit="m", minimum=0.05, maximum=50.0,
                                                doc="cross-track error beyond which STRAIGHT falls back to HOVER")
    straight_safety_behind_start_m: float = spec(1.0, unit="m", minimum=0.05, maximum=50.0,
                                                 doc="distance behind the segment start beyond which STRAIGHT falls back to HOVER")
    turn_safety_radius_error_m: float = spec(1.0, unit="m", minimum=0.05, maximum=50.0,
                                             doc="radial error beyond which TURN falls back to HOVER")
    turn_safety_altitude_error_m: float = spec(1.0, unit="m", minimum=0.05, maximum=50.0,
                                               doc="error out of the turn plane beyond which TURN falls back to HOVER")
    turn_safety_angle_back_rad: float = spec(deg_to_rad(5.0), unit="deg", minimum=0.0, maximum=90.0,
                                             doc="swept angle below minus this falls back to HOVER")
    tilt_feedforward: bool = spec(False, doc="add the tilt feed-forward from the derivative of the along-track speed")
    tilt_feedforward_tr_s: float = spec(0.3, unit="s", minimum=0.01, maximum=5.0,
                                        doc="95 % response time of the filtered derivative for the tilt feed-forward")

    def problems(self) -> list[tuple[str, str]]:
        if self.turn_alpha_min_rad >= self.turn_alpha_max_rad:
            return [("turn_alpha_min_deg", "must be smaller than turn_alpha_max_deg")]
        return []


@dataclass(frozen=True, slots=True, kw_only=True)
class PidGains:
    """PID gains. Units per loop: output unit per unit of error (kp), per error*s (ki), per error/s (kd)."""

    kp: float = spec(unit="out/err", minimum=0.0, maximum=1000.0, doc="proportional gain")
    ki: float = spec(0.0, unit="out/(err*s)", minimum=0.0, maximum=1000.0, doc="integral gain")
    kd: float = spec(0.0, unit="out*s/err", minimum=0.0, maximum=1000.0, doc="derivative gain (filtered, 5 samples)")


@dataclass(frozen=True, slots=True, kw_only=True)
class FrictionCurve:
    """Identified steady-state speed against tilt, v = v_sat sin(k tilt); the NLF inverts it."""

    v_sat_x_m_s: float = spec(unit="m/s", minimum=0.1, maximum=30.0, doc="forward asymptotic speed")
    k_x_per_rad: float = spec(unit="1/rad", minimum=0.1, maximum=100.0, doc="forward curve slope factor")
    v_sat_y_m_s: float = spec(unit="m/s", minimum=0.1, maximum=30.0, doc="lateral asymptotic speed")
    k_y_per_rad: float = spec(unit="1/rad", minimum=0.1, maximum=100.0, doc="lateral curve slope factor")


@dataclass(frozen=True, slots=True, kw_only=True)
class ThrustStage:
    """Climb-rate to normalised thrust, for vehicles that take thrust (PX4 SET_ATTITUDE_TARGET, Pelican)."""

    hover_thrust_norm: float = spec(unit="0..1", minimum=0.05, maximum=0.95, doc="thrust that holds altitude level")
    kp_per_m_s: float = spec(unit="1/(m/s)", minimum=0.0, maximum=10.0, doc="thrust per climb-rate error")
    ki_per_m: float = spec(0.0, unit="1/m", minimum=0.0, maximum=10.0, doc="thrust per integrated climb-rate error")
    thrust_min_norm: float = spec(0.05, unit="0..1", minimum=0.0, maximum=1.0, doc="lowest thrust commanded in flight")
    thrust_max_norm: float = spec(0.9, unit="0..1", minimum=0.0, maximum=1.0, doc="highest thrust commanded")

    def problems(self) -> list[tuple[str, str]]:
        if not self.thrust_min_norm < self.hover_thrust_norm < self.thrust_max_norm:
            return [("hover_thrust_norm", "must lie strictly between thrust_min_norm and thrust_max_norm")]
        return []


@dataclass(frozen=True, slots=True, kw_only=True)
class ControlSettings:
    """Mid-level cascade controller (original: Controller_MidLevelCnt + SpeedLoop)."""

    rate_hz: float = spec(30.0, unit="Hz", minimum=5.0, maximum=500.0, doc="control loop rate")
    max_lateness_s: float = spec(0.25, unit="s", minimum=0.02, maximum=10.0,
                                 doc="a control cycle that starts later than this (the process was stopped or "
                                     "starved of CPU) ends the flight: the vehicle flew that long on a stale "
                                     "command and the estimate on stale inputs")
    max_tilt_rad: float = spec(unit="deg", minimum=1.0, maximum=45.0, doc="largest roll or pitch command")
    yaw_rate_max_rad_s: float = spec(unit="deg/s", minimum=1.0, maximum=720.0, doc="largest yaw-rate command")
    position_xy: PidGains = spec(doc="position loop, world frame: m/s per m")
    position_z: PidGains = spec(doc="altitude loop: m/s (down) per m (down)")
    velocity_xy: PidGains = spec(doc="speed loop, world frame: rad of tilt per m/s")
    yaw: PidGains = spec(doc="heading loop: rad/s per rad")
    friction_linearisation: FrictionCurve | None = spec(None, doc="NLF: inverse of the identified friction curve; null = off")
    output_tilt_filter_tr_s: float | None = spec(None, unit="s", minimum=0.01, maximum=5.0,
                                                 doc="95 % response time of the roll/pitch output filter; null = off")
    speed_reference_tr_s: float | None = spec(
        None, unit="s", minimum=0.01, maximum=5.0,
        doc="95 % response time of the along-track speed reference model: in trajectory mode the speed loop "
            "tracks the planned speed through this filter (the vehicle's own lag), while the tilt feed-forward "
            "accelerates it; without it the loop's integral winds up over each acceleration and overshoots "
            "v_at_max; it shapes accelerations only (a planned deceleration is followed at once); null = off")
    overspeed_gain_x: float = spec(
        1.0, minimum=0.0, maximum=10.0,
        doc="in trajectory mode the along-track speed reference drops by this times the estimated along-track speed "
            "over envelope.v_at_max: the speed loop answers an overspeed (a gust from behind) this much harder than "
            "an underspeed; 0 = off")
    thrust: ThrustStage | None = spec(None, doc="climb-rate to thrust stage; null for vehicles that take climb rate")

    def problems(self) -> list[tuple[str, str]]:
        return []


class OdometrySource(enum.Enum):
    """What the EKF takes horizontal motion from (companion/estimation/fusion.py)."""

    VEHICLE = "vehicle"                    # the vehicle's own velocity (ODOMETRY, LOCAL_POSITION_NED, navdata)
    VEHICLE_POSITION = "vehicle-position"  # the vehicle's own position estimate (GPS or its own flow)
    FLOW = "flow"                          # the companion's camera flow (needs a camera)


@dataclass(frozen=True, slots=True, kw_only=True)
class EstimationSettings:
    """EKF: point-mass prediction from the measured attitude (Eqs. 4-5) and measurement noise."""

    odometry_source: OdometrySource = spec(OdometrySource.VEHICLE,
                                           doc="vehicle: the vehicle's velocity; vehicle-position: its position "
                                               "estimate; flow: the camera's optical flow (--odometry overrides)")

    tilt_accel_gain: float = spec(1.0, unit="1", minimum=0.1, maximum=10.0,
                                  doc="gain on g*tilt in the horizontal model (original ktr)")
    drag_linear_per_s: float = spec(0.5, unit="1/s", minimum=0.0, maximum=20.0, doc="linear friction, a = -k v")
    drag_quadratic_per_m: float = spec(0.1, unit="1/m", minimum=0.0, maximum=20.0, doc="quadratic friction, a = -k |v| v")
    attitude_reversion_tau_s: float | None = spec(None, unit="s", minimum=0.001, maximum=10.0,
                                                  doc="roll/pitch relax to level with this time constant between "
                                                      "measurements; null = random walk")
    predict_step_max_s: float = spec(0.02, unit="s", minimum=0.001, maximum=0.2, doc="longest single prediction step")
    accel_noise_m_s2: float = spec(0.5, unit="m/s^2", minimum=1e-4, maximum=50.0,
                                   doc="horizontal acceleration process noise (model error, wind)")
    vertical_accel_noise_m_s2: float = spec(1.0, unit="m/s^2", minimum=1e-4, maximum=50.0,
                                            doc="vertical acceleration process noise")
    attitude_rate_noise_rad_s: float = spec(deg_to_rad(30.0), unit="deg/s", minimum=1e-3, maximum=1000.0,
                                            doc="roll/pitch random-walk rate noise")
    yaw_rate_noise_rad_s: float = spec(deg_to_rad(10.0), unit="deg/s", minimum=1e-3, maximum=1000.0,
                                       doc="yaw random-walk rate noise")
    body_velocity_std_m_s: float = spec(0.07, unit="m/s", minimum=1e-4, maximum=10.0,
                                        doc="horizontal velocity measurement noise (body or world frame) when the "
                                            "source gives none")
    position_std_m: float = spec(0.1, unit="m", minimum=1e-4, maximum=100.0,
                                 doc="horizontal position measurement noise (odometry vehicle-position) when the "
                                     "source gives none")
    max_position_m: float = spec(1000.0, unit="m", minimum=1.0, maximum=1e6,
                                 doc="position measurements farther than this from the origin are rejected")
    altitude_std_m: float = spec(0.07, unit="m", minimum=1e-4, maximum=10.0, doc="altitude measurement noise")
    yaw_std_rad: float = spec(deg_to_rad(2.0), unit="deg", minimum=1e-3, maximum=90.0, doc="yaw measurement noise")
    attitude_std_rad: float = spec(deg_to_rad(0.33), unit="deg", minimum=1e-3, maximum=30.0, doc="roll/pitch measurement noise")
    gate_probability: float | None = spec(0.9999, unit="0..1", minimum=0.5, maximum=0.999999,
                                          doc="chi-square innovation gate (Mahalanobis); null = no gating")
    max_body_speed_m_s: float = spec(3.0, unit="m/s", minimum=0.1, maximum=30.0,
                                     doc="body-velocity measurements faster than this are rejected")
    altitude_min_m: float = spec(-1.0, unit="m", minimum=-1000.0, maximum=1000.0,
                                 doc="lowest valid altitude reading (below 0: a relative barometer reads a little "
                                     "below the ground reference)")
    altitude_max_m: float = spec(10.0, unit="m", minimum=0.1, maximum=10000.0, doc="highest valid altitude reading")
    initial_position_std_m: float = spec(0.1, unit="m", minimum=1e-4, maximum=1000.0, doc="initial position uncertainty")
    initial_velocity_std_m_s: float = spec(0.3, unit="m/s", minimum=1e-4, maximum=100.0, doc="initial velocity uncertainty")
    initial_yaw_std_rad: float = spec(deg_to_rad(10.0), unit="deg", minimum=1e-3, maximum=360.0, doc="initial yaw uncertainty")
    wind_walk_m_s_per_sqrt_s: float = spec(0.1, unit="m/s/sqrt(s)", minimum=0.0, maximum=10.0,
                                           doc="how fast the estimated horizontal wind may change (its random walk: "
                                               "the standard deviation it gains in 1 s); 0 with initial_wind_std_m_s 0: "
                                               "no wind in the model, as the original")
    initial_wind_std_m_s: float = spec(1.0, unit="m/s", minimum=0.0, maximum=50.0,
                                       doc="initial wind uncertainty (the estimate starts at no wind)")
    ground_height_m: float = spec(0.3, unit="m", minimum=0.0, maximum=5.0,
                                  doc="below this estimated height (or when the vehicle says it is landed) the "
                                      "ground holds the vehicle: no wind acts on it in the model; above what the "
                                      "height sensor reads on the ground (a rangefinder's minimum range, 0.2 m in "
                                      "the SITL), which the vehicle's own land detector says seconds later")

    def problems(self) -> list[tuple[str, str]]:
        if self.altitude_min_m >= self.altitude_max_m:
            return [("altitude_min_m", "must be smaller than altitude_max_m")]
        return []


class AutopilotKind(enum.Enum):
    """Which autopilot the SITL is (its personality, sitl/personalities/; docs/sitl.md)."""

    PX4 = "px4"              # PX4 1.14: OFFBOARD, thrust is raw collective thrust 0..1, refusals as EVENTs
    ARDUPILOT = "ardupilot"  # ArduCopter 4.7: GUIDED_NOGPS, thrust is a climb-rate demand (0.5 = hold), STATUSTEXT


@dataclass(frozen=True, slots=True, kw_only=True)
class AutopilotParam:
    """One parameter of the simulated autopilot set away from its firmware default."""

    name: str = spec(doc="the autopilot's parameter name, e.g. GUID_TIMEOUT or COM_OBL_RC_ACT")
    value: float = spec(minimum=-1e9, maximum=1e9, doc="its value, in the autopilot's own unit")


@dataclass(frozen=True, slots=True, kw_only=True)
class SimSettings:
    """The simulated vehicle of the built-in SITL (``companion sitl``): physics and autopilot behaviour."""

    autopilot: AutopilotKind = spec(AutopilotKind.PX4, doc="the autopilot the SITL is: px4 (1.14.3) or ardupilot "
                                                            "(ArduCopter 4.7), as recorded (sitl/personalities/)")
    autopilot_params: tuple[AutopilotParam, ...] = spec((), doc="its parameters set away from the firmware defaults "
                                                               "(e.g. WPNAV_SPEED_UP, GUID_TIMEOUT)")
    mass_kg: float = spec(1.0, unit="kg", minimum=0.05, maximum=50.0, doc="vehicle mass (thrust in newtons, battery power)")
    hover_thrust_norm: float = spec(0.5, unit="0..1", minimum=0.1, maximum=0.9,
                                    doc="normalised thrust that balances gravity (max thrust = m g / hover)")
    attitude_tau_s: float = spec(0.08, unit="s", minimum=0.005, maximum=2.0,
                                 doc="first-order time constant of roll/pitch tracking (paper: 200-300 ms rise)")
    yaw_rate_tau_s: float = spec(0.1, unit="s", minimum=0.005, maximum=2.0, doc="time constant of yaw-rate tracking")
    thrust_tau_s: float = spec(0.05, unit="s", minimum=0.005, maximum=2.0, doc="time constant of the motors' thrust")
    climb_tau_s: float = spec(0.3, unit="s", minimum=0.01, maximum=5.0,
                              doc="time constant of the autopilot's own climb-rate loop (take-off, land, hold, ardupilot)")
    max_tilt_rad: float = spec(deg_to_rad(35.0), unit="deg", minimum=1.0, maximum=60.0, doc="autopilot's tilt limit")
    drag_linear_per_s: float = spec(0.3, unit="1/s", minimum=0.0, maximum=20.0, doc="linear air friction, a = -k v_air")
    drag_quadratic_per_m: float = spec(0.05, unit="1/m", minimum=0.0, maximum=20.0,
                                       doc="quadratic air friction, a = -k |v_air| v_air")
    battery_capacity_wh: float = spec(20.0, unit="Wh", minimum=0.1, maximum=10000.0, doc="battery energy when full")
    hover_power_w: float = spec(120.0, unit="W", minimum=1.0, maximum=100000.0,
                                doc="electrical power in hover (scales with thrust^1.5)")


@dataclass(frozen=True, slots=True, kw_only=True)
class RangefinderSettings:
    """A down-facing rangefinder the companion reads itself on a serial line (drivers/rangefinder.py), for a vehicle
    whose autopilot reports none (the AscTec Pelican): MaxBotix's serial output, "R" and the reading in ASCII digits,
    then a carriage return."""

    device: str = spec(doc="its serial device, e.g. /dev/ttyUSB1 (companion demo puts the simulated one's here)")
    baud: int = spec(9600, minimum=9600, maximum=230400, doc="its line rate (MaxBotix: 9600 8N1)")
    reading_unit_m: float = spec(0.001, unit="m", minimum=0.0001, maximum=1.0,
                                 doc="metres per count of a reading: 0.001 (HRLV-MaxSonar, millimetres), 0.01 "
                                     "(centimetres), 0.0254 (LV-MaxSonar, inches)")
    min_range_m: float = spec(0.3, unit="m", minimum=0.0, maximum=100.0,
                              doc="readings at or below this are not heights: too close, or on the ground (HRLV-MaxSonar reports "
                                  "0.3 m then)")
    max_range_m: float = spec(5.0, unit="m", minimum=0.1, maximum=200.0,
                              doc="readings at or above this are no echo (HRLV-MaxSonar reports 5000 mm then)")
    std_m: float = spec(0.02, unit="m", minimum=0.001, maximum=10.0, doc="its noise, for the estimator")
    rate_hz: float = spec(10.0, unit="Hz", minimum=1.0, maximum=200.0,
                          doc="how often it reads (HRLV-MaxSonar: 10 Hz); the SITL's sends at this rate")

    def problems(self) -> list[tuple[str, str]]:
        return [("max_range_m", "must be above min_range_m")] if self.max_range_m <= self.min_range_m else []


@dataclass(frozen=True, slots=True, kw_only=True)
class CameraSettings:
    """The down-facing camera: pinhole intrinsics, distortion, rate and mounting (image top = vehicle front)."""

    width_px: int = spec(320, minimum=16, maximum=8192, doc="image width")
    height_px: int = spec(240, minimum=16, maximum=8192, doc="image height")
    fx_px: float = spec(256.0, unit="px", minimum=1.0, maximum=100000.0, doc="focal length along x (64 deg HFOV at 320 px)")
    fy_px: float = spec(256.0, unit="px", minimum=1.0, maximum=100000.0, doc="focal length along y")
    cx_px: float | None = spec(None, unit="px", minimum=0.0, maximum=8192.0, doc="principal point x; null = image centre")
    cy_px: float | None = spec(None, unit="px", minimum=0.0, maximum=8192.0, doc="principal point y; null = image centre")
    distortion: tuple[float, float, float, float, float] = spec((0.0, 0.0, 0.0, 0.0, 0.0), minimum=-10.0, maximum=10.0,
                                                                doc="OpenCV distortion k1, k2, p1, p2, k3")
    rate_hz: float = spec(30.0, unit="Hz", minimum=1.0, maximum=500.0, doc="frame rate")
    mount_yaw_rad: float = spec(0.0, unit="deg", minimum=-180.0, maximum=180.0,
                                doc="rotation of the image about the optical axis: 0 = image top towards the nose")
    calibration_file: str | None = spec(None, doc="an OpenCV calibration file (camera_matrix, distortion_coefficients, "
                                                  "image_width, image_height; YAML or XML, relative to the profile); "
                                                  "it replaces the intrinsics above")

    @property
    def principal_point_px(self) -> tuple[float, float]:
        return (self.cx_px if self.cx_px is not None else (self.width_px - 1) / 2.0,
                self.cy_px if self.cy_px is not None else (self.height_px - 1) / 2.0)


@dataclass(frozen=True, slots=True, kw_only=True)
class FlowSettings:
    """The optical-flow tracker (Shi-Tomasi features, pyramidal Lucas-Kanade)."""

    max_features: int = spec(150, minimum=8, maximum=5000, doc="features tracked at most")
    min_features: int = spec(60, minimum=4, maximum=5000, doc="re-detect when fewer survive")
    feature_quality_norm: float = spec(0.01, unit="0..1", minimum=1e-5, maximum=1.0, doc="Shi-Tomasi quality level")
    min_feature_distance_px: float = spec(8.0, unit="px", minimum=1.0, maximum=500.0, doc="spacing between features")
    window_px: int = spec(21, minimum=5, maximum=101, doc="Lucas-Kanade window size")
    pyramid_levels: int = spec(3, minimum=0, maximum=8, doc="Lucas-Kanade pyramid levels above the full image")
    forward_backward_px: float = spec(0.5, unit="px", minimum=0.01, maximum=20.0,
                                      doc="a track is kept if tracking it back lands this close to its start")
    max_flow_px: float = spec(25.0, unit="px", minimum=1.0, maximum=500.0,
                              doc="largest displacement per frame the tracker follows reliably (the envelope uses it)")
    envelope_margin_norm: float = spec(0.8, unit="0..1", minimum=0.1, maximum=1.0,
                                       doc="fly at most this fraction of the fastest speed the flow can measure")
    low_quality_norm: float = spec(0.2, unit="0..1", minimum=0.0, maximum=1.0,
                                   doc="samples below this quality count as poor (a textureless, dark or blurred floor): "
                                       "not fused, and the envelope slows to low_quality_speed_m_s")
    low_quality_speed_m_s: float = spec(0.3, unit="m/s", minimum=0.05, maximum=10.0,
                                        doc="speed limit while the flow is poor: cross the bad patch slowly")
    lost_timeout_s: float = spec(0.5, unit="s", minimum=0.05, maximum=10.0,
                                 doc="no flow sample at all for this long: hold (speed limit 0)")
    min_height_m: float = spec(0.3, unit="m", minimum=0.0, maximum=100.0,
                               doc="lowest height at which the flow (and the rangefinder) work: the altitude band's floor")
    max_height_m: float = spec(10.0, unit="m", minimum=0.1, maximum=1000.0,
                               doc="highest height for the flow (also capped by estimation.altitude_max_m)")
    lost_land_after_s: float = spec(15.0, unit="s", minimum=0.5, maximum=600.0,
                                    doc="no good flow sample for this long: end the mission and land")

    def problems(self) -> list[tuple[str, str]]:
        out = []
        if self.min_features > self.max_features:
            out.append(("min_features", "must not exceed max_features"))
        if self.min_height_m >= self.max_height_m:
            out.append(("min_height_m", "must be smaller than max_height_m"))
        return out


@dataclass(frozen=True, slots=True, kw_only=True)
class GeofenceSettings:
    """Where the vehicle may fly, around the odometry origin (the take-off point). Missions and position
    targets outside it are rejected; in speed mode the vehicle stops at its edge."""

    radius_m: float = spec(50.0, unit="m", minimum=0.5, maximum=10000.0,
                           doc="largest horizontal distance from the origin")
    max_altitude_m: float = spec(10.0, unit="m", minimum=0.2, maximum=1000.0, doc="highest altitude above the origin")
    min_altitude_m: float = spec(0.3, unit="m", minimum=0.0, maximum=100.0,
                                 doc="lowest altitude above the origin a waypoint or position target may have "
                                     "(landing is a command, not a target)")

    def problems(self) -> list[tuple[str, str]]:
        if self.min_altitude_m >= self.max_altitude_m:
            return [("min_altitude_m", "must be below max_altitude_m")]
        return []


class EndResponse(enum.Enum):
    """How a failure that ends the flight ends it (companion/policy.py)."""

    LAND = "land"   # the autopilot lands where the vehicle is
    HOLD = "hold"   # handed over to the autopilot's own position hold (it needs its own position source)


class BatteryLowResponse(enum.Enum):
    RETURN = "return"   # back to the take-off point at the current height, then land there
    LAND = "land"       # land where the vehicle is
    SLOW = "slow"       # fly on at integrity.degraded_speed_m_s (battery_land_pct still lands)


class GcsSilentResponse(enum.Enum):
    LAND = "land"
    RETURN = "return"
    HOLD = "hold"


class IntegrityCheck(enum.Enum):
    """The integrity monitor's checks (companion/integrity.py), as the reduced envelope names them."""

    LOOP = "loop"
    LINK = "link"
    BATTERY = "battery"
    SOURCES = "sources"
    SENSOR = "sensor"
    FLOW = "flow"
    FINITE = "finite"
    INNOVATIONS = "innovations"
    UNCERTAINTY = "uncertainty"
    PLAUSIBILITY = "plausibility"
    FENCE = "fence"
    BACKLOG = "backlog"


@dataclass(frozen=True, slots=True, kw_only=True)
class EnvelopeReduction:
    """The envelope the vehicle flies in while one check finds something that does not end the flight."""

    check: IntegrityCheck = spec(doc="the integrity check: battery, innovations, backlog (degraded), or any other "
                                     "(untrusted, before integrity.untrusted_land_after_s ends the flight)")
    speed_m_s: float = spec(unit="m/s", minimum=0.0, maximum=50.0, doc="the horizontal speed cap")
    climb_m_s: float | None = spec(None, unit="m/s", minimum=0.0, maximum=50.0,
                                   doc="the vertical speed cap, up and down (null: the envelope's own)")


# By default, while a sensor's innovations are inconsistent with the estimate or the estimator is behind its
# inputs, the vehicle flies at most 0.5 m/s horizontally (the odometry stays trustworthy at low speed) and 0.5 m/s
# vertically (a height in doubt is not chased); a height that is implausible, in the 0.3 s before it ends the
# flight, also holds the vertical speed to 0.3 m/s. Every other finding caps the horizontal speed only
# (degraded_speed_m_s).
DEFAULT_REDUCED_ENVELOPE = (EnvelopeReduction(check=IntegrityCheck.INNOVATIONS, speed_m_s=0.5, climb_m_s=0.5),
                            EnvelopeReduction(check=IntegrityCheck.BACKLOG, speed_m_s=0.5, climb_m_s=0.5),
                            EnvelopeReduction(check=IntegrityCheck.PLAUSIBILITY, speed_m_s=0.5, climb_m_s=0.3))


@dataclass(frozen=True, slots=True, kw_only=True)
class IntegritySettings:
    """The integrity monitor (companion/integrity.py) and its failsafe policy (companion/policy.py)."""

    window_s: float = spec(2.0, unit="s", minimum=0.2, maximum=60.0,
                           doc="the window over which each sensor's innovations are judged")
    min_samples: int = spec(10, minimum=1, maximum=10000, doc="fewer samples of a sensor in the window: no judgement")
    max_gated_norm: float = spec(0.5, unit="0..1", minimum=0.01, maximum=1.0,
                                     doc="a larger share of a sensor's samples rejected by the EKF gate: untrusted")
    max_gated_run_s: float = spec(0.25, unit="s", minimum=0.01, maximum=60.0,
                                  doc="a sensor rejected by the EKF gate this long without a break (going on, or "
                                      "ended by fusing it again: the estimate jumped): untrusted")
    nis_probability: float = spec(0.999, unit="0..1", minimum=0.5, maximum=0.999999,
                                  doc="the windowed mean NIS is above its chi-square bound with 1 - this probability")
    nis_tolerance_x: float = spec(5.0, unit="x", minimum=1.0, maximum=1000.0,
                                doc="times the chi-square bound before a sensor's innovations degrade the verdict "
                                    "(a filter tuned wider or narrower than its sensors is still flyable)")
    max_velocity_std_m_s: float = spec(1.0, unit="m/s", minimum=0.05, maximum=100.0,
                                       doc="a larger horizontal velocity uncertainty: untrusted")
    max_below_ground_m: float = spec(0.5, unit="m", minimum=0.0, maximum=100.0,
                                     doc="an estimated height this far below the take-off point: untrusted")
    ceiling_margin_m: float = spec(2.0, unit="m", minimum=0.0, maximum=1000.0,
                                   doc="an estimated height this far above geofence.max_altitude_m: untrusted")
    max_backlog: int = spec(200, minimum=1, maximum=100000,
                            doc="more telemetry samples waiting for the estimator: degraded")
    max_height_disagreement_m: float = spec(0.5, unit="m", minimum=0.0, maximum=100.0,
                                            doc="the rangefinder and the autopilot's other height (local z or "
                                                "barometer) moved further apart than this: untrusted (0: off; "
                                                "flat ground assumed)")
    max_silence_s: float = spec(0.5, unit="s", minimum=0.05, maximum=60.0,
                                doc="nothing at all from the autopilot this long (its streams run at 10-50 Hz): "
                                    "untrusted, telemetry lost")
    battery_return_pct: float = spec(15.0, unit="%", minimum=0.0, maximum=100.0,
                                     doc="the autopilot's remaining charge below this in flight: on_battery_low (by "
                                         "default the vehicle returns to the take-off point at its height and lands "
                                         "there; PX4's BAT_LOW_THR default; 0: off)")
    battery_land_pct: float = spec(7.0, unit="%", minimum=0.0, maximum=100.0,
                                   doc="the autopilot's remaining charge below this in flight: the flight ends and the "
                                       "vehicle lands (PX4's BAT_CRIT_THR default; 0: off)")
    untrusted_land_after_s: float = spec(0.3, unit="s", minimum=0.0, maximum=60.0,
                                         doc="untrusted this long in flight: the flight ends (on_estimate_untrusted)")
    degraded_speed_m_s: float = spec(0.5, unit="m/s", minimum=0.0, maximum=50.0,
                                     doc="the horizontal speed cap while the verdict is degraded or untrusted, for "
                                         "a check reduced_envelope does not name")
    reduced_envelope: tuple[EnvelopeReduction, ...] = spec(
        DEFAULT_REDUCED_ENVELOPE, doc="per check, the envelope while it finds something (several findings: the smallest of their caps); a "
                "check not named here caps the horizontal speed at degraded_speed_m_s")
    recover_after_s: float = spec(2.0, unit="s", minimum=0.0, maximum=600.0,
                                  doc="after a degraded or untrusted verdict, ok this long before the speed cap lifts")
    on_estimate_untrusted: EndResponse = spec(
        EndResponse.LAND, doc="the estimate untrusted (untrusted_land_after_s, a source missing, the flow lost, a "
                              "sensor fault): land, or hold (hand over to the autopilot's own position hold)")
    on_loop_stalled: EndResponse = spec(EndResponse.LAND, doc="a control cycle later than control.max_lateness_s (the "
                                                              "companion stopped or starved of CPU): land, or hold")
    on_telemetry_lost: EndResponse = spec(EndResponse.LAND, doc="nothing from the autopilot for max_silence_s: land "
                                                                "(asked again until it answers), or hold")
    on_battery_low: BatteryLowResponse = spec(BatteryLowResponse.RETURN,
                                              doc="below battery_return_pct: return (home at this height, then land), "
                                                  "land, or slow (fly on in the reduced envelope)")
    on_left_offboard: EndResponse = spec(EndResponse.LAND,
                                         doc="the vehicle left offboard control (its failsafe, a pilot): land (the "
                                             "autopilot is asked to), or hold (the companion leaves it in that mode)")
    on_gcs_silent: GcsSilentResponse = spec(GcsSilentResponse.LAND,
                                            doc="hovering idle with no ground station heard for --gcs-timeout: land, "
                                                "return, or hold")
    on_stop_requested: EndResponse = spec(EndResponse.LAND,
                                          doc="the flight stopped on request (SIGINT, SIGTERM: Ctrl-C, systemctl "
                                              "stop): land, or hold (hand over to the autopilot's own position "
                                              "hold); companion run --on-stop overrides it")

    def problems(self) -> list[tuple[str, str]]:
        named = [r.check.value for r in self.reduced_envelope]
        twice = sorted({c for c in named if named.count(c) > 1})
        return [("reduced_envelope", f"names {', '.join(twice)} more than once")] if twice else []


@dataclass(frozen=True, slots=True, kw_only=True)
class Profile:
    """Everything vehicle-specific. Load with ``profiles.load_profile``."""

    profile_version: int = spec(minimum=1, maximum=PROFILE_VERSION, doc="schema version of this file")
    name: str = spec(doc="short vehicle name")
    description: str = spec("", doc="free text")
    driver_uri: str = spec("", doc="default connection, e.g. mavlink:udpin:0.0.0.0:14540")
    envelope: Envelope = spec(doc="the paper's configurable parameter set")
    planner: PlannerSettings = spec(PlannerSettings(), doc="trajectory state machine")
    control: ControlSettings = spec(doc="mid-level controller")
    estimation: EstimationSettings = spec(EstimationSettings(), doc="state estimator")
    camera: CameraSettings = spec(CameraSettings(), doc="the down-facing camera")
    rangefinder: RangefinderSettings | None = spec(None, doc="a down-facing rangefinder on its own serial line, for a "
                                                             "vehicle whose autopilot has none (the Pelican); null = "
                                                             "none")
    flow: FlowSettings = spec(FlowSettings(), doc="the optical-flow tracker")
    sim: SimSettings = spec(SimSettings(), doc="the vehicle as simulated by the built-in SITL")
    geofence: GeofenceSettings = spec(GeofenceSettings(), doc="where missions and position targets may go")
    integrity: IntegritySettings = spec(IntegritySettings(), doc="the integrity monitor and the failsafe policy")

    def problems(self) -> list[tuple[str, str]]:
        out = []
        max_accel = GRAVITY_M_S2 * math.tan(self.control.max_tilt_rad)
        for key, value in (("a_xy_max_m_s2", self.envelope.a_xy_max_m_s2), ("a_turn_max_m_s2", self.envelope.a_turn_m_s2)):
            if value > max_accel:
                out.append((f"envelope.{key}", f"{value:g} m/s^2 is more than the tilt limit allows "
                                               f"(g tan({rad_to_deg(self.control.max_tilt_rad):g} deg) = {max_accel:.3g})"))
        if (self.planner.acceleration_lead is AccelerationLead.REFERENCE
                and self.control.speed_reference_tr_s is None):
            out.append(("planner.acceleration_lead", "reference needs control.speed_reference_tr_s: the lead "
                                                     "makes up for that model's lag, and there is none"))
        if self.planner.checkpoint_clearance_m < self.envelope.r_conf_m / 2.0:
            out.append(("planner.checkpoint_clearance_m", "must be at least envelope.r_conf_m / 2, or turns never reach "
                                                          "their waypoint"))
        return out
