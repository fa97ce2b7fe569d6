"""Compute cost of one cycle of each navigation stage (planner, controller, EKF), in microseconds.

    python benchmarks/compute.py               # writes benchmarks/out/compute.json

Each stage is run on a realistic input for a few thousand cycles; p50 and p99 of per-call wall time
are reported. A control cycle at 30-50 Hz has 20-33 ms; these numbers say how much of it is used.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write_result  # noqa: E402

from companion.control.cascade import ControllerConfig, ControllerState, control  # noqa: E402
from companion.estimation.estimator import Estimator  # noqa: E402
from companion.integrity import Limits, Snapshot, assess  # noqa: E402
from companion.policy import Policy, PolicySettings  # noqa: E402
from companion.messages import StateEstimate  # noqa: E402
from companion.mission.mission_file import load_mission  # noqa: E402
from companion.planning import planner as pl  # noqa: E402
from companion.planning.trajectory import PlannerConfig, plan_trajectory  # noqa: E402
from profiles import load_profile  # noqa: E402


def timed(fn, count: int) -> dict:
    samples = np.empty(count)
    for i in range(count):
        start = time.perf_counter()
        fn(i)
        samples[i] = time.perf_counter() - start
    return {"p50_us": round(float(np.percentile(samples, 50)) * 1e6, 1),
            "p99_us": round(float(np.percentile(samples, 99)) * 1e6, 1), "calls": count}


def main() -> int:
    profile = load_profile("ardrone2")
    points, periodic = load_mission("octagon").route()
    cfg = PlannerConfig.from_profile(profile)
    plan_cost = timed(lambda i: plan_trajectory(points, periodic, cfg), 200)
    plan = plan_trajectory(points, periodic, cfg)
    settings = pl.PlannerStageConfig.from_profile(profile)
    rng = np.random.default_rng(0)
    path = np.array([wp.position_ned_m for wp in plan.waypoints])
    estimates = []
    for i in range(3000):  # positions along the first segments, with noise
        a, b = path[(i // 300) % (len(path) - 1)], path[(i // 300) % (len(path) - 1) + 1]
        p = a + (b - a) * ((i % 300) / 300.0) + rng.normal(0, 0.05, 3)
        estimates.append(StateEstimate(stamp_s=i / 30, position_ned_m=tuple(p), velocity_ned_m_s=(1.0, 0.3, 0.0),
                                       roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0))
    state = [pl.start(plan, estimates[0], 0.0)]
    setpoints = []

    def planner_cycle(i):
        state[0], sp, _ = pl.plan_step(settings, state[0], estimates[i], 1 / 30)
        setpoints.append(sp)
    planner_cost = timed(planner_cycle, len(estimates))
    ccfg, cstate = ControllerConfig.from_profile(profile), [ControllerState()]

    def controller_cycle(i):
        cstate[0], _, _ = control(ccfg, cstate[0], setpoints[i], estimates[i], 1 / 30)
    controller_cost = timed(controller_cycle, len(setpoints))
    est = Estimator.from_profile(profile, 0.0)

    def ekf_cycle(i):
        t = (i + 1) / 30
        est.fuse_attitude(0.01, -0.02, t)
        est.fuse_yaw(0.0, t)
        est.fuse_altitude(2.0, t)
        est.fuse_body_velocity(1.0, 0.1, t)
    ekf_cost = timed(ekf_cycle, 3000)
    # the integrity monitor's part of a cycle (companion.app Companion._judge without the driver's queries): the
    # innovation windows of the four sensors just fused (2 s, 60 samples each), the verdict, the policy
    limits, policy = Limits.from_profile(profile), Policy(PolicySettings.from_profile(profile))

    def integrity_cycle(i):
        t = (3000 + i) / 30
        ekf_cycle(3000 + i)
        innovations = est.innovation_stats(t)
        e = est.estimate()
        verdict = assess(limits, Snapshot(lateness_s=0.0, state_finite=est.finite(), speed_m_s=1.0, height_m=2.0,
                                          velocity_std_m_s=e.velocity_std_m_s, missing=(), innovations=innovations,
                                          backlog=0, telemetry_age_s=0.01, distance_m=3.0,
                                          position_std_m=e.position_std_m))
        policy.update(verdict, t)
    integrity_cost = timed(integrity_cycle, 3000)
    integrity_cost = {k: (round(v - ekf_cost[k], 1) if k.endswith("_us") else v) for k, v in integrity_cost.items()}
    result = {"plan_octagon_3_laps": plan_cost, "planner_cycle": planner_cost, "controller_cycle": controller_cost,
              "ekf_cycle_4_updates_at_30_hz": ekf_cost, "integrity_cycle_less_the_ekf": integrity_cost}
    out = write_result("compute", result)
    for name, numbers in result.items():
        print(f"{name:32} p50 {numbers['p50_us']:8.1f} us   p99 {numbers['p99_us']:8.1f} us")
    print(f"written to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
