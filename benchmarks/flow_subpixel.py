"""Carried features or fresh corners: per-frame noise against bias in the flow's velocity (issue 14).

    python benchmarks/flow_subpixel.py [--frames 90] [--quick]

Issue 14 measured the flow's per-frame noise at 3-10x a bare Lucas-Kanade baseline on axis-aligned motion at
3 m, on the pairs whose features start at sub-pixel positions carried over from the previous pair. This asks
what that costs a navigation filter, which integrates the velocity: the mean of the error (a bias, which
integrates into drift in proportion to time) against its spread (noise, which integrates into drift in
proportion to its square root). Three trackers on the same rendered sequences (the SITL camera, gravel and
grass at 3 m, level, straight along the image's x or y axis, or along a diagonal (45 and 135 deg), at 0.3, 0.8,
1.5 m/s, the ardrone2 camera at 30 fps), through ``FlowEstimator.process`` with the exact heights:

- ``carried``: the tracker as it is (features carried from pair to pair, re-detected when too few survive);
- ``rounded``: the carried features rounded to whole pixels before each pair;
- ``fresh``: corners detected afresh in every frame (the issue's baseline).

Per case: the mean and the spread (standard deviation) of the along-track error, and the position error the
velocity integrates into over the sequence; per tracker, the per-frame RMS error on axis-aligned motion against
diagonal motion (issue 14 asks the first within 1.5x of the second). ``--quick``: 45 frames, gravel only. Writes
benchmarks/out/flow_subpixel.json.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write_result  # noqa: E402

from companion.flow.tracker import FeatureTracker  # noqa: E402
from companion.flow.velocity import FlowEstimator, FrameMotion  # noqa: E402
from profiles import load_profile  # noqa: E402
from sitl.camera import GroundCamera  # noqa: E402

HEIGHT_M = 3.0
SPEEDS_M_S = (0.3, 0.8, 1.5)
AXIS_HEADINGS_RAD = (0.0, math.pi / 2)
DIAGONAL_HEADINGS_RAD = (math.pi / 4, 3 * math.pi / 4)


class RoundedTracker(FeatureTracker):
    def track(self, gray):
        if self._points is not None:
            self._points = np.round(self._points).astype(np.float32)
        return super().track(gray)


class FreshTracker(FeatureTracker):
    def track(self, gray):
        result = super().track(gray)
        self._points = self._detect(gray)
        return result


TRACKERS = {"carried": FeatureTracker, "rounded": RoundedTracker, "fresh": FreshTracker}


def case(tracker: str, floor: str, heading_rad: float, speed_m_s: float, frames: int) -> dict:
    profile = load_profile("ardrone2")
    camera, flow = profile.camera, profile.flow
    dt = 1.0 / camera.rate_hz
    velocity = speed_m_s * np.array([math.cos(heading_rad), math.sin(heading_rad), 0.0])
    renderer = GroundCamera(camera, floor, seed=2, noise_std=2.0, rng=np.random.default_rng(3))
    estimator = FlowEstimator(camera, flow)
    estimator.tracker = TRACKERS[tracker](flow)
    along = np.array([math.cos(heading_rad), math.sin(heading_rad)])
    errors = []
    for k in range(frames):
        t = k * dt
        image = renderer.render_exposure(np.array([1.0, 2.0, -HEIGHT_M]) + velocity * t, velocity, 0.0, 0.0, 0.0,
                                         (0.0, 0.0, 0.0), 0.0, 1.0)
        sample = estimator.process(image, t, FrameMotion(0.0, 0.0, (0.0, 0.0, 0.0), HEIGHT_M, HEIGHT_M))
        if sample is not None:
            errors.append(float(np.dot((sample.forward_m_s - velocity[0], sample.right_m_s - velocity[1]), along)))
    e = np.array(errors)
    return {"tracker": tracker, "floor": floor, "heading_deg": math.degrees(heading_rad), "speed_m_s": speed_m_s,
            "axis_aligned": heading_rad in AXIS_HEADINGS_RAD,
            "samples": len(e), "mean_m_s": float(e.mean()), "std_m_s": float(e.std()),
            "rms_m_s": float(np.sqrt(np.mean(e ** 2))),
            "position_error_m": float(np.sum(e) * dt), "duration_s": len(e) * dt}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=90)
    parser.add_argument("--quick", action="store_true", help="45 frames, gravel only")
    args = parser.parse_args()
    frames = 45 if args.quick else args.frames
    floors = ("gravel",) if args.quick else ("gravel", "grass")
    rows = [case(tracker, floor, heading, speed, frames) for tracker in TRACKERS for floor in floors
            for heading in AXIS_HEADINGS_RAD + DIAGONAL_HEADINGS_RAD for speed in SPEEDS_M_S]
    print(f"{'tracker':>8} {'floor':>7} {'heading':>7} {'v[m/s]':>6} {'mean[m/s]':>10} {'std[m/s]':>9} "
          f"{'pos.err[m]':>10}")
    for r in rows:
        print(f"{r['tracker']:>8} {r['floor']:>7} {r['heading_deg']:7.0f} {r['speed_m_s']:6.1f} {r['mean_m_s']:10.4f} "
              f"{r['std_m_s']:9.4f} {r['position_error_m']:10.4f}")
    summary = {}
    for tracker in TRACKERS:
        mine = [r for r in rows if r["tracker"] == tracker
                and r["axis_aligned"]]   # the bias table: axis-aligned motion
        diagonal = [r for r in rows if r["tracker"] == tracker and not r["axis_aligned"]]
        axis_rms = float(np.sqrt(np.mean([r["rms_m_s"] ** 2 for r in mine])))
        diagonal_rms = float(np.sqrt(np.mean([r["rms_m_s"] ** 2 for r in diagonal])))
        summary[tracker] = {"mean_abs_bias_m_s": float(np.mean([abs(r["mean_m_s"]) for r in mine])),
                            "mean_std_m_s": float(np.mean([r["std_m_s"] for r in mine])),
                            "mean_abs_position_error_m": float(np.mean([abs(r["position_error_m"]) for r in mine])),
                            "seconds": mine[0]["duration_s"],
                            "axis_rms_m_s": axis_rms, "diagonal_rms_m_s": diagonal_rms,
                            "axis_over_diagonal_rms": axis_rms / diagonal_rms}
        s = summary[tracker]
        print(f"{tracker:>8}: |bias| {s['mean_abs_bias_m_s']:.4f} m/s, spread {s['mean_std_m_s']:.4f} m/s, "
              f"|position error| after {s['seconds']:.1f} s {s['mean_abs_position_error_m']:.4f} m; per-frame RMS "
              f"axis-aligned {axis_rms:.4f} / diagonal {diagonal_rms:.4f} m/s = {axis_rms / diagonal_rms:.2f}x")
    path = write_result("flow_subpixel", {"frames": frames, "height_m": HEIGHT_M, "cases": rows, "summary": summary})
    print(f"written {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
