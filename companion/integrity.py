"""The integrity monitor: every control cycle, whether the estimate and the loop can be trusted, and why.

Pure: :func:`assess` takes a :class:`Snapshot` of what the companion knows this cycle and the profile's
``integrity`` limits, and returns a :class:`Verdict`: a level and one finding per check that is not
OK, each with its reason. The app logs the verdict in every row of flight.csv (``integrity``,
``integrity_reason``), says each change of level (events.log, STATUSTEXT), and the failsafe policy
(companion.policy) alone decides what a verdict makes the vehicle do.

Levels:

- ``ok``: fly the mission as planned;
- ``degraded``: the estimate still holds, but something is not as it should be (the innovations of a
  sensor are larger than its noise explains, the telemetry queue is backing up): fly on, slower;
- ``untrusted``: the estimate or the loop cannot be flown on (not finite, a required sensor missing,
  a sensor the filter keeps rejecting, an uncertainty or a speed no flight has, the loop stalled).

Checks and where their numbers come from:

- **loop**: the cycle's lateness against ``control.max_lateness_s`` (as late as it is when it is judged: a
  process stopped between the cycle's start and its verdict is the loop's finding, not the telemetry's),
  and so the delay of the vehicle's
  telemetry beyond its usual (companion.nodes.estimator.InputDelay): starved of CPU, the companion handles
  every sample late and its cycles then run on time after the inputs that trigger them (a first version
  without it let a companion on 1/16 of a core climb the vehicle to 20 m for 9 s on stale estimates);
- **link**: nothing at all from the autopilot for ``max_silence_s`` (then no other finding: they all follow);
- **sources**: the quantities the odometry needs, fused within ``companion.monitor.MAX_AGE_S``;
- **flow**: on the camera's flow, no good flow sample for ``flow.lost_land_after_s``;
- **sensor**: a fault the driver sees in a sensor: a rangefinder that has read the same value to the
  centimetre for 0.5 s while the autopilot's other height moved 0.15 m within 1 s (a live one has
  noise; drivers.mavlink.telemetry.HeightAgreement; a first version without the 1 s window ended a
  hexagon flight at 6 m, where the readings at the range's edge repeat while the barometer drifts);
- **finite**: every element of the EKF state and covariance;
- **innovations**: per sensor, over the last ``integrity.window_s``: the share of samples the EKF's
  Mahalanobis gate rejected (more than ``max_gated_norm``: untrusted; the filter and its sensor
  disagree for longer than a glitch), a run of rejections of ``max_gated_run_s`` or longer, going on or
  ended by the sensor fusing again (the covariance grew until the gate let it in, or the estimator's
  ``gate_reset_s`` forced it: on odometry alone either the sensor glitched or the estimate had diverged; a
  2 m/s velocity glitch of 3 s once left the estimate 6 m off), and the normalised innovation squared (NIS). A consistent filter's
  NIS is chi-square with the measurement's degrees of freedom; the mean over n samples is above
  ``chi2(n d, nis_probability) / n`` with probability 1 - ``nis_probability``. The bound is multiplied by
  ``nis_tolerance_x``: a filter tuned with noise wider or narrower than its sensor's is still flyable
  (docs/results.md has the NIS the shipped profiles see in flight);
- **uncertainty**: the horizontal velocity's standard deviation against ``max_velocity_std_m_s``
  (the position's grows without bound on odometry alone and is no verdict);
- **plausibility**: the estimated horizontal speed against ``estimation.max_body_speed_m_s``, the
  height against the ground (``-max_below_ground_m``) and the geofence ceiling plus ``ceiling_margin_m``;
  The rangefinder against the autopilot's other height (its local z, else its barometer): how far their
  difference moved from its usual offset (drivers.mavlink.telemetry.HeightAgreement), against
  ``max_height_disagreement_m``: a stuck rangefinder once flew the vehicle into the ground from 5 m in 3 s
  (the estimate held its height while the thrust loop wound down);
- **fence**: the estimated horizontal distance from the origin plus one standard deviation of the position
  against ``geofence.radius_m`` (missions and targets are checked against it before they fly; this is the
  vehicle itself: wind, a bad estimate);
- **backlog**: telemetry samples waiting for the estimator, against ``max_backlog``;
- **battery**: the autopilot's remaining charge (SYS_STATUS ``battery_remaining``) below
  ``battery_return_pct``: degraded, low (the policy returns home); below ``battery_land_pct``: untrusted,
  critical, the flight ends at once, whatever the estimate (the SITL does not simulate the
  autopilot's own battery failsafe: its action is a parameter, PX4's COM_LOW_BAT_ACT or ArduPilot's
  BATT_FS_CRT_ACT, and the companion must not count on it).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from statistics import NormalDist


class Level(enum.IntEnum):
    OK = 0
    DEGRADED = 1
    UNTRUSTED = 2

    @property
    def label(self) -> str:
        return self.name.lower()


@dataclass(frozen=True, slots=True)
class Finding:
    level: Level
    check: str       # loop, link, battery, sources, sensor, flow, finite, innovations, uncertainty, plausibility, fence, backlog
    reason: str


@dataclass(frozen=True, slots=True)
class Verdict:
    level: Level
    findings: tuple[Finding, ...] = ()

    @property
    def reason(self) -> str:
        """The findings at the verdict's level, joined ('' when OK)."""
        return "; ".join(f.reason for f in self.findings if f.level == self.level)


