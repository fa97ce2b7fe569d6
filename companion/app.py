"""The composition root: one asyncio process, one TaskGroup (ARCHITECTURE.md).

Tasks:
- driver I/O (``driver.run``): telemetry in, heartbeats and the command timeout;
- estimator node: fuses each telemetry sample as it arrives (attitude, body velocity, altitude);
- control loop at the profile's ``control.rate_hz``: planner + mid-level controller -> ``driver.move``,
  and one row of ``flight.csv`` per cycle;
- mission executor: connect, take off, position mode onto the first waypoint, fly the route (trajectory
  mode), hold, land; progress lines while it flies.

Failures end in a hover or a landing, never a stale setpoint: a stop request (SIGINT/SIGTERM), an
error, a vehicle that leaves offboard control or a lost link make the executor land the vehicle
(or leave it hovering with ``on_stop = "hover"``) before the process exits.
"""

from __future__ import annotations

import asyncio
import dataclasses
import enum
import logging
import math
import signal

import numpy as np

from companion.clock import Clock
from companion.control.cascade import ControllerConfig, ControllerState, control
from companion.estimation.estimator import Estimator
from companion.logs import FlightLog
from companion.flow.geometry import pixel_speed_limit_m_s
from companion.flow.node import AttitudeHistory, FlowNode
from companion.messages import (AltitudeSample, AttitudeSample, AttitudeTarget, BodyVelocitySample, DroneMode,
                                FlowSample, Setpoint, StateEstimate)
from companion.mission.mission_file import Mission, YawMode
from companion.planning import planner as pl
from companion.planning.trajectory import PlannerConfig, plan_trajectory
from drivers.base import DriverError, DroneDriver

log = logging.getLogger("companion.app")
progress_log = logging.getLogger("companion.progress")

HOLD_BEFORE_LANDING_S = 2.0
TO_START_TIMEOUT_S = 60.0  # position mode onto the first waypoint must settle within this
SETTLED_SPEED_M_S = 0.3
TELEMETRY_TIMEOUT_S = 1.0
FLOW_LOST_S = 0.5           # no flow sample for this long: the envelope drops to zero (hold)
ENVELOPE_MARGIN = 0.8       # fly at most this fraction of the fastest speed the flow can measure
MIN_QUALITY_FACTOR = 0.3    # low flow quality lowers the envelope down to this fraction   # no attitude for this long: the estimate is dead reckoning; stop the mission
PROGRESS_PERIOD_S = 5.0


class Phase(enum.Enum):
    CONNECTING = "connecting"
    TAKING_OFF = "taking_off"
    TO_START = "to_start"
    TRAJECTORY = "trajectory"
    HOLDING = "holding"
    LANDING = "landing"
    LANDED = "landed"
    ABORTED = "aborted"


@dataclasses.dataclass
class FlightOutcome:
    completed: bool            # the whole mission was flown and the vehicle landed
    phase: Phase               # where the flight ended
    message: str
    duration_s: float = 0.0    # time in trajectory mode


