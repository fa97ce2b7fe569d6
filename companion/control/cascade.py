"""The mid-level cascade controller (paper section 4.2, Fig. 5; original-code-notes section 2). Pure.

Frames: world NED on the left of the cascade (position and speed loops), body FRD on the right.

1. Position loop (world): PID per axis -> speed reference. In TRAJECTORY mode the PID part is
   saturated to v_ct_max (cross-track) and the feed-forward to v_at_max (along-track), so
   v_at + v_ct <= v_xy_max; in POSITION mode the PID gets the whole v_xy_max; in SPEED mode the
   reference is the commanded velocity. The sum is saturated to v_xy_max (and to the setpoint's
   ``speed_limit_m_s``, the odometry envelope, when given). With ``speed_reference_tr_s`` the
   feed-forward's magnitude (the planned along-track speed; its direction stays the path's) goes
   through a first-order reference model first: the speed loop then tracks the speed the vehicle can
   follow while the tilt feed-forward (from the unfiltered plan) accelerates it, so its integral does
   not wind up over an acceleration and carry the vehicle past v_at_max (not in the paper or the
   original: the ardrone2 profile overshot 2.0 m/s by 0.20 m/s on ground truth without it). The model
   shapes accelerations only: a planned deceleration is followed at once (the reference never exceeds
   the plan), so the vehicle brakes where the plan does and the planner needs no braking margin for it
   (``planner.braking_margin: none``). Then the estimated along-track speed over v_at_max is taken off the
   feed-forward ``control.overspeed_gain_x`` times (:func:`overspeed_guarded`): gusts from behind are answered harder.
2. Speed loop (world): PID per axis -> world tilt demand (rad, positive = accelerate that way),
   saturated to max_tilt as a vector; while it is saturated, an axis whose error drives it further out keeps
   its integral (anti-windup on the vector, not the original's per-axis check alone).
3. Yaw decoupling (Eq. 3): rotate the demand into the body frame, pitch = -forward, roll = right.
4. Optional friction linearisation (NLF): tilt = asin(k u)/k inverts v = v_sat sin(k tilt), so the
   steady-state speed becomes linear in the demand u.
5. Tilt feed-forward from the planner is added; each axis is clamped to +-max_tilt, then optionally
   low-pass filtered.
6. Yaw loop on the wrapped heading error -> yaw rate; altitude loop -> vertical speed (down positive),
   saturated to v_z_max (and to the setpoint's ``climb_limit_m_s``, a reduced envelope, when given).
7. Optional thrust stage: hover thrust + PI on the vertical-speed error, divided by cos(roll) cos(pitch).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from companion.control.filters import LowPassState, low_pass_step
from companion.control.pid import Gains, PidState, pid_step
from companion.geometry import saturate_norm, world_to_body_xy, wrap_pi
from companion.messages import AttitudeTarget, ControlMode, Setpoint, StateEstimate


@dataclass(frozen=True, slots=True, kw_only=True)
class ThrustConfig:
    hover_thrust_norm: float
    gains: Gains
    thrust_min_norm: float
    thrust_max_norm: float


@dataclass(frozen=True, slots=True, kw_only=True)
class ControllerConfig:
    """Controller parameters in SI units; build from a profile with :meth:`from_profile`."""

    v_xy_max_m_s: float
    v_at_max_m_s: float
    v_ct_max_m_s: float
    v_z_max_m_s: float
    v_at_z_max_m_s: float
    v_ct_z_max_m_s: float
    max_tilt_rad: float
    yaw_rate_max_rad_s: float
    position_xy: Gains
    position_z: Gains
    velocity_xy: Gains
    yaw: Gains
    nlf_x: tuple[float, float] | None = None  # (v_sat_m_s, k_per_rad) of the forward friction curve
    nlf_y: tuple[float, float] | None = None
    output_tilt_filter_tr_s: float | None = None
    speed_reference_tr_s: float | None = None
    thrust: ThrustConfig | None = None
    a_xy_max_m_s2: float | None = None           # the speed reference model's largest rate (None: unlimited)
    overspeed_gain: float = 0.0                  # the along-track reference drops by this x the speed over v_at_max

    @classmethod
    def from_profile(cls, profile) -> "ControllerConfig":
        env, ctl = profile.envelope, profile.control
        gains = lambda g: Gains(g.kp, g.ki, g.kd)  # noqa: E731
        nlf = ctl.friction_linearisation
        thrust = None
        if ctl.thrust is not None:
            t = ctl.thrust
            thrust = ThrustConfig(hover_thrust_norm=t.hover_thrust_norm, gains=Gains(t.kp_per_m_s, t.ki_per_m, 0.0),
                                  thrust_min_norm=t.thrust_min_norm, thrust_max_norm=t.thrust_max_norm)
        return cls(v_xy_max_m_s=env.v_xy_max_m_s, v_at_max_m_s=env.v_at_max_m_s, v_ct_max_m_s=env.v_ct_max_m_s,
                   v_z_max_m_s=env.v_z_max_m_s, v_at_z_max_m_s=env.v_at_z_max_m_s, v_ct_z_max_m_s=env.v_ct_z_max_m_s,
                   max_tilt_rad=ctl.max_tilt_rad, yaw_rate_max_rad_s=ctl.yaw_rate_max_rad_s,
                   position_xy=gains(ctl.position_xy), position_z=gains(ctl.position_z),
                   velocity_xy=gains(ctl.velocity_xy), yaw=gains(ctl.yaw),
                   nlf_x=(nlf.v_sat_x_m_s, nlf.k_x_per_rad) if nlf else None,
                   nlf_y=(nlf.v_sat_y_m_s, nlf.k_y_per_rad) if nlf else None,
                   output_tilt_filter_tr_s=ctl.output_tilt_filter_tr_s,
                   speed_reference_tr_s=ctl.speed_reference_tr_s, thrust=thrust, a_xy_max_m_s2=env.a_xy_max_m_s2,
                   overspeed_gain=ctl.overspeed_gain_x)


@dataclass(frozen=True, slots=True)
class ControllerState:
    x: PidState = PidState()
    y: PidState = PidState()
    z: PidState = PidState()
    vx: PidState = PidState()
    vy: PidState = PidState()
    yaw: PidState = PidState()
    climb: PidState = PidState()
    pitch_filter: LowPassState = LowPassState()
    roll_filter: LowPassState = LowPassState()
    mode: ControlMode | None = None
    speed_reference: LowPassState = LowPassState()   # the along-track speed reference model (TRAJECTORY)


@dataclass(frozen=True, slots=True)
class ControlDebug:
    """Intermediate signals, for logs and plots."""

    velocity_reference_ned_m_s: tuple[float, float, float]
    tilt_demand_world_rad: tuple[float, float]


def decouple_yaw(tilt_north_rad: float, tilt_east_rad: float, yaw_rad: float) -> tuple[float, float]:
    """Eq. 3: a world tilt demand (positive = accelerate north / east) -> body (pitch, roll) in rad.

    Accelerating forward needs nose down (negative pitch), accelerating right needs positive roll.
    """
    forward, right = world_to_body_xy(tilt_north_rad, tilt_east_rad, yaw_rad)
    return -forward, right


def linearise_friction(demand_rad: float, curve: tuple[float, float] | None) -> float:
    """NLF: tilt = asin(k u)/k, the inverse of v = v_sat sin(k tilt) scaled to unit slope at the origin."""
    if curve is None:
        return demand_rad
    _, k = curve
    return math.asin(max(-1.0, min(1.0, k * demand_rad))) / k


def _clamp(value: float, limit: float) -> float:
    return max(-limit, min(limit, value))


def _speed_loop(gains: Gains, max_tilt_rad: float, state_x: PidState, state_y: PidState, error_n: float,
                error_e: float, dt_s: float) -> tuple[PidState, PidState, np.ndarray]:
    """The speed loop's two PIDs -> the world tilt demand, saturated to max_tilt as a vector, with anti-windup on
    that vector: while the demand is at the limit, an axis whose error drives it further out keeps its integral.

    The PID's own anti-windup (the original's) looks at its axis's integral term alone, so the integrals could
    grow to max_tilt each, sqrt(2) x max_tilt together, while the tilt was long saturated: into 6 m/s of wind the
    vehicle cannot make the planned speed, the integrals wound up for seconds, and when the route turned
    downwind they carried it to 2.18-2.42 m/s against v_at_max 2.0 (issue 13)."""
    new_x, tx = pid_step(gains, max_tilt_rad, state_x, error_n, dt_s)
    new_y, ty = pid_step(gains, max_tilt_rad, state_y, error_e, dt_s)
    if math.hypot(tx, ty) >= max_tilt_rad:
        if error_n * tx > 0.0:
            new_x = replace(new_x, integral=state_x.integral)
        if error_e * ty > 0.0:
            new_y = replace(new_y, integral=state_y.integral)
    return new_x, new_y, saturate_norm(np.array([tx, ty]), max_tilt_rad)


def _speed_reference_step(cfg: ControllerConfig, reference: LowPassState, planned_m_s: float, along_m_s: float,
                          dt_s: float) -> LowPassState:
    """The along-track speed reference model (``speed_reference_tr_s``) one step towards the planned speed, given the
    vehicle's speed along the path: it shapes accelerations only, a deceleration is followed at once."""
    if not reference.initialised and planned_m_s > 1e-9:
        # the route's start: from the speed the vehicle has along the path, not a step to the plan
        # (the plan at the vehicle's place, up to 0.4 m into the first leg, was 0.5-0.7 m/s already)
        reference = LowPassState(min(max(along_m_s, 0.0), planned_m_s), True)
    previous = reference.output
    reference = low_pass_step(reference, planned_m_s, dt_s, cfg.speed_reference_tr_s)
    if cfg.a_xy_max_m_s2 is not None and reference.output > previous + cfg.a_xy_max_m_s2 * dt_s:
        # never faster than a_xy_max: the filter's first response to a step is 3 / tr_s x the step (a route's
        # start, a speed cap lifted: 4.3 m/s^2 for 0.7 -> 2.0 m/s)
        reference = LowPassState(previous + cfg.a_xy_max_m_s2 * dt_s, True)
    if reference.output > planned_m_s:      # accelerations only: a deceleration is followed at once
        reference = LowPassState(planned_m_s, True)
    return reference


