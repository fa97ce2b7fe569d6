"""Replays of the 2013 flight log PreTest01 against this implementation (original-code-notes section 6).

* :func:`replay_planner`: the logged square, periodic, R_conf 0.5, a_max 0.5, t_rv 1.7, v_at_max 1.5,
  v_at_z_max 0.75, turn-radius limits from the original's fixed 0.25 m. For every ``tc_straight``
  sample, the planned speed at the logged reference point (the projection on the segment) with the
  speed of the preceding ``[EKF]`` line is compared with the logged feed-forward |(vxfi, vyfi)|.
* :func:`replay_ekf`: the navdata (``[info]``: attitude, yaw, altitude, body speeds) fed to this EKF
  with the ``ardrone1`` profile from the state the original EKF had at the start of trajectory mode;
  the horizontal track is compared with the original EKF's X, Y over the trajectory-mode window.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion.planning.trajectory import PlannerConfig, TrajectoryPlan, plan_trajectory, planned_speed_m_s, turn_radius_m
from companion.replay.mavwork_log import LogRecord, read_mavwork_log

SQUARE_NED_M = ((0.0, 0.0, 1.0), (3.0, 0.0, 1.0), (3.0, 3.0, 1.0), (0.0, 3.0, 1.0))  # as logged (z = 1)


def logged_planner_config() -> PlannerConfig:
    """The configuration of the logged flight (console trajectory: chk_R 0.5, clearance 0.5)."""
    return PlannerConfig(r_conf_m=0.5, checkpoint_clearance_m=0.5,
                         turn_radius_min_m=turn_radius_m(math.radians(75.0), 0.25),
                         turn_radius_max_m=turn_radius_m(math.radians(171.0), 0.25),
                         v_at_max_m_s=1.5, v_at_z_max_m_s=0.75, v_stall_turn_m_s=0.25,
                         a_xy_max_m_s2=0.5, a_turn_max_m_s2=0.5, braking_lag_s=1.7,   # speed_tr, t_rv x v
                         lookahead_waypoints=5)


@dataclass(frozen=True)
class PlannerReplay:
    plan: TrajectoryPlan
    samples: int
    matched: int              # |error| < tolerance
    errors_m_s: np.ndarray    # per sample, NaN where the point is on no segment
    tolerance_m_s: float

    @property
    def fraction(self) -> float:
        return self.matched / self.samples


def _segment_of(point: tuple[float, float, float], previous: int | None) -> int | None:
    """Which side of the logged square a reference point lies on (lines extended 1 m, the safety zone)."""
    x, y, _ = point
    on = []
    for index, (fixed_axis, fixed, free) in enumerate(((1, 0.0, x), (0, 3.0, y), (1, 3.0, x), (0, 0.0, y))):
        coordinate = point[fixed_axis]
        if abs(coordinate - fixed) < 1e-3 and -1.01 <= free <= 4.01:
            on.append(index)
    if not on:
        return None
    if len(on) > 1 and previous in on:  # a corner: keep the segment we were on
        return previous
    return on[0]


def replay_planner(records: list[LogRecord], tolerance_m_s: float = 1e-3) -> PlannerReplay:
    plan = plan_trajectory(SQUARE_NED_M, True, logged_planner_config())
    ekf: LogRecord | None = None
    segment: int | None = None
    errors = []
    for record in records:
        if record.tag == "EKF":
            ekf = record
            continue
        if record.tag != "Control" or record.fields.get("mode") != "tc_straight" or ekf is None:
            continue
        point = (record.number("x"), record.number("y"), record.number("z"))
        segment = _segment_of(point, segment)
        if segment is None:
            errors.append(math.nan)
            continue
        speed = math.sqrt(ekf.number("Vx") ** 2 + ekf.number("Vy") ** 2 + ekf.number("dZ") ** 2)
        planned = planned_speed_m_s(plan, segment + 1, point, speed)
        logged = math.hypot(record.number("vxfi"), record.number("vyfi"))
        errors.append(abs(planned - logged))
    err = np.array(errors)
    return PlannerReplay(plan, len(err), int(np.sum(err < tolerance_m_s)), err, tolerance_m_s)


@dataclass(frozen=True)
class EkfReplay:
    times_s: np.ndarray
    ours_xy_m: np.ndarray
    logged_xy_m: np.ndarray
    distance_m: np.ndarray    # distance travelled along the logged track
    errors_m: np.ndarray
    rejections: dict

    @property
    def max_error_fraction(self) -> float:
        """Largest horizontal difference over the window, as a fraction of the distance travelled in it."""
        return float(self.errors_m.max() / self.distance_m[-1])

    @property
    def final_error_fraction(self) -> float:
        return float(self.errors_m[-1] / self.distance_m[-1])


def trajectory_window_s(records: list[LogRecord]) -> tuple[float, float]:
    times = [r.number("Time") for r in records if r.tag == "Control" and r.fields.get("mode", "").startswith("tc_")]
    return times[0], times[-1]


def replay_ekf(records: list[LogRecord], profile) -> EkfReplay:
    from companion.estimation.estimator import Estimator

    start_s, end_s = trajectory_window_s(records)
    estimator: Estimator | None = None
    previous: LogRecord | None = None
    offset_s = 0.0
    times, ours, logged = [], [], []
    for record in records:
        if record.tag == "EKF":
            stamp = record.number("Time")
            if estimator is None:
                if stamp < start_s or previous is None:
                    previous = record
                    continue
                # Start from the original EKF's state at the beginning of trajectory mode.
                offset_s = previous.stamp_s - previous.number("Time")
                estimator = Estimator.from_profile(
                    profile, previous.number("Time"),
                    position_ned_m=(previous.number("X"), previous.number("Y"), previous.number("Z")),
                    yaw_rad=previous.number("Yaw"))
                estimator.x[3], estimator.x[4] = previous.number("Vx"), previous.number("Vy")
            if stamp > end_s:
                break
            estimator.predict_to(stamp)
            times.append(stamp)
            ours.append(estimator.x[:2].copy())
            logged.append((record.number("X"), record.number("Y")))
        elif record.tag == "info" and estimator is not None:
            if record.fields.get("comm") != "ok":  # frozen values while the link is down (the original skipped them)
                continue
            t = record.stamp_s - offset_s
            estimator.fuse_attitude(math.radians(record.number("roll")), math.radians(record.number("pitch")), t)
            estimator.fuse_yaw(math.radians(record.number("yaw")), t)
            estimator.fuse_altitude(record.number("z"), t)  # [info] z is altitude, positive up, in this flight
            estimator.fuse_body_velocity(record.number("Vx"), record.number("Vy"), t)
    ours_a, logged_a = np.array(ours), np.array(logged)
    distance = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(logged_a, axis=0), axis=1))])
    errors = np.linalg.norm(ours_a - logged_a, axis=1)
    rejections = {f"{name}: {getattr(reason, 'value', reason)}": count
                  for (name, reason), count in estimator.rejections.items()}
    return EkfReplay(np.array(times), ours_a, logged_a, distance, errors, rejections)


def load(path: str | Path) -> list[LogRecord]:
    return read_mavwork_log(path)
