"""``companion report LOGDIR``: the paper's Table 1 metrics and Figs. 6-8-style plots from a flight log.

Metrics over the trajectory-mode part of the flight (paper Table 1):
- d_mean, d_max: distance from the vehicle to the reference path (the planned path with its arcs, 3-D);
- v_mean, v_max: speed along the trajectory (velocity projected on the path tangent);
  both at a reference point that follows the flight along the path (``path_distance_and_tangent``), so
  overlapping legs (an out-and-back), crossings and laps are each measured against themselves;
- leg_mean_m: mean horizontal distance between consecutive waypoints (the polygon's side); duration_s: time in trajectory mode.
They are computed against the estimate (as the paper did) and, when the log holds the SITL's
``truth.csv``, against ground truth, with the estimate's error at the route's end (its drift since take-off) as a
percentage of the distance flown since take-off. ``min_time_ratio`` compares the flown time with the time-optimal flight on the same path under the
plan's own speed limits and the same acceleration limit (a lower bound: speed_profile), over the part of the
path flown in trajectory mode and from the along-track speed the vehicle had when it began to the one it had
when it ended (truth when the log has it).
``wind``: the estimator's horizontal wind at the end of trajectory mode with its uncertainty and, against
truth, its error there and its RMS error over trajectory mode (``wind_summary``).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from companion.integrity import Level
from companion.logs import read_csv

PAPER_TABLE1 = {  # Pestana et al. 2013, Table 1 (AR.Drone 2.0, outdoors, against the odometry estimate)
    "square": {"d_mean_m": 0.17, "d_max_m": 0.70, "v_mean_m_s": 0.92, "v_max_m_s": 1.90, "leg_mean_m": 7.72, "duration_s": 123.0},
    "hexagon": {"d_mean_m": 0.31, "d_max_m": 1.71, "v_mean_m_s": 1.09, "v_max_m_s": 1.95, "leg_mean_m": 7.75, "duration_s": 123.0},
    "octagon": {"d_mean_m": 0.32, "d_max_m": 2.90, "v_mean_m_s": 1.17, "v_max_m_s": 2.10, "leg_mean_m": 7.75, "duration_s": 95.0},
}


@dataclass(frozen=True)
class TrackMetrics:
    d_mean_m: float
    d_max_m: float
    v_mean_m_s: float
    v_max_m_s: float
    # the speeds the envelope limits: the horizontal speed along the path's horizontal direction (v_at_max) and
    # the vertical speed (v_at_z_max); v_max above is the paper's, along the 3-D tangent, which on a climbing leg
    # rightly exceeds v_at_max (a leg's limit is the 3-D speed whose parts keep both limits)
    v_along_xy_max_m_s: float = math.nan
    v_z_max_m_s: float = math.nan


@dataclass
class FlightReport:
    mission: str
    profile: str
    samples: int
    leg_mean_m: float
    duration_s: float
    estimate: TrackMetrics
    truth: TrackMetrics | None
    drift_m: float | None
    drift_pct: float | None
    distance_flown_m: float
    planned_duration_s: float
    min_time_s: float
    min_time_ratio: float
    completed: bool
    run: int | None = None     # which mission run (runs.jsonl), when the flight flew several
    runs: int = 1
    timing: dict | None = None  # control-loop timing in trajectory mode (timing_stats); None for an older log
    integrity: dict | None = None  # the integrity monitor over the whole flight (integrity_summary); None: older log
    wind: dict | None = None       # the wind estimate (wind_summary); None: a log without it
    ground_links: dict | None = None  # per --gcs link: signed or not, what signing accepted and dropped (meta.json)
    drift_distance_m: float | None = None  # on truth, from take-off to the route's end: drift_pct's denominator


def _percentiles(values: np.ndarray) -> dict | None:
    values = values[np.isfinite(values)]
    if values.size == 0:
        return None
    return {"p50": float(np.percentile(values, 50)), "p99": float(np.percentile(values, 99)),
            "max": float(values.max()), "n": int(values.size)}


def timing_series(flight: dict, rows: np.ndarray) -> dict | None:
    """Per control cycle (flight.csv rows ``rows``): its lateness and its duration, and for the cycles a new
    measurement triggered, the time from that measurement's capture to the command leaving (ms, NaN where the
    cycle sent nothing). None for a log written before these columns existed."""
    if "lateness_ms" not in flight:
        return None
    capture, sent = _floats(flight["meas_capture_s"])[rows], _floats(flight["cmd_sent_s"])[rows]
    triggered = np.array([trig == "measurement" for trig in flight["trigger"]])[rows]
    return {"lateness_ms": _floats(flight["lateness_ms"])[rows], "cycle_ms": _floats(flight["cycle_ms"])[rows],
            "capture_to_command_ms": np.where(triggered, 1e3 * (sent - capture), np.nan)}


def timing_stats(series: dict | None) -> dict | None:
    """p50 / p99 / max / n of each timing series."""
    if series is None:
        return None
    return {name: _percentiles(values) for name, values in series.items()}


def _in_flight() -> tuple[str, ...]:
    """The phases (flight.csv ``phase``) the integrity summary counts: the app's airborne ones and the landing."""
    from companion.app import AIRBORNE, Phase
    return tuple(p.value for p in AIRBORNE) + (Phase.LANDING.value,)


