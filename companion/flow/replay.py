"""``companion flow``: the optical flow offline, from recorded frames and the motion that goes with them.

The same ``FlowEstimator`` the flight runs (companion/flow/velocity.py) turns frames into velocities; what the
flow node gets from the autopilot in flight (attitude at each frame's capture time, the gyro's mean rates over
the frame interval, the height at both frames) comes from one of:

- a flight log's ``flow.csv`` (``LoggedMotion``): exactly the inputs the flight used for each frame, so with
  the frames it recorded (``--record-frames``) the replay reproduces its samples;
- a motion CSV (``MotionTrack.from_csv``): columns ``t_s, roll_rad, pitch_rad, p_rad_s, q_rad_s, r_rad_s,
  height_m`` at any rate, on the frames' time base, interpolated as the flow node does (attitude linearly at
  the capture time, rates integrated by the trapezoid rule over the interval);
- a MAVLink log (``MotionTrack.from_tlog``): ATTITUDE for attitude and rates, a downward DISTANCE_SENSOR for
  the height (its range times the cosines of roll and pitch; else LOCAL_POSITION_NED's -z), on the autopilot's
  ``time_boot_ms``.

Ground truth, when given, is a SITL ``truth.csv`` (``t_s, vn_m_s, ve_m_s, yaw_rad``, turned into the heading
frame) or any CSV with ``t_s, forward_m_s, right_m_s``; the error of each sample is its distance to the truth
at the middle of its frame interval.
"""

from __future__ import annotations

import bisect
import csv
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from companion.flow.velocity import FlowEstimator, FrameMotion, FrameSizeError

MOTION_COLUMNS = ("t_s", "roll_rad", "pitch_rad", "p_rad_s", "q_rad_s", "r_rad_s", "height_m")
FRAME_TIME_MATCH_S = 2e-4     # flow.csv stores frame times to 0.1 ms
QUALITY_BANDS = (0.0, 0.2, 0.5, 0.8, 1.0001)


class ReplayError(Exception):
    """An input of the replay that cannot be used: the message names the file, line and column."""


def _header(path: Path) -> list[str]:
    """A CSV file's column names (ReplayError if it cannot be read)."""
    try:
        with open(path, newline="", errors="replace") as f:
            return [h.strip() for h in next(csv.reader(f), [])]
    except OSError as exc:
        raise ReplayError(f"{path}: cannot read: {exc.strerror or exc}") from None


def _columns(path: Path, required) -> dict[str, np.ndarray]:
    """Numeric columns of a CSV (empty cells: NaN); ReplayError naming the file and line."""
    try:
        with open(path, newline="", errors="replace") as f:
            reader = csv.reader(f)
            header = [h.strip() for h in next(reader, [])]
            missing = [c for c in required if c not in header]
            if missing:
                raise ReplayError(f"{path}:1: missing column(s) {', '.join(missing)} (has: {', '.join(header) or 'none'})")
            index = {name: header.index(name) for name in required}
            values: dict[str, list[float]] = {name: [] for name in required}
            for line_no, row in enumerate(reader, start=2):
                if not row:
                    continue
                for name, k in index.items():
                    cell = row[k].strip() if k < len(row) else ""
                    try:
                        values[name].append(float(cell) if cell else math.nan)
                    except ValueError:
                        raise ReplayError(f"{path}:{line_no}: {name}: {cell!r} is not a number") from None
    except OSError as exc:
        raise ReplayError(f"{path}: cannot read: {exc.strerror or exc}") from None
    return {name: np.asarray(v, dtype=float) for name, v in values.items()}