def overspeed_guarded(ff_xy: np.ndarray, velocity_xy_m_s, v_at_max_m_s: float, gain: float) -> np.ndarray:
    """The along-track feed-forward ``ff_xy`` less ``gain`` x the vehicle's along-track speed over ``v_at_max_m_s``
    (never reversed): the speed loop then sees (1 + gain) x an overspeed as its error, and answers a gust from behind
    that much harder than a headwind's underspeed.

    Cruising at v_at_max, a gust that drops the headwind by 1.3 m/s within a second (wind-moderate's 0.5 m/s gusts of
    3 s, a few times in the dense spiral's 160 s) carried the ``ardrone2`` vehicle to 2.10-2.12 m/s on truth, past
    issue 13's 5 % over v_at_max, in half the seeds; with gain 1: 2.07-2.09 (docs/results.md). A stiffer loop all the
    time would answer both ways, and its gain margin is what limits it (docs/results.md, the speed-loop gains)."""
    speed = float(np.hypot(ff_xy[0], ff_xy[1]))
    if gain <= 0.0 or speed <= 1e-9:
        return ff_xy
    excess = float(velocity_xy_m_s[0] * ff_xy[0] + velocity_xy_m_s[1] * ff_xy[1]) / speed - v_at_max_m_s
    if excess <= 0.0:
        return ff_xy
    return ff_xy * (max(0.0, speed - gain * excess) / speed)