LEVELS = tuple(level.label for level in Level)


def integrity_series(flight: dict) -> dict | None:
    """The monitor's verdict per control cycle over the whole flight: time (companion clock), level (0 ok,
    1 degraded, 2 untrusted; -1 where none was logged), the worst NIS ratio, and the phase. None for an older log."""
    if "integrity" not in flight:
        return None
    level = np.array([LEVELS.index(v) if v in LEVELS else -1 for v in flight["integrity"]])
    return {"t": _floats(flight["t_s"]), "level": level, "nis_ratio": _floats(flight["nis_ratio"]),
            "reason": flight["integrity_reason"], "airborne": np.isin(flight["phase"], _in_flight())}


def integrity_summary(series: dict | None) -> dict | None:
    """Share of airborne cycles at each level, the worst NIS ratio (p99, max) and the first time each level
    other than ok was reached, with its reason."""
    if series is None:
        return None
    air = series["airborne"] & (series["level"] >= 0)
    n = int(air.sum())
    out = {"cycles": n, **{f"{name}_pct": (100.0 * float(np.sum(series["level"][air] == k)) / n if n else 0.0)
                           for k, name in enumerate(LEVELS)}, "first": {}}
    ratio = series["nis_ratio"][air]
    ratio = ratio[np.isfinite(ratio)]
    out["nis_ratio_p99"] = float(np.percentile(ratio, 99)) if ratio.size else None
    out["nis_ratio_max"] = float(ratio.max()) if ratio.size else None
    for k, name in enumerate(LEVELS[1:], start=1):
        hits = np.flatnonzero(air & (series["level"] == k))
        if hits.size:
            i = int(hits[0])
            out["first"][name] = {"t_s": float(series["t"][i]), "reason": series["reason"][i]}
    return out


def wind_series(flight: dict, rows: np.ndarray) -> dict | None:
    """The estimator's wind (north, east) and its uncertainty per control cycle (flight.csv rows ``rows``).
    None for a log written before the wind was estimated."""
    if "wind_n_m_s" not in flight:
        return None
    return {"wind_ne": np.column_stack([_floats(flight[c])[rows] for c in ("wind_n_m_s", "wind_e_m_s")]),
            "wind_std": _floats(flight["wind_std_m_s"])[rows]}


def wind_summary(series: dict | None, truth_ne: np.ndarray | None) -> dict | None:
    """The wind estimate at the end and its uncertainty; against the true wind (``truth_ne``, the same rows),
    the error at the end and the RMS error over the rows."""
    if series is None or not np.isfinite(series["wind_ne"][-1]).all():
        return None
    est = series["wind_ne"]
    out = {"end_ne_m_s": [float(v) for v in est[-1]], "end_std_m_s": float(series["wind_std"][-1]),
           "truth_end_ne_m_s": None, "error_end_m_s": None, "error_rms_m_s": None}
    if truth_ne is not None:
        error = np.linalg.norm(est - truth_ne, axis=1)
        error = error[np.isfinite(error)]
        out.update(truth_end_ne_m_s=[float(v) for v in truth_ne[-1]], error_end_m_s=float(error[-1]),
                   error_rms_m_s=float(np.sqrt(np.mean(error ** 2))))
    return out


def _floats(column: list[str]) -> np.ndarray:
    return np.array([float(v) if v else math.nan for v in column])


