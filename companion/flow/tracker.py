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

TEXTURE_BLOCK_PX = 7   # the Shi-Tomasi block of the texture measure


@dataclass(frozen=True, slots=True)
class Tracks:
    previous_px: np.ndarray   # (N, 2)
    current_px: np.ndarray    # (N, 2)
    attempted: int            # features that were tracked from the previous frame
    texture: float            # median Shi-Tomasi response at the tracked features in this frame (0 = none)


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

    @staticmethod
    def texture_at(gray: np.ndarray, points_px: np.ndarray) -> float:
        """Median Shi-Tomasi response at the points; 0 without points. The value of ``cv2.cornerMinEigenVal(gray,
        TEXTURE_BLOCK_PX)`` at each point (its Sobel 3x3 derivatives, scaled as it scales them, summed over the
        block with the same reflected border), computed at the points only: a fifth of the image-wide call's time."""
        if len(points_px) == 0:
            return 0.0
        h, w = gray.shape[:2]
        scale = 1.0 / (4 * TEXTURE_BLOCK_PX * 255.0)   # OpenCV's for an 8-bit image and a 3x3 aperture
        r = TEXTURE_BLOCK_PX // 2
        dx = cv2.copyMakeBorder(cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3, scale=scale), r, r, r, r,
                                cv2.BORDER_REFLECT_101)
        dy = cv2.copyMakeBorder(cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3, scale=scale), r, r, r, r,
                                cv2.BORDER_REFLECT_101)
        xy = np.clip(np.rint(points_px).astype(np.intp), 0, [w - 1, h - 1])
        offsets = np.arange(TEXTURE_BLOCK_PX)
        rows = (xy[:, 1, None] + offsets)[:, :, None]   # the block around each point, in the padded images
        cols = (xy[:, 0, None] + offsets)[:, None, :]
        gx, gy = dx[rows, cols].astype(np.float64), dy[rows, cols].astype(np.float64)
        a = 0.5 * (gx * gx).sum(axis=(1, 2))
        b = (gx * gy).sum(axis=(1, 2))
        c = 0.5 * (gy * gy).sum(axis=(1, 2))
        return float(np.median((a + c) - np.sqrt((a - c) ** 2 + b ** 2)))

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
            result = Tracks(p0[good].reshape(-1, 2).astype(np.float64), current, len(p0),
                            self.texture_at(gray, current))
            self._points = p1[good].reshape(-1, 1, 2)
        if self._points is None or len(self._points) < self.s.min_features:
            self._points = self._detect(gray)
        self._previous = gray
        return result