OK = Verdict(Level.OK)


@dataclass(frozen=True, slots=True)
class InnovationStats:
    """One sensor's innovations over the window: its NIS (the fused and the gated samples) and the gated share."""

    sensor: str
    dof: int
    samples: int
    gated: int
    mean_nis: float
    gated_run_s: float = 0.0    # how long the gate has been rejecting it without a break, now
    jump_after_s: float = 0.0   # the longest such run that ended in the window (then it fused: the estimate jumped)


@dataclass(frozen=True, slots=True)
class Snapshot:
    lateness_s: float
    state_finite: bool
    speed_m_s: float               # estimated horizontal speed
    height_m: float                # estimated height above the origin (-down)
    velocity_std_m_s: float
    missing: tuple[str, ...]       # companion.monitor.missing_sources
    innovations: tuple[InnovationStats, ...]
    backlog: int                   # telemetry samples not yet fused
    height_disagreement: tuple[float, str] | None = None   # (m, what disagrees): the driver's two heights
    telemetry_age_s: float | None = None   # since the autopilot's last message of any kind (None: unknown)
    flow_lost_s: float | None = None       # on the camera's flow: how long no good flow sample came (None: not)
    sensor_faults: tuple[str, ...] = ()    # what the driver sees wrong in a sensor (a stuck rangefinder)
    distance_m: float = 0.0                # estimated horizontal distance from the origin (the take-off point)
    position_std_m: float = 0.0            # its uncertainty (horizontal, one standard deviation)
    battery_pct: float | None = None       # the autopilot's remaining charge (None: it does not say)
    input_delay_s: float | None = None     # the vehicle's telemetry handled this much later than usual


@dataclass(frozen=True, slots=True)
class Limits:
    max_lateness_s: float
    window_s: float
    min_samples: int
    max_gated_norm: float
    max_gated_run_s: float
    nis_probability: float
    nis_tolerance_x: float
    max_velocity_std_m_s: float
    max_speed_m_s: float
    max_below_ground_m: float
    ceiling_m: float
    max_backlog: int
    max_height_disagreement_m: float
    max_silence_s: float
    fence_radius_m: float
    flow_lost_land_after_s: float
    battery_land_pct: float = 0.0
    battery_return_pct: float = 0.0

    @classmethod
    def from_profile(cls, profile) -> "Limits":
        i = profile.integrity
        return cls(max_lateness_s=profile.control.max_lateness_s, window_s=i.window_s, min_samples=i.min_samples,
                   max_gated_norm=i.max_gated_norm, max_gated_run_s=i.max_gated_run_s, nis_probability=i.nis_probability,
                   nis_tolerance_x=i.nis_tolerance_x, max_velocity_std_m_s=i.max_velocity_std_m_s,
                   max_speed_m_s=profile.estimation.max_body_speed_m_s, max_below_ground_m=i.max_below_ground_m,
                   ceiling_m=profile.geofence.max_altitude_m + i.ceiling_margin_m, max_backlog=i.max_backlog,
                   max_height_disagreement_m=i.max_height_disagreement_m, max_silence_s=i.max_silence_s,
                   fence_radius_m=profile.geofence.radius_m, flow_lost_land_after_s=profile.flow.lost_land_after_s,
                   battery_land_pct=i.battery_land_pct, battery_return_pct=i.battery_return_pct)