# The reference point follows the flight along the path (never the globally nearest point, which on an
# out-and-back or self-crossing route can be a point of another leg): each sample's is searched from the furthest
# arc length reached so far, at most REACH_BACK_M behind it (the vehicle short of a reversal, noise while braking)
# and REACH_AHEAD_M plus what MAX_SPEED_M_S covers until the sample ahead of it (a corner cut short: the next
# samples catch up). Where two legs lie on one line (the reversal of an out-and-back), the tie goes to the leg
# the vehicle is moving along.
REACH_BACK_M = 0.3
REACH_AHEAD_M = 1.0
MAX_SPEED_M_S = 10.0
_TIE_M2 = 1e-8   # squared distances this close are a tie


def path_distance_and_tangent(points: np.ndarray, path: np.ndarray, t_s: np.ndarray | None = None,
                              velocities: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each point (in flight order), the distance to the polyline ``path``, the unit tangent at its
    reference point and how far along the path that point is (m), found locally along the path (see
    REACH_BACK_M): the route's legs in the order they are flown, so a return leg over an outbound one, a
    crossing or the next lap is measured against itself. ``t_s``: the points' times (the search reaches further
    after a gap); ``velocities``: which of two legs on one line. A path of one point (a one-waypoint route: a
    hover) has no direction: the distance to it, a zero tangent, 0 along it."""
    if len(path) == 0:
        raise ValueError("no planned path to measure against")
    points = np.asarray(points, dtype=float)
    path = np.asarray(path, dtype=float)
    if len(path) == 1:
        return np.linalg.norm(points - path[0], axis=1), np.zeros((len(points), 3)), np.zeros(len(points))
    a = path[:-1]
    seg = path[1:] - a
    length = np.sqrt(np.einsum("ij,ij->i", seg, seg))
    unit = np.where(length[:, None] > 1e-12, seg / np.maximum(length, 1e-12)[:, None], 0.0)
    start_s = np.concatenate(([0.0], np.cumsum(length)[:-1]))
    end_s = start_s + length
    offset = np.einsum("ij,ij->i", unit, a)   # each segment's start along its own direction
    gaps = np.diff(t_s, prepend=t_s[0]) if t_s is not None else np.zeros(len(points))
    dist = np.empty(len(points))
    tangent = np.empty((len(points), 3))
    at_s = np.empty(len(points))
    reached = 0.0
    for i, p in enumerate(points):
        s_lo = max(reached - REACH_BACK_M, 0.0)
        s_hi = reached + REACH_AHEAD_M + MAX_SPEED_M_S * max(float(gaps[i]), 0.0)
        lo = min(int(np.searchsorted(end_s, s_lo, side="left")), len(seg) - 1)
        hi = max(int(np.searchsorted(start_s, s_hi, side="right")), lo + 1)
        u = unit[lo:hi]
        along = np.minimum(np.maximum(u @ p - offset[lo:hi], np.maximum(s_lo - start_s[lo:hi], 0.0)), length[lo:hi])
        off = a[lo:hi] + along[:, None] * u - p
        d2 = (off * off).sum(axis=1)
        tied = np.flatnonzero(d2 <= d2.min() + _TIE_M2)
        best = int(tied[0])
        if len(tied) > 1 and velocities is not None:
            best = int(tied[np.argmax(u[tied] @ velocities[i])])
        k = lo + best
        dist[i] = math.sqrt(d2[best])
        tangent[i] = unit[k]
        at_s[i] = start_s[k] + along[best]
        reached = max(reached, at_s[i])
    return dist, tangent, at_s


def track_metrics(positions: np.ndarray, velocities: np.ndarray, path: np.ndarray, t_s: np.ndarray | None = None
                  ) -> tuple[TrackMetrics, np.ndarray, np.ndarray, np.ndarray]:
    """The Table 1 metrics, and per sample the distance to the path, the along-track speed and the reference
    point's distance along the path."""
    dist, tangent, at_s = path_distance_and_tangent(positions, path, t_s, velocities)
    along = np.einsum("ij,ij->i", velocities, tangent)
    horizontal = np.linalg.norm(tangent[:, :2], axis=1)
    heading = np.where(horizontal[:, None] > 1e-9, tangent[:, :2] / np.maximum(horizontal, 1e-9)[:, None], 0.0)
    along_xy = np.einsum("ij,ij->i", velocities[:, :2], heading)
    return TrackMetrics(float(np.mean(dist)), float(np.max(dist)), float(np.mean(along)), float(np.max(along)),
                        float(np.max(along_xy)), float(np.max(np.abs(velocities[:, 2])))), dist, along, at_s


