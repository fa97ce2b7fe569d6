"""The simulated autopilot: arming, flight modes, take-off, hold, land and the offboard-loss failsafe.

Pure logic (time passed in, no I/O): the SITL server feeds it commands and setpoints decoded from
MAVLink and asks it each tick for the command to the vehicle's attitude loop. It behaves like PX4
OFFBOARD or ArduPilot GUIDED_NOGPS as far as a companion can tell (mavlink-conventions.md 1.2-1.3):

- PX4: SET_ATTITUDE_TARGET is accepted in any mode as proof of life; switching to OFFBOARD is
  refused unless setpoints are fresh; ``thrust`` is collective thrust 0..1.
- ArduPilot: SET_ATTITUDE_TARGET is used only in GUIDED / GUIDED_NOGPS; ``thrust`` is a climb-rate
  demand (0.5 holds altitude, 1 climbs at WPNAV_SPEED_UP, 0 descends at WPNAV_SPEED_DN).
- Both: a quaternion far from unit length or a mixed rate mask is ignored (the vehicle keeps its
  last good setpoint until the timeout); no setpoint for ``offboard_timeout_s`` in OFFBOARD -> the
  autopilot hovers on its own (HOLD), and after ``failsafe_land_after_s`` more it lands.

HOLD, TAKEOFF and LAND use the autopilot's own velocity and altitude hold (as an autopilot with a
flow sensor does); LAND disarms on touchdown.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.geometry import world_to_body_xy, wrap_pi
from drivers.mavlink.conventions import (FlightMode, IGNORE_ATTITUDE, IGNORE_PITCH_RATE, IGNORE_ROLL_RATE,
                                         IGNORE_THROTTLE, IGNORE_YAW_RATE, ardupilot_thrust_to_climb_rate,
                                         quaternion_to_euler)
from profiles.schema import AutopilotKind, SimSettings
from sitl.dynamics import VehicleCommand, VehicleState

HOLD_VELOCITY_GAIN_RAD_PER_M_S = 0.2   # tilt per m/s of horizontal speed in the autopilot's own hold
HOLD_TILT_MAX_RAD = math.radians(20.0)
ALTITUDE_GAIN_PER_S = 1.0              # m/s of climb per m of altitude error
YAW_GAIN_PER_S = 2.0                   # yaw-rate per rad of error towards the quaternion's yaw
DEFAULT_TAKEOFF_ALTITUDE_M = 2.5


@dataclass
class AttitudeSetpoint:
    roll_rad: float
    pitch_rad: float
    yaw_rad: float | None
    yaw_rate_rad_s: float
    thrust_norm: float | None       # PX4
    velocity_down_m_s: float | None  # ArduPilot climb-rate semantics
    stamp_s: float


class Refused(Exception):
    """A command the autopilot refuses; the message goes back in the COMMAND_ACK / STATUSTEXT."""


class SimAutopilot:
    def __init__(self, sim: SimSettings):
        self.sim = sim
        self.armed = False
        self.mode = FlightMode.STANDBY
        self.setpoint: AttitudeSetpoint | None = None
        self.failsafe = False
        self.failsafe_since_s: float | None = None
        self.takeoff_altitude_m = DEFAULT_TAKEOFF_ALTITUDE_M
        self.hold_down_m = 0.0
        self.offboard_entered_s = 0.0
        self.events: list[str] = []   # text for STATUSTEXT, drained by the server
        self.rejected_setpoints = 0

    # ---- inputs --------------------------------------------------------------------------------
    def accepts_setpoints(self) -> bool:
        if self.sim.autopilot is AutopilotKind.PX4:
            return True  # proof of life in any mode
        return self.mode in (FlightMode.OFFBOARD, FlightMode.HOLD, FlightMode.TAKEOFF) and not self.failsafe

    def set_attitude_target(self, type_mask: int, q, yaw_rate_rad_s: float, thrust: float, now_s: float) -> bool:
        """Decode one SET_ATTITUDE_TARGET; returns whether it was accepted."""
        if not self.accepts_setpoints():
            return False
        rates = type_mask & (IGNORE_ROLL_RATE | IGNORE_PITCH_RATE | IGNORE_YAW_RATE)
        invalid = (type_mask & IGNORE_ATTITUDE or type_mask & IGNORE_THROTTLE
                   or (self.sim.autopilot is AutopilotKind.ARDUPILOT and rates not in (0, 7)))
        try:
            roll, pitch, yaw = quaternion_to_euler(q)
        except ValueError:
            invalid = True
        if invalid or not math.isfinite(thrust):
            self.rejected_setpoints += 1
            return False
        yaw_ff = 0.0 if type_mask & IGNORE_YAW_RATE else yaw_rate_rad_s
        if not math.isfinite(yaw_ff):
            yaw_ff = 0.0
        if self.sim.autopilot is AutopilotKind.PX4:
            self.setpoint = AttitudeSetpoint(roll, pitch, yaw, yaw_ff, max(0.0, min(1.0, thrust)), None, now_s)
        else:
            vd = ardupilot_thrust_to_climb_rate(thrust, self.sim.climb_speed_up_m_s, self.sim.climb_speed_down_m_s)
            self.setpoint = AttitudeSetpoint(roll, pitch, yaw, yaw_ff, None, vd, now_s)
        return True

    def setpoint_fresh(self, now_s: float) -> bool:
        return self.setpoint is not None and now_s - self.setpoint.stamp_s <= self.sim.offboard_timeout_s

    def arm(self, arm: bool, truth: VehicleState, force: bool = False) -> None:
        if arm:
            if self.armed:
                return
            if not truth.landed and not force:
                raise Refused("arming refused: not on the ground")
            self.armed = True
            self.events.append("Armed")
            return
        if not truth.landed and not force:
            raise Refused("disarming refused: in the air (use land, or force)")
        self.armed = False
        self.events.append("Disarmed")

    def set_mode(self, mode: FlightMode, truth: VehicleState, now_s: float) -> None:
        if mode is FlightMode.OFFBOARD:
            if self.sim.autopilot is AutopilotKind.PX4 and not self.setpoint_fresh(now_s):
                raise Refused("OFFBOARD refused: no recent attitude setpoints (stream them first)")
            self.offboard_entered_s = now_s
            self.failsafe, self.failsafe_since_s = False, None
        if mode is FlightMode.TAKEOFF:
            self.takeoff(self.takeoff_altitude_m, truth)
            return
        if mode is FlightMode.HOLD:
            self.hold_down_m = float(truth.position_ned_m[2])
        if mode is not self.mode:
            self.events.append(f"Mode {mode.value}")
        self.mode = mode
        if mode is not FlightMode.OFFBOARD:
            self.failsafe = False if mode is not FlightMode.LAND else self.failsafe

    def takeoff(self, altitude_m: float, truth: VehicleState) -> None:
        if not self.armed:
            raise Refused("take-off refused: not armed")
        if not (math.isfinite(altitude_m) and 0.3 <= altitude_m <= 100.0):
            raise Refused(f"take-off refused: altitude {altitude_m} m out of 0.3..100 m")
        self.takeoff_altitude_m = altitude_m
        self.hold_down_m = -altitude_m
        self.mode = FlightMode.TAKEOFF
        self.events.append(f"Taking off to {altitude_m:.1f} m")

    def land(self) -> None:
        self.mode = FlightMode.LAND
        self.events.append("Landing")

    # ---- each tick -----------------------------------------------------------------------------
    def command(self, truth: VehicleState, now_s: float) -> VehicleCommand:
        """The command to the attitude loop now; runs the failsafe and the automatic modes."""
        if not self.armed:
            return VehicleCommand(0.0, 0.0, 0.0, thrust_norm=0.0)
        if self.mode is FlightMode.OFFBOARD:
            # The timeout runs from the last setpoint, or from the mode change if none came since.
            last = max(self.setpoint.stamp_s if self.setpoint is not None else -math.inf, self.offboard_entered_s)
            if now_s - last > self.sim.offboard_timeout_s:
                self.failsafe, self.failsafe_since_s = True, now_s
                self.hold_down_m = float(truth.position_ned_m[2])
                self.mode = FlightMode.HOLD
                self.events.append(f"Failsafe: no offboard setpoint for {self.sim.offboard_timeout_s:g} s, holding")
            elif self.setpoint is None or self.setpoint.stamp_s < self.offboard_entered_s - self.sim.offboard_timeout_s:
                return self._hold_xy(truth, 0.0)  # ArduPilot entered GUIDED_NOGPS before any setpoint: hold
            else:
                sp = self.setpoint
                yaw_rate = sp.yaw_rate_rad_s
                if sp.yaw_rad is not None:
                    yaw_rate += YAW_GAIN_PER_S * wrap_pi(sp.yaw_rad - truth.yaw_rad)
                return VehicleCommand(sp.roll_rad, sp.pitch_rad, yaw_rate, velocity_down_m_s=sp.velocity_down_m_s,
                                      thrust_norm=sp.thrust_norm)
        if self.failsafe and self.mode is FlightMode.HOLD and now_s - self.failsafe_since_s >= self.sim.failsafe_land_after_s:
            self.land()
            self.events.append("Failsafe: landing")
        if self.mode is FlightMode.LAND:
            if truth.landed:
                self.armed = False
                self.events.append("Landed, disarmed")
                return VehicleCommand(0.0, 0.0, 0.0, thrust_norm=0.0)
            return self._hold_xy(truth, self.sim.land_speed_m_s)
        if self.mode is FlightMode.TAKEOFF:
            if truth.position_ned_m[2] <= self.hold_down_m + 0.1:
                self.mode = FlightMode.HOLD
                self.events.append("Take-off complete, holding")
            climb = min(self.sim.takeoff_speed_m_s, ALTITUDE_GAIN_PER_S * (truth.position_ned_m[2] - self.hold_down_m) + 0.2)
            return self._hold_xy(truth, -max(climb, 0.0))
        if self.mode is FlightMode.HOLD:
            error = self.hold_down_m - truth.position_ned_m[2]
            return self._hold_xy(truth, max(-1.0, min(1.0, ALTITUDE_GAIN_PER_S * error)))
        # STANDBY while armed: idle on the ground, hold altitude if somehow in the air
        if truth.landed:
            return VehicleCommand(0.0, 0.0, 0.0, thrust_norm=0.1)
        return self._hold_xy(truth, 0.0)

    def _hold_xy(self, truth: VehicleState, velocity_down_m_s: float) -> VehicleCommand:
        """Level the vehicle against its horizontal velocity (the autopilot's own velocity hold)."""
        vn, ve = float(truth.velocity_ned_m_s[0]), float(truth.velocity_ned_m_s[1])
        forward, right = world_to_body_xy(-HOLD_VELOCITY_GAIN_RAD_PER_M_S * vn, -HOLD_VELOCITY_GAIN_RAD_PER_M_S * ve,
                                          truth.yaw_rad)
        clamp = lambda v: max(-HOLD_TILT_MAX_RAD, min(HOLD_TILT_MAX_RAD, v))  # noqa: E731
        return VehicleCommand(clamp(right), clamp(-forward), 0.0, velocity_down_m_s=velocity_down_m_s)