class MotionTrack:
    """Attitude, gyro rates and height as time series: the FrameMotion of any frame interval."""

    def __init__(self, t_s, roll_rad, pitch_rad, p_rad_s, q_rad_s, r_rad_s, height_m, source: str):
        t = np.asarray(t_s, dtype=float)
        keep = np.isfinite(t)
        order = np.argsort(t[keep], kind="stable")
        self.t = t[keep][order]
        if len(self.t) < 2:
            raise ReplayError(f"{source}: fewer than two motion samples")
        if np.any(np.diff(self.t) <= 0):
            raise ReplayError(f"{source}: two motion samples at the same time {self.t[np.argmin(np.diff(self.t))]:.6f} s")
        pick = lambda a: np.asarray(a, dtype=float)[keep][order]   # noqa: E731
        self.roll, self.pitch, self.height = pick(roll_rad), pick(pitch_rad), pick(height_m)
        self.rates = np.column_stack([pick(p_rad_s), pick(q_rad_s), pick(r_rad_s)])
        for name, a in (("roll_rad", self.roll), ("pitch_rad", self.pitch), ("height_m", self.height),
                        ("rates", self.rates)):
            if not np.all(np.isfinite(a)):
                raise ReplayError(f"{source}: {name} has empty or non-finite values")
        # running integral of the rates at the knots (trapezoid: exact for piecewise-linear rates)
        steps = 0.5 * (self.rates[1:] + self.rates[:-1]) * np.diff(self.t)[:, None]
        self._area = np.vstack([np.zeros(3), np.cumsum(steps, axis=0)])
        self.source = source

    @classmethod
    def from_csv(cls, path: Path) -> MotionTrack:
        c = _columns(Path(path), MOTION_COLUMNS)
        return cls(*(c[name] for name in MOTION_COLUMNS), source=str(path))

    @classmethod
    def from_tlog(cls, path: Path) -> MotionTrack:
        from pymavlink import mavutil

        try:
            log = mavutil.mavlink_connection(str(path), dialect="common", robust_parsing=True)
        except OSError as exc:
            raise ReplayError(f"{path}: cannot read: {exc.strerror or exc}") from None
        attitude, ranges, local = [], [], []
        while (msg := log.recv_match(type=["ATTITUDE", "DISTANCE_SENSOR", "LOCAL_POSITION_NED"])) is not None:
            kind = msg.get_type()
            if kind == "ATTITUDE":
                attitude.append((msg.time_boot_ms / 1e3, msg.roll, msg.pitch, msg.rollspeed, msg.pitchspeed,
                                 msg.yawspeed))
            elif kind == "DISTANCE_SENSOR" and msg.orientation == 25 and msg.current_distance > 0:  # pitch 270: down
                ranges.append((msg.time_boot_ms / 1e3, msg.current_distance / 100.0))
            elif kind == "LOCAL_POSITION_NED":
                local.append((msg.time_boot_ms / 1e3, -msg.z))
        heights = ranges or local
        if not attitude or not heights:
            raise ReplayError(f"{path}: needs ATTITUDE and DISTANCE_SENSOR (downward) or LOCAL_POSITION_NED messages; "
                              f"found {len(attitude)} ATTITUDE, {len(ranges)} DISTANCE_SENSOR, {len(local)} LOCAL_POSITION_NED")
        a = np.unique(np.array(attitude), axis=0)
        h = np.unique(np.array(heights), axis=0)
        a = a[np.concatenate([[True], np.diff(a[:, 0]) > 0])]
        h = h[np.concatenate([[True], np.diff(h[:, 0]) > 0])]
        height = np.interp(a[:, 0], h[:, 0], h[:, 1])
        if ranges:   # the rangefinder measures along the body's down axis: the height is its vertical part
            height = height * np.cos(a[:, 1]) * np.cos(a[:, 2])
        return cls(a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4], a[:, 5], height,
                   source=f"{path} ({'DISTANCE_SENSOR' if ranges else 'LOCAL_POSITION_NED'} height)")

    def covers(self, t_s: float) -> bool:
        return self.t[0] <= t_s <= self.t[-1]

    def _integral(self, t_s: float) -> np.ndarray:
        i = min(max(bisect.bisect_right(self.t, t_s) - 1, 0), len(self.t) - 2)
        h = self.t[i + 1] - self.t[i]
        dt = t_s - self.t[i]
        slope = (self.rates[i + 1] - self.rates[i]) / h
        return self._area[i] + self.rates[i] * dt + 0.5 * slope * dt * dt

    def motion(self, t0_s: float | None, t1_s: float) -> FrameMotion | None:
        if not self.covers(t1_s) or (t0_s is not None and not self.covers(t0_s)):
            return None
        if t0_s is None:
            roll, pitch, height = (float(np.interp(t1_s, self.t, a)) for a in (self.roll, self.pitch, self.height))
            return FrameMotion(roll, pitch, (0.0, 0.0, 0.0), height, height)
        rates = (self._integral(t1_s) - self._integral(t0_s)) / (t1_s - t0_s)
        return FrameMotion(float(np.interp(t0_s, self.t, self.roll)), float(np.interp(t0_s, self.t, self.pitch)),
                           tuple(float(r) for r in rates), float(np.interp(t0_s, self.t, self.height)),
                           float(np.interp(t1_s, self.t, self.height)))