def load_flight(log_dir: Path) -> dict:
    log_dir = Path(log_dir)
    meta_path, flight_path = log_dir / "meta.json", log_dir / "flight.csv"
    for path in (meta_path, flight_path):
        if not path.exists():
            raise FileNotFoundError(f"{path}: not a flight log directory (no {path.name})")
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{meta_path}:{exc.lineno}: {exc.msg}") from None
    flight = read_csv(flight_path)
    truth = read_csv(log_dir / "truth.csv") if (log_dir / "truth.csv").exists() else None
    outcome = json.loads((log_dir / "outcome.json").read_text()) if (log_dir / "outcome.json").exists() else None
    runs_path = log_dir / "runs.jsonl"
    runs = [json.loads(line) for line in runs_path.read_text().splitlines() if line.strip()] if runs_path.exists() else []
    return {"meta": meta, "flight": flight, "truth": truth, "outcome": outcome, "runs": runs}


def reference(meta: dict):
    """Re-plan the logged route with the logged profile: the reference path and its planned speed."""
    from companion.config.schema import from_mapping
    from companion.planning.speed_profile import speed_profile
    from companion.planning.trajectory import PlannerConfig, plan_trajectory
    from profiles.schema import Profile

    profile = from_mapping(Profile, meta["profile_data"], "meta.json profile_data")
    points = [tuple(p) for p in meta["route_ned_m"]]
    plan = plan_trajectory(points, bool(meta["route_periodic"]), PlannerConfig.from_profile(profile))
    return profile, plan, speed_profile(plan, 0.05)


def flown_runs(data: dict) -> list[int]:
    """The mission runs (runs.jsonl indices) of a loaded log (``load_flight``) that reached trajectory mode;
    [] for a log without runs."""
    if not data["runs"] or "run" not in data["flight"]:
        return []
    return sorted({int(r) for r, phase in zip(data["flight"]["run"], data["flight"]["phase"])
                   if phase == "trajectory" and r != ""})