def _restarted(state: ControllerState, mode: ControlMode) -> ControllerState:
    """The loops restarted for a new control mode. Into trajectory mode (the route starts from a hover settled on
    its first waypoint, executor.to_start) the integrals that hold that hover's steady disturbance carry over: the
    speed loop's (world frame: the tilt that holds the vehicle against the wind) and the thrust stage's (a
    payload's hover thrust). Thrown away, a tailwind blew the vehicle 0.3 m/s ahead of the plan at the start of the
    route (6 m/s of wind: 2.27 m/s on truth against v_at_max 2.0). Out of trajectory mode the vehicle is braking,
    its integrals hold that transient, not the wind: carried into the hold after the route, it landed 0.24 m off
    the last waypoint in calm air (0.06 m otherwise)."""
    carried = mode is ControlMode.TRAJECTORY
    return ControllerState(vx=PidState(integral=state.vx.integral) if carried else PidState(),
                           vy=PidState(integral=state.vy.integral) if carried else PidState(),
                           climb=PidState(integral=state.climb.integral) if carried else PidState(),
                           pitch_filter=state.pitch_filter, roll_filter=state.roll_filter, mode=mode)


def control(config: ControllerConfig, state: ControllerState, setpoint: Setpoint, estimate: StateEstimate,
            dt_s: float) -> tuple[ControllerState, AttitudeTarget, ControlDebug]:
    """One controller cycle: setpoint + estimate -> attitude target. A mode change restarts the loops (_restarted)."""
    if state.mode is not setpoint.mode:
        state = _restarted(state, setpoint.mode)
    cfg = config
    mode = setpoint.mode
    pos = estimate.position_ned_m
    vel = estimate.velocity_ned_m_s
    ref = setpoint.position_ned_m
    ff = setpoint.velocity_ff_ned_m_s
    trajectory = mode is ControlMode.TRAJECTORY
    speed_reference = state.speed_reference

    # 1. Position loop -> world speed reference.
    if mode is ControlMode.SPEED:
        state_x, state_y = state.x, state.y
        v_ref_xy = np.array([ff[0], ff[1]])
    else:
        xy_limit = cfg.v_ct_max_m_s if trajectory else cfg.v_xy_max_m_s
        state_x, ux = pid_step(cfg.position_xy, xy_limit, state.x, ref[0] - pos[0], dt_s)
        state_y, uy = pid_step(cfg.position_xy, xy_limit, state.y, ref[1] - pos[1], dt_s)
        v_ref_xy = saturate_norm(np.array([ux, uy]), xy_limit)
        if trajectory:
            ff_xy = saturate_norm(np.array([ff[0], ff[1]]), cfg.v_at_max_m_s)
            if cfg.speed_reference_tr_s is not None:
                planned = float(np.hypot(ff_xy[0], ff_xy[1]))
                along = float(vel[0] * ff_xy[0] + vel[1] * ff_xy[1]) / planned if planned > 1e-9 else 0.0
                speed_reference = _speed_reference_step(cfg, speed_reference, planned, along, dt_s)
                if planned > 1e-9:
                    ff_xy = ff_xy * (speed_reference.output / planned)
            ff_xy = overspeed_guarded(ff_xy, vel, cfg.v_at_max_m_s, cfg.overspeed_gain)
            v_ref_xy = v_ref_xy + ff_xy
    speed_cap = cfg.v_xy_max_m_s
    if setpoint.speed_limit_m_s is not None:
        speed_cap = min(speed_cap, max(0.0, setpoint.speed_limit_m_s))
    v_ref_xy = saturate_norm(v_ref_xy, speed_cap)

    # 2. Speed loop -> world tilt demand.
    state_vx, state_vy, tilt_world = _speed_loop(cfg.velocity_xy, cfg.max_tilt_rad, state.vx, state.vy,
                                                 float(v_ref_xy[0]) - vel[0], float(v_ref_xy[1]) - vel[1], dt_s)

    # 3-5. Yaw decoupling, NLF, feed-forward, saturation, output filter.
    pitch, roll = decouple_yaw(float(tilt_world[0]), float(tilt_world[1]), estimate.yaw_rad)
    pitch = -linearise_friction(-pitch, cfg.nlf_x)
    roll = linearise_friction(roll, cfg.nlf_y)
    pitch = _clamp(pitch + setpoint.tilt_ff_pitch_rad, cfg.max_tilt_rad)
    roll = _clamp(roll + setpoint.tilt_ff_roll_rad, cfg.max_tilt_rad)
    pitch_filter, roll_filter = state.pitch_filter, state.roll_filter
    if cfg.output_tilt_filter_tr_s is not None:
        pitch_filter = low_pass_step(pitch_filter, pitch, dt_s, cfg.output_tilt_filter_tr_s)
        roll_filter = low_pass_step(roll_filter, roll, dt_s, cfg.output_tilt_filter_tr_s)
        pitch, roll = pitch_filter.output, roll_filter.output

    # 6. Yaw and altitude loops.
    state_yaw, yaw_rate = pid_step(cfg.yaw, cfg.yaw_rate_max_rad_s, state.yaw, wrap_pi(setpoint.yaw_rad - estimate.yaw_rad), dt_s)
    z_limit = cfg.v_ct_z_max_m_s if trajectory else cfg.v_z_max_m_s
    state_z, vd = pid_step(cfg.position_z, z_limit, state.z, ref[2] - pos[2], dt_s)
    if trajectory:
        vd += _clamp(ff[2], cfg.v_at_z_max_m_s)
    z_cap = cfg.v_z_max_m_s
    if setpoint.climb_limit_m_s is not None:
        z_cap = min(z_cap, max(0.0, setpoint.climb_limit_m_s))
    vd = _clamp(vd, z_cap)

    # 7. Thrust stage for vehicles that take thrust.
    thrust = None
    state_climb = state.climb
    if cfg.thrust is not None:
        t = cfg.thrust
        delta_limit = max(t.thrust_max_norm - t.hover_thrust_norm, t.hover_thrust_norm - t.thrust_min_norm)
        # Descending too slowly (vel[2] < vd) needs less thrust: error = measured - commanded down speed.
        state_climb, delta = pid_step(t.gains, delta_limit, state.climb, vel[2] - vd, dt_s)
        tilt_cos = max(math.cos(roll) * math.cos(pitch), 0.5)
        thrust = max(t.thrust_min_norm, min(t.thrust_max_norm, (t.hover_thrust_norm + delta) / tilt_cos))

    new_state = ControllerState(state_x, state_y, state_z, state_vx, state_vy, state_yaw, state_climb,
                                pitch_filter, roll_filter, mode, speed_reference)
    target = AttitudeTarget(stamp_s=setpoint.stamp_s, roll_rad=roll, pitch_rad=pitch, yaw_rate_rad_s=yaw_rate,
                            velocity_down_m_s=vd, thrust_norm=thrust)
    debug = ControlDebug((float(v_ref_xy[0]), float(v_ref_xy[1]), vd), (float(tilt_world[0]), float(tilt_world[1])))
    return new_state, target, debug
