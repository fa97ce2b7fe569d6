"""MAVLink conventions shared by the MAVLink driver and the SITL's autopilot endpoint (one place).

- Frames: MAVLink's local frame is NED and its body frame FRD, the same as inside companion, so
  positions and velocities cross unchanged; attitude quaternions are (w, x, y, z) rotating
  LOCAL_NED into BODY_FRD (ZYX Euler angles roll, pitch, yaw).
- Flight modes: PX4 packs (main mode, sub mode) into ``custom_mode``; ArduPilot Copter numbers its modes.
- SET_ATTITUDE_TARGET thrust: PX4 takes normalised collective thrust; ArduPilot (without
  GUID_OPTIONS bit 3) takes a climb-rate demand where 0.5 holds altitude (mavlink-conventions.md 1.3).
"""

from __future__ import annotations

import enum
import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # superset of common; what MAVProxy speaks

COMPANION_COMPONENT_ID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
AUTOPILOT_COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1         # 1

# SET_ATTITUDE_TARGET type_mask bits
IGNORE_ROLL_RATE, IGNORE_PITCH_RATE, IGNORE_YAW_RATE = 1, 2, 4
IGNORE_THROTTLE, IGNORE_ATTITUDE = 64, 128


class FlightMode(enum.Enum):
    """The autopilot modes companion uses, whatever the autopilot calls them."""

    STANDBY = "standby"     # on the ground / manual; nothing automatic
    TAKEOFF = "takeoff"     # the autopilot climbs to a take-off altitude
    HOLD = "hold"           # the autopilot hovers on its own (level, altitude and velocity hold)
    OFFBOARD = "offboard"   # attitude + thrust targets from the companion (PX4 OFFBOARD, AP GUIDED_NOGPS)
    LAND = "land"           # the autopilot descends and disarms on touchdown
    POSITION = "position"   # a pilot's position-hold mode (PX4 POSCTL, AP LOITER): PX4's default offboard-loss mode


# PX4: custom_mode = main << 16 | sub << 24 (px4_custom_mode.h)
PX4_MAIN_POSCTL, PX4_MAIN_AUTO, PX4_MAIN_OFFBOARD, PX4_MAIN_STABILIZED = 3, 4, 6, 7
PX4_AUTO_TAKEOFF, PX4_AUTO_LOITER, PX4_AUTO_LAND = 2, 3, 6
_PX4_MODES = {FlightMode.STANDBY: (PX4_MAIN_STABILIZED, 0), FlightMode.TAKEOFF: (PX4_MAIN_AUTO, PX4_AUTO_TAKEOFF),
              FlightMode.HOLD: (PX4_MAIN_AUTO, PX4_AUTO_LOITER), FlightMode.OFFBOARD: (PX4_MAIN_OFFBOARD, 0),
              FlightMode.LAND: (PX4_MAIN_AUTO, PX4_AUTO_LAND), FlightMode.POSITION: (PX4_MAIN_POSCTL, 0)}
# ArduPilot Copter mode numbers (ArduCopter/mode.h). GUIDED takes off and holds; GUIDED_NOGPS flies attitude.
AP_STABILIZE, AP_GUIDED, AP_LOITER, AP_LAND, AP_GUIDED_NOGPS = 0, 4, 5, 9, 20
_AP_MODES = {FlightMode.STANDBY: AP_STABILIZE, FlightMode.TAKEOFF: AP_GUIDED, FlightMode.HOLD: AP_GUIDED,
             FlightMode.OFFBOARD: AP_GUIDED_NOGPS, FlightMode.LAND: AP_LAND, FlightMode.POSITION: AP_LOITER}
_AP_MODE_NAMES = {AP_STABILIZE: FlightMode.STANDBY, AP_GUIDED: FlightMode.HOLD, AP_LAND: FlightMode.LAND,
                  AP_GUIDED_NOGPS: FlightMode.OFFBOARD, AP_LOITER: FlightMode.POSITION}
AP_MODE_TEXT = {AP_STABILIZE: "STABILIZE", AP_GUIDED: "GUIDED", AP_LOITER: "LOITER", AP_LAND: "LAND",
                AP_GUIDED_NOGPS: "GUIDED_NOGPS"}   # the names ArduPilot's own messages use