def analyse(log_dir: Path, run: int | None = None, data: dict | None = None) -> tuple[FlightReport, dict]:
    """Compute the report for one mission run (runs.jsonl: each MISSION_START; default the last one flown in
    trajectory mode); also returns the arrays the plots need. ``data``: the log already loaded."""
    from companion.planning.speed_profile import time_optimal_duration_s

    data = data if data is not None else load_flight(log_dir)
    meta, flight, truth = data["meta"], data["flight"], data["truth"]
    in_traj = np.array([p == "trajectory" for p in flight["phase"]])
    runs = data["runs"]
    if runs and "run" in flight:
        flown = flown_runs(data)
        if run is None and flown:
            run = flown[-1]
        if run is not None:
            if not 0 <= run < len(runs):
                raise ValueError(f"{log_dir}: no mission run {run} (runs.jsonl has {len(runs)})")
            meta = dict(meta, **{k: runs[run][k] for k in ("mission", "route_ned_m", "route_periodic", "profile_data")})
            in_traj &= np.array([r == str(run) for r in flight["run"]])
    profile, plan, prof = reference(meta)
    if not in_traj.any():
        raise ValueError(f"{log_dir}: the flight never reached trajectory mode (see events.log)")
    t = _floats(flight["t_s"])[in_traj]
    pos = np.column_stack([_floats(flight[c])[in_traj] for c in ("north_m", "east_m", "down_m")])
    vel = np.column_stack([_floats(flight[c])[in_traj] for c in ("vn_m_s", "ve_m_s", "vd_m_s")])
    est_metrics, est_d, est_along, flown_s = track_metrics(pos, vel, prof.position_ned_m, t)
    flown_along = est_along
    route = np.array(meta["route_ned_m"], dtype=float)
    legs = np.linalg.norm(np.diff(route[:, :2], axis=0), axis=1)  # horizontal: the polygons' sides
    legs = legs[legs > 1e-6]
    arrays = {"t": t - t[0], "pos": pos, "vel": vel, "est_d": est_d, "est_along": est_along, "path": prof.position_ned_m,
              "planned_speed": _floats(flight["planned_speed_m_s"])[in_traj],
              "yaw": _floats(flight["yaw_rad"])[in_traj], "yaw_ref": _floats(flight["yaw_ref_rad"])[in_traj],
              "waypoints": route, "timing": timing_series(flight, in_traj), "integrity": integrity_series(flight),
              "wind": wind_series(flight, in_traj)}
    truth_metrics = drift = drift_pct = drift_distance = None
    distance = float(np.sum(np.linalg.norm(np.diff(pos, axis=0), axis=1)))
    if truth is not None:
        vt = _floats(flight["vehicle_t_s"])[in_traj]
        tt = _floats(truth["t_s"])
        if np.isnan(vt).any():
            raise ValueError(f"{log_dir}: flight.csv lacks vehicle_t_s, cannot align with truth.csv")
        truth_ned = np.column_stack([_floats(truth[c]) for c in ("north_m", "east_m", "down_m")])
        tpos = np.column_stack([np.interp(vt, tt, truth_ned[:, k]) for k in range(3)])
        tvel = np.column_stack([np.interp(vt, tt, _floats(truth[c])) for c in ("vn_m_s", "ve_m_s", "vd_m_s")])
        truth_metrics, true_d, true_along, flown_s = track_metrics(tpos, tvel, prof.position_ned_m, t)
        flown_along = true_along
        distance = float(np.sum(np.linalg.norm(np.diff(tpos, axis=0), axis=1)))
        drift = float(np.linalg.norm(pos[-1] - tpos[-1]))
        # the error since take-off (the estimate starts at the truth's origin) against the distance flown since then:
        # the route's distance alone put the take-off's and the approach's error over the route (issue 13)
        drift_distance = float(np.sum(np.linalg.norm(np.diff(np.vstack([truth_ned[tt <= vt[-1]], tpos[-1:]]), axis=0),
                                                     axis=1)))
        drift_pct = 100.0 * drift / max(drift_distance, 1e-9)
        arrays.update(truth_pos=tpos, truth_d=true_d, truth_along=true_along,
                      truth_yaw=np.interp(vt, tt, np.unwrap(_floats(truth["yaw_rad"]))))
        if "wind_n_m_s" in truth:
            arrays["truth_wind"] = np.column_stack([np.interp(vt, tt, _floats(truth[c])) for c in ("wind_n_m_s", "wind_e_m_s")])
    env = profile.envelope
    duration = float(t[-1] - t[0])
    # the bound of the flight as flown: over the part of the path between the first and the last reference point
    # of trajectory mode, from the along-track speed the vehicle had there (truth when the log has it); from rest
    # to rest over the whole path it was longer than a flight whose trajectory mode ends before it stops (issue 13)
    min_time = time_optimal_duration_s(prof, env.a_xy_max_m_s2, max(float(flown_along[0]), 0.0),
                                       max(float(flown_along[-1]), 0.0), float(flown_s[0]), float(flown_s[-1]))
    completed = bool(data["outcome"].get("completed")) if data["outcome"] else False
    report = FlightReport(mission=meta.get("mission", ""), profile=profile.name, samples=int(in_traj.sum()),
                          leg_mean_m=float(np.mean(legs)) if len(legs) else 0.0, duration_s=duration,
                          estimate=est_metrics, truth=truth_metrics, drift_m=drift, drift_pct=drift_pct,
                          drift_distance_m=drift_distance,
                          distance_flown_m=distance, planned_duration_s=prof.duration_s, min_time_s=min_time,
                          min_time_ratio=duration / min_time if min_time > 0 else math.nan, completed=completed,
                          run=run, runs=max(len(runs), 1), timing=timing_stats(arrays["timing"]),
                          integrity=integrity_summary(arrays["integrity"]),
                          wind=wind_summary(arrays["wind"], arrays.get("truth_wind")),
                          ground_links=meta.get("gcs_links") or None)
    if report.integrity is not None:
        report.integrity["nis_tolerance_x"] = profile.integrity.nis_tolerance_x
    return report, arrays


