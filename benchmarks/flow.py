"""Optical-flow processing time per frame, against exactly the OpenCV calls it makes, and what it could skip.

    python benchmarks/flow.py [--frames 300] [--quick]

For 160x120, 320x240 and 640x480 (the default camera's field of view, focal length scaled with the
width), frames rendered by the SITL camera over gravel at 3 m while flying at 1.5 m/s, OpenCV on one
thread as in flight (``companion.flow.node``): the full ``FlowEstimator.process`` (tracking with the
forward-backward check and re-detection, undistortion, derotated flat-ground geometry, robust velocity,
quality) against **the same OpenCV calls**: every cv2 function it calls is timed as it is called, on its
own inputs (the tracker's features, its re-detections), so "OpenCV" is exactly what ``process`` asked of
OpenCV and "ours" is everything else (the Python and numpy around it). Then **the calls it could skip**:
the backward Lucas-Kanade pass (the forward-backward check that rejects bad tracks), the full-frame
Shi-Tomasi map for the texture measure, the Laplacian for the sharpness measure and the re-detections,
each as its share of the frame. p50 / p99 in ms. ``--quick``: 60 frames. Writes benchmarks/out/flow.json.
(Python's OpenCV binding cannot pass a built pyramid to calcOpticalFlowPyrLK, so each pass builds its own.)
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write_result  # noqa: E402

from companion.flow.velocity import FlowEstimator, FrameMotion  # noqa: E402
from profiles import load_profile  # noqa: E402
from sitl.camera import GroundCamera  # noqa: E402


class CallTimes:
    """Wraps cv2 functions so each call's wall time is added to the current frame's total, per function."""

    def __init__(self, names):
        self.frame: dict[str, float] = {}
        self._originals = {name: getattr(cv2, name) for name in names}
        self._passes = 0

    def __enter__(self):
        for name, original in self._originals.items():
            setattr(cv2, name, self._timed(name, original))
        return self

    def __exit__(self, *exc):
        for name, original in self._originals.items():
            setattr(cv2, name, original)

    def _timed(self, name, original):
        def call(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                key = name
                if name == "calcOpticalFlowPyrLK":  # the tracker's first pass is forward, its second backward
                    key, self._passes = ("LK forward", "LK backward")[self._passes % 2], self._passes + 1
                self.frame[key] = self.frame.get(key, 0.0) + time.perf_counter() - t0
        return call


CALLS = ("calcOpticalFlowPyrLK", "goodFeaturesToTrack", "cornerMinEigenVal", "Laplacian")
PARTS = ("LK forward", "LK backward", "goodFeaturesToTrack", "cornerMinEigenVal", "Laplacian")


def stats(values_ms) -> dict:
    a = np.asarray(values_ms, dtype=float)
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "mean": float(a.mean())}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--quick", action="store_true", help="60 frames")
    args = parser.parse_args()
    frames_n = 60 if args.quick else args.frames
    cv2.setNumThreads(1)
    profile = load_profile("sitl-quad")
    results = {}
    print("per frame: p50 ms of process, of its OpenCV calls and of the rest; then each call's mean share of process")
    print(f"{'size':>9}{'process':>9}{'OpenCV':>8}{'ours':>7}{'LK fwd':>8}{'LK back':>8}{'detect':>8}{'eig map':>8}"
          f"{'Laplace':>8}{'feat':>6}")
    for width, height in ((160, 120), (320, 240), (640, 480)):
        scale = width / profile.camera.width_px
        camera = dataclasses.replace(profile.camera, width_px=width, height_px=height,
                                     fx_px=profile.camera.fx_px * scale, fy_px=profile.camera.fy_px * scale)
        renderer = GroundCamera(camera, "gravel", seed=5)
        dt = 1.0 / camera.rate_hz
        frames = [renderer.render(np.array([1.5 * k * dt, 0.0, -3.0]), 0.0, 0.0, 0.0) for k in range(frames_n + 1)]
        estimator = FlowEstimator(camera, profile.flow)
        motion = FrameMotion(0.0, 0.0, (0.0, 0.0, 0.0), 3.0, 3.0)
        process_ms, opencv_ms, parts, counts = [], [], {name: [] for name in PARTS}, []
        with CallTimes(CALLS) as calls:
            for k, frame in enumerate(frames):
                calls.frame = {}
                t0 = time.perf_counter()
                sample = estimator.process(frame, k * dt, motion)
                elapsed = time.perf_counter() - t0
                if k == 0:
                    continue
                process_ms.append(1e3 * elapsed)
                opencv_ms.append(1e3 * sum(calls.frame.values()))
                for name in PARTS:
                    parts[name].append(1e3 * calls.frame.get(name, 0.0))
                counts.append(sample.features if sample else 0)
        mean_process = float(np.mean(process_ms))
        row = {"process_ms": stats(process_ms), "opencv_ms": stats(opencv_ms),
               "ours_ms": stats(np.subtract(process_ms, opencv_ms)),
               "parts_ms": {name: stats(v) for name, v in parts.items()},
               "share_of_process": {name: float(np.mean(v)) / mean_process for name, v in parts.items()},
               "features_mean": float(np.mean(counts))}
        results[f"{width}x{height}"] = row
        share = row["share_of_process"]
        print(f"{width:>4}x{height:<4}{row['process_ms']['p50']:9.2f}{row['opencv_ms']['p50']:8.2f}"
              f"{row['ours_ms']['p50']:7.2f}" + "".join(f"{100 * share[n]:7.0f}%" for n in PARTS)
              + f"{row['features_mean']:6.0f}")
    print(f"written {write_result('flow', {'frames': frames_n, 'opencv_threads': 1, 'results': results})}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