class LoggedMotion:
    """The motion a flight gave the flow for each frame, and the sample it got (a flight log's flow.csv)."""

    COLUMNS = ("frame_vehicle_t_s", "roll0_rad", "pitch0_rad", "p_rad_s", "q_rad_s", "r_rad_s", "height0_m",
               "height1_m", "forward_m_s", "right_m_s", "quality_norm")

    def __init__(self, path: Path):
        c = _columns(Path(path), self.COLUMNS)
        keep = np.isfinite(c["frame_vehicle_t_s"]) & np.isfinite(c["height1_m"])
        self.columns = {name: v[keep] for name, v in c.items()}
        self.t = self.columns["frame_vehicle_t_s"]
        if len(self.t) == 0:
            raise ReplayError(f"{path}: no flow samples with their motion (frame_vehicle_t_s, roll0_rad, ...)")
        self.source = str(path)

    def _row(self, t_s: float) -> int | None:
        i = int(np.searchsorted(self.t, t_s))
        best = min((k for k in (i - 1, i) if 0 <= k < len(self.t)), key=lambda k: abs(self.t[k] - t_s))
        return best if abs(self.t[best] - t_s) <= FRAME_TIME_MATCH_S else None

    def covers(self, t_s: float) -> bool:
        return self._row(t_s) is not None

    def motion(self, t0_s: float | None, t1_s: float) -> FrameMotion | None:
        k = self._row(t1_s)
        if k is None:
            return None
        c = self.columns
        return FrameMotion(float(c["roll0_rad"][k]), float(c["pitch0_rad"][k]),
                           (float(c["p_rad_s"][k]), float(c["q_rad_s"][k]), float(c["r_rad_s"][k])),
                           float(c["height0_m"][k]), float(c["height1_m"][k]))

    def flight_sample(self, t1_s: float) -> tuple[float, float, float] | None:
        """(forward, right, quality) the flight measured on the frame captured at ``t1_s``."""
        k = self._row(t1_s)
        if k is None:
            return None
        return tuple(float(self.columns[name][k]) for name in ("forward_m_s", "right_m_s", "quality_norm"))


class Truth:
    """Ground-truth horizontal velocity in the heading frame (forward, right) at any time."""

    def __init__(self, path: Path):
        path = Path(path)
        if {"forward_m_s", "right_m_s"} <= set(_header(path)):
            c = _columns(path, ("t_s", "forward_m_s", "right_m_s"))
            self.t, self.forward, self.right = c["t_s"], c["forward_m_s"], c["right_m_s"]
        else:
            c = _columns(path, ("t_s", "vn_m_s", "ve_m_s", "yaw_rad"))
            yaw = np.unwrap(c["yaw_rad"])
            self.t = c["t_s"]
            self.forward = c["vn_m_s"] * np.cos(yaw) + c["ve_m_s"] * np.sin(yaw)
            self.right = -c["vn_m_s"] * np.sin(yaw) + c["ve_m_s"] * np.cos(yaw)
        if len(self.t) < 2 or np.any(np.diff(self.t) <= 0):
            raise ReplayError(f"{path}: the truth's t_s must increase, with two rows at least")
        self.source = str(path)

    def at(self, t_s: float) -> tuple[float, float] | None:
        if not self.t[0] <= t_s <= self.t[-1]:
            return None
        return float(np.interp(t_s, self.t, self.forward)), float(np.interp(t_s, self.t, self.right))


@dataclass
class ReplayRow:
    frame: int
    file: str
    capture_s: float
    t_s: float | None = None          # the sample's time (middle of its frame interval); None: no sample
    forward_m_s: float | None = None
    right_m_s: float | None = None
    std_m_s: float | None = None
    quality_norm: float | None = None
    inliers: int | None = None
    features: int | None = None
    process_ms: float | None = None
    truth_forward_m_s: float | None = None
    truth_right_m_s: float | None = None
    error_m_s: float | None = None
    flight_forward_m_s: float | None = None
    flight_right_m_s: float | None = None
    problem: str = ""


