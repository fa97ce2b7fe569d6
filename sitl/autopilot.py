"""The simulated autopilot: arming, flight modes, take-off, hold, land and the setpoint-loss behaviour.

Pure logic (time passed in, no I/O): the SITL server feeds it commands and setpoints decoded from
MAVLink and asks it each tick for the command to the vehicle's attitude loop. Everything that
differs between autopilots is the ``Personality`` (``sitl/personalities/``), built from recordings of
the real ones; this module only applies it:

- boot: time since power-on (``boot_s``) decides what is initialised; a warm start begins well after
  every boot milestone, a cold start at power-on (arming refused for ~23 s on ArduPilot);
- arming: refused during boot (ArduPilot's timed texts), in modes it cannot arm in (ArduPilot LAND),
  or while a PX4 arming check blocks the current mode (no local position, no offboard signal);
- modes: ArduPilot refuses GUIDED until its EKF has a position; PX4 refuses OFFBOARD until
  setpoints are fresh and AUTO modes until it has a local position;
- SET_ATTITUDE_TARGET: ArduPilot uses it only in guided modes, thrust as a climb rate (0.5 holds);
  PX4 takes it in any mode as proof of life, thrust as raw collective thrust, used in OFFBOARD;
- setpoints stop: ArduPilot after GUID_TIMEOUT levels and holds its climb rate at 0, silently, in
  the same mode; PX4 after COM_OF_LOSS_T (+0.118 s) runs COM_OBL_RC_ACT (default: Position mode);
- after a landing: ArduPilot stays in LAND, PX4 shows the mode last commanded (OFFBOARD); both
  disarm on the ground a personality-given time after touchdown, and after ~10 s armed idle.

Its own estimator (for the hold modes) is the truth: what the companion receives of it, with the
errors of the scenario, is the server's job. Refusal texts go out through ``texts`` (STATUSTEXT) or
``events`` (PX4 EVENT), drained by the server.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

from companion.geometry import world_to_body_xy, wrap_pi
from drivers.mavlink.conventions import (AP_MODE_TEXT, FlightMode, IGNORE_ATTITUDE, IGNORE_PITCH_RATE,
                                         IGNORE_ROLL_RATE, IGNORE_THROTTLE, IGNORE_YAW_RATE,
                                         ardupilot_thrust_to_climb_rate, mavlink, mode_to_custom, quaternion_to_euler)
from drivers.mavlink.px4_events import ERROR_LEVEL, catalog
from sitl.dynamics import VehicleCommand, VehicleState
from sitl.personalities import px4 as px4_data
from sitl.personalities.base import Personality, PositionSource, Reporting, ThrustField

HOLD_VELOCITY_GAIN_RAD_PER_M_S = 0.2   # tilt per m/s of horizontal speed in the autopilot's own hold
HOLD_POSITION_GAIN_PER_S = 0.5         # m/s of velocity reference per m of position error (position hold)
HOLD_TILT_MAX_RAD = math.radians(20.0)
ALTITUDE_GAIN_PER_S = 1.0              # m/s of climb per m of altitude error
YAW_GAIN_PER_S = 2.0                   # yaw-rate per rad of error towards the quaternion's yaw
IDLE_THRUST_NORM = 0.1                 # armed, spinning, on the ground
WARM_BOOT_S = 120.0                    # a warm start: every boot milestone of either personality has passed
CRITICAL, WARNING, INFO = mavlink.MAV_SEVERITY_CRITICAL, mavlink.MAV_SEVERITY_WARNING, mavlink.MAV_SEVERITY_INFO


@dataclass
class AttitudeSetpoint:
    roll_rad: float
    pitch_rad: float
    yaw_rad: float | None
    yaw_rate_rad_s: float
    thrust_norm: float | None       # raw thrust (PX4, ArduPilot with GUID_OPTIONS bit 3)
    velocity_down_m_s: float | None  # ArduPilot climb-rate semantics
    stamp_s: float


class Refused(Exception):
    """A command the autopilot refuses: the MAV_RESULT and the autopilot's text (STATUSTEXT or event)."""

    def __init__(self, text: str, result: int = mavlink.MAV_RESULT_DENIED):
        super().__init__(text)
        self.result = result


