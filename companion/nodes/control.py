"""The control loop: a cycle as soon as a horizontal velocity or position is fused, the profile's rate as a floor.

Each cycle, in order:

1. parameters set over MAVLink (and a speed cap) take effect, and a re-plan that is ready swaps in:
   only here, between two cycles, so a cycle never sees half a change;
2. the integrity monitor's verdict on the estimate and the loop (companion.integrity), and in flight the
   failsafe policy's response to it (companion.policy): the one place a verdict becomes an action; each
   change of response is logged and told to ground stations (``on_integrity``);
3. the speed limit (the odometry envelope, a DO_CHANGE_SPEED cap, the policy's), the planner's setpoint
   and the mid-level controller's attitude target, sent to the driver while it is in offboard control;
4. one row of flight.csv: the estimate, setpoint, command, verdict and the cycle's timing.

A cycle that fails sends nothing (the driver's command timeout hovers the vehicle if it persists) and
ends the flight safely.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np

from companion.control.cascade import ControllerConfig, ControllerState, control
from companion.integrity import OK, Limits, Snapshot, Verdict, assess, nis_ratio
from companion.messages import AttitudeTarget, DroneMode, Setpoint, StateEstimate
from companion.nodes.envelope import envelope_limit_m_s
from companion.nodes.estimator import Measurement
from companion.planning import planner as pl
from companion.policy import Policy, PolicySettings, Response, Trigger
from drivers.base import DriverError

log = logging.getLogger("companion.control")


@dataclass(frozen=True)
class CycleTiming:
    """What started a control cycle, the measurement it used, how late it ran and when its command left."""

    trigger: str                       # "measurement" or "timer"
    measurement: Measurement | None
    lateness_s: float                  # start - the due time (timer); for a measurement, start - its fuse time if later
    duration_s: float | None           # wall time of the computation
    command_sent_s: float | None       # this clock; None when no command went out


class ControlLoop:
    def __init__(self, profile, driver, clock, estimator, route, flight_log=None):
        """``estimator``: the EstimatorNode; ``route``: the RouteNode. ``flight`` (set by the composition root:
        the executor) says the phase, the mission run and when the route started, and hears of the items
        reached; ``request_stop(why, trigger)`` ends the flight (the policy answers the trigger)."""
        self.profile, self.driver, self.clock = profile, driver, clock
        self.estimator, self.route, self.flight_log = estimator, route, flight_log
        self.flight = None
        self.request_stop = lambda why, trigger=None: None
        self.pending_profile = None                # parameters set over MAVLink, applied at the next cycle
        self.planner_settings = pl.PlannerStageConfig.from_profile(profile)
        self.controller_config = ControllerConfig.from_profile(profile)
        self.integrity_limits = Limits.from_profile(profile)
        self.policy = Policy(PolicySettings.from_profile(profile))
        self.verdict: Verdict = OK
        self.nis_ratio: float | None = None        # the worst sensor's windowed mean NIS / its consistent bound
        self.on_integrity = None                   # callback(response, text): the failsafe's changes, told to ground stations
        self.planner_state: pl.PlannerState | None = None
        self.controller_state = ControllerState()
        self.speed_limit_m_s: float | None = None
        self.last_setpoint: Setpoint | None = None
        self.last_command: AttitudeTarget | None = None
        self.last_cycle_s: float | None = None
        self.control_errors = 0
        self._move_errors = 0

    async def run(self) -> None:
        """A cycle as soon as a horizontal velocity or position is fused, with the profile's rate as a floor: at
        most 1 / control.rate_hz without one (a timer cycle), so the loop runs even while measurements stop."""
        period = 1.0 / self.profile.control.rate_hz
        last = self.clock.now_s()
        measured = self.estimator.measured
        while True:
            due = last + period
            try:
                await self.clock.wait_for(measured.wait(), max(due - self.clock.now_s(), 0.0))
                trigger = "measurement"
            except TimeoutError:
                trigger = "timer"
            measured.clear()
            now = self.clock.now_s()
            started = time.perf_counter()
            # a measurement's cycle is late from its fuse time, and never less late than the timer's floor: after a
            # stop (SIGSTOP, starvation) a fresh measurement must not hide that the cycle itself is seconds overdue
            lateness_s = now - due
            if trigger == "measurement":
                lateness_s = max(lateness_s, now - self.estimator.last_measurement.fused_s)
            self.last_cycle_s = now
            try:
                self.cycle(min(now - last, 5 * period) if now > last else period, trigger, lateness_s, started)
            except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
                # No command goes out this cycle (the driver's timeout hovers the vehicle if it persists);
                # the flight ends safely.
                self.control_errors += 1
                if self.control_errors == 1:
                    log.exception("control cycle failed: %s", exc)
                self.request_stop("control cycle failed", Trigger.NODE_FAILED)
            last = now

    def speed_limits(self) -> list[float]:
        """The caps on the horizontal speed now: the odometry envelope, a DO_CHANGE_SPEED cap, the policy's."""
        envelope = envelope_limit_m_s(self.profile, self.estimator.flow_node, self.estimator.height_m(),
                                      self.clock.now_s())
        return [v for v in (envelope, self.route.speed_cap_m_s, self.policy.speed_limit_m_s()) if v is not None]

    def cycle(self, dt_s: float, trigger: str = "timer", lateness_s: float = 0.0, started: float | None = None) -> None:
        begun_s = self.clock.now_s()
        est = self.estimator.estimate()
        if est is None:
            return
        sent_s = None
        setpoint = command = None
        if self.pending_profile is not None:
            self._apply_profile(est)
        if self.route.replanned is not None:
            self._swap_in_replan()
        # judged as late as the cycle is by now: a process stopped (SIGSTOP) or starved between the cycle's start
        # and here finds everything stale on resuming, and that is the loop's fault, not the telemetry's (CI once
        # saw a stop land there: "telemetry lost: nothing from the autopilot for 3.00 s")
        self._judge(est, lateness_s + max(self.clock.now_s() - begun_s, 0.0))
        if self.planner_state is not None:
            limits = self.speed_limits()
            self.speed_limit_m_s = min(limits) if limits else None
            before = self.planner_state.memory.true_next_k
            self.planner_state, setpoint, event = pl.plan_step(self.planner_settings, self.planner_state, est, dt_s,
                                                               self.speed_limit_m_s, self.policy.limits().climb_m_s)
            if event:
                log.info("planner: %s", event)
            if self.flight is not None and self.flight.on_route():
                self.flight.items_reached(*self.route.reached(before, self.planner_state.memory.true_next_k))
            self.controller_state, command, _ = control(self.controller_config, self.controller_state, setpoint, est, dt_s)
            # Once the policy has ended the flight (land or hold), nothing more is commanded: what this loop
            # computes now may rest on a stale estimate (a starved process once sank the vehicle at 1.5 m/s on it),
            # and the executor is asking the autopilot to land or hold; until it does, the autopilot's own
            # offboard-loss failsafe holds.
            if self.driver.mode is DroneMode.MOVING and not self.policy.response.ends_flight:
                try:
                    self.driver.move(command)
                    sent_s = self.clock.now_s()
                except DriverError as exc:
                    self._move_errors += 1
                    if self._move_errors == 1:
                        log.error("command not sent: %s", exc)
        self.last_setpoint, self.last_command = setpoint, command
        if self.flight_log is not None:
            self._log_row(est, setpoint, command, trigger, lateness_s, started, sent_s)

    def _log_row(self, est, setpoint, command, trigger, lateness_s, started, sent_s) -> None:
        attitude, now = self.estimator.attitude, self.clock.now_s()
        vehicle_t = None
        if attitude is not None and attitude.vehicle_time_s is not None:
            vehicle_t = attitude.vehicle_time_s + (now - attitude.stamp_s)
        flow_node = self.estimator.flow_node
        flow = flow_node.last_sample if flow_node is not None else None
        timing = CycleTiming(trigger, self.estimator.last_measurement, lateness_s,
                             time.perf_counter() - started if started is not None else None, sent_s)
        phase = self.flight.phase.value if self.flight is not None else ""
        run_index = self.flight.run_index if self.flight is not None else None
        self.flight_log.row(now, vehicle_t, phase, self.driver.mode.value, est, setpoint, command,
                            self.speed_limit_m_s, flow.quality_norm if flow else None, run_index, timing,
                            self.verdict, self.nis_ratio)

    # ---- parameters and re-plans: between two cycles ---------------------------------------------------
    def set_speed_cap(self, speed_m_s: float | None) -> bool:
        """MAV_CMD_DO_CHANGE_SPEED: at most this horizontal speed in every mode (None: the envelope alone);
        a route being flown is re-planned at the next cycle, as for a parameter change (not when the cap stays
        the same: a stream of repeated commands once re-planned the route for each). True when it changed."""
        if speed_m_s == self.route.speed_cap_m_s:
            return False
        self.route.speed_cap_m_s = speed_m_s
        if self.pending_profile is None:
            self.pending_profile = self.profile
        return True

    def _apply_profile(self, est) -> None:
        """Parameters set over MAVLink (and a speed cap) take effect here, between two control cycles: the
        planner and the controller get the new settings at once (the speed limit in force caps the setpoints
        meanwhile), and the route is re-planned off the loop, swapped in where the vehicle then is on it."""
        self.profile, self.pending_profile = self.pending_profile, None
        self.route.profile = self.profile
        self.planner_settings = pl.PlannerStageConfig.from_profile(self.profile)
        self.controller_config = ControllerConfig.from_profile(self.profile)
        self.integrity_limits = Limits.from_profile(self.profile)
        self.policy.settings = PolicySettings.from_profile(self.profile)
        log.info("parameters applied at t=%.3f s, (%.2f, %.2f, %.2f) m%s", self.clock.now_s(), *est.position_ned_m,
                 ": re-planning the route" if self.route.points else "")
        if self.route.points:
            self.route.start_replan()

    def _swap_in_replan(self) -> None:
        """At a cycle boundary: the re-planned route replaces the plan, the planner keeping its progress on it
        (``planner.replanned``)."""
        plan = self.route.take_replanned()
        if self.planner_state is not None:
            self.planner_state = pl.replanned(self.planner_state, plan)
        log.info("route re-planned with the new settings at t=%.3f s (%d waypoints)", self.clock.now_s(), len(plan))

    # ---- integrity (companion.integrity) and the failsafe policy (companion.policy) ------------------
    def _judge(self, est: StateEstimate, lateness_s: float) -> None:
        """This cycle's verdict on the estimate and the loop; in flight, the policy's response to it (a speed
        cap, or the end of the flight, which the executor carries out). Each change of level is logged and told."""
        estimator, driver, now = self.estimator.estimator, self.driver, self.clock.now_s()
        innovations = estimator.innovation_stats(now)
        started_s = self.flight.trajectory_started_s if self.flight is not None else None
        snapshot = Snapshot(lateness_s=lateness_s, state_finite=estimator.finite(),
                            speed_m_s=math.hypot(est.velocity_ned_m_s[0], est.velocity_ned_m_s[1]),
                            height_m=-est.position_ned_m[2], velocity_std_m_s=est.velocity_std_m_s,
                            missing=tuple(self.estimator.missing_sources()), innovations=innovations,
                            backlog=driver.telemetry.qsize(), height_disagreement=driver.height_disagreement_m(),
                            telemetry_age_s=driver.telemetry_age_s(), flow_lost_s=self.estimator.flow_lost_s(started_s),
                            sensor_faults=driver.sensor_faults(),
                            distance_m=math.hypot(est.position_ned_m[0], est.position_ned_m[1]),
                            position_std_m=est.position_std_m,
                            battery_pct=driver.status.battery_pct if driver.status is not None else None,
                            input_delay_s=self.estimator.input_delay.delay_s())
        self.verdict = verdict = assess(self.integrity_limits, snapshot)
        self.nis_ratio = nis_ratio(self.integrity_limits, innovations)
        if self.flight is None or not self.flight.airborne():   # on the ground: logged; take-off checks it
            return
        before = self.policy.response
        response = self.policy.update(verdict, now)
        if response is not before:
            text = (f"integrity {verdict.level.label}: {before.value} -> {response.value}"
                    + (f" ({self.policy.reason})" if self.policy.reason else ""))
            {Response.LAND: log.error, Response.HOLD: log.error, Response.RETURN: log.warning,
             Response.SLOW: log.warning, Response.FLY: log.info}[response](text)
            if self.on_integrity is not None:
                self.on_integrity(response, text)
            if response is Response.RETURN:
                self.flight.return_home(self.policy.reason)

    def behind_s(self) -> float:
        """How far the loop is behind its timer floor (0 while it keeps up)."""
        if self.last_cycle_s is None:
            return 0.0
        return max(self.clock.now_s() - self.last_cycle_s - 1.0 / self.profile.control.rate_hz, 0.0)