@dataclass
class ReplayResult:
    rows: list[ReplayRow] = field(default_factory=list)
    frames: int = 0
    samples: int = 0
    rejected: int = 0
    no_motion: int = 0

    def sampled(self) -> list[ReplayRow]:
        return [r for r in self.rows if r.t_s is not None]


def replay(frames, motion, camera, flow_settings, truth: Truth | None = None, restarted=frozenset(),
           name_of=None, progress=None) -> ReplayResult:
    """Run the flow estimator over ``frames`` (companion.flow.frames.Frame, stamped with their capture times on
    the motion's time base) with ``motion`` (MotionTrack or LoggedMotion). As in flight, a frame the flow cannot
    use (unreadable, another aspect ratio) restarts the tracks and gives no sample; so does a frame the motion
    does not cover. ``restarted``: sequence numbers before which the recorded flight restarted its tracks;
    ``name_of(frame)``: the frame's file name for the output; ``progress(frames_done)``: called per frame."""
    estimator = FlowEstimator(camera, flow_settings)
    result = ReplayResult()
    previous_t: float | None = None
    logged = isinstance(motion, LoggedMotion)

    def restart():
        nonlocal previous_t
        estimator.reset()
        previous_t = None

    for frame in frames:
        row = ReplayRow(frame.seq, name_of(frame) if name_of else str(frame.seq), frame.vehicle_time_s)
        result.rows.append(row)
        result.frames += 1
        if progress is not None:
            progress(result.frames)
        if frame.seq in restarted:
            restart()
        if frame.image is None:
            row.problem = frame.problem or "unreadable"
            result.rejected += 1
            restart()
            continue
        m = motion.motion(previous_t, frame.vehicle_time_s)
        if m is None and logged:
            # No sample in flight: its tracker had nothing to track from (the first frame, or one after a restart
            # or without features). Restarting leaves the tracker in the state the flight's was in; the frame's
            # motion is not used.
            restart()
            m = FrameMotion(0.0, 0.0, (0.0, 0.0, 0.0), 1.0, 1.0)
        elif m is None:
            row.problem = "no motion at this time"
            result.no_motion += 1
            restart()
            continue
        started = time.perf_counter()
        try:
            sample = estimator.process(frame.image, frame.vehicle_time_s, m)
        except FrameSizeError as exc:
            row.problem = str(exc)
            result.rejected += 1
            restart()
            continue
        row.process_ms = 1e3 * (time.perf_counter() - started)
        previous_t = frame.vehicle_time_s
        if sample is None:
            continue
        result.samples += 1
        row.t_s, row.forward_m_s, row.right_m_s = sample.stamp_s, sample.forward_m_s, sample.right_m_s
        row.std_m_s, row.quality_norm = sample.std_m_s, sample.quality_norm
        row.inliers, row.features = sample.inliers, sample.features
        if truth is not None and (tv := truth.at(sample.stamp_s)) is not None:
            row.truth_forward_m_s, row.truth_right_m_s = tv
            row.error_m_s = math.hypot(sample.forward_m_s - tv[0], sample.right_m_s - tv[1])
        if logged and (flown := motion.flight_sample(frame.vehicle_time_s)) is not None:
            row.flight_forward_m_s, row.flight_right_m_s = flown[0], flown[1]
    return result


def open_motion(path: Path):
    """A motion source from a path: a flight log directory or its flow.csv (LoggedMotion), a motion CSV
    (MOTION_COLUMNS), or a MAVLink log (.tlog)."""
    path = Path(path)
    if path.is_dir():
        path = path / "flow.csv"
    if not path.is_file():
        raise ReplayError(f"{path}: no such file")
    if path.suffix.lower() in (".tlog", ".mavlink"):
        return MotionTrack.from_tlog(path)
    if "frame_vehicle_t_s" in _header(path):
        return LoggedMotion(path)
    return MotionTrack.from_csv(path)


ROW_COLUMNS = ["frame", "file", "capture_s", "t_s", "forward_m_s", "right_m_s", "std_m_s", "quality_norm", "inliers",
               "features", "process_ms", "truth_forward_m_s", "truth_right_m_s", "error_m_s", "flight_forward_m_s",
               "flight_right_m_s", "problem"]