def format_report(report: FlightReport) -> str:
    paper = PAPER_TABLE1.get(report.mission)
    of_runs = f" (mission run {report.run} of runs 0-{report.runs - 1}; --run N for another)" if report.runs > 1 else ""
    lines = [f"flight: mission {report.mission}, profile {report.profile}, "
             f"{'completed and landed' if report.completed else 'NOT completed'}{of_runs}",
             f"{'':22}{'d_mean[m]':>10}{'d_max[m]':>10}{'v_mean[m/s]':>12}{'v_max[m/s]':>11}{'leg[m]':>8}{'t[s]':>8}"]

    def row(name, m: TrackMetrics):
        return (f"{name:22}{m.d_mean_m:10.2f}{m.d_max_m:10.2f}{m.v_mean_m_s:12.2f}{m.v_max_m_s:11.2f}"
                f"{report.leg_mean_m:8.2f}{report.duration_s:8.1f}")

    lines.append(row("vs estimate", report.estimate))
    if report.truth is not None:
        lines.append(row("vs ground truth", report.truth))
    if paper:
        lines.append(f"{'paper Table 1':22}{paper['d_mean_m']:10.2f}{paper['d_max_m']:10.2f}{paper['v_mean_m_s']:12.2f}"
                     f"{paper['v_max_m_s']:11.2f}{paper['leg_mean_m']:8.2f}{paper['duration_s']:8.1f}")
    limits = [f"{name} {m.v_along_xy_max_m_s:.2f} / {m.v_z_max_m_s:.2f} m/s"
              for name, m in (("estimate", report.estimate), ("truth", report.truth)) if m is not None]
    lines.append("largest along-track horizontal / vertical speed (the envelope's v_at_max, v_at_z_max): "
                 + ", ".join(limits))
    if report.drift_m is not None and report.distance_flown_m >= 1.0:
        since = report.drift_distance_m if report.drift_distance_m is not None else report.distance_flown_m
        lines.append(f"estimate drift at the route's end: {report.drift_m:.2f} m = {report.drift_pct:.2f} % of the "
                     f"{since:.1f} m flown since take-off ({report.distance_flown_m:.1f} m of them on the route)")
    elif report.drift_m is not None:   # a hover: a share of nothing flown says nothing
        lines.append(f"estimate drift at the end: {report.drift_m:.2f} m ({report.distance_flown_m:.1f} m flown)")
    if report.min_time_s > 0:
        lines.append(f"time in trajectory mode {report.duration_s:.1f} s; planned {report.planned_duration_s:.1f} s; "
                     f"time-optimal on the same path and limits {report.min_time_s:.1f} s "
                     f"(ratio {report.min_time_ratio:.2f})")
    else:
        lines.append(f"time in trajectory mode {report.duration_s:.1f} s: a route with no leg to fly (one waypoint); "
                     "d_mean and d_max are the distances from it")
    w = report.wind
    if w is not None:
        line = (f"wind estimate at the end: {w['end_ne_m_s'][0]:.2f} N / {w['end_ne_m_s'][1]:.2f} E m/s "
                f"(+- {w['end_std_m_s']:.2f})")
        if w["truth_end_ne_m_s"] is not None:
            line += (f"; truth {w['truth_end_ne_m_s'][0]:.2f} N / {w['truth_end_ne_m_s'][1]:.2f} E: error "
                     f"{w['error_end_m_s']:.2f} m/s (RMS {w['error_rms_m_s']:.2f} m/s in trajectory mode)")
        lines.append(line)
    for name, label in (("lateness_ms", "control cycle lateness"), ("cycle_ms", "control cycle duration"),
                        ("capture_to_command_ms", "capture to command")):
        stats = (report.timing or {}).get(name)
        if stats:
            lines.append(f"{label:24} p50 {stats['p50']:6.2f} ms, p99 {stats['p99']:6.2f} ms, max {stats['max']:6.2f} ms "
                         f"({stats['n']} cycles)")
    for connection, link in (report.ground_links or {}).items():
        if link.get("signing"):
            lines.append(f"ground-station link {connection}: signed; {link['accepted']} frames accepted, dropped "
                         f"{link['unsigned']} unsigned, {link['bad_signature']} with a bad signature, "
                         f"{link['replayed']} replayed, {link['not_allowed']} from systems not allowed")
        else:
            lines.append(f"ground-station link {connection}: NOT signed (docs/security.md)")
    i = report.integrity
    if i and i["cycles"]:
        ratio = f"; worst NIS / its bound: p99 {i['nis_ratio_p99']:.2f}, max {i['nis_ratio_max']:.2f}" \
            if i["nis_ratio_max"] is not None else ""
        lines.append(f"{'integrity in flight':24} ok {i['ok_pct']:.1f} %, degraded {i['degraded_pct']:.1f} %, "
                     f"untrusted {i['untrusted_pct']:.1f} % of {i['cycles']} cycles{ratio}")
        for name, first in i["first"].items():
            lines.append(f"{'':24} first {name} at t={first['t_s']:.2f} s: {first['reason']}")
    return "\n".join(lines)


