"""Autopilot telemetry -> the companion's typed samples, from what real autopilots send (sans-IO).

The same decoder runs in the MAVLink driver and in the replay tests on the recorded ArduCopter and
PX4 sessions (``tests/data/*/README.md`` say what each sent), so what is learnt from the real logs
is what flies.

Per quantity, in order of preference:

- **attitude**: ATTITUDE.
- **height above the take-off ground** (``AltitudeSample``): DISTANCE_SENSOR facing down
  (orientation PITCH_270) within its own min/max range, tilt-corrected; else the autopilot's local
  position z (ODOMETRY in LOCAL_NED, else LOCAL_POSITION_NED) minus its value on the ground; else
  HIGHRES_IMU.pressure_alt minus its value on the ground. Both autopilots send pressure_alt **above
  mean sea level** once they have an origin (ArduCopter 584.09 m at its SITL home, 0 before the
  origin is set; PX4 32.4 m on the ground), and both send local z relative to their EKF origin, not
  the ground (PX4 reads +0.47 m on the ground before arming). So neither is ever used as a height,
  only as a difference from a **ground reference** taken while the vehicle is landed: the reference
  follows the readings while landed (a jump there, e.g. ArduPilot's origin being set, moves it) and
  is frozen at take-off. Without a ground reference (the companion started in the air) they give
  no height at all. In flight, a jump of more than ``JUMP_M`` between two readings (a changed
  origin, an EKF reset) invalidates the source until landed again, instead of reading as a climb.
- **horizontal velocity** (``BodyVelocitySample`` or ``VelocityNedSample``): ODOMETRY in the frame
  its ``child_frame_id`` declares (BODY_FRD: rotated into the heading frame with the measured roll
  and pitch; LOCAL_NED: world frame, as PX4 sends it); else LOCAL_POSITION_NED vx, vy (ArduPilot has
  no ODOMETRY). ODOMETRY quality -1 (failed) is dropped; the velocity covariance, when given, is the
  sample's noise.
- **horizontal position** (``PositionNeSample``): ODOMETRY with frame_id LOCAL_NED and a finite
  position, else LOCAL_POSITION_NED x, y, minus their value on the ground.

An estimator status (ArduPilot EKF_STATUS_REPORT, PX4 ESTIMATOR_STATUS) that says the autopilot's
horizontal velocity or position is not valid (or that it is in constant-position mode) stops those
samples until it says they are valid again.

Nothing here raises on a malformed message: a field that is not finite drops the sample.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass, field

from companion.estimation.models.mm_altitude import altitude_from_range
from companion.geometry import frd_to_heading_frame
from companion.messages import (AltitudeSample, AttitudeSample, BodyVelocitySample, PositionNeSample, Quantity,
                                VelocityNedSample)
from drivers.mavlink.conventions import mavlink

RATE_WINDOW_S = 2.0        # message rates are counted over this window
ANGLE_LIMIT_RAD = math.pi + 1e-3   # ATTITUDE's angles are -pi..pi (a float32 pi is 9e-8 above math.pi)
MAX_BODY_RATE_RAD_S = 35.0  # 2000 deg/s: the full scale of a flight controller's gyro (ICM-20602, BMI088)
FRESH_S = 0.5              # a source that sent nothing for this long gives way to the next one
JUMP_M = 5.0               # a reference-based reading that moves this much between two samples has jumped
GROUND_FILTER_S = 1.0      # time constant of the ground reference while landed
BARO_STD_M = 0.3           # barometric height noise (m); PX4's pressure_alt rms is ~0.1 m, drift dominates
LOCAL_Z_STD_M = 0.15       # the autopilot's fused height (LOCAL_POSITION_NED z): its vertical rms was 0.02-0.05 m
HIGHRES_IMU_PRESSURE_ALT = 1 << 11   # HIGHRES_IMU_UPDATED_PRESSURE_ALT (fields_updated bit)

# ESTIMATOR_STATUS_FLAGS (common.xml); EKF_STATUS_REPORT.flags uses the same bits (EKF_STATUS_FLAGS)
VELOCITY_HORIZ, POS_HORIZ_REL, POS_HORIZ_ABS, POS_VERT_ABS, POS_VERT_AGL, CONST_POS_MODE = 2, 8, 16, 32, 64, 128


# The messages each quantity can come from, in order of preference (see the module docstring)
CANDIDATES = {Quantity.ATTITUDE: ("ATTITUDE",),
              Quantity.ALTITUDE: ("DISTANCE_SENSOR", "ODOMETRY", "LOCAL_POSITION_NED", "HIGHRES_IMU"),
              Quantity.VELOCITY: ("ODOMETRY", "LOCAL_POSITION_NED"),
              Quantity.POSITION: ("ODOMETRY", "LOCAL_POSITION_NED")}


class HeightAgreement:
    """The rangefinder's height against the other height the autopilot gives (its local z, else its barometer):
    how far their difference has moved from its usual offset. The offset follows the difference slowly
    (``OFFSET_TAU_S``: barometer drift, another ground reference) while the two agree within
    ``FOLLOW_M``, and stands still while they do not: a stuck rangefinder over a sinking vehicle, or a
    barometer gone wrong, grows the disagreement until the integrity monitor calls it (flat ground assumed:
    a step in the floor under the rangefinder is a disagreement too)."""

    OFFSET_TAU_S = 10.0
    FOLLOW_M = 0.3
    SMOOTH_TAU_S = 0.15   # the difference is low-passed first: a barometer's 0.1 m noise falls to ~0.03 m
    STUCK_S = 0.5         # the same reading, to the centimetre, this long ...
    STUCK_MOVED_M = 0.15  # ... while the other height (low-passed) moved this much within STUCK_WINDOW_S:
    STUCK_WINDOW_S = 1.0  # a rate of 0.15 m/s or more, which a barometer's drift (cm/s) never reaches
    RANGE_EDGE_M = 0.02   # readings this close to the sensor's minimum or maximum are saturated, not live

    def __init__(self) -> None:
        self.other_m: float | None = None
        self.other_s: float | None = None
        self.range_s: float | None = None
        self.offset_m: float | None = None
        self.difference_m: float | None = None
        self.disagreement_m = 0.0
        self.other_smooth_m: float | None = None
        self._reading: float | None = None            # the raw reading and since when it has not changed
        self._same_since_s: float | None = None
        self._others: collections.deque = collections.deque()   # (time, low-passed other height), STUCK_WINDOW_S
        self.stuck: str | None = None

    def other(self, height_m: float, now_s: float) -> None:
        if self.other_smooth_m is None or self.other_s is None:
            self.other_smooth_m = height_m
        else:
            a = 1.0 - math.exp(-max(now_s - self.other_s, 0.0) / self.SMOOTH_TAU_S)
            self.other_smooth_m += a * (height_m - self.other_smooth_m)
        self.other_m, self.other_s = height_m, now_s
        self._others.append((now_s, self.other_smooth_m))
        while self._others and self._others[0][0] < now_s - self.STUCK_WINDOW_S:
            self._others.popleft()

    def live(self) -> None:
        """A reading that cannot be a stuck one arrived (out of range, or at the range's edge)."""
        self._reading = self._same_since_s = self.stuck = None

    def rangefinder(self, height_m: float, now_s: float, reading_m: float | None = None) -> None:
        if self.other_s is None or now_s - self.other_s > FRESH_S:
            return
        self._stuck_check(height_m if reading_m is None else reading_m, now_s)
        raw = height_m - self.other_m
        if self.offset_m is None:
            self.offset_m = self.difference_m = raw
        dt = max(now_s - self.range_s, 0.0) if self.range_s is not None else 0.0
        self.difference_m += (1.0 - math.exp(-dt / self.SMOOTH_TAU_S)) * (raw - self.difference_m)
        off = self.difference_m - self.offset_m
        if abs(off) <= self.FOLLOW_M:
            self.offset_m += (1.0 - math.exp(-dt / self.OFFSET_TAU_S)) * off
        self.range_s, self.disagreement_m = now_s, abs(self.difference_m - self.offset_m)

    def _stuck_check(self, reading_m: float, now_s: float) -> None:
        """A reading that stays the same to the centimetre (a live one has noise) while the other height moves
        at 0.15 m/s or more."""
        if self._reading is None or abs(reading_m - self._reading) >= 0.005:
            self._reading, self._same_since_s, self.stuck = reading_m, now_s, None
            return
        same_s = now_s - self._same_since_s
        since = max(self._same_since_s, now_s - self.STUCK_WINDOW_S)
        then = next((h for t, h in self._others if t >= since), self.other_smooth_m)
        moved_m = abs(self.other_smooth_m - then)
        if same_s >= self.STUCK_S and moved_m >= self.STUCK_MOVED_M:
            self.stuck = (f"the rangefinder has read {reading_m:.2f} m for {same_s:.1f} s while the other height "
                          f"moved {moved_m:.2f} m: stuck")

    def stuck_now(self, now_s: float) -> str | None:
        """Why the rangefinder looks stuck (None: it does not, or it is silent)."""
        return self.stuck if self.range_s is not None and now_s - self.range_s <= FRESH_S else None

    def value(self, now_s: float) -> float | None:
        """The disagreement (m) while both heights are fresh; None otherwise."""
        if self.range_s is None or self.other_s is None or max(now_s - self.range_s, now_s - self.other_s) > FRESH_S:
            return None
        return self.disagreement_m


@dataclass
class GroundReference:
    """A reading's value on the ground: follows the readings while landed, frozen in flight."""

    value: float | None = None
    jumped: str | None = None     # why the source is unusable until the next landing
    last: float | None = None
    last_s: float | None = None
    fixed_after_takeoff: bool = False   # horizontal position: the companion's origin is where it first took off
    flown: bool = False

    def update(self, reading: float, now_s: float, on_ground: bool) -> float | None:
        """The reading minus the reference (None while there is no usable reference). ``on_ground``:
        the vehicle stands on the ground, not taking off: the reference follows the reading (for a
        ``fixed_after_takeoff`` reference only until the first take-off)."""
        previous, self.last = self.last, reading
        dt = now_s - self.last_s if self.last_s is not None else None
        self.last_s = now_s
        if not on_ground and self.value is not None:
            self.flown = True
        if on_ground and not (self.fixed_after_takeoff and self.flown):
            self.jumped = None
            if self.value is None or abs(reading - self.value) > JUMP_M:
                self.value = reading
            else:
                self.value += (reading - self.value) * min(1.0, (dt or 0.0) / GROUND_FILTER_S)
            return reading - self.value
        if self.value is None or self.jumped is not None:
            return None
        if previous is not None and abs(reading - previous) > JUMP_M:
            self.jumped = f"jumped by {reading - previous:+.2f} m between two readings in flight"
            return None
        return reading - self.value

    def problem(self) -> str | None:
        if self.jumped:
            return self.jumped
        if self.value is None:
            return "no ground reference (the vehicle was not seen landed and disarmed)"
        return None

    def shift(self, delta: float) -> None:
        """The source's origin moved by ``delta`` (an estimator reset): keep heights continuous."""
        if self.value is not None:
            self.value += delta
        if self.last is not None:
            self.last += delta


@dataclass
class StreamMeter:
    """When each message type was last seen, and its rate over the last RATE_WINDOW_S."""

    seen: dict[str, collections.deque] = field(default_factory=dict)

    def saw(self, kind: str, now_s: float) -> None:
        stamps = self.seen.setdefault(kind, collections.deque())
        stamps.append(now_s)
        while stamps and now_s - stamps[0] > RATE_WINDOW_S:
            stamps.popleft()

    def last_s(self, kind: str) -> float | None:
        stamps = self.seen.get(kind)
        return stamps[-1] if stamps else None

    def fresh(self, kind: str, now_s: float, max_age_s: float = FRESH_S) -> bool:
        last = self.last_s(kind)
        return last is not None and now_s - last <= max_age_s

    def rate_hz(self, kind: str, now_s: float) -> float:
        stamps = self.seen.get(kind)
        if not stamps or now_s - stamps[-1] > RATE_WINDOW_S:
            return 0.0
        recent = [t for t in stamps if now_s - t <= RATE_WINDOW_S]
        if len(recent) < 2:
            return 0.0
        return (len(recent) - 1) / max(recent[-1] - recent[0], 1e-6)


def _finite(*values) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


def _std_from_variance(variance) -> float | None:
    return math.sqrt(variance) if _finite(variance) and variance > 0.0 else None


class Telemetry:
    """Decodes autopilot messages (only the autopilot's: the caller filters by component) into samples,
    and remembers where each quantity came from. ``handle(msg, now_s)`` returns the samples a message
    gives (possibly none)."""

    def __init__(self) -> None:
        self.meter = StreamMeter()
        self.attitude: AttitudeSample | None = None
        self.altitude_m: float | None = None
        self.altitude_source: str | None = None
        self.range_m: float | None = None
        self.range_valid_s: float | None = None
        self.baro = GroundReference()
        self.local_z = GroundReference()
        self.local_n = GroundReference(fixed_after_takeoff=True)
        self.local_e = GroundReference(fixed_after_takeoff=True)
        self.height_check = HeightAgreement()
        self.estimator_flags: int | None = None
        self.odometry_reset: int | None = None
        self.unsupported_frames: collections.Counter = collections.Counter()
        self.used: dict[str, str] = {}          # quantity -> the message its last sample came from
        self.landed: bool | None = None         # unknown until EXTENDED_SYS_STATE says
        self.armed: bool | None = None          # unknown until the autopilot's HEARTBEAT says

    # ---- ground references --------------------------------------------------------------------
    @property
    def _references(self) -> tuple[GroundReference, ...]:
        return self.baro, self.local_z, self.local_n, self.local_e

    @property
    def on_ground(self) -> bool:
        """Landed (EXTENDED_SYS_STATE ON_GROUND) and disarmed (HEARTBEAT): the ground references follow
        the readings. Arming freezes them (the take-off is about to start), disarming releases them."""
        return self.landed is True and self.armed is False

    # ---- validity -------------------------------------------------------------------------------
    def _estimator_says(self, needed: int) -> bool:
        flags = self.estimator_flags
        return flags is None or (flags & needed != 0 and not flags & CONST_POS_MODE)

    def _odometry_local(self, now_s: float) -> bool:
        """ODOMETRY in LOCAL_NED is arriving: LOCAL_POSITION_NED (the same estimate, PX4) is not used too."""
        return self.meter.fresh("ODOMETRY/local", now_s)

    # ---- decoding -----------------------------------------------------------------------------
    def handle(self, msg, now_s: float) -> list:
        kind = msg.get_type()
        self.meter.saw(kind, now_s)
        handler = getattr(self, "_on_" + kind.lower(), None)
        if handler is None:
            return []
        try:
            return handler(msg, now_s)
        except (ValueError, TypeError, ArithmeticError):
            return []  # a malformed field: no sample (the message is counted as seen)

    def _on_attitude(self, msg, now_s: float) -> list:
        if not _finite(msg.roll, msg.pitch, msg.yaw, msg.rollspeed, msg.pitchspeed, msg.yawspeed):
            return []
        if not (abs(msg.roll) <= ANGLE_LIMIT_RAD and abs(msg.pitch) <= math.pi / 2 + 1e-3 and abs(msg.yaw) <= ANGLE_LIMIT_RAD
                and max(abs(msg.rollspeed), abs(msg.pitchspeed), abs(msg.yawspeed)) <= MAX_BODY_RATE_RAD_S):
            return []   # beyond the angles' ranges (Euler angles: pitch within +/- pi/2) or any gyro's full scale
        self.attitude = AttitudeSample(stamp_s=now_s, roll_rad=msg.roll, pitch_rad=msg.pitch, yaw_rad=msg.yaw,
                                       roll_rate_rad_s=msg.rollspeed, pitch_rate_rad_s=msg.pitchspeed,
                                       yaw_rate_rad_s=msg.yawspeed, vehicle_time_s=msg.time_boot_ms / 1000.0)
        self.used[Quantity.ATTITUDE] = "ATTITUDE"
        return [self.attitude]

    def _altitude(self, height_m: float, now_s: float, std_m: float | None, source: str, message: str) -> list:
        self.altitude_m, self.altitude_source = height_m, source
        self.used[Quantity.ALTITUDE] = message
        return [AltitudeSample(stamp_s=now_s, altitude_m=height_m, std_m=std_m, source=source)]

    def _range_fresh(self, now_s: float) -> bool:
        return self.range_valid_s is not None and now_s - self.range_valid_s <= FRESH_S

    def _on_distance_sensor(self, msg, now_s: float) -> list:
        if msg.orientation != mavlink.MAV_SENSOR_ROTATION_PITCH_270:
            return []
        distance = msg.current_distance / 100.0
        low, high = msg.min_distance / 100.0, msg.max_distance / 100.0
        if not low + HeightAgreement.RANGE_EDGE_M < distance < high - HeightAgreement.RANGE_EDGE_M:
            self.height_check.live()   # out of range or saturated: alive, and no reading to judge
        if not low <= distance <= high or self.attitude is None:
            self.range_m = None
            return []
        self.range_m, self.range_valid_s = distance, now_s
        self.meter.saw("DISTANCE_SENSOR/valid", now_s)
        height = altitude_from_range(distance, self.attitude.roll_rad, self.attitude.pitch_rad)
        if not self.on_ground:
            self.height_check.rangefinder(height, now_s, distance)
        return self._altitude(height, now_s, None, "rangefinder", "DISTANCE_SENSOR")

    def _on_highres_imu(self, msg, now_s: float) -> list:
        if not msg.fields_updated & HIGHRES_IMU_PRESSURE_ALT or not _finite(msg.pressure_alt):
            return []  # PX4 sets the bit in some samples only (fields_updated 7167, 6719, 511, 63)
        height = self.baro.update(float(msg.pressure_alt), now_s, self.on_ground)
        self.meter.saw("HIGHRES_IMU/pressure_alt", now_s)
        if height is not None and not self.meter.fresh("local_z", now_s):
            self.height_check.other(height, now_s)
        if height is None or self._range_fresh(now_s) or self.meter.fresh("local_z", now_s):
            return []
        return self._altitude(height, now_s, BARO_STD_M, "baro", "HIGHRES_IMU")

    def _local(self, x, y, z, vx, vy, now_s: float, message: str, velocity_std: float | None,
               position_std: float | None) -> list:
        """Samples from the autopilot's local position estimate (LOCAL_POSITION_NED or ODOMETRY LOCAL_NED)."""
        out = []
        flags = self.estimator_flags
        if _finite(z) and (flags is None or flags & (POS_VERT_ABS | POS_VERT_AGL)):   # its height is valid
            height = self.local_z.update(-float(z), now_s, self.on_ground)
            if height is not None:
                self.meter.saw("local_z", now_s)
                self.height_check.other(height, now_s)
                if not self._range_fresh(now_s):
                    out += self._altitude(height, now_s, LOCAL_Z_STD_M, "autopilot", message)
        if _finite(vx, vy) and self._estimator_says(VELOCITY_HORIZ):
            self.used[Quantity.VELOCITY] = message
            out.append(VelocityNedSample(stamp_s=now_s, north_m_s=float(vx), east_m_s=float(vy), std_m_s=velocity_std,
                                         source=message))
        if _finite(x, y) and self._estimator_says(POS_HORIZ_REL | POS_HORIZ_ABS):
            north = self.local_n.update(float(x), now_s, self.on_ground)
            east = self.local_e.update(float(y), now_s, self.on_ground)
            if north is not None and east is not None:
                self.used[Quantity.POSITION] = message
                out.append(PositionNeSample(stamp_s=now_s, north_m=north, east_m=east, std_m=position_std,
                                            source=message))
        return out

    def _on_local_position_ned(self, msg, now_s: float) -> list:
        if self._odometry_local(now_s):
            return []
        return self._local(msg.x, msg.y, msg.z, msg.vx, msg.vy, now_s, "LOCAL_POSITION_NED", None, None)

    def _on_odometry(self, msg, now_s: float) -> list:
        if msg.quality < 0:  # -1: "odometry has failed" (common.xml)
            return []
        if msg.reset_counter != self.odometry_reset and self.odometry_reset is not None:
            self._on_estimator_reset(msg)
        self.odometry_reset = msg.reset_counter
        velocity_std = _std_from_variance(msg.velocity_covariance[0])
        child = msg.child_frame_id
        if child == mavlink.MAV_FRAME_LOCAL_NED:  # PX4: velocity in the world frame
            self.meter.saw("ODOMETRY/local", now_s)
            position_std = _std_from_variance(msg.pose_covariance[0]) if msg.frame_id == mavlink.MAV_FRAME_LOCAL_NED \
                else None
            x, y, z = (msg.x, msg.y, msg.z) if msg.frame_id == mavlink.MAV_FRAME_LOCAL_NED else (math.nan,) * 3
            return self._local(x, y, z, msg.vx, msg.vy, now_s, "ODOMETRY", velocity_std, position_std)
        if child == mavlink.MAV_FRAME_BODY_FRD:
            if self.attitude is None or not _finite(msg.vx, msg.vy, msg.vz):
                return []
            forward, right, _ = frd_to_heading_frame((msg.vx, msg.vy, msg.vz), self.attitude.roll_rad,
                                                     self.attitude.pitch_rad)
            quality = msg.quality / 100.0 if 0 < msg.quality <= 100 else 1.0
            self.used[Quantity.VELOCITY] = "ODOMETRY"
            return [BodyVelocitySample(stamp_s=now_s, forward_m_s=forward, right_m_s=right, std_m_s=velocity_std,
                                       quality_norm=quality, source="ODOMETRY")]
        self.unsupported_frames[(msg.frame_id, child)] += 1
        return []

    def _on_estimator_reset(self, msg) -> None:
        """PX4's reset_counter moved: the estimate jumped; the references move with it (no false climb)."""
        for ref, value in ((self.local_z, -msg.z), (self.local_n, msg.x), (self.local_e, msg.y)):
            if ref.last is not None and _finite(value):
                ref.shift(float(value) - ref.last)

    def _on_heartbeat(self, msg, now_s: float) -> list:
        self.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        return []

    def _on_extended_sys_state(self, msg, now_s: float) -> list:
        self.landed = msg.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
        return []

    def _on_ekf_status_report(self, msg, now_s: float) -> list:
        self.estimator_flags = int(msg.flags)
        return []

    def _on_estimator_status(self, msg, now_s: float) -> list:
        self.estimator_flags = int(msg.flags)
        return []

    # ---- what is in use -----------------------------------------------------------------------
    def source(self, quantity: str, now_s: float) -> tuple[str, float] | None:
        """The message the quantity currently comes from and its rate, or None when nothing fresh gives it."""
        message = self.used.get(quantity)
        if message is None:
            return None
        last = {"DISTANCE_SENSOR": "DISTANCE_SENSOR/valid", "HIGHRES_IMU": "HIGHRES_IMU/pressure_alt"}.get(message, message)
        if not self.meter.fresh(last, now_s, 2 * FRESH_S):
            return None
        return message, self.meter.rate_hz(last, now_s)

    def why_not(self, message: str, quantity: str, now_s: float) -> str:
        """Why ``message``, which arrives, gives no usable ``quantity`` (for error messages)."""
        if message == "DISTANCE_SENSOR":
            return "no reading facing down within its range" if self.range_m is None else "out of date"
        if message == "HIGHRES_IMU":
            if not self.meter.fresh("HIGHRES_IMU/pressure_alt", now_s):
                return "no pressure altitude in it (fields_updated)"
            return self.baro.problem() or "a fresher source is used"
        if message == "ODOMETRY" and self.unsupported_frames:
            frames = ", ".join(f"frame {f}/child {c}" for f, c in self.unsupported_frames)
            return f"in a frame the driver does not take ({frames})"
        if not self._estimator_says(VELOCITY_HORIZ if quantity == Quantity.VELOCITY else POS_HORIZ_REL | POS_HORIZ_ABS):
            return f"the autopilot's estimator status says it is not valid (flags {self.estimator_flags:#x})"
        if quantity == Quantity.ALTITUDE:
            return self.local_z.problem() or "a fresher source is used"
        return "not usable"

    def unusable(self, quantity: str) -> str | None:
        """Why a quantity's reference-based sources cannot be used now (a jump in flight, no reference)."""
        if quantity != Quantity.ALTITUDE:
            return None
        reasons = []
        for name, ref in (("HIGHRES_IMU.pressure_alt", self.baro), ("local position z", self.local_z)):
            if ref.jumped:
                reasons.append(f"{name} {ref.jumped}")
            elif ref.value is None and ref.last is not None:
                reasons.append(f"{name} has no ground reference (not seen while landed)")
        return "; ".join(reasons) or None
