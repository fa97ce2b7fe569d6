"""Which telemetry samples go into the EKF, by the profile's odometry source; when each quantity was fused.

Clock-free and I/O-free: the application's estimator node and the log replays call ``fuse`` with
the samples a driver publishes. The odometry source (``estimation.odometry_source``, or ``--odometry``):

- ``vehicle``: the vehicle's own horizontal velocity (ODOMETRY, LOCAL_POSITION_NED velocity, the
  AR.Drone's navdata), no position: the paper's setting, dead reckoning on odometry;
- ``vehicle-position``: the vehicle's own position estimate (when the autopilot has one: GPS, or its
  own flow and rangefinder), fused as a measurement; its velocity is not fused beside it: both come
  from the same estimator, and in the recorded PX4 session its velocity was 0.3 m/s rms off the truth
  while its position stayed within 0.21 m (fusing both: 1.1 m rms, position alone: 0.23 m rms,
  docs/results.md); the companion's EKF derives the velocity;
- ``flow``: the companion's camera flow only; the vehicle's velocity and position are ignored. A flow sample
  below ``flow.low_quality_norm`` is not fused (its noise is widened 1 / quality above it).

While the vehicle says it is landed, a body-frame velocity sample (the camera's flow, the AR.Drone's navdata) is
replaced by the ground's velocity, zero (a zero-velocity update, as PX4's EKF2 makes at rest). A world-frame one
(ODOMETRY, LOCAL_POSITION_NED) comes from the autopilot's own estimator, which holds its vehicle on the ground
itself (EKF2's zero-velocity update, EKF3's constant-position mode without aiding), and is fused as it is.

Attitude and altitude are fused whatever the source. The estimator starts at the odometry origin on
the first attitude sample. ``fused_s[quantity]`` is the stamp of the last sample of that quantity
the EKF accepted, ``offered_s`` the last one offered (accepted or not), and ``rejected[quantity]``
why the last one was refused: the monitor that refuses to fly blind reads them.
"""

from __future__ import annotations

import math

from companion.estimation.estimator import Estimator
from companion.messages import (AltitudeSample, AttitudeSample, BodyVelocitySample, PositionNeSample, Quantity,
                                VelocityNedSample)

ODOMETRY_SOURCES = ("vehicle", "vehicle-position", "flow")
ATTITUDE, ALTITUDE, VELOCITY, POSITION = Quantity.ALL


