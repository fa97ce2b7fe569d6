"""Feature tracking between consecutive frames: Shi-Tomasi corners and pyramidal Lucas-Kanade (OpenCV).

Stateful but clock-free: ``track(gray)`` takes the next grayscale frame and returns the matched
points of the previous and this frame. Features are re-detected when fewer than ``min_features``
survive; a track is kept only if tracking it back from this frame lands within
``forward_backward_px`` of where it started (forward-backward consistency).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True, slots=True)
class Tracks:
    previous_px: np.ndarray   # (N, 2)
    current_px: np.ndarray    # (N, 2)
    attempted: int            # features that were tracked from the previous frame


class FeatureTracker:
    def __init__(self, settings):
        self.s = settings
        self._previous: np.ndarray | None = None
        self._points: np.ndarray | None = None   # (N, 1, 2) float32 in the previous frame
        self._lk = dict(winSize=(settings.window_px, settings.window_px), maxLevel=settings.pyramid_levels,
                        criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))

    def reset(self) -> None:
        self._previous = self._points = None

    def _detect(self, gray: np.ndarray) -> np.ndarray | None:
        s = self.s
        points = cv2.goodFeaturesToTrack(gray, maxCorners=s.max_features, qualityLevel=s.feature_quality_norm,
                                         minDistance=s.min_feature_distance_px, blockSize=7)
        if points is None:
            return None
        return points.astype(np.float32)

    def track(self, gray: np.ndarray) -> Tracks | None:
        """Match features from the previous frame into ``gray``; None for the first frame."""
        result = None
        if self._previous is not None and self._points is not None and len(self._points):
            p0 = self._points
            p1, status, _ = cv2.calcOpticalFlowPyrLK(self._previous, gray, p0, None, **self._lk)
            back, status_back, _ = cv2.calcOpticalFlowPyrLK(gray, self._previous, p1, None, **self._lk)
            fb = np.linalg.norm((back - p0).reshape(-1, 2), axis=1)
            good = (status.ravel() == 1) & (status_back.ravel() == 1) & (fb < self.s.forward_backward_px)
            h, w = gray.shape[:2]
            inside = (p1[:, 0, 0] >= 0) & (p1[:, 0, 0] < w) & (p1[:, 0, 1] >= 0) & (p1[:, 0, 1] < h)
            good &= inside
            current = p1[good].reshape(-1, 2).astype(np.float64)
            result = Tracks(p0[good].reshape(-1, 2).astype(np.float64), current, len(p0))
            self._points = p1[good].reshape(-1, 1, 2)
        if self._points is None or len(self._points) < self.s.min_features:
            self._points = self._detect(gray)
        self._previous = gray
        return result
