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
import gc
import logging
import math
import signal
import time

import numpy as np

from companion.clock import Clock
from companion.control.cascade import ControllerConfig, ControllerState, control
from companion.control.pid import PidState
from companion.estimation.fusion import ODOMETRY_SOURCES, POSITION, VELOCITY, SampleFusion
from companion.logs import FlightLog
from companion.flow.geometry import pixel_speed_limit_m_s
from companion.flow.node import AttitudeHistory, FlowNode
from companion.messages import AttitudeSample, AttitudeTarget, BodyVelocitySample, DroneMode, FlowSample, Setpoint, StateEstimate
from companion.integrity import OK, Level, Limits, Snapshot, Verdict, assess, nis_ratio, stalled
from companion.monitor import missing_sources
from companion.policy import Policy, PolicySettings, Response
from companion.mission.mission_file import Mission, YawMode
from companion.planning import planner as pl
from companion.planning.fsm import speed_mode
from companion.planning.trajectory import PlannerConfig, plan_trajectory, plan_trajectory_steps
from drivers.base import DriverError, DroneDriver

log = logging.getLogger("companion.app")
progress_log = logging.getLogger("companion.progress")

HOLD_BEFORE_LANDING_S = 2.0
TO_START_TIMEOUT_S = 60.0  # position mode onto the first waypoint must settle within this
SETTLED_SPEED_M_S = 0.3
FLOW_LOST_S = 0.5           # no flow sample for this long: the envelope drops to zero (hold)
ENVELOPE_MARGIN = 0.8       # fly at most this fraction of the fastest speed the flow can measure
MIN_QUALITY_FACTOR = 0.3    # low flow quality lowers the envelope down to this fraction   # no attitude for this long: the estimate is dead reckoning; stop the mission
PROGRESS_PERIOD_S = 5.0
VELOCITY_TIMEOUT_S = 1.0    # speed mode without a new velocity target for this long: hover where it is
DEFAULT_HEIGHT_M = 1.5      # take-off height when there is no mission to take it from


class Phase(enum.Enum):
    CONNECTING = "connecting"
    WAITING = "waiting"          # on the ground, waiting for MISSION_START from a ground station
    TAKING_OFF = "taking_off"
    TO_START = "to_start"        # position mode onto the route's first waypoint
    TRAJECTORY = "trajectory"
    PAUSED = "paused"            # DO_PAUSE_CONTINUE: hovering on the route, CONTINUE resumes it
    HOLDING = "holding"          # hovering, waiting for a command (or for the landing)
    POSITION = "position"        # SET_POSITION_TARGET_LOCAL_NED position: the paper's position mode
    SPEED = "speed"              # SET_POSITION_TARGET_LOCAL_NED velocity: the paper's speed mode
    RETURNING = "returning"      # MAV_CMD_NAV_RETURN_TO_LAUNCH: position mode to the take-off point, then land
    LANDING = "landing"
    LANDED = "landed"
    ABORTED = "aborted"


AIRBORNE = (Phase.TO_START, Phase.TRAJECTORY, Phase.PAUSED, Phase.HOLDING, Phase.POSITION, Phase.SPEED,
            Phase.RETURNING)
ON_ROUTE = (Phase.TO_START, Phase.TRAJECTORY)
LANDING_TIMEOUT_S = 120.0   # from the land command to touchdown and disarm
LAND_RETRY_S = 1.0          # an unanswered land is asked again after this (the driver retries 3 times within)
LAND_RETRIES_FOR_S = 30.0   # ... for this long: a link cut for 10 s comes back within it; one gone for good does not


class Action(enum.Enum):
    START = "start"          # fly the mission in force from item ``seq``
    PAUSE = "pause"
    CONTINUE = "continue"
    LAND = "land"
    RETURN = "return"
    GOTO = "goto"            # position mode at ``point``
    VELOCITY = "velocity"    # speed mode at ``velocity``
    HOLD = "hold"            # hover here (e.g. a new mission replaced the one being flown)


@dataclasses.dataclass(frozen=True)
class Request:
    """A ground-station command for the executor (validated before it is queued)."""

    action: Action
    seq: int = 0
    point: tuple | None = None
    velocity: tuple | None = None
    yaw_rad: float | None = None


@dataclasses.dataclass(frozen=True)
class Measurement:
    """The newest horizontal velocity or position fused: where from, which frame, captured and fused when."""

    source: str
    seq: int | None
    capture_s: float       # this clock (a flow sample: its frame's capture time; telemetry: its arrival)
    fused_s: float


@dataclasses.dataclass(frozen=True)
class CycleTiming:
    """What started a control cycle, the measurement it used, how late it ran and when its command left."""

    trigger: str                       # "measurement" or "timer"
    measurement: Measurement | None
    lateness_s: float                  # start - the fuse time (measurement) or the due time (timer)
    duration_s: float | None           # wall time of the computation
    command_sent_s: float | None       # this clock; None when no command went out


@dataclasses.dataclass
class FlightOutcome:
    completed: bool            # the whole mission was flown and the vehicle landed
    phase: Phase               # where the flight ended
    message: str
    duration_s: float = 0.0    # time in trajectory mode


