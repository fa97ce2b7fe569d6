"""Does the flow's quality predict its error? A calibration over rendered sequences with known motion.

    python benchmarks/flow_quality.py [--quick] [--plot PNG]

Each case renders a short sequence with the SITL camera (sitl/camera.py) at a known pose and motion, and runs
``FlowEstimator.process`` on it with the exact attitude, gyro and heights (so only the images can make an error);
each sample's error is its distance to the true heading-frame velocity. The matrix:

- floors: grass, gravel, tiles (a periodic texture: aliasing beyond the tracker's reach);
- heights 1, 2, 4, 6 m;
- image displacement 0.15, 0.5 and 0.8 of ``flow.max_flow_px`` per frame (inside the envelope) and 1.5 and 2.5
  of it (beyond), along a random direction;
- conditions: plain; dark (gain 0.12: mean grey about 15); blurred (30 ms exposure); rotating (roll and pitch
  oscillating at 1 Hz, 0.3 rad/s peak, derotated with the gyro); dark and blurred.

Writes the error percentiles per quality band, how often an accurate sample (error <= 0.05 m/s) is flagged
low (quality < ``flow.low_quality_norm``) per condition, and how often a wrong one (error > 0.5 m/s) is
trusted, to benchmarks/out/flow_quality.json, and the calibration plot (error against quality, and each
band's p95) with ``--plot``. ``--quick``: fewer frames per case and two heights.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write_result  # noqa: E402

from companion.flow.velocity import FlowEstimator, FrameMotion  # noqa: E402
from profiles import load_profile  # noqa: E402
from sitl.camera import GroundCamera  # noqa: E402

PROFILE = load_profile("ardrone2")
FLOORS = ("grass", "gravel", "tiles")
HEIGHTS_M = (1.0, 2.0, 4.0, 6.0)
REACH = (0.15, 0.5, 0.8, 1.5, 2.5)          # image displacement per frame / flow.max_flow_px
CONDITIONS = ("plain", "dark", "blurred", "rotating", "dark+blurred")
BANDS = (0.0, 0.2, 0.5, 0.8, 1.0001)
ACCURATE_M_S, WRONG_M_S = 0.05, 0.5


def case_samples(floor: str, height_m: float, reach: float, condition: str, frames: int, seed: int):
    """(quality, error, speed) of each sample of one case."""
    camera, flow = PROFILE.camera, PROFILE.flow
    dt = 1.0 / camera.rate_hz
    rng = np.random.default_rng(seed)
    speed = reach * flow.max_flow_px * height_m * camera.rate_hz / camera.fx_px
    heading = rng.uniform(-math.pi, math.pi)
    yaw = rng.uniform(-math.pi, math.pi)
    v_ned = speed * np.array([math.cos(heading + yaw), math.sin(heading + yaw), 0.0])
    start = rng.uniform(-20.0, 20.0, 2)
    renderer = GroundCamera(camera, floor, seed=seed % 7, noise_std=2.0, rng=np.random.default_rng(seed))
    gain = 0.12 if "dark" in condition else 1.0
    exposure = 0.03 if "blurred" in condition else 0.0
    amplitude = 0.3 / (2 * math.pi) if condition == "rotating" else 0.0   # 0.3 rad/s peak at 1 Hz
    phase = rng.uniform(0.0, 2 * math.pi, 2)

    def attitude(t):
        return (amplitude * math.sin(2 * math.pi * t + phase[0]), amplitude * math.sin(2 * math.pi * t + phase[1]))

    def euler_rates(t):
        w = 2 * math.pi * amplitude
        return (w * math.cos(2 * math.pi * t + phase[0]), w * math.cos(2 * math.pi * t + phase[1]), 0.0)

    estimator = FlowEstimator(camera, flow)
    out = []
    previous = None
    for k in range(frames):
        t = k * dt
        roll, pitch = attitude(t)
        position = np.array([start[0], start[1], -height_m]) + v_ned * t
        image = renderer.render_exposure(position, v_ned, roll, pitch, yaw, euler_rates(t), exposure, gain)
        if previous is None:
            motion = FrameMotion(roll, pitch, (0.0, 0.0, 0.0), height_m, height_m)
        else:
            # the mean body rates over the interval: for small tilts the Euler rates' mean, i.e. the change / dt
            r0, p0 = previous
            motion = FrameMotion(r0, p0, ((roll - r0) / dt, (pitch - p0) / dt, 0.0), height_m, height_m)
        previous = (roll, pitch)
        sample = estimator.process(image, t, motion)
        if sample is None:
            continue
        truth = (speed * math.cos(heading), speed * math.sin(heading))   # heading frame: yaw removed
        out.append((sample.quality_norm, math.hypot(sample.forward_m_s - truth[0], sample.right_m_s - truth[1]), speed))
    return out


def percentiles(errors) -> dict:
    if len(errors) == 0:
        return {"n": 0}
    e = np.asarray(errors)
    return {"n": int(len(e)), "p50_m_s": float(np.percentile(e, 50)), "p95_m_s": float(np.percentile(e, 95)),
            "max_m_s": float(e.max())}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="6 frames per case, heights 1 and 4 m")
    parser.add_argument("--frames", type=int, default=13, help="frames per case (default 13: 12 samples)")
    parser.add_argument("--plot", metavar="PNG", help="write the calibration plot here")
    args = parser.parse_args()
    frames, heights = (6, (1.0, 4.0)) if args.quick else (args.frames, HEIGHTS_M)
    low = PROFILE.flow.low_quality_norm
    rows = []   # (floor, height, reach, condition, quality, error)
    cases = [(f, h, r, c) for f in FLOORS for h in heights for r in REACH for c in CONDITIONS]
    for n, (floor, height, reach, condition) in enumerate(cases):
        for quality, error, _ in case_samples(floor, height, reach, condition, frames, seed=1000 + n):
            rows.append((floor, height, reach, condition, quality, error))
        if (n + 1) % 30 == 0:
            print(f"  {n + 1}/{len(cases)} cases", file=sys.stderr, flush=True)
    q = np.array([r[4] for r in rows])
    e = np.array([r[5] for r in rows])
    inside = np.array([r[2] <= 1.0 for r in rows])
    result = {"profile": PROFILE.name, "frames_per_case": frames, "cases": len(cases), "samples": len(rows),
              "low_quality_norm": low,
              "by_quality": [dict(percentiles(e[(q >= lo) & (q < hi)]), quality_from=lo, quality_to=min(hi, 1.0))
                             for lo, hi in zip(BANDS, BANDS[1:])],
              "trusted": percentiles(e[q >= low]),
              "trusted_inside_envelope": percentiles(e[(q >= low) & inside]),
              "trusted_beyond_envelope": percentiles(e[(q >= low) & ~inside]),
              "wrong_trusted": int(np.sum((e > WRONG_M_S) & (q >= low))), "wrong": int(np.sum(e > WRONG_M_S)),
              "accurate_flagged_low": {}}
    for condition in CONDITIONS:
        m = np.array([r[3] == condition for r in rows]) & (e <= ACCURATE_M_S)
        result["accurate_flagged_low"][condition] = {"accurate": int(m.sum()),
                                                     "flagged_low": int(np.sum(m & (q < low)))}
    path = write_result("flow_quality", result)
    print(f"{len(rows)} samples from {len(cases)} cases ({frames} frames each)")
    print(f"{'quality':>11} {'n':>6} {'p50':>7} {'p95':>7} {'max':>7}  [m/s]")
    for band in result["by_quality"]:
        if band["n"]:
            print(f"{band['quality_from']:.1f}-{band['quality_to']:.1f} {band['n']:>10} {band['p50_m_s']:7.3f} "
                  f"{band['p95_m_s']:7.3f} {band['max_m_s']:7.3f}")
        else:
            print(f"{band['quality_from']:.1f}-{band['quality_to']:.1f} {0:>10}")
    for key in ("trusted", "trusted_inside_envelope", "trusted_beyond_envelope"):
        p = result[key]
        print(f"{key} (quality >= {low:g}): n {p['n']}" + (f", p50 {p['p50_m_s']:.3f}, p95 {p['p95_m_s']:.3f}, "
                                                           f"max {p['max_m_s']:.3f} m/s" if p["n"] else ""))
    print(f"wrong (error > {WRONG_M_S} m/s) and trusted: {result['wrong_trusted']} of {result['wrong']}")
    for condition, c in result["accurate_flagged_low"].items():
        print(f"accurate (error <= {ACCURATE_M_S} m/s), {condition}: {c['flagged_low']} of {c['accurate']} flagged low")
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(8, 5))
        for condition, marker in zip(CONDITIONS, ".xo+^"):
            m = np.array([r[3] == condition for r in rows])
            ax.semilogy(q[m], np.maximum(e[m], 1e-4), marker, ms=3, alpha=0.5, label=condition,
                        mfc="none" if marker == "o" else None)
        centres = [(lo + min(hi, 1.0)) / 2 for lo, hi in zip(BANDS, BANDS[1:])]
        p95 = [b.get("p95_m_s", np.nan) for b in result["by_quality"]]
        ax.semilogy(centres, p95, "k-s", lw=2, label="p95 of the band")
        ax.axvline(low, color="r", ls="--", lw=1, label=f"flow.low_quality_norm {low:g}")
        ax.axhline(0.1, color="g", ls=":", lw=1, label="0.1 m/s")
        ax.set_xlabel("quality"), ax.set_ylabel("|velocity error| [m/s]")
        ax.set_title(f"flow quality against error: {len(rows)} samples, {len(cases)} rendered cases")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7, loc="upper left")
        fig.tight_layout()
        fig.savefig(args.plot, dpi=100)
        print(f"plot: {args.plot}")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
