"""Replay of a recorded autopilot session (.tlog, both directions) through the driver's telemetry decoder
and the companion's estimator, against the simulator's ground truth recorded in the same log.

The recordings in ``tests/data/ardupilot-copter-sitl`` (ArduCopter with and without GPS) and
``tests/data/px4-sih-sitl`` (PX4 1.14.3 SIH) hold what the autopilot sent (component 1), what the
scripted companion sent (component 191), and the simulator's truth: ArduPilot's SIM_STATE (altitude
AMSL, NED velocity) or PX4 SIH's HIL_STATE_QUATERNION (altitude in mm, velocity in cm/s). Time is the
tlog's receipt time, the same clock the live driver stamps samples with.

What comes out: the companion's height and horizontal velocity against the truth while airborne,
where each quantity came from, the stream requests and how the autopilot answered them, and every
refused command with the autopilot's reasons (STATUSTEXT, or PX4's EVENT arming checks).
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from companion.estimation.fusion import SampleFusion
from companion.messages import Quantity, VelocityNedSample
from drivers.mavlink.conventions import (AUTOPILOT_COMPONENT_ID, COMPANION_COMPONENT_ID, custom_from_set_mode_params,
                                         mavlink)
from drivers.mavlink.px4_events import EVENT_ID, decode_event
from drivers.mavlink.refusals import TEXT_WINDOW_S, Refusals
from drivers.mavlink.streams import StreamRequest, command_name, result_name, warn_refused
from drivers.mavlink.telemetry import Telemetry

AIRBORNE_M = 0.3   # truth height above which the vehicle counts as flying


@dataclass(frozen=True)
class Refusal:
    stamp_s: float
    command: str
    result: str
    reasons: str


@dataclass
class AutopilotReplay:
    autopilot: int | None = None
    truth_t_s: list = field(default_factory=list)
    truth_height_m: list = field(default_factory=list)
    truth_velocity_ne_m_s: list = field(default_factory=list)
    estimate_height_m: list = field(default_factory=list)
    estimate_velocity_ne_m_s: list = field(default_factory=list)
    reported_velocity_ne_m_s: list = field(default_factory=list)   # the autopilot's own latest velocity, NaN if none
    truth_position_ne_m: list = field(default_factory=list)         # from where the estimator started
    estimate_position_ne_m: list = field(default_factory=list)
    streams: dict[int, StreamRequest] = field(default_factory=dict)
    refusals: list[Refusal] = field(default_factory=list)
    sources: dict[str, str] = field(default_factory=dict)     # per quantity, what it came from most while airborne
    events: list[tuple[float, str]] = field(default_factory=list)   # PX4 EVENT texts
    statustexts: list[tuple[float, str]] = field(default_factory=list)

    def _airborne(self) -> np.ndarray:
        return np.asarray(self.truth_height_m) > AIRBORNE_M

    @property
    def height_errors_m(self) -> np.ndarray:
        h = np.asarray(self.estimate_height_m) - np.asarray(self.truth_height_m)
        return h[self._airborne()]

    @property
    def velocity_errors_m_s(self) -> np.ndarray:
        v = np.asarray(self.estimate_velocity_ne_m_s) - np.asarray(self.truth_velocity_ne_m_s)
        return np.hypot(v[:, 0], v[:, 1])[self._airborne()]

    @property
    def reported_velocity_errors_m_s(self) -> np.ndarray:
        """The autopilot's own velocity against the truth (what the companion's estimate is compared with)."""
        v = np.asarray(self.reported_velocity_ne_m_s) - np.asarray(self.truth_velocity_ne_m_s)
        errors = np.hypot(v[:, 0], v[:, 1])[self._airborne()]
        return errors[np.isfinite(errors)]

    def summary(self) -> dict:
        h, v = self.height_errors_m, self.velocity_errors_m_s
        reported = self.reported_velocity_errors_m_s
        p = np.asarray(self.estimate_position_ne_m) - np.asarray(self.truth_position_ne_m)
        position = np.hypot(p[:, 0], p[:, 1])[self._airborne()]
        return {"airborne_samples": int(len(h)),
                "position_rms_m": float(np.sqrt(np.mean(position ** 2))), "position_end_m": float(position[-1]),
                "height_rms_m": float(np.sqrt(np.mean(h ** 2))), "height_max_m": float(np.max(np.abs(h))),
                "velocity_rms_m_s": float(np.sqrt(np.mean(v ** 2))), "velocity_max_m_s": float(np.max(v)),
                "autopilot_velocity_rms_m_s": float(np.sqrt(np.mean(reported ** 2))) if len(reported) else None,
                "sources": dict(self.sources)}


def read_tlog(path: Path):
    """(receipt time s, message) for every packet of a .tlog, both directions."""
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    while True:
        msg = log.recv_match()
        if msg is None:
            return
        yield msg._timestamp, msg


EARTH_RADIUS_M = 6371000.0


def _truth(msg) -> tuple[float, float, float, float, float] | None:
    """(altitude AMSL m, v_north m/s, v_east m/s, latitude deg, longitude deg) from the simulator's truth
    message, if ``msg`` is one."""
    kind = msg.get_type()
    if kind == "SIM_STATE":   # ArduPilot SITL: alt m, vn/ve m/s, lat/lon deg (lat_int/lon_int 1e7)
        return float(msg.alt), float(msg.vn), float(msg.ve), msg.lat_int / 1e7, msg.lon_int / 1e7
    if kind == "HIL_STATE_QUATERNION":  # PX4 SIH: alt mm, vx/vy cm/s, lat/lon 1e7
        return msg.alt / 1000.0, msg.vx / 100.0, msg.vy / 100.0, msg.lat / 1e7, msg.lon / 1e7
    return None


def _truth_attitude(msg) -> tuple[float, float] | None:
    """(roll, pitch) in rad from the simulator's truth message, if ``msg`` carries the attitude: ArduPilot
    SITL's SIMSTATE, PX4 SIH's HIL_STATE_QUATERNION (a quaternion, w first)."""
    kind = msg.get_type()
    if kind == "SIMSTATE":
        return float(msg.roll), float(msg.pitch)
    if kind == "HIL_STATE_QUATERNION":
        w, x, y, z = msg.attitude_quaternion
        return math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)), math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    return None


@dataclass(frozen=True)
class AttitudeErrorStats:
    """The reported attitude's (ATTITUDE) errors in a recorded session, per axis (roll, pitch), in rad:
    against the simulator's truth, its mean, its standard deviation and its correlation time (the lag at
    which its autocorrelation falls to 1/e); and from ATTITUDE alone, how far successive samples differ from
    their own rates' trapezoid times dt (``residual_rad``), split by the residuals' lag-1 correlation into
    white noise on the attitude (``white_rad``: pure attitude noise gives -0.5) and noise on the rates
    (``rate_noise_rad_s``: +0.5). The SITL's attitude model (sitl.server.AttitudeError) is set from these."""

    samples: int
    mean_rad: tuple[float, float]
    std_rad: tuple[float, float]
    tau_s: tuple[float, float]
    residual_rad: tuple[float, float]
    white_rad: tuple[float, float]
    rate_noise_rad_s: tuple[float, float]
    period_s: float


