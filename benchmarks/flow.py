"""Optical-flow processing time per frame, against a bare OpenCV Lucas-Kanade call on the same frames.

    python benchmarks/flow.py [--frames 300]

For 160x120, 320x240 and 640x480 (the default camera's field of view, focal length scaled with the
width), frames rendered by the SITL camera over gravel at 3 m while flying at 1.5 m/s: the full
``FlowEstimator.process`` (tracking with forward-backward check and re-detection, undistortion,
derotated flat-ground geometry, robust velocity, quality) against one bare
``cv2.calcOpticalFlowPyrLK`` on the same frame pair and features (same window and pyramid). Reports
p50 and p99 in milliseconds and the ratio of the medians. Writes benchmarks/out/flow.json.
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


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=300)
    args = parser.parse_args()
    profile = load_profile("sitl-quad")
    results = {}
    print(f"{'size':>9}{'process p50':>13}{'p99':>8}{'bare LK p50':>13}{'p99':>8}{'ratio':>7}{'features':>10}")
    for width, height in ((160, 120), (320, 240), (640, 480)):
        scale = width / profile.camera.width_px
        camera = dataclasses.replace(profile.camera, width_px=width, height_px=height,
                                     fx_px=profile.camera.fx_px * scale, fy_px=profile.camera.fy_px * scale)
        renderer = GroundCamera(camera, "gravel", seed=5)
        dt = 1.0 / camera.rate_hz
        frames = [renderer.render(np.array([1.5 * k * dt, 0.0, -3.0]), 0.0, 0.0, 0.0) for k in range(args.frames + 1)]
        estimator = FlowEstimator(camera, profile.flow)
        full, bare, counts = [], [], []
        s = profile.flow
        lk = dict(winSize=(s.window_px, s.window_px), maxLevel=s.pyramid_levels,
                  criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
        motion = FrameMotion(0.0, 0.0, (0.0, 0.0, 0.0), 3.0, 3.0)
        for k, frame in enumerate(frames):
            t0 = time.perf_counter()
            sample = estimator.process(frame, k * dt, motion)
            full.append(time.perf_counter() - t0)
            if k == 0:
                continue
            points = cv2.goodFeaturesToTrack(frames[k - 1], maxCorners=s.max_features,
                                             qualityLevel=s.feature_quality_norm, minDistance=s.min_feature_distance_px)
            t0 = time.perf_counter()
            cv2.calcOpticalFlowPyrLK(frames[k - 1], frame, points, None, **lk)
            bare.append(time.perf_counter() - t0)
            counts.append(sample.features if sample else 0)
        full_ms, bare_ms = np.array(full[1:]) * 1e3, np.array(bare) * 1e3
        row = {"process_p50_ms": float(np.percentile(full_ms, 50)), "process_p99_ms": float(np.percentile(full_ms, 99)),
               "bare_lk_p50_ms": float(np.percentile(bare_ms, 50)), "bare_lk_p99_ms": float(np.percentile(bare_ms, 99)),
               "features_mean": float(np.mean(counts))}
        row["ratio_p50"] = row["process_p50_ms"] / row["bare_lk_p50_ms"]
        results[f"{width}x{height}"] = row
        print(f"{width:>4}x{height:<4}{row['process_p50_ms']:13.2f}{row['process_p99_ms']:8.2f}{row['bare_lk_p50_ms']:13.2f}"
              f"{row['bare_lk_p99_ms']:8.2f}{row['ratio_p50']:7.2f}{row['features_mean']:10.0f}")
    print(f"written {write_result('flow', {'frames': args.frames, 'results': results})}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
