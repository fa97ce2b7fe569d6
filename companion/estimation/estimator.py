"""The estimator stage: EKF state + measurement models built from a profile. Thin and clock-free.

Time is passed in (``stamp_s``); each ``fuse_*`` call first predicts to the measurement's stamp. A
measurement stamped in the past (an optical-flow velocity is the mean over the last frame interval and
arrives after the frame's processing: 20-40 ms old) is compared with the filter's own prediction at that
stamp, not now: its innovation is ``z - h(x(stamp))``, applied to the current state (the usual shift
for delayed measurements), so latency neither biases the estimate nor trips the gate while accelerating.
Rejections are counted per model and returned, so the node can log them and the failsafe logic can
see a sensor that keeps being rejected.
"""

from __future__ import annotations

import bisect
import functools
import math
from collections import Counter, deque
from dataclasses import dataclass, field

import numpy as np

from companion.estimation import ekf
from companion.integrity import InnovationStats
from companion.estimation.models.base import Rejection
from companion.estimation.models.mm_altitude import AltitudeModel
from companion.estimation.models.mm_attitude import AttitudeModel
from companion.estimation.models.mm_body_velocity import BodyVelocityModel
from companion.estimation.models.mm_direct import DirectModel, position_ne_model, velocity_ned_model
from companion.estimation.models.mm_yaw import YawModel
from companion.estimation.state import D, DIM, E, N, PITCH, ROLL, VD, VE, VN, WE, WN, YAW
from companion.messages import StateEstimate


PAST_STATES = 128     # states kept for delayed measurements: > 0.5 s of predictions and updates at 100+ Hz
MAX_DELAY_S = 0.5     # older measurements are fused as they are (no past state that old is kept)


@functools.lru_cache(maxsize=256)
def _noise_covariance(dimension: int, sigma: float) -> np.ndarray:
    """R = sigma^2 I (cached: the same few values all flight; do not modify the returned array)."""
    return np.eye(dimension) * sigma * sigma


class InnovationWindow:
    """One sensor's NIS over a sliding window of time, with running sums: O(1) a sample and a query. Also its
    gated runs: how long the gate rejected it without a break, the run going on now and the longest that
    ended in the window (the sensor then fused again, and the estimate jumped to it)."""

    def __init__(self, sensor: str, dof: int):
        self.sensor, self.dof = sensor, dof
        self._entries: deque = deque()
        self._runs: deque = deque()     # (stamp it ended, its length)
        self.samples = self.gated = 0
        self._total = 0.0
        self._run_start_s: float | None = None
        self._last_s: float | None = None

    def add(self, stamp_s: float, nis: float, gated: bool) -> None:
        self._entries.append((stamp_s, nis, gated))
        self.samples += 1
        self.gated += gated
        self._total += nis
        if gated:
            if self._run_start_s is None:
                self._run_start_s = stamp_s
        elif self._run_start_s is not None:
            self._runs.append((stamp_s, stamp_s - self._run_start_s))
            self._run_start_s = None
        self._last_s = stamp_s

    def drop_before(self, since_s: float) -> None:
        entries = self._entries
        while entries and entries[0][0] < since_s:
            _, nis, gated = entries.popleft()
            self.samples -= 1
            self.gated -= gated
            self._total -= nis
        if not entries:
            self._total = 0.0   # no rounding left behind
        while self._runs and self._runs[0][0] < since_s:
            self._runs.popleft()

    def stats(self) -> InnovationStats:
        ongoing = self._last_s - self._run_start_s if self._run_start_s is not None else 0.0
        ended = max((length for _, length in self._runs), default=0.0)
        return InnovationStats(self.sensor, self.dof, self.samples, self.gated, self._total / max(self.samples, 1),
                               gated_run_s=ongoing, jump_after_s=ended)