class Companion:
    def __init__(self, profile, driver: DroneDriver, clock: Clock, mission: Mission, flight_log: FlightLog | None,
                 on_stop: str = "land", odometry: str = "vehicle", frame_source=None):
        """``odometry``: "vehicle" fuses the vehicle's own body velocity; "flow" the camera's optical flow
        from ``frame_source`` (and ignores the vehicle's), with the odometry envelope on the speed."""
        self.profile, self.driver, self.clock, self.mission, self.flight_log = profile, driver, clock, mission, flight_log
        self.on_stop = on_stop
        if odometry not in ("vehicle", "flow"):
            raise ValueError(f"odometry must be 'vehicle' or 'flow', got {odometry!r}")
        if odometry == "flow" and frame_source is None:
            raise ValueError("odometry 'flow' needs a frame source")
        self.odometry = odometry
        self.history = AttitudeHistory()
        self.flow_node = (FlowNode(profile, frame_source, self.history, self._height_m, self.fuse_flow)
                          if odometry == "flow" else None)
        self.speed_limit_m_s: float | None = None
        self.planner_settings = pl.PlannerStageConfig.from_profile(profile)
        self.controller_config = ControllerConfig.from_profile(profile)
        points, periodic = mission.route()
        self.plan = plan_trajectory(points, periodic, PlannerConfig.from_profile(profile))
        self.estimator: Estimator | None = None
        self.planner_state: pl.PlannerState | None = None
        self.controller_state = ControllerState()
        self.phase = Phase.CONNECTING
        self.stop_requested = asyncio.Event()
        self.last_setpoint: Setpoint | None = None
        self.last_command: AttitudeTarget | None = None
        self.attitude: AttitudeSample | None = None
        self.trajectory_started_s: float | None = None
        self.trajectory_ended_s: float | None = None
        self._move_errors = 0
        self.bad_samples = 0
        self.control_errors = 0

    # ---- the process --------------------------------------------------------------------------
    async def run(self) -> FlightOutcome:
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, self.request_stop, sig.name)
            except (NotImplementedError, RuntimeError):  # not the main thread
                pass
        try:
            async with asyncio.TaskGroup() as tg:
                helpers = [tg.create_task(self.driver_task(), name="driver"),
                           tg.create_task(self.estimator_node(), name="estimator"),
                           tg.create_task(self.control_loop(), name="control")]
                if self.flow_node is not None:
                    helpers.append(tg.create_task(self.flow_node.run(), name="flow"))
                outcome = await tg.create_task(self.execute(), name="executor")
                for task in helpers:
                    task.cancel()
            if self.flow_node is not None:
                n = self.flow_node
                log.info("flow: %d frames in, %d processed, %d dropped while the worker was busy",
                         n.frames_in, n.frames_processed, n.frames_dropped)
            if self.estimator is not None and self.estimator.rejections:
                log.info("estimator rejections: %s", ", ".join(f"{name} {why.value if hasattr(why, 'value') else why}: "
                                                              f"{count}" for (name, why), count in
                                                              sorted(self.estimator.rejections.items(), key=str)))
        finally:
            for sig in (signal.SIGINT, signal.SIGTERM):
                try:
                    loop.remove_signal_handler(sig)
                except (NotImplementedError, RuntimeError):
                    pass
            if self.flight_log is not None:
                self.flight_log.close()
        return outcome

    def request_stop(self, why: str = "stop requested") -> None:
        if not self.stop_requested.is_set():
            log.warning("%s: ending the flight (%s)", why, "landing" if self.on_stop == "land" else "hovering")
            self.stop_requested.set()

    async def driver_task(self) -> None:
        await self.driver.run()

    # ---- estimator node ------------------------------------------------------------------------
    async def estimator_node(self) -> None:
        while True:
            sample = await self.driver.telemetry.get()
            try:
                self.fuse(sample)
            except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
                # One bad sample must not end the flight; a persistent fault shows in the log and the rejections.
                self.bad_samples += 1
                if self.bad_samples in (1, 10, 100, 1000):
                    log.error("estimator: %s sample not fused (%d so far): %s", type(sample).__name__,
                              self.bad_samples, exc)

    def fuse(self, sample) -> None:
        """Fuse one telemetry sample (the estimator starts at the odometry origin on the first attitude)."""
        est_cfg = self.profile.estimation
        if isinstance(sample, AttitudeSample):
            self.attitude = sample
            self.history.add(sample)
            if self.estimator is None:
                self.estimator = Estimator.from_profile(self.profile, sample.stamp_s, yaw_rad=sample.yaw_rad)
                log.info("estimator started at the odometry origin, yaw %.1f deg", math.degrees(sample.yaw_rad))
            self.estimator.predict_to(sample.stamp_s, sample.yaw_rate_rad_s)
            self.estimator.fuse_attitude(sample.roll_rad, sample.pitch_rad, sample.stamp_s)
            self.estimator.fuse_yaw(sample.yaw_rad, sample.stamp_s)
        elif self.estimator is None:
            return
        elif isinstance(sample, BodyVelocitySample):
            if self.odometry == "flow" and sample.source != "flow":
                return  # flying on the camera: the vehicle's own velocity is not used
            std = sample.std_m_s if sample.std_m_s is not None else est_cfg.body_velocity_std_m_s
            scale = max(std / est_cfg.body_velocity_std_m_s, 1.0) / max(sample.quality_norm, 0.05)
            self.estimator.fuse_body_velocity(sample.forward_m_s, sample.right_m_s, sample.stamp_s, scale)
        elif isinstance(sample, AltitudeSample):
            std = sample.std_m if sample.std_m is not None else est_cfg.altitude_std_m
            self.estimator.fuse_altitude(sample.altitude_m, sample.stamp_s, max(std / est_cfg.altitude_std_m, 1.0))

    def fuse_flow(self, sample: FlowSample) -> None:
        """A FlowSample from the flow node: fused as body velocity, its noise widened as its quality falls."""
        offset = self.history.vehicle_offset_s()
        if self.flight_log is not None and offset is not None:
            self.flight_log.flow_row(sample.stamp_s - offset, sample, self.flow_node.last_frame_time_s,
                                     self.flow_node.last_motion)
        try:
            self.fuse(BodyVelocitySample(stamp_s=sample.stamp_s, forward_m_s=sample.forward_m_s,
                                         right_m_s=sample.right_m_s, std_m_s=sample.std_m_s,
                                         quality_norm=sample.quality_norm, source="flow"))
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            self.bad_samples += 1
            log.error("estimator: flow sample not fused: %s", exc)

    def _height_m(self) -> float | None:
        if self.estimator is None:
            return None
        return max(-float(self.estimator.x[2]), 0.05)

    def envelope_limit_m_s(self) -> float | None:
        """The odometry envelope: the fastest speed the camera flow can measure at this height and frame rate,
        scaled by the flow's quality; ``flow.low_quality_speed_m_s`` while the flow is poor; 0 (hold) with no
        flow at all. None when flying on the vehicle's odometry."""
        if self.flow_node is None:
            return None
        height = self._height_m()
        last = self.flow_node.last_sample
        flow = self.profile.flow
        if height is None or last is None or self.clock.now_s() - last.stamp_s > flow.lost_timeout_s:
            return 0.0  # no measurable flow: hold (the estimate is dead reckoning)
        cam = self.profile.camera
        limit = flow.envelope_margin_norm * pixel_speed_limit_m_s(flow.max_flow_px, min(cam.fx_px, cam.fy_px), height,
                                                                  cam.rate_hz)
        quality = self.flow_node.quality_norm  # smoothed over ~0.2 s: one poor frame does not brake the vehicle
        if quality < flow.low_quality_norm:
            return min(limit, flow.low_quality_speed_m_s)
        return max(limit * quality, min(limit, flow.low_quality_speed_m_s))

    def flow_ok(self) -> bool:
        """False once no good flow sample came for ``flow.lost_land_after_s`` (the mission then ends)."""
        if self.flow_node is None:
            return True
        if self.flow_node.last_good_s is None:
            return self.trajectory_started_s is None or \
                self.clock.now_s() - self.trajectory_started_s < self.profile.flow.lost_land_after_s
        return self.clock.now_s() - self.flow_node.last_good_s < self.profile.flow.lost_land_after_s

    def _settled_at(self, point, clearance_m: float) -> bool:
        est = self.estimate()
        error = math.dist(est.position_ned_m, point)
        return error <= clearance_m and math.hypot(*est.velocity_ned_m_s[:2]) <= SETTLED_SPEED_M_S

    def telemetry_ok(self) -> bool:
        return self.attitude is not None and self.clock.now_s() - self.attitude.stamp_s <= TELEMETRY_TIMEOUT_S

    def estimate(self) -> StateEstimate | None:
        if self.estimator is None:
            return None
        self.estimator.predict_to(self.clock.now_s(), self.attitude.yaw_rate_rad_s if self.attitude else None)
        return self.estimator.estimate()

    # ---- control loop --------------------------------------------------------------------------
    async def control_loop(self) -> None:
        dt = 1.0 / self.profile.control.rate_hz
        next_t = self.clock.now_s()
        while True:
            next_t += dt
            await self.clock.sleep_until(next_t)
            now = self.clock.now_s()
            if now - next_t > 5 * dt:  # fell behind (a stall): do not try to catch up in a burst
                next_t = now
            try:
                self.cycle(dt)
            except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
                # No command goes out this cycle (the driver's timeout hovers the vehicle if it persists);
                # the flight ends safely.
                self.control_errors += 1
                if self.control_errors == 1:
                    log.exception("control cycle failed: %s", exc)
                self.request_stop("control cycle failed")

    def cycle(self, dt_s: float) -> None:
        est = self.estimate()
        if est is None:
            return
        setpoint = command = None
        if self.planner_state is not None:
            self.speed_limit_m_s = self.envelope_limit_m_s()
            self.planner_state, setpoint, event = pl.plan_step(self.planner_settings, self.planner_state, est, dt_s,
                                                               self.speed_limit_m_s)
            if event:
                log.info("planner: %s", event)
            self.controller_state, command, _ = control(self.controller_config, self.controller_state, setpoint, est, dt_s)
            if self.driver.mode is DroneMode.MOVING:
                try:
                    self.driver.move(command)
                except DriverError as exc:
                    self._move_errors += 1
                    if self._move_errors == 1:
                        log.error("command not sent: %s", exc)
        self.last_setpoint, self.last_command = setpoint, command
        if self.flight_log is not None:
            vehicle_t = None
            if self.attitude is not None and self.attitude.vehicle_time_s is not None:
                vehicle_t = self.attitude.vehicle_time_s + (self.clock.now_s() - self.attitude.stamp_s)
            flow = self.flow_node.last_sample if self.flow_node is not None else None
            self.flight_log.row(self.clock.now_s(), vehicle_t, self.phase.value, self.driver.mode.value, est,
                                setpoint, command, self.speed_limit_m_s, flow.quality_norm if flow else None)

    # ---- mission executor ----------------------------------------------------------------------
    def _set_phase(self, phase: Phase) -> None:
        if phase is not self.phase:
            log.info("phase %s -> %s", self.phase.value, phase.value)
            self.phase = phase

    async def _until(self, condition, timeout_s: float | None, what: str) -> bool:
        """Wait for ``condition`` (polled at 20 Hz); False if a stop was requested first."""
        deadline = None if timeout_s is None else self.clock.now_s() + timeout_s
        while not condition():
            if self.stop_requested.is_set():
                return False
            if deadline is not None and self.clock.now_s() > deadline:
                raise DriverError(f"timed out after {timeout_s:g} s waiting for {what}")
            await self.clock.sleep_until(self.clock.now_s() + 0.05)
        return True

    async def execute(self) -> FlightOutcome:
        try:
            return await self._execute()
        except (DriverError, OSError) as exc:
            log.error("flight aborted: %s", exc)
            await self._safe_end()
            return FlightOutcome(False, Phase.ABORTED, str(exc), self._trajectory_time())

    async def _execute(self) -> FlightOutcome:
        driver = self.driver
        await driver.connect(timeout_s=15.0)
        configure = getattr(driver, "configure", None)
        if configure is not None:
            await configure()
        if not await self._until(lambda: self.estimator is not None, 10.0, "attitude telemetry"):
            return await self._stopped()
        first = self.plan.waypoints[0].position_ned_m
        self._set_phase(Phase.TAKING_OFF)
        await driver.takeoff(max(-first[2], 0.5))
        if self.stop_requested.is_set():
            return await self._stopped()

        est = self.estimate()
        yaw_ref = self.mission.yaw_rad if self.mission.yaw_mode is YawMode.FIXED else est.yaw_rad
        self.planner_state = pl.hold(self.plan, est.position_ned_m, yaw_ref)
        self.cycle(1.0 / self.profile.control.rate_hz)
        await driver.start_moving(self.last_command)

        # Position mode onto the first waypoint (take-off may have drifted), then the trajectory.
        self._set_phase(Phase.TO_START)
        self.planner_state = pl.hold(self.plan, first, yaw_ref)
        clearance = self.profile.planner.checkpoint_clearance_m
        if not await self._until(lambda: self._settled_at(first, clearance) or driver.mode is not DroneMode.MOVING,
                                 TO_START_TIMEOUT_S, "the first waypoint"):
            return await self._stopped()
        if driver.mode is not DroneMode.MOVING:
            raise DriverError(f"the vehicle left offboard control (now {driver.mode.value})")
        self.planner_state = pl.start(self.plan, self.estimate(), yaw_ref)
        self._set_phase(Phase.TRAJECTORY)
        self.trajectory_started_s = self.clock.now_s()
        flying = asyncio.get_running_loop().create_task(self._report_progress())
        try:
            ok = await self._until(lambda: (self.planner_state.memory.finished or driver.mode is not DroneMode.MOVING
                                            or not self.telemetry_ok() or not self.flow_ok()), None, "the end of the route")
        finally:
            flying.cancel()
        self.trajectory_ended_s = self.clock.now_s()
        if not ok:
            return await self._stopped()
        if not self.telemetry_ok():
            raise DriverError(f"telemetry lost for more than {TELEMETRY_TIMEOUT_S:g} s (link ok: {driver.link_ok})")
        if not self.flow_ok():
            raise DriverError(f"no good optical flow for {self.profile.flow.lost_land_after_s:g} s")
        if driver.mode is not DroneMode.MOVING:
            raise DriverError(f"the vehicle left offboard control (now {driver.mode.value})")
        log.info("route finished in %.1f s", self._trajectory_time())

        self._set_phase(Phase.HOLDING)
        self.planner_state = pl.hold(self.plan, self.estimate().position_ned_m, yaw_ref)
        hold_until = self.clock.now_s() + HOLD_BEFORE_LANDING_S
        if not await self._until(lambda: self.clock.now_s() >= hold_until, None, "hold"):
            return await self._stopped()
        self._set_phase(Phase.LANDING)
        self.planner_state = None
        await driver.land()
        await self._until(lambda: driver.mode is DroneMode.IDLE, 120.0, "touchdown")
        self._set_phase(Phase.LANDED)
        return FlightOutcome(True, Phase.LANDED, "mission complete, landed", self._trajectory_time())

    def _trajectory_time(self) -> float:
        if self.trajectory_started_s is None:
            return 0.0
        end = self.trajectory_ended_s if self.trajectory_ended_s is not None else self.clock.now_s()
        return end - self.trajectory_started_s

    async def _stopped(self) -> FlightOutcome:
        await self._safe_end()
        return FlightOutcome(False, self.phase, "stopped on request", self._trajectory_time())

    async def _safe_end(self) -> None:
        """Leave the vehicle hovering or landing on its own: stop commanding first, then tell it."""
        self.planner_state = None
        driver = self.driver
        try:
            if driver.mode in (DroneMode.MOVING, DroneMode.TAKING_OFF, DroneMode.HOVERING):
                if self.on_stop == "hover":
                    await driver.hover()
                else:
                    self._set_phase(Phase.LANDING)
                    await driver.land()
                    await self._until_landed()
        except DriverError as exc:
            log.error("could not hand the vehicle over safely: %s (its own failsafe takes over)", exc)
        if self.phase is Phase.LANDING and driver.mode is DroneMode.IDLE:
            self._set_phase(Phase.LANDED)

    async def _until_landed(self) -> None:
        deadline = self.clock.now_s() + 120.0
        while self.driver.mode is not DroneMode.IDLE and self.clock.now_s() < deadline:
            await self.clock.sleep_until(self.clock.now_s() + 0.1)

    async def _report_progress(self) -> None:
        n = len(self.plan)
        while True:
            await self.clock.sleep_until(self.clock.now_s() + PROGRESS_PERIOD_S)
            est, sp = self.estimate(), self.last_setpoint
            if est is None or sp is None:
                continue
            speed = math.hypot(est.velocity_ned_m_s[0], est.velocity_ned_m_s[1])
            progress_log.info("t=%5.1f s  %-8s wp %3d/%d  pos (%6.2f, %6.2f, %5.2f) m  speed %.2f m/s  plan %.2f m/s",
                              self._trajectory_time(), sp.fsm_state.value,
                              min(self.planner_state.memory.true_next_k if self.planner_state else 0, n - 1), n - 1,
                              *est.position_ned_m, speed, sp.planned_speed_m_s)