@dataclass
class SimAutopilot:
    personality: Personality
    sim: object                                  # profiles.schema.SimSettings (climb rates, hover thrust)
    position_source: PositionSource = PositionSource.GPS
    boot_offset_s: float = WARM_BOOT_S
    params: dict[str, float] = field(default_factory=dict)
    armed: bool = False
    mode: FlightMode | None = None
    user_mode: FlightMode | None = None          # PX4: the mode last commanded (shown again after a landing)
    setpoint: AttitudeSetpoint | None = None
    offboard_entered_s: float = 0.0
    failsafe: str | None = None                  # what the setpoint-loss failsafe is doing, if active
    hold_point_ned_m: tuple | None = None
    takeoff_target_down_m: float = 0.0
    takeoff_altitude_m: float = 2.5
    armed_at_s: float = 0.0
    took_off: bool = False                       # since arming
    touchdown_s: float | None = None
    rejected_setpoints: int = 0
    texts: list = field(default_factory=list)    # (severity, text) for STATUSTEXT
    events: list = field(default_factory=list)   # (event name, log_levels, argument bytes) for PX4 EVENT
    log: list = field(default_factory=list)      # lines for the SITL's own log
    _glitch_pending: bool = False                # ArduPilot: a mode set before "ready" falls back at ready
    _airborne: bool = False

    def __post_init__(self) -> None:
        p = self.personality
        self.params = {**p.parameters, **self.params}
        self.mode = self.user_mode = p.boot_mode
        if self.position_source not in p.position_s and self.position_source is not PositionSource.NONE:
            raise ValueError(f"the {p.name} personality has no recording with position source "
                             f"{self.position_source.value}; use one of "
                             f"{', '.join(s.value for s in p.position_s)} or none")

    # ---- time since power-on ---------------------------------------------------------------------
    def boot_s(self, now_s: float) -> float:
        return now_s + self.boot_offset_s

    def ready(self, now_s: float) -> bool:
        return self.boot_s(now_s) >= self.personality.ready_s

    def position_valid(self, now_s: float) -> bool:
        start = self.personality.position_s.get(self.position_source)
        return start is not None and self.boot_s(now_s) >= start

    def origin_set(self, now_s: float) -> bool:
        start = self.personality.origin_s.get(self.position_source)
        return start is not None and self.boot_s(now_s) >= start

    def baro_offset_m(self, now_s: float) -> float:
        """What the barometric altitude reads on the ground: AMSL once there is an origin (PX4: from boot)."""
        p = self.personality
        return p.ground_amsl_m if (p.baro_amsl_before_origin or self.origin_set(now_s)) else 0.0

    @property
    def setpoint_timeout_s(self) -> float:
        return max(float(self.params[self.personality.setpoint_timeout_param]), 0.1)  # GUID_TIMEOUT floor 0.1

    def setpoint_fresh(self, now_s: float) -> bool:
        return self.setpoint is not None and now_s - self.setpoint.stamp_s <= self.setpoint_timeout_s

    # ---- saying no ---------------------------------------------------------------------------------
    def _say(self, severity: int, text: str) -> None:
        self.texts.append((severity, text))
        self.log.append(text)

    def _mode_name(self, mode: FlightMode) -> str:
        return AP_MODE_TEXT.get(mode_to_custom(self.personality.mav_autopilot, mode), mode.value)

    def failing_checks(self, now_s: float) -> list[tuple[str, int, bytes]]:
        """PX4: the arming checks failing now (event name, log levels, recorded arguments)."""
        boot = self.boot_s(now_s)
        failing = {"always": True, "no_attitude": boot < self.personality.ready_s,
                   "no_position": not (self.position_valid(now_s) and boot >= self.personality.arming_ok_s),
                   "no_offboard_signal": not self.setpoint_fresh(now_s)}
        return [(name, levels, args) for name, levels, args, when in px4_data.ARMING_CHECKS if failing[when]]

    def _px4_blocking(self, now_s: float, mode: FlightMode) -> list[str]:
        """PX4: the failing error-level checks whose mode set includes ``mode``."""
        bit = catalog().mode_group_bit(mode_to_custom(self.personality.mav_autopilot, mode))
        names = []
        for name, levels, args, in self.failing_checks(now_s):
            if levels & 0x0F <= ERROR_LEVEL and bit is not None and int.from_bytes(args[:4], "little") & bit:
                names.append(name)
        return names

    # ---- commands ----------------------------------------------------------------------------------
    def arm(self, arm: bool, truth: VehicleState, now_s: float, force: bool = False) -> None:
        p = self.personality
        if not arm:
            if not truth.landed and not force:
                raise Refused("disarming refused: in the air (use land, or force)")
            self._disarm("Disarming motors")
            return
        if self.armed:
            return
        if not force:
            if not truth.landed:
                raise Refused("Arm: not on the ground", mavlink.MAV_RESULT_FAILED)
            if p.reporting is Reporting.STATUSTEXT:
                boot = self.boot_s(now_s)
                if boot < p.arming_ok_s:
                    current = [entry for entry in p.arming_refusals if entry.start_s <= boot][-1]
                    for text in current.texts:
                        self._say(CRITICAL, text)
                    raise Refused("; ".join(current.texts), mavlink.MAV_RESULT_FAILED)
                if self.mode in p.not_armable_text:
                    self._say(CRITICAL, p.not_armable_text[self.mode])
                    raise Refused(p.not_armable_text[self.mode], mavlink.MAV_RESULT_FAILED)
            elif self._px4_blocking(now_s, self.mode):
                raise Refused(", ".join(self._px4_blocking(now_s, self.mode)), mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
        self.armed, self.armed_at_s, self.took_off, self.touchdown_s = True, now_s, False, None
        self.log.append("Arming motors")
        if p.reporting is Reporting.STATUSTEXT:
            self._say(INFO, "Arming motors")
        else:
            self.events.append(px4_data.ARMED_EVENT)

    def _disarm(self, why: str) -> None:
        if not self.armed:
            return
        self.armed = False
        self.failsafe = None
        self.log.append(why)
        if self.personality.reporting is Reporting.STATUSTEXT:
            self._say(INFO, "Disarming motors")
        if self.personality.mode_after_landing == "user" and self.user_mode is not None:
            self.mode = self.user_mode

    def set_mode(self, mode: FlightMode, truth: VehicleState, now_s: float) -> None:
        p = self.personality
        if mode is FlightMode.TAKEOFF:
            self.takeoff(math.nan, truth, now_s)
            return
        if not self.ready(now_s) and p.mode_before_ready_reverts:
            self._glitch_pending = True   # ArduPilot: accepted, then STABILIZE again at "ArduPilot Ready"
        elif mode in p.modes_needing_position and not self.position_valid(now_s):
            if p.mode_refused_text is not None:
                text = p.mode_refused_text.format(mode=self._mode_name(mode))
                self._say(WARNING, text)
                raise Refused(text, mavlink.MAV_RESULT_FAILED)
            raise Refused(f"{mode.value}: no valid local position estimate", mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
        if mode is FlightMode.OFFBOARD and p.reporting is Reporting.EVENTS and self._px4_blocking(now_s, mode):
            raise Refused("no offboard signal", mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
        self._enter(mode, truth, now_s)
        self.user_mode = mode

    def _enter(self, mode: FlightMode, truth: VehicleState, now_s: float) -> None:
        if mode is FlightMode.OFFBOARD:
            self.offboard_entered_s = now_s
        if mode in (FlightMode.HOLD, FlightMode.POSITION):
            self.hold_point_ned_m = tuple(float(v) for v in truth.position_ned_m)
        if mode is not self.mode:
            self.log.append(f"mode {mode.value}")
        self.mode, self.failsafe = mode, None

    def takeoff(self, altitude_m: float, truth: VehicleState, now_s: float) -> None:
        p = self.personality
        if not self.armed:
            raise Refused("take-off refused: not armed", mavlink.MAV_RESULT_FAILED)
        if p.takeoff_altitude_param is not None and not math.isfinite(altitude_m):
            altitude_m = float(self.params[p.takeoff_altitude_param])   # PX4: NaN = the minimum take-off altitude
        if not math.isfinite(altitude_m):
            raise Refused("take-off refused: no altitude given", mavlink.MAV_RESULT_FAILED)
        if not 0.3 <= altitude_m <= 100.0:
            raise Refused(f"take-off refused: altitude {altitude_m:g} m out of 0.3..100 m", mavlink.MAV_RESULT_FAILED)
        if p.reporting is Reporting.STATUSTEXT and self.mode not in (FlightMode.HOLD, FlightMode.TAKEOFF):
            raise Refused(f"take-off refused in {self._mode_name(self.mode)}", mavlink.MAV_RESULT_FAILED)
        if not self.position_valid(now_s):
            raise Refused("take-off refused: no position estimate", mavlink.MAV_RESULT_FAILED)
        self.takeoff_altitude_m = altitude_m
        self.takeoff_target_down_m = float(truth.position_ned_m[2]) - altitude_m
        self.hold_point_ned_m = tuple(float(v) for v in truth.position_ned_m)
        self.took_off = True
        if p.reporting is Reporting.EVENTS:
            self.events.append((*px4_data.TAKEOFF_ALTITUDE_EVENT, struct.pack("<f", altitude_m)))
            self.mode = FlightMode.TAKEOFF
        else:
            self.mode = FlightMode.TAKEOFF   # shown as GUIDED (the same custom mode)
        self.log.append(f"taking off to {altitude_m:.1f} m")

    def land(self, truth: VehicleState, now_s: float) -> None:
        """MAV_CMD_NAV_LAND (PX4 answers "Landing at current position")."""
        if self.personality.reporting is Reporting.EVENTS and self.mode is not FlightMode.LAND:
            self.events.append(px4_data.LANDING_EVENT)
        self._enter(FlightMode.LAND, truth, now_s)

    def set_attitude_target(self, type_mask: int, q, yaw_rate_rad_s: float, thrust: float, now_s: float) -> bool:
        """Decode one SET_ATTITUDE_TARGET; returns whether it was accepted."""
        p = self.personality
        if p.setpoints_only_in is not None and (self.mode not in p.setpoints_only_in or self.failsafe):
            return False
        rates = type_mask & (IGNORE_ROLL_RATE | IGNORE_PITCH_RATE | IGNORE_YAW_RATE)
        invalid = (type_mask & IGNORE_ATTITUDE or type_mask & IGNORE_THROTTLE
                   or (p.reporting is Reporting.STATUSTEXT and rates not in (0, 7)))
        try:
            roll, pitch, yaw = quaternion_to_euler(q)
        except ValueError:
            invalid = True
        if invalid or not math.isfinite(thrust):
            self.rejected_setpoints += 1
            return False
        yaw_ff = 0.0 if type_mask & IGNORE_YAW_RATE or not math.isfinite(yaw_rate_rad_s) else yaw_rate_rad_s
        raw_thrust = p.thrust is ThrustField.RAW or int(self.params.get("GUID_OPTIONS", 0)) & 8
        if raw_thrust:
            self.setpoint = AttitudeSetpoint(roll, pitch, yaw, yaw_ff, max(0.0, min(1.0, thrust)), None, now_s)
        else:
            vd = ardupilot_thrust_to_climb_rate(thrust, self.params["WPNAV_SPEED_UP"] / 100.0,
                                                self.params["WPNAV_SPEED_DN"] / 100.0)
            self.setpoint = AttitudeSetpoint(roll, pitch, yaw, yaw_ff, None, vd, now_s)
        return True

    # ---- each tick ---------------------------------------------------------------------------------
    def command(self, truth: VehicleState, now_s: float) -> VehicleCommand:
        """The command to the attitude loop now; runs the boot glitch, the failsafes and the automatic modes."""
        p = self.personality
        if self._glitch_pending and self.ready(now_s):
            self._glitch_pending = False
            self.mode = self.user_mode = p.boot_mode
        if not self.armed:
            return VehicleCommand(0.0, 0.0, 0.0, thrust_norm=0.0)
        if truth.landed:
            self._airborne = False
            return self._on_ground(truth, now_s)
        if self.touchdown_s is None and self.mode is FlightMode.TAKEOFF and not self._airborne:
            if p.reporting is Reporting.EVENTS:
                self.events.append(px4_data.TAKEOFF_DETECTED_EVENT)
        self._airborne, self.touchdown_s = True, None
        if self.mode is FlightMode.OFFBOARD:
            return self._offboard(truth, now_s)
        if self.mode is FlightMode.LAND:
            return self._hold(truth, p.land_speed_m_s, None)
        if self.mode is FlightMode.TAKEOFF:
            error = truth.position_ned_m[2] - self.takeoff_target_down_m
            if error <= p.takeoff_done_within_m:
                self.mode = FlightMode.HOLD
                self.hold_point_ned_m = (self.hold_point_ned_m[0], self.hold_point_ned_m[1],
                                         float(truth.position_ned_m[2]))
                self.log.append("take-off complete, holding")
                return self._hold(truth, 0.0, self.hold_point_ned_m)
            climb = min(p.takeoff_speed_m_s, ALTITUDE_GAIN_PER_S * error + 0.2)
            return self._hold(truth, -max(climb, 0.0), self.hold_point_ned_m)
        if self.mode in (FlightMode.HOLD, FlightMode.POSITION) and self.hold_point_ned_m is not None:
            error = self.hold_point_ned_m[2] - truth.position_ned_m[2]
            return self._hold(truth, max(-1.0, min(1.0, ALTITUDE_GAIN_PER_S * error)), self.hold_point_ned_m)
        if self.failsafe == "altitude":
            return VehicleCommand(0.0, 0.0, 0.0, velocity_down_m_s=0.0)
        return self._hold(truth, 0.0, None)   # STANDBY (STABILIZE) in the air: level, hold the climb rate

    def _on_ground(self, truth: VehicleState, now_s: float) -> VehicleCommand:
        p = self.personality
        if now_s - self.armed_at_s < p.spool_up_s:
            return VehicleCommand(0.0, 0.0, 0.0, thrust_norm=0.0)   # motors still spooling up
        if self.took_off and self.mode is not FlightMode.TAKEOFF:
            if self.touchdown_s is None:
                self.touchdown_s = now_s
                if p.reporting is Reporting.EVENTS:
                    self.events.append(px4_data.LANDED_EVENT)
            if now_s - self.touchdown_s >= p.disarm_after_landing_s:
                if p.reporting is Reporting.EVENTS:
                    self.events.append(px4_data.DISARMED_LANDING_EVENT)
                self._disarm("landed, disarmed")
            return VehicleCommand(0.0, 0.0, 0.0, thrust_norm=0.0)
        if not self.took_off and now_s - self.armed_at_s >= p.auto_disarm_s:
            self._disarm(f"armed on the ground for {p.auto_disarm_s:g} s without a take-off: disarmed")
            return VehicleCommand(0.0, 0.0, 0.0, thrust_norm=0.0)
        if self.mode is FlightMode.TAKEOFF:
            return self._hold(truth, -p.takeoff_speed_m_s, self.hold_point_ned_m)
        if self.mode is FlightMode.OFFBOARD and self.setpoint_fresh(now_s):
            sp = self.setpoint
            self.took_off = self.took_off or (sp.thrust_norm or 0.0) > self.sim.hover_thrust_norm or \
                (sp.velocity_down_m_s or 0.0) < 0.0   # ArduPilot: a climb demand while armed takes off
            return VehicleCommand(sp.roll_rad, sp.pitch_rad, 0.0, velocity_down_m_s=sp.velocity_down_m_s,
                                  thrust_norm=sp.thrust_norm)
        return VehicleCommand(0.0, 0.0, 0.0, thrust_norm=IDLE_THRUST_NORM)

    def _offboard(self, truth: VehicleState, now_s: float) -> VehicleCommand:
        p = self.personality
        last = max(self.setpoint.stamp_s if self.setpoint is not None else -math.inf, self.offboard_entered_s)
        if now_s - last > self.setpoint_timeout_s:
            if p.reporting is Reporting.STATUSTEXT:   # GUID_TIMEOUT: level, climb 0, same mode, silent
                return VehicleCommand(0.0, 0.0, 0.0, velocity_down_m_s=0.0)
            if now_s - last > self.setpoint_timeout_s + p.failsafe_after_timeout_s:
                return self._offboard_loss(truth, now_s)
        if self.setpoint is None or self.setpoint.stamp_s < self.offboard_entered_s - self.setpoint_timeout_s:
            return self._hold(truth, 0.0, None)  # entered before any setpoint: hold
        sp = self.setpoint
        yaw_rate = sp.yaw_rate_rad_s
        if sp.yaw_rad is not None:
            yaw_rate += YAW_GAIN_PER_S * wrap_pi(sp.yaw_rad - truth.yaw_rad)
        return VehicleCommand(sp.roll_rad, sp.pitch_rad, yaw_rate, velocity_down_m_s=sp.velocity_down_m_s,
                              thrust_norm=sp.thrust_norm)

    def _offboard_loss(self, truth: VehicleState, now_s: float) -> VehicleCommand:
        """PX4: COM_OBL_RC_ACT, announced by "Failsafe activated, triggering <action>"."""
        action = int(self.params.get("COM_OBL_RC_ACT", 0))
        event_action, what = px4_data.OFFBOARD_LOSS_ACTIONS.get(action, (7, "land"))
        self.events.append((*px4_data.FAILSAFE_EVENT, (0x00060000).to_bytes(4, "little") + bytes([event_action])))
        self.log.append(f"offboard lost for {self.setpoint_timeout_s:g} s: failsafe {what} (COM_OBL_RC_ACT {action})")
        if what in ("position", "hold", "return") and self.position_valid(now_s):
            self._enter(FlightMode.POSITION if what == "position" else FlightMode.HOLD, truth, now_s)
        elif what in ("terminate", "disarm"):
            self._disarm("failsafe: disarmed")
        elif what == "altitude" or what == "stabilized":
            self._enter(FlightMode.STANDBY, truth, now_s)
            self.failsafe = "altitude"
            return VehicleCommand(0.0, 0.0, 0.0, velocity_down_m_s=0.0)
        else:
            self._enter(FlightMode.LAND, truth, now_s)
        self.failsafe = what
        return self.command(truth, now_s)

    def _hold(self, truth: VehicleState, velocity_down_m_s: float, point) -> VehicleCommand:
        """The autopilot's own hold: level against its velocity, or fly back to ``point`` (position hold)."""
        vn, ve = float(truth.velocity_ned_m_s[0]), float(truth.velocity_ned_m_s[1])
        ref_n = ref_e = 0.0
        if point is not None:
            ref_n = HOLD_POSITION_GAIN_PER_S * (point[0] - float(truth.position_ned_m[0]))
            ref_e = HOLD_POSITION_GAIN_PER_S * (point[1] - float(truth.position_ned_m[1]))
            norm = math.hypot(ref_n, ref_e)
            if norm > 1.0:
                ref_n, ref_e = ref_n / norm, ref_e / norm
        forward, right = world_to_body_xy(HOLD_VELOCITY_GAIN_RAD_PER_M_S * (ref_n - vn),
                                          HOLD_VELOCITY_GAIN_RAD_PER_M_S * (ref_e - ve), truth.yaw_rad)
        clamp = lambda v: max(-HOLD_TILT_MAX_RAD, min(HOLD_TILT_MAX_RAD, v))  # noqa: E731
        return VehicleCommand(clamp(right), clamp(-forward), 0.0, velocity_down_m_s=velocity_down_m_s)