def _correlation_time_s(e: np.ndarray, period_s: float) -> float:
    e = e - e.mean()
    var = float(np.dot(e, e))
    for lag in range(1, len(e) // 2):
        if float(np.dot(e[:-lag], e[lag:])) < var / math.e:
            return lag * period_s
    return len(e) // 2 * period_s


def attitude_error_stats(path: Path) -> AttitudeErrorStats:
    """The reported attitude's errors in the recorded session at ``path`` (see AttitudeErrorStats). The truth
    is matched to the attitude at the truth message's receipt time (interpolated): the simulators' truth
    messages carry no usable time stamp (HIL_STATE_QUATERNION's time_usec is 0 in the PX4 recording)."""
    att_rx, att, truth_rx, truth = [], [], [], []
    for stamp, msg in read_tlog(path):
        if msg.get_srcComponent() != AUTOPILOT_COMPONENT_ID:
            continue
        if msg.get_type() == "ATTITUDE":
            att_rx.append(stamp)
            att.append((msg.time_boot_ms / 1000.0, msg.roll, msg.pitch, msg.rollspeed, msg.pitchspeed))
        elif (ra := _truth_attitude(msg)) is not None:
            truth_rx.append(stamp)
            truth.append(ra)
    if len(att) < 10 or len(truth) < 10:
        raise ValueError(f"{path}: {len(att)} ATTITUDE and {len(truth)} truth attitudes: too few to compare")
    a, rx, tr, trx = np.array(att), np.array(att_rx), np.array(truth), np.array(truth_rx)
    inside = (trx > rx[0]) & (trx < rx[-1])
    err = np.stack([np.interp(trx[inside], rx, a[:, 1 + i]) - tr[inside, i] for i in range(2)], axis=1)
    period = float(np.median(np.diff(trx)))
    fresh = np.r_[True, np.diff(a[:, 0]) > 0]   # a repeated time stamp is the same sample sent again
    a = a[fresh]
    dt = np.diff(a[:, 0])
    steady = (dt > 0) & (dt < 0.05)
    residual, white, rate = [], [], []
    for i in range(2):
        d = (np.diff(a[:, 1 + i]) - 0.5 * (a[1:, 3 + i] + a[:-1, 3 + i]) * dt)[steady]
        d = d - d.mean()
        var, cov1 = float(np.mean(d * d)), float(np.mean(d[:-1] * d[1:]))
        # residual = (n1 - n0) + (w0 + w1) dt / 2: var = 2 a + b, lag-1 covariance = -a + b / 2
        att_var = max((var - 2 * cov1) / 4, 0.0)
        rate_var = max(2 * (cov1 + att_var), 0.0)
        residual.append(math.sqrt(var))
        white.append(math.sqrt(att_var))
        rate.append(math.sqrt(rate_var) / float(np.median(dt[steady])))
    return AttitudeErrorStats(samples=int(inside.sum()), mean_rad=tuple(float(v) for v in err.mean(axis=0)),
                              std_rad=tuple(float(v) for v in err.std(axis=0)),
                              tau_s=tuple(_correlation_time_s(err[:, i], period) for i in range(2)),
                              residual_rad=tuple(residual), white_rad=tuple(white), rate_noise_rad_s=tuple(rate),
                              period_s=period)


def _north_east_m(lat: float, lon: float, lat0: float, lon0: float) -> tuple[float, float]:
    """Local flat-earth north/east offsets (metres) of a truth position from the first one."""
    return (math.radians(lat - lat0) * EARTH_RADIUS_M,
            math.radians(lon - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0)))


