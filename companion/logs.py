"""The flight log directory, written by every flight (real or simulated) and read by ``companion report``.

    LOGDIR/
      meta.json     what flew: profile, mission, connection, versions, start time, the command line
      flight.csv    one row per control cycle: phase, estimate, setpoint, command (columns below)
      flow.csv      flights on the camera: one row per optical-flow sample (FLOW_COLUMNS)
      events.log    the flight's log lines (mode changes, planner events, warnings)
      flight.tlog   every MAVLink packet in and out (MAVProxy / QGroundControl / pymavlink read it)
      truth.csv     simulated flights only: the SITL's ground truth (sitl/truth.py TRUTH_COLUMNS)
      summary.json  the report's metrics (written by ``companion report``)
      frames/       with --record-frames: every camera frame the flow processed, PNG + timestamps.csv
      flow_replay.* ``companion flow LOGDIR``: the flow replayed offline (CSV, JSON, PNG)

Times: ``t_s`` is the companion's clock; ``vehicle_t_s`` the vehicle's boot time at the same
instant (from the last ATTITUDE), so the companion's rows align with the autopilot's own logs and
with the SITL's ``truth.csv``.
"""

from __future__ import annotations

import csv
import json
import logging
import math
from pathlib import Path

from companion.messages import AttitudeTarget, Setpoint, StateEstimate

FLIGHT_COLUMNS = ["t_s", "vehicle_t_s", "phase", "drone_mode", "north_m", "east_m", "down_m", "vn_m_s", "ve_m_s",
                  "vd_m_s", "roll_rad", "pitch_rad", "yaw_rad", "position_std_m", "control_mode", "fsm_state",
                  "ref_north_m", "ref_east_m", "ref_down_m", "ff_vn_m_s", "ff_ve_m_s", "ff_vd_m_s", "yaw_ref_rad",
                  "planned_speed_m_s", "target_waypoint", "cmd_roll_rad", "cmd_pitch_rad", "cmd_yaw_rate_rad_s",
                  "cmd_vd_m_s", "cmd_thrust_norm", "speed_limit_m_s", "flow_quality_norm", "run",
                  "trigger", "meas_source", "meas_seq", "meas_capture_s", "meas_fused_s", "lateness_ms", "cycle_ms",
                  "cmd_sent_s", "integrity", "integrity_reason", "nis_ratio", "climb_limit_m_s",
                  "wind_n_m_s", "wind_e_m_s", "wind_std_m_s"]


FLOW_COLUMNS = ["t_s", "vehicle_t_s", "forward_m_s", "right_m_s", "std_m_s", "quality_norm", "inliers", "features",
                "frame_vehicle_t_s", "roll0_rad", "pitch0_rad", "p_rad_s", "q_rad_s", "r_rad_s", "height0_m", "height1_m",
                "frame_seq", "capture_s", "fused_s"]


def _f(value: float | None, digits: int = 4) -> str:
    return "" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


