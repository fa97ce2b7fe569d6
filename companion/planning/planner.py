"""The planner stage: state machine + tilt feed-forward + yaw reference -> Setpoint. Pure.

This is the one object the planner node (and replay tools) drive each control cycle. It holds the
plan and the state, and is rebuilt, not mutated, when a new mission or new parameters arrive: a
re-plan happens at a safe point by constructing a new ``PlannerState`` with :func:`start`.
"""

from __future__ import annotations

from dataclasses import dataclass

from companion.messages import FsmState, Setpoint, StateEstimate
from companion.planning.fsm import FsmMemory, SafetyZones, carry_over, position_mode, start_trajectory, step
from companion.planning.tilt_feedforward import TiltFeedforwardState, tilt_feedforward_step
from companion.planning.trajectory import TrajectoryPlan


@dataclass(frozen=True, slots=True, kw_only=True)
class PlannerStageConfig:
    zones: SafetyZones
    tilt_feedforward: bool
    tilt_feedforward_tr_s: float
    accel_limit_m_s2: float

    @classmethod
    def from_profile(cls, profile) -> "PlannerStageConfig":
        env = profile.envelope
        return cls(zones=SafetyZones.from_profile(profile), tilt_feedforward=profile.planner.tilt_feedforward,
                   tilt_feedforward_tr_s=profile.planner.tilt_feedforward_tr_s,
                   accel_limit_m_s2=max(env.a_xy_max_m_s2, env.a_turn_m_s2))


@dataclass(frozen=True, slots=True)
class PlannerState:
    plan: TrajectoryPlan
    memory: FsmMemory
    yaw_reference_rad: float
    tilt: TiltFeedforwardState = TiltFeedforwardState()


def start(plan: TrajectoryPlan, estimate: StateEstimate, yaw_reference_rad: float) -> PlannerState:
    """Enter trajectory mode on ``plan`` from the current estimate (tilt feed-forward reset)."""
    return PlannerState(plan, start_trajectory(plan, estimate.position_ned_m), yaw_reference_rad)


def hold(plan: TrajectoryPlan, position_ned_m, yaw_reference_rad: float) -> PlannerState:
    """POSITION mode at ``position_ned_m`` (the current estimate to hover, a waypoint to go there)."""
    return PlannerState(plan, position_mode(position_ned_m), yaw_reference_rad)


def replanned(state: PlannerState, plan: TrajectoryPlan) -> PlannerState:
    """The same flight on ``plan``, a re-plan of the same route with new settings (``fsm.carry_over``)."""
    return PlannerState(plan, carry_over(state.plan, state.memory, plan), state.yaw_reference_rad, state.tilt)


def plan_step(settings: PlannerStageConfig, state: PlannerState, estimate: StateEstimate,
              dt_s: float, speed_limit_m_s: float | None = None,
              climb_limit_m_s: float | None = None) -> tuple[PlannerState, Setpoint, str | None]:
    """One planner cycle; returns the new state, the setpoint and an event message (or None). The limits are
    passed on to the controller in the setpoint (companion.messages.Setpoint)."""
    memory, out = step(state.plan, state.memory, estimate.position_ned_m, estimate.velocity_ned_m_s, settings.zones)
    tilt = state.tilt
    pitch_ff = roll_ff = 0.0
    if settings.tilt_feedforward and out.state in (FsmState.STRAIGHT, FsmState.TURN, FsmState.HOVER):
        tilt, pitch_ff, roll_ff = tilt_feedforward_step(tilt, out.velocity_ff_ned_m_s, estimate.yaw_rad, dt_s,
                                                        settings.tilt_feedforward_tr_s, settings.accel_limit_m_s2)
    setpoint = Setpoint(stamp_s=estimate.stamp_s, mode=out.mode, fsm_state=out.state, position_ned_m=out.position_ned_m,
                        velocity_ff_ned_m_s=out.velocity_ff_ned_m_s, yaw_rad=state.yaw_reference_rad,
                        tilt_ff_pitch_rad=pitch_ff, tilt_ff_roll_rad=roll_ff, planned_speed_m_s=out.planned_speed_m_s,
                        target_waypoint=out.target_waypoint, speed_limit_m_s=speed_limit_m_s,
                        climb_limit_m_s=climb_limit_m_s)
    return PlannerState(state.plan, memory, state.yaw_reference_rad, tilt), setpoint, out.event