def chi2_quantile(probability: float, dof: int) -> float:
    """The chi-square quantile (Wilson-Hilferty; no SciPy needed): at 0.999 within 2 % at 3 degrees of freedom,
    0.6 % at 10, 0.3 % at 20 (a window holds 10 or more samples of 1-2 degrees each)."""
    z = NormalDist().inv_cdf(probability)
    k = float(dof)
    return k * (1.0 - 2.0 / (9.0 * k) + z * math.sqrt(2.0 / (9.0 * k))) ** 3


def consistent_nis(limits: Limits, stats: InnovationStats) -> float:
    """The largest windowed mean NIS a consistent filter reaches with probability ``nis_probability``."""
    return chi2_quantile(limits.nis_probability, stats.samples * stats.dof) / stats.samples


def nis_bound(limits: Limits, stats: InnovationStats) -> float:
    """The largest windowed mean NIS that is not a finding: the consistent one times the tolerance."""
    return limits.nis_tolerance_x * consistent_nis(limits, stats)


def nis_ratio(limits: Limits, innovations) -> float | None:
    """The worst judged sensor's windowed mean NIS over its consistent bound (flight.csv ``nis_ratio``; None
    while no sensor has ``min_samples`` in the window)."""
    return max((s.mean_nis / consistent_nis(limits, s) for s in innovations if s.samples >= limits.min_samples),
               default=None)


def stalled(late_s: float, limits: Limits) -> str:
    """The loop finding's reason: a cycle ``late_s`` late means the process was stopped or starved."""
    return (f"control cycle {1e3 * late_s:.0f} ms late (control.max_lateness_s {1e3 * limits.max_lateness_s:.0f} "
            "ms): the loop was stopped or starved of CPU")