class FlightLog:
    def __init__(self, directory: Path, meta: dict):
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.meta = dict(meta)
        self._write_meta()
        (self.directory / "runs.jsonl").unlink(missing_ok=True)   # a new flight: no runs of an old one
        self._file = open(self.directory / "flight.csv", "w", newline="", buffering=256 * 1024)
        self._csv = csv.writer(self._file)
        self._csv.writerow(FLIGHT_COLUMNS)
        self._handler = logging.FileHandler(self.directory / "events.log")
        self._handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
        logging.getLogger("companion").addHandler(self._handler)
        self.rows = 0
        self._flushed_s = -math.inf
        self._flow = None

    def _write_meta(self) -> None:
        partial = self.directory / "meta.json.part"
        partial.write_text(json.dumps(self.meta, indent=2, default=str))
        partial.replace(self.directory / "meta.json")

    def update_meta(self, **items) -> None:
        """Add what is learnt while flying (e.g. the telemetry sources) to meta.json."""
        self.meta.update(items)
        self._write_meta()

    @property
    def tlog_path(self) -> Path:
        return self.directory / "flight.tlog"

    @property
    def truth_path(self) -> Path:
        return self.directory / "truth.csv"

    def row(self, t_s: float, vehicle_t_s: float | None, phase: str, drone_mode: str, est: StateEstimate,
            sp: Setpoint | None, cmd: AttitudeTarget | None, speed_limit_m_s: float | None = None,
            flow_quality_norm: float | None = None, run: int | None = None, timing=None, verdict=None,
            nis_ratio: float | None = None) -> None:
        r = [_f(t_s, 3), _f(vehicle_t_s, 3), phase, drone_mode, *(_f(v) for v in est.position_ned_m),
             *(_f(v) for v in est.velocity_ned_m_s), _f(est.roll_rad, 5), _f(est.pitch_rad, 5), _f(est.yaw_rad, 5),
             _f(est.position_std_m)]
        if sp is not None:
            r += [sp.mode.value, sp.fsm_state.value, *(_f(v) for v in sp.position_ned_m),
                  *(_f(v) for v in sp.velocity_ff_ned_m_s), _f(sp.yaw_rad, 5), _f(sp.planned_speed_m_s),
                  "" if sp.target_waypoint is None else str(sp.target_waypoint)]
        else:
            r += [""] * 11
        if cmd is not None:
            r += [_f(cmd.roll_rad, 5), _f(cmd.pitch_rad, 5), _f(cmd.yaw_rate_rad_s, 5), _f(cmd.velocity_down_m_s),
                  _f(cmd.thrust_norm)]
        else:
            r += [""] * 5
        r += [_f(speed_limit_m_s, 3), _f(flow_quality_norm, 3), "" if run is None else str(run)]
        if timing is not None:
            m = timing.measurement
            r += [timing.trigger, m.source if m else "", "" if m is None or m.seq is None else str(m.seq),
                  _f(m.capture_s if m else None, 4), _f(m.fused_s if m else None, 4), _f(1e3 * timing.lateness_s, 2),
                  _f(1e3 * timing.duration_s if timing.duration_s is not None else None, 3),
                  _f(timing.command_sent_s, 4)]
        else:
            r += [""] * 8
        r += [verdict.level.label, verdict.reason, _f(nis_ratio, 3)] if verdict is not None else ["", "", ""]
        r += [_f(sp.climb_limit_m_s if sp is not None else None, 3), _f(est.wind_ne_m_s[0], 3), _f(est.wind_ne_m_s[1], 3),
              _f(est.wind_std_m_s, 3)]
        self._csv.writerow(r)
        self.rows += 1
        if t_s - self._flushed_s >= 1.0:  # at most a second behind on disk: tail -f, and little lost in a crash
            self._file.flush()
            self._flushed_s = t_s

    def mission_run(self, run: int, t_s: float, name: str, route_ned_m, periodic: bool, profile_data: dict) -> None:
        """A mission started (runs.jsonl): flight.csv rows with this ``run`` fly this route with this profile."""
        with open(self.directory / "runs.jsonl", "a") as f:
            f.write(json.dumps({"run": run, "t_s": t_s, "mission": name, "route_ned_m": [list(p) for p in route_ned_m],
                                "route_periodic": periodic, "profile_data": profile_data}, default=str) + "\n")

    def flow_row(self, vehicle_t_s: float, sample, frame_vehicle_t_s: float | None = None, motion=None,
                 frame_seq: int | None = None, capture_s: float | None = None, fused_s: float | None = None) -> None:
        """One optical-flow sample (flow.csv, written only when flying on the camera): with its frame's sequence
        number and capture time and the time it was fused, on the companion's clock."""
        if self._flow is None:
            self._flow_file = open(self.directory / "flow.csv", "w", newline="", buffering=64 * 1024)
            self._flow = csv.writer(self._flow_file)
            self._flow.writerow(FLOW_COLUMNS)
        self._flow.writerow([_f(sample.stamp_s, 3), _f(vehicle_t_s, 4), _f(sample.forward_m_s), _f(sample.right_m_s),
                             _f(sample.std_m_s), _f(sample.quality_norm, 3), sample.inliers, sample.features,
                             _f(frame_vehicle_t_s, 6)]   # the flow's inputs to 1e-7 rad: `companion flow` replays them
                            + ([_f(motion.roll_rad, 7), _f(motion.pitch_rad, 7), *(_f(r, 7) for r in motion.rates_rad_s),
                                _f(motion.height0_m, 6), _f(motion.height1_m, 6)] if motion is not None else [""] * 7)
                            + ["" if frame_seq is None else str(frame_seq), _f(capture_s, 4), _f(fused_s, 4)])

    def close(self) -> None:
        self._file.close()
        if self._flow is not None:
            self._flow_file.close()
        logging.getLogger("companion").removeHandler(self._handler)
        self._handler.close()


def read_csv(path: Path) -> dict[str, list[str]]:
    """A CSV file as columns of strings (empty cells stay empty)."""
    with open(path, newline="") as f:
        reader = csv.reader(f)
        header = next(reader)
        columns: dict[str, list[str]] = {name: [] for name in header}
        for line_no, row in enumerate(reader, start=2):
            if len(row) != len(header):
                if len(row) == 0:
                    continue
                raise ValueError(f"{path}:{line_no}: expected {len(header)} columns, got {len(row)}")
            for name, value in zip(header, row):
                columns[name].append(value)
    return columns


def last_phase(log_dir: Path) -> str:
    """The flight's current (last logged) phase, from events.log, which is written line by line while
    flying; "" before the first phase change. For scripts watching a flight from outside."""
    path = Path(log_dir) / "events.log"
    if not path.exists():
        return ""
    changes = [line.rsplit(" -> ", 1)[1].strip() for line in path.read_text().splitlines()
               if "companion.executor: phase " in line]
    return changes[-1] if changes else ""