def replay_autopilot_log(path: Path, profile, odometry: str = "vehicle", without: frozenset = frozenset()) -> AutopilotReplay:
    """Replay ``path``; ``without``: message types to leave out (e.g. DISTANCE_SENSOR, to see what the height
    comes from on a vehicle without a rangefinder)."""
    telemetry, fusion, refusals, out = Telemetry(), SampleFusion(profile, odometry), Refusals(), AutopilotReplay()
    pending_commands: dict[int, tuple] = {}     # command -> (param1, param2, param3) of the last request
    unexplained: list[tuple] = []   # refusals waiting for the autopilot's texts around them
    custom_mode: int | None = None
    ground_truth_m: float | None = None
    origin: tuple[float, float] | None = None   # the truth's lat/lon when the estimator started
    airborne_sources: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    reported = (math.nan, math.nan)
    t0 = None
    for stamp, msg in read_tlog(path):
        t0 = stamp if t0 is None else t0
        now = stamp - t0
        while unexplained and now - unexplained[0][0] > TEXT_WINDOW_S:
            _explain(out, refusals, *unexplained.pop(0))
        kind = msg.get_type()
        if kind == f"UNKNOWN_{EVENT_ID}":
            event = decode_event(bytes(msg.get_msgbuf()))
            if event is not None:
                out.events.append((now, refusals.event(event, now)))
            continue
        source = msg.get_srcComponent()
        if kind in without:
            continue
        if source == COMPANION_COMPONENT_ID:
            if kind == "COMMAND_LONG":
                pending_commands[msg.command] = (msg.param1, msg.param2, msg.param3)
                if msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL and msg.param2 > 0:
                    out.streams[int(msg.param1)] = StreamRequest(int(msg.param1), 1e6 / msg.param2)
            continue
        if source != AUTOPILOT_COMPONENT_ID:
            continue
        truth = _truth(msg)
        if truth is not None:
            if ground_truth_m is None:
                ground_truth_m = truth[0]
            if fusion.estimator is not None:
                origin = origin or truth[3:]
                est = fusion.estimator
                est.predict_to(now, fusion.attitude.yaw_rate_rad_s if fusion.attitude else None)
                out.truth_t_s.append(now)
                out.truth_height_m.append(truth[0] - ground_truth_m)
                out.truth_velocity_ne_m_s.append(truth[1:3])
                out.estimate_height_m.append(-float(est.x[2]))
                out.estimate_velocity_ne_m_s.append((float(est.x[3]), float(est.x[4])))
                out.reported_velocity_ne_m_s.append(reported)
                out.truth_position_ne_m.append(_north_east_m(*truth[3:], *origin))
                out.estimate_position_ne_m.append((float(est.x[0]), float(est.x[1])))
                if out.truth_height_m[-1] > AIRBORNE_M:
                    for quantity, message in telemetry.used.items():
                        if telemetry.source(quantity, now) is not None:
                            airborne_sources[quantity][message] += 1
            continue
        if kind == "HEARTBEAT":
            out.autopilot, custom_mode = msg.autopilot, msg.custom_mode
        elif kind == "STATUSTEXT":
            refusals.statustext(msg.text, msg.severity, now)
            out.statustexts.append((now, msg.text))
        elif kind == "COMMAND_ACK":
            params = pending_commands.get(msg.command)
            request = None
            if msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL and params is not None:
                request = out.streams.get(int(params[0]))
                if request is not None and request.result is None:
                    request.answered(msg.result, now)
            if msg.result not in (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_IN_PROGRESS):
                mode = custom_mode
                if msg.command == mavlink.MAV_CMD_DO_SET_MODE and params is not None and out.autopilot is not None:
                    mode = custom_from_set_mode_params(out.autopilot, params[1], params[2])
                unexplained.append((now, msg.command, msg.result, mode, request))
        for sample in telemetry.handle(msg, now):
            if isinstance(sample, VelocityNedSample):
                reported = (sample.north_m_s, sample.east_m_s)
            fusion.fuse(sample)
    for refusal in unexplained:
        _explain(out, refusals, *refusal)
    for request in out.streams.values():
        if request.refused:
            warn_refused(request)
    out.sources = {q: airborne_sources[q].most_common(1)[0][0] for q in Quantity.ALL if airborne_sources[q]}
    return out


def _explain(out: AutopilotReplay, refusals: Refusals, at: float, command: int, result: int, mode: int | None,
             request: StreamRequest | None) -> None:
    """A refusal with the autopilot's reasons around it (a stream denial's STATUSTEXT is only INFO)."""
    if request is not None:
        request.reason = refusals.explain(at, None, mavlink.MAV_SEVERITY_INFO)
    reasons = request.reason if request is not None else refusals.explain(at, mode)
    out.refusals.append(Refusal(at, command_name(command), result_name(result), reasons))