def write_rows(result: ReplayResult, path: Path) -> None:
    def cell(v):
        if v is None:
            return ""
        return f"{v:.6f}" if isinstance(v, float) else str(v)

    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(ROW_COLUMNS)
        for r in result.rows:
            writer.writerow([cell(getattr(r, name)) for name in ROW_COLUMNS])


def _percentiles(errors: np.ndarray) -> dict:
    if len(errors) == 0:
        return {"n": 0}
    return {"n": int(len(errors)), "rms_m_s": float(np.sqrt(np.mean(errors ** 2))),
            "p50_m_s": float(np.percentile(errors, 50)), "p95_m_s": float(np.percentile(errors, 95)),
            "max_m_s": float(np.max(errors))}


def statistics(result: ReplayResult, low_quality_norm: float) -> dict:
    """Counts; against the truth, error percentiles overall, per quality band and for the samples the flight would
    trust (quality >= ``low_quality_norm``); against the flight's own samples, the largest difference."""
    rows = result.sampled()
    stats: dict = {"frames": result.frames, "samples": result.samples, "rejected": result.rejected,
                   "no_motion": result.no_motion}
    times = [r.process_ms for r in result.rows if r.process_ms is not None]
    if times:
        stats["process_ms"] = {"p50": float(np.percentile(times, 50)), "p99": float(np.percentile(times, 99))}
    judged = [r for r in rows if r.error_m_s is not None]
    if judged:
        errors = np.array([r.error_m_s for r in judged])
        quality = np.array([r.quality_norm for r in judged])
        stats["error"] = _percentiles(errors)
        stats["error_trusted"] = dict(_percentiles(errors[quality >= low_quality_norm]), quality_min=low_quality_norm)
        stats["error_by_quality"] = [dict(_percentiles(errors[(quality >= lo) & (quality < hi)]), quality_from=lo,
                                          quality_to=min(hi, 1.0)) for lo, hi in zip(QUALITY_BANDS, QUALITY_BANDS[1:])]
    compared = [r for r in rows if r.flight_forward_m_s is not None]
    if compared:
        diff = [max(abs(r.forward_m_s - r.flight_forward_m_s), abs(r.right_m_s - r.flight_right_m_s)) for r in compared]
        stats["flight"] = {"compared": len(compared), "max_difference_m_s": float(max(diff))}
    return stats


def plot_replay(result: ReplayResult, path: Path, title: str, low_quality_norm: float) -> Path:
    """Velocity against truth (and the flight's own samples) over time, and error against quality."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result.sampled()
    t = np.array([r.t_s for r in rows])
    has_truth = any(r.truth_forward_m_s is not None for r in rows)
    fig, axes = plt.subplots(3 if has_truth else 2, 1, figsize=(10, 9 if has_truth else 6))
    for ax, name, label in ((axes[0], "forward", "forward [m/s]"), (axes[1], "right", "right [m/s]")):
        ax.plot(t, [getattr(r, f"{name}_m_s") for r in rows], ".", ms=2, label="flow (replay)")
        if has_truth:
            tt = [r.t_s for r in rows if r.truth_forward_m_s is not None]
            ax.plot(tt, [getattr(r, f"truth_{name}_m_s") for r in rows if r.truth_forward_m_s is not None], "k-",
                    lw=1, label="truth")
        if any(r.flight_forward_m_s is not None for r in rows):
            tf = [r.t_s for r in rows if r.flight_forward_m_s is not None]
            ax.plot(tf, [getattr(r, f"flight_{name}_m_s") for r in rows if r.flight_forward_m_s is not None], "r+",
                    ms=3, alpha=0.5, label="flow (in flight)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[1].set_xlabel("capture time [s]")
    axes[0].set_title(title)
    if has_truth:
        judged = [r for r in rows if r.error_m_s is not None]
        ax = axes[2]
        ax.semilogy([r.quality_norm for r in judged], [max(r.error_m_s, 1e-4) for r in judged], ".", ms=2)
        ax.axvline(low_quality_norm, color="r", lw=1, ls="--", label=f"flow.low_quality_norm {low_quality_norm:g}")
        ax.set_xlabel("quality"), ax.set_ylabel("|error| [m/s]")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