class Companion:
    def __init__(self, profile, driver: DroneDriver, clock: Clock, mission: Mission | None, flight_log: FlightLog | None,
                 on_stop: str = "land", odometry: str = "vehicle", frame_source=None, *, wait_for_start: bool = False,
                 then: str = "land", lockstep=None):
        """``odometry``: "vehicle" fuses the vehicle's own velocity; "vehicle-position" its velocity and its
        position estimate; "flow" the camera's optical flow from ``frame_source`` (and ignores the vehicle's),
        with the odometry envelope on the speed (companion.estimation.fusion).
        ``wait_for_start``: stay on the ground until a ground station sends MAV_CMD_MISSION_START;
        ``then``: after the route, "land" or "hover" (and wait for commands); ``lockstep``: a
        companion.lockstep.LockstepClient driving ``clock`` (then ``frame_source`` is its held frames)."""
        self.profile, self.driver, self.clock, self.mission, self.flight_log = profile, driver, clock, mission, flight_log
        self.on_stop = on_stop
        if then not in ("land", "hover"):
            raise ValueError(f"then must be 'land' or 'hover', got {then!r}")
        self.wait_for_start, self.then = wait_for_start, then
        self.requests: asyncio.Queue[Request] = asyncio.Queue()
        self.speed_cap_m_s: float | None = None    # MAV_CMD_DO_CHANGE_SPEED
        self.pending_profile = None                # parameters set over MAVLink, applied at the next cycle
        self.store = None                          # companion.store.StateStore: where accepted changes persist
        self.on_item_reached = None                # callback(seq): MISSION_ITEM_REACHED
        self.on_phase = None                       # callback(phase): told to ground stations
        self.current_seq = 0
        self.mission_finished = False
        self.route_points: list = []
        self.route_seqs: list = []
        self.route_periodic = False
        self.paused_route = None                   # (points, seqs, periodic) left to fly when paused
        self.velocity_target_s = 0.0
        self.yaw_ref = 0.0
        self.gcs_timeout_s: float | None = None    # hovering idle with no ground station heard this long: land
        self.ground_heard_s = -math.inf
        self.run_index: int | None = None          # mission runs (MISSION_START) so far, for the logs
        self.ground = None                         # companion.gcs.GroundStationLink, when ground stations are served
        if odometry not in ODOMETRY_SOURCES:
            raise ValueError(f"odometry must be one of {', '.join(ODOMETRY_SOURCES)}, got {odometry!r}")
        if odometry == "flow" and frame_source is None:
            raise ValueError("odometry 'flow' needs a frame source")
        self.odometry = odometry
        self.lockstep = lockstep
        if lockstep is not None:
            lockstep.busy, lockstep.wait_idle = self.busy, self.wait_idle
        self.history = AttitudeHistory()
        self.flow_node = (FlowNode(profile, frame_source, self.history, self._height_m, self.fuse_flow, clock,
                                   drop_when_busy=lockstep is None) if odometry == "flow" else None)
        self.measured = asyncio.Event()            # a horizontal velocity or position was fused: a control cycle runs
        self.last_measurement: Measurement | None = None
        self.speed_limit_m_s: float | None = None
        self.planner_settings = pl.PlannerStageConfig.from_profile(profile)
        self.controller_config = ControllerConfig.from_profile(profile)
        self.plan = plan_trajectory([], False, PlannerConfig.from_profile(profile))
        self._replan_task: asyncio.Task | None = None   # cancelled whenever the route changes or is re-planned again
        self._replanned = None                           # its plan, waiting for the next cycle
        if mission is not None:
            self._set_route(*self._route_from_mission(0))
        self.fusion = SampleFusion(profile, odometry)
        self.integrity_limits = Limits.from_profile(profile)
        self.policy = Policy(PolicySettings.from_profile(profile))
        self.verdict: Verdict = OK
        self.nis_ratio: float | None = None        # the worst sensor's windowed mean NIS / its consistent bound
        self.on_integrity = None                   # callback(response, text): the failsafe's changes, told to ground stations
        self.planner_state: pl.PlannerState | None = None
        self.controller_state = ControllerState()
        self.phase = Phase.CONNECTING
        self.stop_requested = asyncio.Event()
        self.last_setpoint: Setpoint | None = None
        self.last_command: AttitudeTarget | None = None
        self.trajectory_started_s: float | None = None
        self.trajectory_ended_s: float | None = None
        self._move_errors = 0
        self.bad_samples = 0
        self.control_errors = 0
        self.last_cycle_s: float | None = None

    # ---- the process --------------------------------------------------------------------------
    async def run(self) -> FlightOutcome:
        loop = asyncio.get_running_loop()
        # Everything loaded so far (modules, profile, mission, plan) lives for the whole flight: out of the
        # garbage collector's way, so its full passes walk only what the flight allocates (they took several
        # ms over the whole heap, delaying control cycles).
        gc.collect()
        gc.freeze()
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
                if self.ground is not None:
                    helpers.append(tg.create_task(self.ground.run(), name="ground"))
                if self.lockstep is not None:
                    helpers.append(tg.create_task(self.lockstep.run(), name="lockstep"))
                outcome = await tg.create_task(self.execute(), name="executor")
                for task in helpers:
                    task.cancel()
            if self.flow_node is not None:
                n = self.flow_node
                log.info("flow: %d frames in, %d processed, %d dropped while the worker was busy, %d rejected",
                         n.frames_in, n.frames_processed, n.frames_dropped, n.frames_rejected)
            if self.estimator is not None and self.estimator.rejections:
                log.info("estimator rejections: %s", ", ".join(f"{name} {why.value if hasattr(why, 'value') else why}: "
                                                              f"{count}" for (name, why), count in
                                                              sorted(self.estimator.rejections.items(), key=str)))
        finally:
            if self._replan_task is not None:
                self._replan_task.cancel()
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

    @property
    def estimator(self):
        return self.fusion.estimator

    @property
    def attitude(self) -> AttitudeSample | None:
        return self.fusion.attitude

    def fuse(self, sample, seq: int | None = None, capture_s: float | None = None) -> None:
        """Fuse one telemetry sample (the estimator starts at the odometry origin on the first attitude). A fused
        horizontal velocity or position triggers a control cycle (``measured``); ``seq`` and ``capture_s`` (on
        this clock) say which frame it came from, for the latency columns of flight.csv."""
        if isinstance(sample, AttitudeSample):
            self.history.add(sample)
            if self.fusion.estimator is None:
                log.info("estimator started at the odometry origin, yaw %.1f deg", math.degrees(sample.yaw_rad))
        before = self.fusion.fused_s.copy()
        self.fusion.fuse(sample)
        quantity = self.fusion.wanted(sample)
        if quantity in (VELOCITY, POSITION) and self.fusion.fused_s.get(quantity) != before.get(quantity):
            self.last_measurement = Measurement(sample.source, seq, sample.stamp_s if capture_s is None else capture_s,
                                                self.clock.now_s())
            self.measured.set()

    def fuse_flow(self, sample: FlowSample, frame) -> None:
        """A FlowSample from the flow node: fused as body velocity, its noise widened as its quality falls."""
        offset = self.history.vehicle_offset_s()
        capture_s = frame.vehicle_time_s + offset if offset is not None else None
        if self.flight_log is not None and offset is not None:
            self.flight_log.flow_row(sample.stamp_s - offset, sample, self.flow_node.last_frame_time_s,
                                     self.flow_node.last_motion, frame.seq, capture_s, self.clock.now_s())
        try:
            self.fuse(BodyVelocitySample(stamp_s=sample.stamp_s, forward_m_s=sample.forward_m_s,
                                         right_m_s=sample.right_m_s, std_m_s=sample.std_m_s,
                                         quality_norm=sample.quality_norm, source="flow"), frame.seq, capture_s)
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            self.bad_samples += 1
            log.error("estimator: flow sample not fused: %s", exc)

    # ---- lockstep (companion.lockstep): what still has to run before the SITL's next step -------------
    def busy(self) -> bool:
        link = getattr(self.driver, "link", None)
        frames = self.lockstep.frames if self.lockstep is not None else None
        return (not self.driver.telemetry.empty() or (link is not None and not link.messages.empty())
                or (self.flow_node is not None and self.flow_node.busy) or (frames is not None and frames.pending > 0))

    async def wait_idle(self) -> None:
        """While the flow worker thread computes, wait for it instead of spinning the event loop."""
        if self.flow_node is not None and self.flow_node.busy:
            await self.flow_node.wait_idle()
        else:
            await asyncio.sleep(0)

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

    def flow_lost_s(self) -> float | None:
        """How long no good flow sample came (from the route's start if none ever did; None: not flying on the
        camera): the integrity monitor's flow check (``flow.lost_land_after_s``)."""
        if self.flow_node is None:
            return None
        if self.flow_node.last_good_s is None:
            return 0.0 if self.trajectory_started_s is None else self.clock.now_s() - self.trajectory_started_s
        return self.clock.now_s() - self.flow_node.last_good_s

    def _settled_at(self, point, clearance_m: float) -> bool:
        est = self.estimate()
        error = math.dist(est.position_ned_m, point)
        return error <= clearance_m and math.hypot(*est.velocity_ned_m_s) <= SETTLED_SPEED_M_S   # climbing too

    def estimate(self) -> StateEstimate | None:
        if self.estimator is None:
            return None
        self.estimator.predict_to(self.clock.now_s(), self.attitude.yaw_rate_rad_s if self.attitude else None)
        return self.estimator.estimate()

    # ---- control loop --------------------------------------------------------------------------
    async def control_loop(self) -> None:
        """A cycle as soon as a horizontal velocity or position is fused, with the profile's rate as a floor: at
        most 1 / control.rate_hz without one (a timer cycle), so the loop runs even while measurements stop."""
        period = 1.0 / self.profile.control.rate_hz
        last = self.clock.now_s()
        while True:
            due = last + period
            try:
                await self.clock.wait_for(self.measured.wait(), max(due - self.clock.now_s(), 0.0))
                trigger = "measurement"
            except TimeoutError:
                trigger = "timer"
            self.measured.clear()
            now = self.clock.now_s()
            started = time.perf_counter()
            lateness_s = now - (due if trigger == "timer" else self.last_measurement.fused_s)
            self.last_cycle_s = now
            try:
                self.cycle(min(now - last, 5 * period) if now > last else period, trigger, lateness_s, started)
            except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
                # No command goes out this cycle (the driver's timeout hovers the vehicle if it persists);
                # the flight ends safely.
                self.control_errors += 1
                if self.control_errors == 1:
                    log.exception("control cycle failed: %s", exc)
                self.request_stop("control cycle failed")
            last = now

    def cycle(self, dt_s: float, trigger: str = "timer", lateness_s: float = 0.0, started: float | None = None) -> None:
        est = self.estimate()
        if est is None:
            return
        sent_s = None
        setpoint = command = None
        if self.pending_profile is not None:
            self._apply_profile(est)
        if self._replanned is not None:
            self._swap_in_replan()
        self._judge(est, lateness_s)
        if self.planner_state is not None:
            limits = [v for v in (self.envelope_limit_m_s(), self.speed_cap_m_s, self.policy.speed_limit_m_s())
                      if v is not None]
            self.speed_limit_m_s = min(limits) if limits else None
            before = self.planner_state.memory.true_next_k
            self.planner_state, setpoint, event = pl.plan_step(self.planner_settings, self.planner_state, est, dt_s,
                                                               self.speed_limit_m_s)
            if event:
                log.info("planner: %s", event)
            if self.phase in ON_ROUTE:
                self._report_reached(before, self.planner_state.memory.true_next_k)
            self.controller_state, command, _ = control(self.controller_config, self.controller_state, setpoint, est, dt_s)
            if self.driver.mode is DroneMode.MOVING:
                try:
                    self.driver.move(command)
                    sent_s = self.clock.now_s()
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
            timing = CycleTiming(trigger, self.last_measurement, lateness_s,
                                 time.perf_counter() - started if started is not None else None, sent_s)
            self.flight_log.row(self.clock.now_s(), vehicle_t, self.phase.value, self.driver.mode.value, est,
                                setpoint, command, self.speed_limit_m_s, flow.quality_norm if flow else None,
                                self.run_index, timing, self.verdict, self.nis_ratio)

    # ---- integrity (companion.integrity) and the failsafe policy (companion.policy) ------------------
    def _judge(self, est: StateEstimate, lateness_s: float) -> None:
        """This cycle's verdict on the estimate and the loop; in flight, the policy's response to it (a speed
        cap, or the end of the flight: :meth:`_check_flying`). Each change of level is logged and told."""
        estimator = self.estimator
        innovations = estimator.innovation_stats(self.clock.now_s())
        snapshot = Snapshot(lateness_s=lateness_s, state_finite=estimator.finite(),
                            speed_m_s=math.hypot(est.velocity_ned_m_s[0], est.velocity_ned_m_s[1]),
                            height_m=-est.position_ned_m[2], velocity_std_m_s=est.velocity_std_m_s,
                            missing=tuple(self.missing_sources()), innovations=innovations,
                            backlog=self.driver.telemetry.qsize(),
                            height_disagreement=self.driver.height_disagreement_m(),
                            telemetry_age_s=self.driver.telemetry_age_s(), flow_lost_s=self.flow_lost_s(),
                            sensor_faults=self.driver.sensor_faults(),
                            distance_m=math.hypot(est.position_ned_m[0], est.position_ned_m[1]),
                            position_std_m=est.position_std_m,
                            battery_pct=self.driver.status.battery_pct if self.driver.status is not None else None)
        self.verdict = verdict = assess(self.integrity_limits, snapshot)
        self.nis_ratio = nis_ratio(self.integrity_limits, innovations)
        if self.phase not in AIRBORNE:   # on the ground the verdict is logged; take-off checks the sources
            return
        before = self.policy.response
        response = self.policy.update(verdict, self.clock.now_s())
        if response is not before:
            text = (f"integrity {verdict.level.label}: {before.value} -> {response.value}"
                    + (f" ({self.policy.reason})" if self.policy.reason else ""))
            {Response.LAND: log.error, Response.SLOW: log.warning, Response.FLY: log.info}[response](text)
            if self.on_integrity is not None:
                self.on_integrity(response, text)

    # ---- routes ------------------------------------------------------------------------------------
    def _set_route(self, points: list, seqs: list, periodic: bool, plan=None) -> None:
        """Fly ``points`` from now on (seqs: the mission item of each point, None for a point that is not one),
        planned as ``plan`` (planned here if not given). Any re-plan of the previous route is dropped."""
        if plan is None:
            plan = plan_trajectory(list(points), periodic, self._planner_config())
        self.route_points, self.route_seqs, self.route_periodic = list(points), list(seqs), periodic
        self.plan = plan
        self._replanned = None
        if self._replan_task is not None:
            self._replan_task.cancel()
            self._replan_task = None

    async def _plan_route(self, points: list, seqs: list, periodic: bool) -> None:
        """:meth:`_set_route`, planned in slices between control cycles (``Clock.run_steps``): a long route
        does not stall the loop; the route and its plan change together once it is ready."""
        plan = await self.clock.run_steps(plan_trajectory_steps(list(points), periodic, self._planner_config()))
        self._set_route(points, seqs, periodic, plan)

    def _start_replan(self) -> None:
        """Re-plan the route being flown with the settings now in force, off the control loop; the cycle after
        it is ready swaps it in (:meth:`_swap_in_replan`). A newer request replaces one still running."""
        if self._replan_task is not None:
            self._replan_task.cancel()   # a cancelled re-plan never sets _replanned: no stale plan can swap in
        points, periodic, config = list(self.route_points), self.route_periodic, self._planner_config()

        async def replan() -> None:
            try:
                self._replanned = await self.clock.run_steps(plan_trajectory_steps(points, periodic, config))
            except (ValueError, ArithmeticError) as exc:  # not expected: the route was planned before
                log.error("re-planning failed (%s): flying on the route as planned before", exc)

        self._replanned = None
        self._replan_task = asyncio.get_running_loop().create_task(replan())

    def _swap_in_replan(self) -> None:
        """At a cycle boundary: the re-planned route replaces the plan, the planner keeping its progress on it
        (``planner.replanned``)."""
        plan, self._replanned, self._replan_task = self._replanned, None, None
        if self.planner_state is not None:
            self.planner_state = pl.replanned(self.planner_state, plan)
        self.plan = plan
        log.info("route re-planned with the new settings at t=%.3f s (%d waypoints)", self.clock.now_s(), len(plan))

    def _planner_config(self) -> PlannerConfig:
        """The profile's planner settings, with v_at_max lowered to a MAV_CMD_DO_CHANGE_SPEED cap: the speed
        plan then brakes for turns and stops from the capped speed, rather than the controller clipping it."""
        config = PlannerConfig.from_profile(self.profile)
        cap = self.speed_cap_m_s
        if cap is not None and cap < config.v_at_max_m_s:
            config = dataclasses.replace(config, v_at_max_m_s=cap, v_stall_turn_m_s=min(config.v_stall_turn_m_s, cap))
        return config

    def set_speed_cap(self, speed_m_s: float | None) -> None:
        """MAV_CMD_DO_CHANGE_SPEED: at most this horizontal speed in every mode (None: the envelope alone);
        a route being flown is re-planned at the next cycle, as for a parameter change (not when the cap stays
        the same: a stream of repeated commands once re-planned the route for each)."""
        if speed_m_s == self.speed_cap_m_s:
            return
        self.speed_cap_m_s = speed_m_s
        if self.pending_profile is None:
            self.pending_profile = self.profile

    def _route_from_mission(self, start_seq: int) -> tuple[list, list, bool]:
        """The mission in force, from waypoint ``start_seq`` of its first lap: (points, seqs, periodic)."""
        from companion.mission.items import waypoint_seqs
        points, periodic = self.mission.route()
        seqs = waypoint_seqs(self.mission)
        start = min(max(start_seq, 0), len(self.mission.waypoints_ned_m) - 1)
        if periodic:  # an endless periodic route starting elsewhere is the same loop, rotated
            points, seqs = points[start:] + points[:start], seqs[start:] + seqs[:start]
        else:
            points, seqs = points[start:], seqs[start:]
        return points, seqs, periodic

    def _remaining_route(self, here) -> tuple[list, list, bool]:
        """What is left of the route being flown: from the estimate ``here`` to the next waypoint on."""
        memory = self.planner_state.memory if self.planner_state is not None else None
        if memory is None or len(self.plan) == 0:
            return [], [], False
        nxt = self.plan.at(memory.true_next_k).source_index
        if self.route_periodic:
            return (self.route_points[nxt:] + self.route_points[:nxt], self.route_seqs[nxt:] + self.route_seqs[:nxt],
                    True)
        return [tuple(here)] + self.route_points[nxt:], [None] + self.route_seqs[nxt:], False

    def _report_reached(self, before_k: int, after_k: int) -> None:
        for k in range(before_k, after_k):
            seq = self.route_seqs[self.plan.at(k).source_index] if len(self.plan) else None
            if seq is not None and self.on_item_reached is not None:
                self.on_item_reached(seq)
        if len(self.plan):
            nxt = self.route_seqs[self.plan.at(after_k).source_index]
            if nxt is not None:
                self.current_seq = nxt

    def _apply_profile(self, est) -> None:
        """Parameters set over MAVLink (and a speed cap) take effect here, between two control cycles: the
        planner and the controller get the new settings at once (the speed limit in force caps the setpoints
        meanwhile), and the route is re-planned off the loop, swapped in where the vehicle then is on it."""
        self.profile, self.pending_profile = self.pending_profile, None
        self.planner_settings = pl.PlannerStageConfig.from_profile(self.profile)
        self.controller_config = ControllerConfig.from_profile(self.profile)
        log.info("parameters applied at t=%.3f s, (%.2f, %.2f, %.2f) m%s", self.clock.now_s(), *est.position_ned_m,
                 ": re-planning the route" if self.route_points else "")
        if self.route_points:
            self._start_replan()

    # ---- ground-station commands (validated here, executed by the executor) --------------------------
    def _queue(self, request: Request) -> None:
        while not self.requests.empty():  # the newest command wins
            self.requests.get_nowait()
        self.requests.put_nowait(request)

    def command(self, action: Action, **kw) -> str | None:
        """Queue a ground-station command; returns why it cannot be done now (None = accepted)."""
        phase = self.phase
        if action is Action.START:
            if self.mission is None:
                return "no mission: upload one first"
            if phase is not Phase.WAITING and phase not in AIRBORNE:
                return f"cannot start a mission while {phase.value}"
            seq = kw.get("seq", 0)
            if not 0 <= seq < len(self.mission.waypoints_ned_m):
                return f"item {seq} is not a waypoint of the mission (0..{len(self.mission.waypoints_ned_m) - 1})"
        elif phase not in AIRBORNE:
            return f"not flying ({phase.value})"
        if action is Action.PAUSE and phase not in (Phase.TO_START, Phase.TRAJECTORY, Phase.SPEED, Phase.RETURNING,
                                                    Phase.POSITION):
            return f"nothing to pause while {phase.value}"
        if action is Action.CONTINUE and (phase is not Phase.PAUSED or self.paused_route is None):
            return "nothing to continue (not paused on a route; MISSION_START starts the mission)"
        if action is Action.VELOCITY and phase is Phase.SPEED:  # a new target in speed mode: at once
            self._speed_mode(kw["velocity"], self.planner_state.memory.hold_point_ned_m[2])
            return None
        self._queue(Request(action, **kw))
        return None

    def set_mission(self, mission: Mission | None) -> None:
        """An accepted upload (or a clear): stored first (OSError: nothing changes), then in force. A route
        being flown stops and the vehicle hovers: the new mission flies on MISSION_START."""
        if self.store is not None:
            self.store.save_mission(mission)
        self.mission = mission
        self.mission_finished = False
        self.current_seq = 0
        self.paused_route = None
        if self.phase in (Phase.TO_START, Phase.TRAJECTORY, Phase.PAUSED):
            log.warning("the mission changed in flight: hovering until MISSION_START")
            self._queue(Request(Action.HOLD))

    def set_current(self, seq: int) -> str | None:
        """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT: flown from ``seq`` (now if on the route, else at START)."""
        if self.mission is None or not 0 <= seq < len(self.mission.waypoints_ned_m):
            return f"item {seq} is not a waypoint of the mission"
        self.current_seq = seq
        if self.phase in ON_ROUTE or self.phase is Phase.PAUSED:
            self._queue(Request(Action.START, seq=seq))
        return None

    def set_profile(self, profile) -> None:
        self.pending_profile = profile

    def mission_state(self) -> int:
        """MISSION_STATE for MISSION_CURRENT."""
        from drivers.mavlink.conventions import mavlink
        if self.mission is None:
            return mavlink.MISSION_STATE_NO_MISSION
        if self.phase in ON_ROUTE:
            return mavlink.MISSION_STATE_ACTIVE
        if self.phase is Phase.PAUSED:
            return mavlink.MISSION_STATE_PAUSED
        return mavlink.MISSION_STATE_COMPLETE if self.mission_finished else mavlink.MISSION_STATE_NOT_STARTED

    # ---- mission executor ----------------------------------------------------------------------
    def _set_phase(self, phase: Phase) -> None:
        if phase is not self.phase:
            log.info("phase %s -> %s", self.phase.value, phase.value)
            self.phase = phase
            if self.on_phase is not None:
                self.on_phase(phase)

    def _interruption(self) -> Request | None:
        """What ended an interruptible wait early: None for a stop request, else the command that arrived."""
        return None if self.stop_requested.is_set() else self.requests.get_nowait()

    async def _until(self, condition, timeout_s: float | None, what: str, interruptible: bool = False) -> bool:
        """Wait for ``condition`` (polled at 20 Hz); False if a stop was requested first (or, if
        ``interruptible``, a ground-station command arrived)."""
        deadline = None if timeout_s is None else self.clock.now_s() + timeout_s
        while not condition():
            if self.stop_requested.is_set() or (interruptible and not self.requests.empty()):
                return False
            if deadline is not None and self.clock.now_s() > deadline:
                raise DriverError(f"timed out after {timeout_s:g} s waiting for {what}")
            await self.clock.sleep_until(self.clock.now_s() + 0.05)
        return True

    def missing_sources(self) -> list[str]:
        """What the flight needs and the EKF is not getting (companion.monitor); empty when all is there."""
        return missing_sources(self.fusion, self.odometry, self.clock.now_s(), self.driver.why_missing)

    def _loop_behind_s(self) -> float:
        """How far the control loop is behind its timer floor (0 while it keeps up)."""
        if self.last_cycle_s is None:
            return 0.0
        return max(self.clock.now_s() - self.last_cycle_s - 1.0 / self.profile.control.rate_hz, 0.0)

    def _check_flying(self) -> None:
        """End the flight (DriverError with the policy's reason) once the failsafe policy says land; the policy
        decides (companion.policy), this only carries it out. A loop stalled so long that no cycle has run since
        is found here too, before blaming the inputs its stall left stale."""
        behind = self._loop_behind_s()
        if behind > self.profile.control.max_lateness_s:
            self.policy.event(stalled(behind, self.integrity_limits))
        if self.driver.mode is not DroneMode.MOVING:
            self.policy.event(f"the vehicle left offboard control (now {self.driver.mode.value})")
        if self.policy.response is Response.LAND:
            raise DriverError(self.policy.reason)

    def _flying_ok(self) -> bool:
        return (self.driver.mode is DroneMode.MOVING and self.policy.response is not Response.LAND
                and self._loop_behind_s() <= self.profile.control.max_lateness_s)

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
        await driver.configure(uses_thrust_stage=self.profile.control.thrust is not None)
        if not await self._until(lambda: self.estimator is not None, 10.0, "attitude telemetry"):
            return await self._stopped()
        self._report_sources()
        request = Request(Action.START, seq=self.current_seq)
        if self.wait_for_start:
            self._set_phase(Phase.WAITING)
            log.info("waiting for MAV_CMD_MISSION_START (mission: %s)",
                     f"{len(self.mission.waypoints_ned_m)} waypoints" if self.mission else "none, upload one")
            await self._until(lambda: False, None, "MISSION_START", interruptible=True)
            request = self._interruption()
            if request is None:
                return await self._stopped()
        if self.mission is None:
            raise DriverError("no mission to fly")
        first = self.mission.waypoints_ned_m[min(request.seq, len(self.mission.waypoints_ned_m) - 1)]
        missing = self.missing_sources()
        if missing:
            raise DriverError("refusing to take off: " + "; ".join(missing))
        if self.verdict.level is Level.UNTRUSTED:
            raise DriverError(f"refusing to take off: the estimate is untrusted: {self.verdict.reason}")
        self._set_phase(Phase.TAKING_OFF)
        await driver.takeoff(max(-first[2], 0.5))
        if self.stop_requested.is_set():
            return await self._stopped()

        est = self.estimate()
        self.yaw_ref = self.mission.yaw_rad if self.mission.yaw_mode is YawMode.FIXED else est.yaw_rad
        self.planner_state = pl.hold(self.plan, est.position_ned_m, self.yaw_ref)
        self._take_over_hover_thrust()
        self.cycle(1.0 / self.profile.control.rate_hz)
        await driver.start_moving(self.last_command, latest=lambda: self.last_command)

        while True:
            if request is None:
                request = await self._hold_here(Phase.HOLDING)
                if request is None:
                    return await self._stopped()
            log.info("executing %s", request.action.value)
            action = request.action
            if action is Action.LAND:
                return await self._land()
            handler = {Action.START: self._fly_mission, Action.PAUSE: self._pause, Action.CONTINUE: self._continue,
                       Action.RETURN: self._return, Action.GOTO: self._goto, Action.VELOCITY: self._velocity,
                       Action.HOLD: self._hold_request}[action]
            request = await handler(request)
            if self.stop_requested.is_set():
                return await self._stopped()

    def _take_over_hover_thrust(self) -> None:
        """Start the thrust stage from the thrust that held the vehicle up before the handover, when the autopilot
        says it (PX4: ATTITUDE_TARGET while it hovers), not from the profile's hover thrust: with an unprofiled
        payload the first seconds otherwise sink the vehicle until the integrator has found the difference."""
        thrust = self.controller_config.thrust
        measured = self.driver.hover_thrust_norm()
        if thrust is None or measured is None or thrust.gains.ki <= 0.0:
            return
        measured = max(thrust.thrust_min_norm, min(thrust.thrust_max_norm, measured))
        log.info("thrust stage starts from the autopilot's hover thrust %.3f (profile %.3f)", measured,
                 thrust.hover_thrust_norm)
        self.controller_state = dataclasses.replace(
            self.controller_state, climb=PidState(integral=(measured - thrust.hover_thrust_norm) / thrust.gains.ki))

    def _report_sources(self) -> None:
        """Say what each quantity is measured from (and record it in meta.json)."""
        sources = self.driver.sources()
        fused = {"odometry": self.odometry, **sources}
        log.info("odometry %s; telemetry sources: %s", self.odometry, ", ".join(f"{q}: {s}" for q, s in sources.items()))
        refused = self.driver.refused_streams()
        if self.flight_log is not None:
            self.flight_log.update_meta(telemetry_sources=fused, refused_streams=refused)

    async def _hold_here(self, phase: Phase) -> Request | None:
        """Hover at the current estimate until a command arrives (None: a stop was requested)."""
        self._set_phase(phase)
        self.planner_state = pl.hold(self.plan, self.estimate().position_ned_m, self.yaw_ref)
        return await self._idle()

    async def _hold_request(self, request: Request) -> Request | None:
        return None

    def heard_from_ground(self) -> None:
        """A ground station spoke (any message to us, or its heartbeat)."""
        self.ground_heard_s = self.clock.now_s()

    async def _idle(self) -> Request | None:
        """Keep doing what the planner does (hover, position mode) until a command arrives; None on a stop
        request. Hovering with nothing to do and no ground station heard for ``gcs_timeout_s``: land."""
        since = self.clock.now_s()

        def unattended() -> bool:
            return (self.gcs_timeout_s is not None
                    and self.clock.now_s() - max(since, self.ground_heard_s) > self.gcs_timeout_s)

        if await self._until(lambda: not self._flying_ok() or unattended(), None, "a command", interruptible=True):
            self._check_flying()
            log.warning("no ground station heard for %g s while %s: landing", self.gcs_timeout_s, self.phase.value)
            return Request(Action.LAND)
        return self._interruption()

    async def _fly_mission(self, request: Request) -> Request | None:
        if self.mission is None:
            log.warning("no mission to start")
            return None
        self.mission_finished = False
        self.current_seq = request.seq
        await self._plan_route(*self._route_from_mission(request.seq))
        self.run_index = 0 if self.run_index is None else self.run_index + 1
        if self.flight_log is not None:
            from companion.config.schema import to_mapping
            self.flight_log.mission_run(self.run_index, self.clock.now_s(), self.mission.name, self.route_points,
                                        self.route_periodic, to_mapping(self.profile))
        return await self._fly_route()

    async def _fly_route(self) -> Request | None:
        """Position mode onto the route's first waypoint, then trajectory mode to its end (or a command)."""
        first = self.plan.waypoints[0].position_ned_m
        self._set_phase(Phase.TO_START)
        self.planner_state = pl.hold(self.plan, first, self.yaw_ref)
        clearance = self.profile.planner.checkpoint_clearance_m
        if not await self._until(lambda: self._settled_at(first, clearance) or not self._flying_ok(),
                                 TO_START_TIMEOUT_S, "the first waypoint", interruptible=True):
            request = self._interruption()
            if request is not None and request.action is Action.PAUSE:
                self.paused_route = (self.route_points, self.route_seqs, self.route_periodic)
            return request
        self._check_flying()
        if self.route_seqs and self.route_seqs[0] is not None and self.on_item_reached is not None:
            self.on_item_reached(self.route_seqs[0])
        self.planner_state = pl.start(self.plan, self.estimate(), self.yaw_ref)
        self._set_phase(Phase.TRAJECTORY)
        if self.trajectory_started_s is None:
            self.trajectory_started_s = self.clock.now_s()
        flying = asyncio.get_running_loop().create_task(self._report_progress())
        try:
            ok = await self._until(lambda: self.planner_state.memory.finished or not self._flying_ok(), None,
                                   "the end of the route", interruptible=True)
        finally:
            flying.cancel()
        self.trajectory_ended_s = self.clock.now_s()
        if not ok:
            request = self._interruption()
            if request is not None and request.action is Action.PAUSE:
                self.paused_route = self._remaining_route(self.estimate().position_ned_m)
            return request
        self._check_flying()
        log.info("route finished in %.1f s", self._trajectory_time())
        self.mission_finished = True
        self._set_phase(Phase.HOLDING)
        self.planner_state = pl.hold(self.plan, self.estimate().position_ned_m, self.yaw_ref)
        if self.then == "land":
            hold_until = self.clock.now_s() + HOLD_BEFORE_LANDING_S
            if not await self._until(lambda: self.clock.now_s() >= hold_until, None, "hold", interruptible=True):
                return self._interruption()
            return Request(Action.LAND)
        return None

    async def _pause(self, request: Request) -> Request | None:
        if self.phase not in ON_ROUTE:
            self.paused_route = None
        return await self._hold_here(Phase.PAUSED)

    async def _continue(self, request: Request) -> Request | None:
        points, seqs, periodic = self.paused_route
        self.paused_route = None
        await self._plan_route(points, seqs, periodic)
        return await self._fly_route()

    async def _goto(self, request: Request) -> Request | None:
        self._set_phase(Phase.POSITION)
        yaw = request.yaw_rad if request.yaw_rad is not None else self.yaw_ref
        self.planner_state = pl.hold(self.plan, request.point, yaw)
        return await self._idle()

    async def _velocity(self, request: Request) -> Request | None:
        from companion.mission.limits import point_problem
        self._set_phase(Phase.SPEED)
        self._speed_mode(request.velocity, self.estimate().position_ned_m[2])
        odometry = self.odometry

        def leave() -> bool:
            est = self.estimate()
            return (not self._flying_ok() or self.clock.now_s() - self.velocity_target_s > VELOCITY_TIMEOUT_S
                    or point_problem(self.profile, est.position_ned_m, odometry) is not None)

        if not await self._until(leave, None, "a command", interruptible=True):
            return self._interruption()
        self._check_flying()
        here = self.estimate().position_ned_m
        why = point_problem(self.profile, here, odometry)
        log.warning("speed mode ended: %s; hovering", why[1] if why else
                    f"no velocity target for {VELOCITY_TIMEOUT_S:g} s")
        return None

    def _speed_mode(self, velocity_ned_m_s, down_m: float) -> None:
        """SPEED mode at ``velocity_ned_m_s``, holding altitude ``down_m``; restarts the target timeout."""
        self.planner_state = pl.PlannerState(self.plan, speed_mode(velocity_ned_m_s, down_m), self.yaw_ref)
        self.velocity_target_s = self.clock.now_s()

    async def _return(self, request: Request) -> Request | None:
        """Back to the take-off point (the odometry origin) at the current height, then land."""
        self._set_phase(Phase.RETURNING)
        home = (0.0, 0.0, self.estimate().position_ned_m[2])
        self.planner_state = pl.hold(self.plan, home, self.yaw_ref)
        clearance = self.profile.planner.checkpoint_clearance_m
        if not await self._until(lambda: self._settled_at(home, clearance) or not self._flying_ok(), 120.0,
                                 "the take-off point", interruptible=True):
            return self._interruption()
        self._check_flying()
        return Request(Action.LAND)

    async def _land(self) -> FlightOutcome:
        self._set_phase(Phase.LANDING)
        self.planner_state = None
        await self._command_landing()
        # A stop request changes nothing now: landing is the safe end. (It once cut this wait short, and the
        # flight was marked landed and the autopilot put back in its ground mode in the air.)
        await self._until_landed()
        if self.driver.mode is not DroneMode.IDLE:
            raise DriverError(f"timed out after {LANDING_TIMEOUT_S:g} s waiting for touchdown")
        self._set_phase(Phase.LANDED)
        await self.driver.rest()
        if self.mission_finished:
            return FlightOutcome(True, Phase.LANDED, "mission complete, landed", self._trajectory_time())
        return FlightOutcome(False, Phase.LANDED, "landed on command before the mission was complete",
                             self._trajectory_time())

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
                    await self._command_landing()
                    await self._until_landed()
        except DriverError as exc:
            log.error("could not hand the vehicle over safely: %s (its own failsafe takes over)", exc)
        if self.phase is Phase.LANDING and driver.mode is DroneMode.IDLE:
            self._set_phase(Phase.LANDED)
            try:
                await driver.rest()
            except DriverError as exc:
                log.warning("after landing: %s", exc)

    async def _command_landing(self) -> None:
        """The land command, asked again until the autopilot answers, for at most LAND_RETRIES_FOR_S: a land lost
        on a cut link once left the vehicle in the autopilot's position hold for good. Beyond that the link is
        gone and the autopilot's own failsafe has the vehicle (DriverError)."""
        deadline = self.clock.now_s() + LAND_RETRIES_FOR_S
        attempts = 0
        while True:
            try:
                await self.driver.land()
                if attempts:
                    log.warning("land confirmed after %d unanswered attempts", attempts)
                return
            except DriverError as exc:
                attempts += 1
                if self.clock.now_s() >= deadline:
                    raise DriverError(f"{exc}, for {LAND_RETRIES_FOR_S:g} s") from None
                if attempts == 1 or attempts % 10 == 0:
                    log.error("land not confirmed (%s): asking again until the autopilot answers (for %g s)", exc,
                              LAND_RETRIES_FOR_S)
                await self.clock.sleep_until(self.clock.now_s() + LAND_RETRY_S)

    async def _until_landed(self) -> None:
        """Wait for touchdown (at most LANDING_TIMEOUT_S), whatever else is asked meanwhile."""
        deadline = self.clock.now_s() + LANDING_TIMEOUT_S
        told = False
        while self.driver.mode is not DroneMode.IDLE and self.clock.now_s() < deadline:
            if self.stop_requested.is_set() and not told:
                log.warning("already landing: waiting for touchdown (the autopilot lands on its own if this "
                            "process is killed)")
                told = True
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