def assess(limits: Limits, s: Snapshot) -> Verdict:
    findings: list[Finding] = []

    def add(level: Level, check: str, reason: str) -> None:
        findings.append(Finding(level, check, reason))

    if s.lateness_s > limits.max_lateness_s:
        # the process was stopped or starved: everything it holds is stale, so nothing else is a finding
        add(Level.UNTRUSTED, "loop", stalled(s.lateness_s, limits))
        return Verdict(Level.UNTRUSTED, tuple(findings))
    if s.input_delay_s is not None and s.input_delay_s > limits.max_lateness_s:
        # every input arrives late: what the loop computes is stale, as for a late cycle
        add(Level.UNTRUSTED, "loop", f"telemetry handled {1e3 * s.input_delay_s:.0f} ms later than usual "
                                     f"(control.max_lateness_s {1e3 * limits.max_lateness_s:.0f} ms): the companion "
                                     "is starved of CPU or its link is backed up")
        return Verdict(Level.UNTRUSTED, tuple(findings))
    if s.telemetry_age_s is not None and s.telemetry_age_s > limits.max_silence_s:
        # everything stopped at once: the link, not a sensor (what follows from it is no separate finding)
        add(Level.UNTRUSTED, "link", f"telemetry lost: nothing from the autopilot for {s.telemetry_age_s:.2f} s "
                                     f"(integrity.max_silence_s {limits.max_silence_s:g})")
        return Verdict(Level.UNTRUSTED, tuple(findings))
    if s.battery_pct is not None and s.battery_pct < limits.battery_land_pct:
        add(Level.UNTRUSTED, "battery", f"battery critical: {s.battery_pct:.0f} % left (integrity.battery_land_pct "
                                        f"{limits.battery_land_pct:g} %)")
    elif s.battery_pct is not None and s.battery_pct < limits.battery_return_pct:
        add(Level.DEGRADED, "battery", f"battery low: {s.battery_pct:.0f} % left (integrity.battery_return_pct "
                                       f"{limits.battery_return_pct:g} %)")
    for line in s.missing:
        add(Level.UNTRUSTED, "sources", line)
    for reason in s.sensor_faults:
        add(Level.UNTRUSTED, "sensor", reason)
    if s.flow_lost_s is not None and s.flow_lost_s >= limits.flow_lost_land_after_s:
        add(Level.UNTRUSTED, "flow", f"no good optical flow for {limits.flow_lost_land_after_s:g} s "
                                     "(flow.lost_land_after_s)")
    if not s.state_finite:
        add(Level.UNTRUSTED, "finite", "the estimate is not finite (NaN or infinity in the EKF state or covariance)")
    else:
        if s.velocity_std_m_s > limits.max_velocity_std_m_s:
            add(Level.UNTRUSTED, "uncertainty", f"velocity uncertainty {s.velocity_std_m_s:.2f} m/s (integrity."
                                                f"max_velocity_std_m_s {limits.max_velocity_std_m_s:g})")
        if s.speed_m_s > limits.max_speed_m_s:
            add(Level.UNTRUSTED, "plausibility", f"estimated speed {s.speed_m_s:.1f} m/s beyond the vehicle's "
                                                 f"{limits.max_speed_m_s:g} m/s (estimation.max_body_speed_m_s)")
        if s.height_m < -limits.max_below_ground_m:
            add(Level.UNTRUSTED, "plausibility", f"estimated height {s.height_m:.2f} m: below the ground")
        elif s.height_m > limits.ceiling_m:
            add(Level.UNTRUSTED, "plausibility", f"estimated height {s.height_m:.1f} m above the geofence ceiling "
                                                 f"and its margin ({limits.ceiling_m:g} m)")
        if s.distance_m + s.position_std_m > limits.fence_radius_m:
            add(Level.UNTRUSTED, "fence", f"at the geofence: {s.distance_m:.1f} m from the origin, "
                                          f"+/- {s.position_std_m:.1f} m (geofence.radius_m {limits.fence_radius_m:g})")
    if s.height_disagreement is not None and limits.max_height_disagreement_m > 0.0:
        apart_m, what = s.height_disagreement
        if apart_m > limits.max_height_disagreement_m:
            add(Level.UNTRUSTED, "plausibility", f"{what} disagree by {apart_m:.2f} m (integrity."
                                                 f"max_height_disagreement_m {limits.max_height_disagreement_m:g}): "
                                                 "one of them is wrong")
    for stats in s.innovations:
        if stats.jump_after_s >= limits.max_gated_run_s:
            add(Level.UNTRUSTED, "innovations", f"{stats.sensor}: rejected by the EKF gate for {stats.jump_after_s:.2f} s, "
                                                "then fused: the estimate jumped to it (a sensor glitch, or the "
                                                "estimate had diverged)")
            continue
        if stats.gated_run_s >= limits.max_gated_run_s:
            add(Level.UNTRUSTED, "innovations", f"{stats.sensor}: rejected by the EKF gate for the last "
                                                f"{stats.gated_run_s:.2f} s (the estimate and the sensor disagree)")
            continue
        if stats.samples < limits.min_samples:
            continue
        share = stats.gated / stats.samples
        if share > limits.max_gated_norm:
            add(Level.UNTRUSTED, "innovations", f"{stats.sensor}: {stats.gated} of {stats.samples} samples in "
                                                f"{limits.window_s:g} s rejected by the EKF gate (the estimate and "
                                                "the sensor disagree)")
        elif stats.mean_nis > (bound := nis_bound(limits, stats)):
            add(Level.DEGRADED, "innovations", f"{stats.sensor}: mean NIS {stats.mean_nis:.1f} over {stats.samples} "
                                               f"samples (consistent up to {bound:.1f})")
    if s.backlog > limits.max_backlog:
        add(Level.DEGRADED, "backlog", f"{s.backlog} telemetry samples waiting (integrity.max_backlog "
                                       f"{limits.max_backlog}): the estimator is behind its inputs")
    if not findings:
        return OK
    return Verdict(max(f.level for f in findings), tuple(findings))