class SampleFusion:
    def __init__(self, profile, odometry: str):
        if odometry not in ODOMETRY_SOURCES:
            raise ValueError(f"odometry must be one of {', '.join(ODOMETRY_SOURCES)}, got {odometry!r}")
        self.profile, self.odometry = profile, odometry
        self.estimator: Estimator | None = None
        self.attitude: AttitudeSample | None = None
        self.fused_s: dict[str, float] = {}
        self.offered_s: dict[str, float] = {}
        self.rejected: dict[str, str] = {}
        self.sources: dict[str, str] = {}   # quantity -> source of the last fused sample

    def wanted(self, sample) -> str | None:
        """The quantity ``sample`` measures, or None when this odometry source does not use it."""
        if isinstance(sample, AttitudeSample):
            return ATTITUDE
        if isinstance(sample, AltitudeSample):
            return ALTITUDE
        if isinstance(sample, (BodyVelocitySample, VelocityNedSample)):
            wanted = {"vehicle": sample.source != "flow", "flow": sample.source == "flow", "vehicle-position": False}
            return VELOCITY if wanted[self.odometry] else None
        if isinstance(sample, PositionNeSample):
            return POSITION if self.odometry == "vehicle-position" else None
        return None

    def fuse(self, sample) -> None:
        """Fuse one sample (ValueError, ArithmeticError or LinAlgError from the EKF propagate)."""
        quantity = self.wanted(sample)
        if quantity is None:
            return
        e = self.profile.estimation
        refused = None   # why the sample is not offered to the EKF at all (else its gate's rejection, if any)
        if quantity == ATTITUDE:
            self.attitude = sample
            if self.estimator is None:
                self.estimator = Estimator.from_profile(self.profile, sample.stamp_s, yaw_rad=sample.yaw_rad)
            self.estimator.predict_to(sample.stamp_s, sample.yaw_rate_rad_s)
            rejection = self.estimator.fuse_attitude(sample.roll_rad, sample.pitch_rad, sample.stamp_s)
            self.estimator.fuse_yaw(sample.yaw_rad, sample.stamp_s)
        elif self.estimator is None:
            return
        elif quantity == ALTITUDE:
            std = sample.std_m if sample.std_m is not None else e.altitude_std_m
            rejection = self.estimator.fuse_altitude(sample.altitude_m, sample.stamp_s, max(std / e.altitude_std_m, 1.0))
        elif quantity == POSITION:
            std = sample.std_m if sample.std_m is not None else e.position_std_m
            rejection = self.estimator.fuse_position_ne(sample.north_m, sample.east_m, sample.stamp_s,
                                                        max(std / e.position_std_m, 1.0))
        elif isinstance(sample, VelocityNedSample):
            std = sample.std_m_s if sample.std_m_s is not None else e.body_velocity_std_m_s
            rejection = self.estimator.fuse_velocity_ned(sample.north_m_s, sample.east_m_s, sample.stamp_s,
                                                         max(std / e.body_velocity_std_m_s, 1.0))
        elif self.estimator.landed:
            # held by the ground (the vehicle says it is landed): its velocity is zero, whatever a raw sensor reads
            # (a zero-velocity update; the camera a few centimetres off the floor reads nothing). Without it the
            # velocity's uncertainty grew on the ground unmeasured (the flow there is poor: not fused), and the
            # first good flow sample after lift-off moved the estimate 0.6 m through the position-velocity
            # correlation (the flown square on flow: d_mean 0.37 m on truth for 0.08)
            rejection = self.estimator.fuse_velocity_ned(0.0, 0.0, sample.stamp_s)
        elif sample.source == "flow" and sample.quality_norm < self.profile.flow.low_quality_norm:
            # poor flow is not fused (as PX4's EKF2_OF_QMIN): over a textureless floor it reads the vehicle near
            # still, and fused with its noise widened 1 / quality it pulled the estimate from 1.9 to 0.25 m/s within
            # 0.6 s while the vehicle flew on at 1.9 (the odometry envelope, braking to 0.3 m/s on the estimate,
            # then did not brake it); the estimate dead-reckons on the attitude until the flow is good again
            rejection = None
            refused = (f"not fused: quality {sample.quality_norm:.2f} below flow.low_quality_norm "
                       f"{self.profile.flow.low_quality_norm:g}")
        else:
            std = sample.std_m_s if sample.std_m_s is not None else e.body_velocity_std_m_s
            scale = max(std / e.body_velocity_std_m_s, 1.0) / max(sample.quality_norm, 0.05)
            rejection = self.estimator.fuse_body_velocity(sample.forward_m_s, sample.right_m_s, sample.stamp_s, scale)
        self.offered_s[quantity] = sample.stamp_s
        if refused is None and rejection is None:
            self.fused_s[quantity] = sample.stamp_s
            self.sources[quantity] = sample.source
            self.rejected.pop(quantity, None)
        else:
            why = refused if refused is not None else f"rejected: {rejection.value}"
            self.rejected[quantity] = f"{sample.source} {_describe(sample)} {why}"

    def age_s(self, quantity: str, now_s: float) -> float:
        """Seconds since the last accepted sample of ``quantity`` (inf if none yet)."""
        stamp = self.fused_s.get(quantity)
        return math.inf if stamp is None else now_s - stamp


def _describe(sample) -> str:
    if isinstance(sample, AltitudeSample):
        return f"height {sample.altitude_m:.2f} m"
    if isinstance(sample, PositionNeSample):
        return f"position ({sample.north_m:.2f}, {sample.east_m:.2f}) m"
    if isinstance(sample, VelocityNedSample):
        return f"velocity ({sample.north_m_s:.2f}, {sample.east_m_s:.2f}) m/s"
    if isinstance(sample, BodyVelocitySample):
        return f"velocity ({sample.forward_m_s:.2f}, {sample.right_m_s:.2f}) m/s"
    return type(sample).__name__