def px4_custom_mode(mode: FlightMode) -> int:
    main, sub = _PX4_MODES[mode]
    return (main << 16) | (sub << 24)


def mode_to_custom(autopilot: int, mode: FlightMode) -> int:
    """The ``custom_mode`` value for ``mode`` on an autopilot (MAV_AUTOPILOT_PX4 or ARDUPILOTMEGA)."""
    return px4_custom_mode(mode) if autopilot == mavlink.MAV_AUTOPILOT_PX4 else _AP_MODES[mode]


def mode_from_custom(autopilot: int, custom_mode: int) -> FlightMode | None:
    """The FlightMode a heartbeat's ``custom_mode`` means, or None for modes companion does not use."""
    if autopilot == mavlink.MAV_AUTOPILOT_PX4:
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        for mode, (m, s) in _PX4_MODES.items():
            if m == main and (s == sub or m != PX4_MAIN_AUTO):
                return mode
        return None
    return _AP_MODE_NAMES.get(custom_mode)


def set_mode_params(autopilot: int, mode: FlightMode) -> tuple[float, float, float]:
    """MAV_CMD_DO_SET_MODE params 1-3 for ``mode``."""
    base = float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
    if autopilot == mavlink.MAV_AUTOPILOT_PX4:
        main, sub = _PX4_MODES[mode]
        return base, float(main), float(sub)
    return base, float(_AP_MODES[mode]), 0.0


def custom_from_set_mode_params(autopilot: int, param2: float, param3: float) -> int:
    """The ``custom_mode`` a MAV_CMD_DO_SET_MODE asks for (a NaN sub mode is 0: NaN means "unset")."""
    main = int(param2) if math.isfinite(param2) else 0
    sub = int(param3) if math.isfinite(param3) else 0
    if autopilot == mavlink.MAV_AUTOPILOT_PX4:
        return (main << 16) | (sub << 24)
    return main


def euler_to_quaternion(roll_rad: float, pitch_rad: float, yaw_rad: float) -> tuple[float, float, float, float]:
    """ZYX Euler angles -> (w, x, y, z), the rotation from local NED to body FRD."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def quaternion_to_euler(q) -> tuple[float, float, float]:
    """(w, x, y, z) -> (roll, pitch, yaw) in rad. Raises ValueError for a quaternion far from unit length."""
    w, x, y, z = (float(v) for v in q)
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(norm) or abs(norm - 1.0) > 1e-3:  # ArduPilot's tolerance; PX4 normalises
        raise ValueError(f"quaternion {tuple(q)} is not unit length (norm {norm:.6g})")
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def climb_rate_to_ardupilot_thrust(velocity_down_m_s: float, speed_up_m_s: float, speed_down_m_s: float) -> float:
    """ArduPilot GUIDED_NOGPS: thrust 0.5 holds, 1.0 climbs at WPNAV_SPEED_UP, 0.0 descends at WPNAV_SPEED_DN."""
    if velocity_down_m_s <= 0.0:
        return min(1.0, 0.5 + 0.5 * (-velocity_down_m_s) / speed_up_m_s)
    return max(0.0, 0.5 - 0.5 * velocity_down_m_s / speed_down_m_s)


def ardupilot_thrust_to_climb_rate(thrust: float, speed_up_m_s: float, speed_down_m_s: float) -> float:
    """Inverse of :func:`climb_rate_to_ardupilot_thrust`: thrust field -> down velocity (m/s)."""
    thrust = max(0.0, min(1.0, thrust))
    if thrust >= 0.5:
        return -(thrust - 0.5) * 2.0 * speed_up_m_s
    return (0.5 - thrust) * 2.0 * speed_down_m_s


_statustext_id = 0


def statustexts(severity: int, text: str) -> list:
    """STATUSTEXT messages for ``text``: one if it fits in 50 bytes, else MAVLink 2 chunks sharing an id."""
    global _statustext_id
    data = text.encode()
    if len(data) <= 50:
        return [mavlink.MAVLink_statustext_message(severity, data)]
    _statustext_id = _statustext_id % 65535 + 1
    return [mavlink.MAVLink_statustext_message(severity, data[i:i + 50], _statustext_id, k)
            for k, i in enumerate(range(0, len(data), 50))]