def write_summary(report: FlightReport, log_dir: Path) -> Path:
    path = Path(log_dir) / "summary.json"
    path.write_text(json.dumps(asdict(report), indent=2))
    return path


def plot_report(report: FlightReport, arrays: dict, out_dir: Path) -> list[Path]:
    """Figs. 6-8 style: 3-D and top view of reference vs flown, along-track speed, yaw, tracking error."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from companion.plotting import equal_axes_3d

    out_dir = Path(out_dir)
    written = []
    path, pos, wps = arrays["path"], arrays["pos"], arrays["waypoints"]
    truth = arrays.get("truth_pos")
    title = f"{report.mission} ({report.profile})"

    fig = plt.figure(figsize=(8, 7))
    ax = fig.add_subplot(projection="3d")
    ax.plot(path[:, 1], path[:, 0], -path[:, 2], "k--", lw=1, label="reference")
    ax.plot(pos[:, 1], pos[:, 0], -pos[:, 2], "b", lw=1, label="estimate")
    if truth is not None:
        ax.plot(truth[:, 1], truth[:, 0], -truth[:, 2], "r", lw=1, alpha=0.7, label="ground truth")
    ax.scatter(wps[:, 1], wps[:, 0], -wps[:, 2], c="k", s=12)
    ax.set_xlabel("east [m]"), ax.set_ylabel("north [m]"), ax.set_zlabel("altitude [m]")
    ned = np.vstack([path, pos] + ([truth] if truth is not None else []))
    equal_axes_3d(ax, ned[:, [1, 0, 2]] * np.array([1.0, 1.0, -1.0]))   # east, north, up
    ax.set_title(f"{title}: reference vs flown")
    ax.legend()
    written.append(out_dir / "trajectory_3d.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 7))
    ax.plot(path[:, 1], path[:, 0], "k--", lw=1, label="reference")
    ax.plot(pos[:, 1], pos[:, 0], "b", lw=1, label="estimate")
    if truth is not None:
        ax.plot(truth[:, 1], truth[:, 0], "r", lw=1, alpha=0.7, label="ground truth")
    ax.plot(wps[:, 1], wps[:, 0], "ko", ms=4)
    ax.set_aspect("equal"), ax.grid(alpha=0.3), ax.legend()
    ax.set_xlabel("east [m]"), ax.set_ylabel("north [m]"), ax.set_title(f"{title}: top view")
    written.append(out_dir / "top_view.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)

    t = arrays["t"]
    fig, axes = plt.subplots(3, 1, figsize=(11, 9), sharex=True)
    axes[0].plot(t, arrays["planned_speed"], "k--", lw=1, label="planned")
    axes[0].plot(t, arrays["est_along"], "b", lw=1, label="estimate")
    if truth is not None:
        axes[0].plot(t, arrays["truth_along"], "r", lw=1, alpha=0.7, label="ground truth")
    axes[0].set_ylabel("along-track speed [m/s]"), axes[0].legend(), axes[0].grid(alpha=0.3)
    axes[1].plot(t, np.degrees(arrays["yaw_ref"]), "k--", lw=1, label="reference")
    axes[1].plot(t, np.degrees(np.unwrap(arrays["yaw"])), "b", lw=1, label="estimate")
    if truth is not None:
        axes[1].plot(t, np.degrees(arrays["truth_yaw"]), "r", lw=1, alpha=0.7, label="ground truth")
    axes[1].set_ylabel("yaw [deg]"), axes[1].legend(), axes[1].grid(alpha=0.3)
    axes[2].plot(t, arrays["est_d"], "b", lw=1, label="vs estimate")
    if truth is not None:
        axes[2].plot(t, arrays["truth_d"], "r", lw=1, alpha=0.7, label="vs ground truth")
    axes[2].set_ylabel("tracking error [m]"), axes[2].set_xlabel("time in trajectory mode [s]")
    axes[2].legend(), axes[2].grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    written.append(out_dir / "time_series.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)

    wind = arrays.get("wind")
    if wind is not None:
        fig, axes = plt.subplots(2, 1, figsize=(11, 5.5), sharex=True)
        true_wind = arrays.get("truth_wind")
        for k, (ax, name) in enumerate(zip(axes, ("north", "east"))):
            w, band = wind["wind_ne"][:, k], 2.0 * wind["wind_std"] / math.sqrt(2.0)   # per axis, about
            ax.plot(t, w, "b", lw=1, label="estimate")
            ax.fill_between(t, w - band, w + band, color="b", alpha=0.15, lw=0, label="+- 2 sigma")
            if true_wind is not None:
                ax.plot(t, true_wind[:, k], "r", lw=1, alpha=0.7, label="ground truth")
            ax.set_ylabel(f"wind {name} [m/s]"), ax.grid(alpha=0.3), ax.legend(loc="upper right")
        axes[1].set_xlabel("time in trajectory mode [s]")
        fig.suptitle(f"{title}: the estimator's wind (flight.csv wind_n_m_s, wind_e_m_s, wind_std_m_s)")
        fig.tight_layout()
        written.append(out_dir / "wind.png")
        fig.savefig(written[-1], dpi=110)
        plt.close(fig)

    timing = arrays.get("timing")
    if timing is not None:
        fig, axes = plt.subplots(2, 1, figsize=(11, 6.5), sharex=True)
        axes[0].plot(t, timing["lateness_ms"], "b.", ms=2, label="lateness (start behind its measurement or timer)")
        axes[0].plot(t, timing["cycle_ms"], "k.", ms=2, alpha=0.5, label="duration (computation)")
        axes[0].set_ylabel("control cycle [ms]"), axes[0].legend(loc="upper right"), axes[0].grid(alpha=0.3)
        measured = np.isfinite(timing["capture_to_command_ms"])
        axes[1].plot(t[measured], timing["capture_to_command_ms"][measured], "r.", ms=2)
        axes[1].set_ylabel("capture to command [ms]"), axes[1].set_xlabel("time in trajectory mode [s]")
        axes[1].grid(alpha=0.3)
        fig.suptitle(f"{title}: control-loop timing (flight.csv; on a lockstep run, simulated time)")
        fig.tight_layout()
        written.append(out_dir / "timing.png")
        fig.savefig(written[-1], dpi=110)
        plt.close(fig)

    integrity = arrays.get("integrity")
    if integrity is not None:
        fig, axes = plt.subplots(2, 1, figsize=(11, 5.5), sharex=True, gridspec_kw={"height_ratios": [1, 1.4]})
        ti, level = integrity["t"], integrity["level"]
        axes[0].step(ti, np.where(level >= 0, level, np.nan), "k", where="post", lw=1)
        for k, colour in enumerate(("tab:green", "tab:orange", "tab:red")):
            axes[0].fill_between(ti, -0.5, 2.5, where=level == k, step="post", color=colour, alpha=0.25, lw=0)
        axes[0].fill_between(ti, -0.5, 2.5, where=~integrity["airborne"], step="post", color="0.8", alpha=0.6, lw=0,
                             label="not in flight")
        axes[0].set_yticks(range(3), LEVELS), axes[0].set_ylim(-0.5, 2.5), axes[0].legend(loc="upper right")
        axes[1].plot(ti, integrity["nis_ratio"], "b", lw=1, label="worst sensor's windowed mean NIS / consistent bound")
        tolerance = (report.integrity or {}).get("nis_tolerance_x")
        axes[1].axhline(1.0, color="k", ls="--", lw=0.8)
        if tolerance:
            axes[1].axhline(tolerance, color="tab:orange", ls="--", lw=0.8, label="degraded above")
        axes[1].set_yscale("log"), axes[1].set_ylabel("NIS ratio"), axes[1].set_xlabel("flight time [s]")
        axes[1].legend(loc="upper right"), axes[1].grid(alpha=0.3)
        fig.suptitle(f"{title}: integrity monitor verdicts (flight.csv integrity, integrity_reason, nis_ratio)")
        fig.tight_layout()
        written.append(out_dir / "integrity.png")
        fig.savefig(written[-1], dpi=110)
        plt.close(fig)
    return written
