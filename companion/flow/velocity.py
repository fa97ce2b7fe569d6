"""Metric body velocity from tracked features, range and gyro: the flow estimator (one per camera).

``FlowEstimator.process(gray, stamp_s, motion)`` turns each new frame into a :class:`FlowSample` (or
None for the first frame). ``motion`` carries what the vehicle knows about the frame interval: roll
and pitch at the previous frame, the mean body rates over the interval (gyro), and the height above
the ground at both frames (rangefinder). Robust: the velocity is the median of the per-feature
estimates; features farther than ``OUTLIER_K`` median absolute deviations are outliers (the
original Pelican code used the same kind of robust median).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from companion.flow.geometry import ground_displacements, normalized_points, scaled_camera
from companion.flow.tracker import FeatureTracker
from companion.messages import FlowSample

log = logging.getLogger("companion.flow")

OUTLIER_K = 3.0
MIN_SPREAD_M_S = 0.005          # floor of the per-feature spread (noise-free renders)
# The features' disagreement (px per frame) at which the quality halves. benchmarks/flow_quality.py: accurate
# samples disagree by 0.01-0.05 px (plain, blurred, rotating floors) and 0.2-0.35 px (dark ones); noise-only
# tracks on a textureless floor by 0.9-1.3 px, dark and blurred floors that fail by 1.3-2.3 px, a periodic
# floor aliased beyond the tracker's reach by 6-18 px.
SPREAD_HALF_QUALITY_PX = 0.6


@dataclass(frozen=True, slots=True)
class FrameMotion:
    roll_rad: float               # at the previous frame
    pitch_rad: float
    rates_rad_s: tuple[float, float, float]  # mean body rates over the interval
    height0_m: float              # above the ground at the previous frame
    height1_m: float              # at this frame


def _no_flow(stamp_s: float, features: int) -> FlowSample:
    """A sample that says the flow measured nothing (quality 0): tracking failed or too few features."""
    return FlowSample(stamp_s=stamp_s, forward_m_s=0.0, right_m_s=0.0, std_m_s=10.0, quality_norm=0.0,
                      inliers=0, features=features)


class FrameSizeError(ValueError):
    """A frame whose aspect ratio is not the calibration's: no scaling of the intrinsics applies."""


class FlowEstimator:
    def __init__(self, camera, settings):
        self.calibration = camera          # the profile's intrinsics, at their own frame size
        self.camera, self.settings = camera, settings
        self.tracker = FeatureTracker(settings)
        self._previous_stamp_s: float | None = None
        self.resized = 0                   # how often the frame size changed (the intrinsics rescaled)

    def _fit_size(self, width_px: int, height_px: int) -> None:
        """Frames of another size than the last: the calibration's intrinsics scaled to them when the aspect ratio
        is the same (a binned sensor, a scaled stream; logged), the tracks restarted; FrameSizeError otherwise."""
        camera = scaled_camera(self.calibration, width_px, height_px)
        if camera is None:
            raise FrameSizeError(f"{width_px}x{height_px} pixels, the calibration is {self.calibration.width_px}x"
                                 f"{self.calibration.height_px} (camera.width_px, camera.height_px): another aspect "
                                 "ratio, its intrinsics do not apply")
        self.resized += 1
        if self.resized == 1 or self.resized % 100 == 0:
            log.warning("camera frames of %dx%d pixels, the calibration's are %dx%d: intrinsics scaled by %.3g (%d "
                        "size changes so far)", width_px, height_px, self.calibration.width_px,
                        self.calibration.height_px, width_px / self.calibration.width_px, self.resized)
        self.camera = camera
        self.reset()

    def reset(self) -> None:
        """Restart the tracks: the next frame gives no sample (nothing to compare it with)."""
        self.tracker.reset()
        self._previous_stamp_s = None

    def process(self, gray: np.ndarray, stamp_s: float, motion: FrameMotion) -> FlowSample | None:
        if gray.shape[1] != self.camera.width_px or gray.shape[0] != self.camera.height_px:
            self._fit_size(gray.shape[1], gray.shape[0])
        tracks = self.tracker.track(gray)
        previous, self._previous_stamp_s = self._previous_stamp_s, stamp_s
        if tracks is None or previous is None:
            return None
        dt = stamp_s - previous
        mid = previous + dt / 2
        if dt <= 0.0 or len(tracks.current_px) < 3:
            return _no_flow(mid, tracks.attempted)
        n0 = normalized_points(tracks.previous_px, self.camera)
        n1 = normalized_points(tracks.current_px, self.camera)
        d = ground_displacements(n0, n1, motion.roll_rad, motion.pitch_rad, motion.rates_rad_s, dt,
                                 motion.height0_m, motion.height1_m, self.camera.mount_yaw_rad)
        v = d[:, :2] / dt
        v = v[np.all(np.isfinite(v), axis=1)]
        if len(v) < 3:
            return _no_flow(mid, tracks.attempted)
        median = np.median(v, axis=0)
        dev = np.linalg.norm(v - median, axis=1)
        mad = max(float(np.median(dev)), MIN_SPREAD_M_S)
        inlier = dev <= OUTLIER_K * mad * 1.4826
        estimate = np.mean(v[inlier], axis=0)
        spread = max(float(np.std(v[inlier] - estimate)), MIN_SPREAD_M_S)
        n_in = int(inlier.sum())
        # Quality from what predicts the error: how many features agree, and how well. The features' disagreement
        # in pixels per frame (their velocities' spread, seen in the image) is the tracker's own error; it does
        # not depend on brightness or contrast as such (a dark floor tracked well agrees to 0.2-0.35 px).
        spread_px = spread * dt * self.camera.fx_px / max(0.5 * (motion.height0_m + motion.height1_m), 1e-3)
        agreement = 1.0 / (1.0 + (spread_px / SPREAD_HALF_QUALITY_PX) ** 4)
        quality = min(1.0, n_in / self.settings.min_features) * (n_in / len(v)) * agreement
        return FlowSample(stamp_s=mid, forward_m_s=float(estimate[0]), right_m_s=float(estimate[1]),
                          std_m_s=spread / math.sqrt(n_in), quality_norm=float(max(0.0, min(1.0, quality))),
                          inliers=n_in, features=tracks.attempted)