@dataclass
class Estimator:
    """Stateful wrapper around the pure EKF functions."""

    process: ekf.ProcessModel
    body_velocity: BodyVelocityModel
    velocity_ned: DirectModel
    position_ne: DirectModel
    altitude: AltitudeModel
    yaw: YawModel
    attitude: AttitudeModel
    noise_std: dict[str, float]
    gate_probability: float | None
    x: np.ndarray
    P: np.ndarray
    stamp_s: float
    gate_reset_s: float = 0.5
    ground_height_m: float = 0.3
    landed: bool = False   # the vehicle says it is on the ground (set by whoever has its status)
    rejections: Counter = field(default_factory=Counter)
    # per measurement model, the samples the gate judged over the last innovation_window_s (the integrity
    # monitor's innovation consistency: companion.integrity)
    innovations: dict = field(default_factory=dict)
    innovation_window_s: float = 2.0
    _gated_since_s: dict = field(default_factory=dict)
    _past: deque = field(default_factory=lambda: deque(maxlen=PAST_STATES))   # (stamp, x) after each change

    @classmethod
    def from_profile(cls, profile, stamp_s: float, position_ned_m=(0.0, 0.0, 0.0), yaw_rad: float = 0.0) -> "Estimator":
        e = profile.estimation
        x = np.zeros(DIM)
        x[N:D + 1] = position_ned_m
        x[YAW] = yaw_rad
        P = np.diag([e.initial_position_std_m ** 2] * 3 + [e.initial_velocity_std_m_s ** 2] * 3
                    + [e.attitude_std_rad ** 2] * 2 + [e.initial_yaw_std_rad ** 2] + [e.initial_wind_std_m_s ** 2] * 2)
        return cls(process=ekf.ProcessModel.from_profile(profile),
                   body_velocity=BodyVelocityModel(e.max_body_speed_m_s),
                   velocity_ned=velocity_ned_model(e.max_body_speed_m_s),
                   position_ne=position_ne_model(e.max_position_m),
                   altitude=AltitudeModel(e.altitude_min_m, e.altitude_max_m), yaw=YawModel(), attitude=AttitudeModel(),
                   noise_std={"body_velocity": e.body_velocity_std_m_s, "velocity_ned": e.body_velocity_std_m_s,
                              "position_ne": e.position_std_m, "altitude": e.altitude_std_m,
                              "yaw": e.yaw_std_rad, "attitude": e.attitude_std_rad},
                   gate_probability=e.gate_probability, x=x, P=P, stamp_s=stamp_s, ground_height_m=e.ground_height_m,
                   innovation_window_s=profile.integrity.window_s)

    @property
    def grounded(self) -> bool:
        """On the ground, held by it: the vehicle says so, or the estimated height is below ground_height_m."""
        return self.landed or -self.x[D] < self.ground_height_m

    def predict_to(self, stamp_s: float, yaw_rate_rad_s: float | None = None) -> None:
        if stamp_s > self.stamp_s:
            self.x, self.P = ekf.predict(self.x, self.P, stamp_s - self.stamp_s, self.process, yaw_rate_rad_s,
                                         self.grounded)
            self.stamp_s = stamp_s
            self._past.append((stamp_s, self.x))

    def _state_at(self, stamp_s: float) -> np.ndarray | None:
        """The filter's latest state at or before ``stamp_s`` (None beyond what is kept)."""
        past = self._past
        if not past or stamp_s < past[0][0] or self.stamp_s - stamp_s > MAX_DELAY_S:
            return None
        i = bisect.bisect_right(past, stamp_s, key=lambda entry: entry[0])
        return past[i - 1][1] if i > 0 else None

    def _fuse(self, model, z, stamp_s: float, std_scale: float = 1.0) -> Rejection | None:
        self.predict_to(stamp_s)
        z = np.atleast_1d(np.asarray(z, dtype=float))
        if stamp_s < self.stamp_s:
            then = self._state_at(stamp_s)
            if then is not None:   # delayed: shift by what the filter predicts has changed since the stamp
                z = z + model.residual(model.h(self.x), model.h(then))
        R = _noise_covariance(len(z), self.noise_std[model.name] * std_scale)
        gate = ekf.chi2_threshold(self.gate_probability, len(z)) if self.gate_probability is not None else None
        result = ekf.update(self.x, self.P, model, z, R, gate)
        if result.rejection is Rejection.GATED:
            # A sensor rejected by the gate for longer than gate_reset_s means the state has diverged,
            # not that the sensor is wrong: fuse it ungated instead of locking it out for ever.
            since = self._gated_since_s.setdefault(model.name, stamp_s)
            if stamp_s - since >= self.gate_reset_s:
                result = ekf.update(self.x, self.P, model, z, R, None)
                self.rejections[(model.name, "gate reset")] += 1
                del self._gated_since_s[model.name]
        elif result.rejection is None:
            self._gated_since_s.pop(model.name, None)
        if result.rejection is not None:
            self.rejections[(model.name, result.rejection)] += 1
        if math.isfinite(result.mahalanobis_sq):   # range and finiteness rejections never reach the gate
            window = self.innovations.get(model.name)
            if window is None:
                window = self.innovations[model.name] = InnovationWindow(model.name, len(z))
            window.add(stamp_s, result.mahalanobis_sq, result.rejection is Rejection.GATED)
            window.drop_before(stamp_s - self.innovation_window_s)
        self.x, self.P = result.x, result.P
        self._past.append((self.stamp_s, self.x))
        return result.rejection

    def fuse_body_velocity(self, forward_m_s: float, right_m_s: float, stamp_s: float,
                           std_scale: float = 1.0) -> Rejection | None:
        """Yaw-aligned body velocity; ``std_scale`` > 1 widens the noise for a low-quality sample."""
        return self._fuse(self.body_velocity, (forward_m_s, right_m_s), stamp_s, std_scale)

    def fuse_velocity_ned(self, north_m_s: float, east_m_s: float, stamp_s: float,
                          std_scale: float = 1.0) -> Rejection | None:
        """World-frame horizontal velocity (the autopilot's own estimate)."""
        return self._fuse(self.velocity_ned, (north_m_s, east_m_s), stamp_s, std_scale)

    def fuse_position_ne(self, north_m: float, east_m: float, stamp_s: float, std_scale: float = 1.0) -> Rejection | None:
        """Horizontal position relative to the odometry origin (the autopilot's own estimate)."""
        return self._fuse(self.position_ne, (north_m, east_m), stamp_s, std_scale)

    def fuse_altitude(self, altitude_m: float, stamp_s: float, std_scale: float = 1.0) -> Rejection | None:
        """Height above the ground; ``std_scale`` > 1 for a coarser source (a barometer)."""
        return self._fuse(self.altitude, (altitude_m,), stamp_s, std_scale)

    def fuse_yaw(self, yaw_rad: float, stamp_s: float) -> Rejection | None:
        return self._fuse(self.yaw, (yaw_rad,), stamp_s)

    def fuse_attitude(self, roll_rad: float, pitch_rad: float, stamp_s: float) -> Rejection | None:
        return self._fuse(self.attitude, (roll_rad, pitch_rad), stamp_s)

    def innovation_stats(self, now_s: float) -> tuple[InnovationStats, ...]:
        """Each sensor's innovations over the last ``innovation_window_s`` (a sensor gone silent drops out)."""
        out = []
        for window in self.innovations.values():
            window.drop_before(now_s - self.innovation_window_s)
            if window.samples:
                out.append(window.stats())
        return tuple(out)

    def finite(self) -> bool:
        return bool(np.isfinite(self.x).all() and np.isfinite(self.P).all())

    def estimate(self) -> StateEstimate:
        x, P = self.x, self.P
        return StateEstimate(stamp_s=self.stamp_s, position_ned_m=(float(x[N]), float(x[E]), float(x[D])),
                             velocity_ned_m_s=(float(x[VN]), float(x[VE]), float(x[VD])),
                             roll_rad=float(x[ROLL]), pitch_rad=float(x[PITCH]), yaw_rad=float(x[YAW]),
                             position_std_m=math.sqrt(max(P[N, N] + P[E, E], 0.0)),
                             velocity_std_m_s=math.sqrt(max(P[VN, VN] + P[VE, VE], 0.0)),
                             wind_ne_m_s=(float(x[WN]), float(x[WE])),
                             wind_std_m_s=math.sqrt(max(P[WN, WN] + P[WE, WE], 0.0)))
