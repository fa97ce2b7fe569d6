"""The mission executor: the flight from connection to touchdown, and the ground station's commands.

Connect, take off (refused while a source is missing or the estimate untrusted), position mode onto
the route's first waypoint, trajectory mode to its end, hold, land; a ground-station command (pause,
continue, go to, fly at a velocity, return, land, a new mission) interrupts the phase it arrives in.
It decides nothing about integrity: once the failsafe policy (companion.policy) ends the flight, on the
control loop's verdict or an event the executor tells it of (the vehicle left offboard control, the loop
found stalled, no ground station heard), the phase in progress ends with the policy's reason and the
executor carries out its response: land the vehicle, asking again until the autopilot confirms, or hand
it over to the autopilot's own hold. A stop request (SIGINT/SIGTERM) is one of those events: the policy
answers it (``integrity.on_stop_requested``: land, or hold); while landing it only waits for touchdown.
"""

from __future__ import annotations

import asyncio
import dataclasses
import enum
import logging
import math

from companion.control.pid import PidState
from companion.integrity import Level, stalled
from companion.messages import DroneMode
from companion.mission.mission_file import Mission, YawMode
from companion.planning import planner as pl
from companion.planning.fsm import speed_mode
from companion.policy import Response, Trigger
from drivers.base import DriverError

log = logging.getLogger("companion.executor")
progress_log = logging.getLogger("companion.progress")

HOLD_BEFORE_LANDING_S = 2.0
TO_START_TIMEOUT_S = 60.0  # position mode onto the first waypoint must settle within this
SETTLED_SPEED_M_S = 0.3
PROGRESS_PERIOD_S = 5.0
VELOCITY_TIMEOUT_S = 1.0    # speed mode without a new velocity target for this long: hover where it is
LANDING_TIMEOUT_S = 120.0   # from the land command to touchdown and disarm
LAND_RETRY_S = 1.0          # an unanswered land is asked again after this (the driver retries 3 times within)
LAND_RETRIES_FOR_S = 30.0   # ... for this long: a link cut for 10 s comes back within it; one gone for good does not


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
    HANDED_OVER = "handed_over"  # the policy's hold: the autopilot holds the vehicle on its own, in the air


AIRBORNE = (Phase.TO_START, Phase.TRAJECTORY, Phase.PAUSED, Phase.HOLDING, Phase.POSITION, Phase.SPEED,
            Phase.RETURNING)
ON_ROUTE = (Phase.TO_START, Phase.TRAJECTORY)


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


@dataclasses.dataclass
class FlightOutcome:
    completed: bool            # the whole mission was flown and the vehicle landed
    phase: Phase               # where the flight ended
    message: str
    duration_s: float = 0.0    # time in trajectory mode


class _Stopped(Exception):
    """The flight ended on a stop request (the policy's answer to it): the outcome is "stopped on request"."""


class Executor:
    def __init__(self, driver, clock, estimator, route, control, mission: Mission | None, flight_log=None,
                 *, wait_for_start: bool = False, then: str = "land"):
        """``estimator``, ``route``, ``control``: the EstimatorNode, RouteNode and ControlLoop it flies with.
        ``wait_for_start``: stay on the ground until a ground station sends MAV_CMD_MISSION_START; ``then``:
        after the route, "land" or "hover" (and wait for commands)."""
        if then not in ("land", "hover"):
            raise ValueError(f"then must be 'land' or 'hover', got {then!r}")
        self.driver, self.clock, self.estimator, self.route, self.control = driver, clock, estimator, route, control
        self.mission, self.flight_log = mission, flight_log
        self.wait_for_start, self.then = wait_for_start, then
        self.requests: asyncio.Queue[Request] = asyncio.Queue()
        self.store = None                          # companion.store.StateStore: where accepted changes persist
        self.on_item_reached = None                # callback(seq): MISSION_ITEM_REACHED
        self.on_phase = None                       # callback(phase): told to ground stations
        self.current_seq = 0
        self.mission_finished = False
        self.paused_route = None                   # (points, seqs, periodic) left to fly when paused
        self.velocity_target_s = 0.0
        self.yaw_ref = 0.0
        self.gcs_timeout_s: float | None = None    # hovering idle with no ground station heard this long: land
        self.ground_heard_s = -math.inf
        self.run_index: int | None = None          # mission runs (MISSION_START) so far, for the logs
        self.phase = Phase.CONNECTING
        self.stop_requested = asyncio.Event()
        self._ended_by_stop = False
        self.trajectory_started_s: float | None = None
        self.trajectory_ended_s: float | None = None
        if mission is not None:
            route.set(*route.from_mission(mission, 0))

    @property
    def profile(self):
        """The profile in force (parameters set over MAVLink apply at a control-cycle boundary)."""
        return self.control.profile

    def request_stop(self, why: str = "stop requested", trigger: Trigger = Trigger.STOP_REQUESTED) -> None:
        """End the flight: the policy answers ``trigger`` (a signal: ``integrity.on_stop_requested``, land or
        hold; a failed control cycle: a node failure, land), unless the vehicle is already landing or handed over,
        the safe ends, which a stop changes nothing in."""
        if self.stop_requested.is_set():
            return
        policy = self.control.policy
        if self.phase not in (Phase.LANDING, Phase.LANDED, Phase.HANDED_OVER):
            before = policy.response
            policy.event(why, trigger)
            # the flight then ends as stopped on request (not aborted), unless the policy had already ended it
            self._ended_by_stop = (trigger is Trigger.STOP_REQUESTED and not before.ends_flight
                                   and policy.response.ends_flight)
        ending = {Response.LAND: "landing", Response.HOLD: "handing over to the autopilot's hold"}
        log.warning("%s: ending the flight (%s)", why, ending.get(policy.response, "landing"))
        self.stop_requested.set()

    # ---- what the control loop asks of the flight ----------------------------------------------------
    def airborne(self) -> bool:
        return self.phase in AIRBORNE

    def on_route(self) -> bool:
        return self.phase in ON_ROUTE

    def return_home(self, why: str) -> None:
        """The failsafe policy says return (a low battery): flown as MAV_CMD_NAV_RETURN_TO_LAUNCH, at once, in any
        phase of the flight but a return or a landing already under way."""
        if self.phase in AIRBORNE and self.phase is not Phase.RETURNING:
            log.warning("%s: returning to the take-off point", why)
            self._queue(Request(Action.RETURN))

    def items_reached(self, passed: list[int], next_seq: int | None) -> None:
        """The control loop's planner passed these mission items; ``next_seq`` is now the current one."""
        if self.on_item_reached is not None:
            for seq in passed:
                self.on_item_reached(seq)
        if next_seq is not None:
            self.current_seq = next_seq

    def _settled_at(self, point, clearance_m: float) -> bool:
        est = self.estimator.estimate()
        error = math.dist(est.position_ned_m, point)
        return error <= clearance_m and math.hypot(*est.velocity_ned_m_s) <= SETTLED_SPEED_M_S   # climbing too

    # ---- ground-station commands (validated here, carried out by the flight below) --------------------
    def _queue(self, request: Request) -> None:
        while not self.requests.empty():  # the newest command wins
            self.requests.get_nowait()
        self.requests.put_nowait(request)

    def command(self, action: Action, **kw) -> str | None:
        """Queue a ground-station command; returns why it cannot be done now (None = accepted)."""
        phase = self.phase
        if self.control.policy.response is Response.RETURN and action not in (Action.LAND, Action.RETURN):
            return f"returning home ({self.control.policy.reason}): only a landing can be commanded"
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
            self._speed_mode(kw["velocity"], self.control.planner_state.memory.hold_point_ned_m[2])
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

    # ---- the flight ----------------------------------------------------------------------------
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

    def _check_flying(self) -> None:
        """End the flight (DriverError with the policy's reason) once the failsafe policy says land or hold; the
        policy decides (companion.policy), this only carries it out. A loop stalled so long that no cycle has run since
        is found here too, before blaming the inputs its stall left stale."""
        limits = self.control.integrity_limits
        behind = self.control.behind_s()
        if behind > limits.max_lateness_s:
            self.control.policy.event(stalled(behind, limits), Trigger.LOOP_STALLED)
        if self.driver.mode is DroneMode.EMERGENCY:
            self.control.policy.event("the vehicle's motors are cut: it is in its emergency state (a collision, a "
                                      "blocked propeller, its own cut-out); nothing more is commanded",
                                      Trigger.MOTORS_CUT)
        elif self.driver.mode is not DroneMode.MOVING:
            self.control.policy.event(self.driver.left_control_reason()
                                      or f"the vehicle left offboard control (now {self.driver.mode.value})",
                                      Trigger.LEFT_OFFBOARD)
        if self.control.policy.response.ends_flight:
            raise _Stopped() if self._ended_by_stop else DriverError(self.control.policy.reason)

    def _flying_ok(self) -> bool:
        return (self.driver.mode is DroneMode.MOVING and not self.control.policy.response.ends_flight
                and self.control.behind_s() <= self.control.integrity_limits.max_lateness_s)

    async def execute(self) -> FlightOutcome:
        try:
            return await self._execute()
        except _Stopped:
            return await self._stopped()
        except (DriverError, OSError) as exc:
            log.error("flight aborted: %s", exc)
            await self._safe_end()
            if self.phase is Phase.HANDED_OVER:
                return FlightOutcome(False, Phase.HANDED_OVER, f"handed over to the autopilot: {exc}",
                                     self._trajectory_time())
            return FlightOutcome(False, Phase.ABORTED, str(exc), self._trajectory_time())
        except Exception as exc:  # noqa: BLE001 - a bug here too must leave the vehicle landing or hovering
            log.exception("flight aborted on an internal error")
            await self._safe_end()
            return FlightOutcome(False, Phase.ABORTED, f"internal error: {type(exc).__name__}: {exc}",
                                 self._trajectory_time())

    async def _execute(self) -> FlightOutcome:
        driver = self.driver
        await driver.connect(timeout_s=15.0)
        await driver.configure(uses_thrust_stage=self.profile.control.thrust is not None)
        driver.refuse_if_in_the_air()   # before anything else: a restarted companion never takes a flying vehicle
        if not await self._until(lambda: self.estimator.estimator is not None, 10.0, "attitude telemetry"):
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
        missing = self.estimator.missing_sources()
        if missing:
            raise DriverError("refusing to take off: " + "; ".join(missing))
        if self.control.verdict.level is Level.UNTRUSTED:
            raise DriverError(f"refusing to take off: the estimate is untrusted: {self.control.verdict.reason}")
        self._set_phase(Phase.TAKING_OFF)
        await driver.takeoff(max(-first[2], 0.5))
        if self.stop_requested.is_set():
            return await self._stopped()

        est = self.estimator.estimate()
        self.yaw_ref = self.mission.yaw_rad if self.mission.yaw_mode is YawMode.FIXED else est.yaw_rad
        self.control.planner_state = pl.hold(self.route.plan, est.position_ned_m, self.yaw_ref)
        self._take_over_hover_thrust()
        self.control.cycle(1.0 / self.profile.control.rate_hz)
        await driver.start_moving(self.control.last_command, latest=lambda: self.control.last_command)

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
        thrust = self.control.controller_config.thrust
        measured = self.driver.hover_thrust_norm()
        if thrust is None or measured is None or thrust.gains.ki <= 0.0:
            return
        measured = max(thrust.thrust_min_norm, min(thrust.thrust_max_norm, measured))
        log.info("thrust stage starts from the autopilot's hover thrust %.3f (profile %.3f)", measured,
                 thrust.hover_thrust_norm)
        self.control.controller_state = dataclasses.replace(
            self.control.controller_state, climb=PidState(integral=(measured - thrust.hover_thrust_norm) / thrust.gains.ki))

    def _report_sources(self) -> None:
        """Say what each quantity is measured from (and record it in meta.json)."""
        sources = self.driver.sources()
        fused = {"odometry": self.estimator.odometry, **sources}
        log.info("odometry %s; telemetry sources: %s", self.estimator.odometry, ", ".join(f"{q}: {s}" for q, s in sources.items()))
        refused = self.driver.refused_streams()
        if self.flight_log is not None:
            self.flight_log.update_meta(telemetry_sources=fused, refused_streams=refused)

    async def _hold_here(self, phase: Phase) -> Request | None:
        """Hover at the current estimate until a command arrives (None: a stop was requested)."""
        self._set_phase(phase)
        self.control.planner_state = pl.hold(self.route.plan, self.estimator.estimate().position_ned_m, self.yaw_ref)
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
            why = f"no ground station heard for {self.gcs_timeout_s:g} s while {self.phase.value}"
            answer = self.control.policy.settings.response_to(Trigger.GCS_SILENT)   # integrity.on_gcs_silent
            if answer is Response.HOLD:
                self.control.policy.event(why, Trigger.GCS_SILENT)
                self._check_flying()   # ends the flight: handed over
            log.warning("%s: %s", why, "returning to the take-off point" if answer is Response.RETURN else "landing")
            return Request(Action.RETURN if answer is Response.RETURN else Action.LAND)
        return self._interruption()

    async def _fly_mission(self, request: Request) -> Request | None:
        if self.mission is None:
            log.warning("no mission to start")
            return None
        self.mission_finished = False
        self.current_seq = request.seq
        await self.route.plan_and_set(*self.route.from_mission(self.mission, request.seq))
        self.run_index = 0 if self.run_index is None else self.run_index + 1
        if self.flight_log is not None:
            from companion.config.schema import to_mapping
            self.flight_log.mission_run(self.run_index, self.clock.now_s(), self.mission.name, self.route.points,
                                        self.route.periodic, to_mapping(self.profile))
        return await self._fly_route()

    async def _fly_route(self) -> Request | None:
        """Position mode onto the route's first waypoint, then trajectory mode to its end (or a command)."""
        first = self.route.plan.waypoints[0].position_ned_m
        self._set_phase(Phase.TO_START)
        self.control.planner_state = pl.hold(self.route.plan, first, self.yaw_ref)
        # settled on it, not closing in: within the checkpoint clearance (0.35 m) trajectory mode began 0.3-0.4 m off
        # the waypoint on truth, the flight's largest error (issue 13; docs/navigation.md)
        clearance = min(self.profile.planner.checkpoint_clearance_m, self.profile.envelope.r_conf_m / 2.0)
        if not await self._until(lambda: self._settled_at(first, clearance) or not self._flying_ok(),
                                 TO_START_TIMEOUT_S, "the first waypoint", interruptible=True):
            request = self._interruption()
            if request is not None and request.action is Action.PAUSE:
                self.paused_route = (self.route.points, self.route.seqs, self.route.periodic)
            return request
        self._check_flying()
        if self.route.seqs and self.route.seqs[0] is not None and self.on_item_reached is not None:
            self.on_item_reached(self.route.seqs[0])
        self.control.planner_state = pl.start(self.route.plan, self.estimator.estimate(), self.yaw_ref)
        self._set_phase(Phase.TRAJECTORY)
        if self.trajectory_started_s is None:
            self.trajectory_started_s = self.clock.now_s()
        flying = asyncio.get_running_loop().create_task(self._report_progress())
        try:
            ok = await self._until(lambda: self.control.planner_state.memory.finished or not self._flying_ok(), None,
                                   "the end of the route", interruptible=True)
        finally:
            flying.cancel()
        self.trajectory_ended_s = self.clock.now_s()
        if not ok:
            request = self._interruption()
            if request is not None and request.action is Action.PAUSE:
                state = self.control.planner_state
                self.paused_route = self.route.remaining(self.estimator.estimate().position_ned_m,
                                                         state.memory.true_next_k if state is not None else None)
            return request
        self._check_flying()
        log.info("route finished in %.1f s", self._trajectory_time())
        self.mission_finished = True
        self._set_phase(Phase.HOLDING)
        # the hold is the route's end: its last waypoint (the state machine's hover point), not where the vehicle
        # happens to be when it came within planner.checkpoint_clearance_m of it, still moving (it sat up to 0.7 m off)
        state = self.control.planner_state
        end = state.memory.hold_point_ned_m if state is not None else self.estimator.estimate().position_ned_m
        self.control.planner_state = pl.hold(self.route.plan, end, self.yaw_ref)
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
        await self.route.plan_and_set(points, seqs, periodic)
        return await self._fly_route()

    async def _goto(self, request: Request) -> Request | None:
        self._set_phase(Phase.POSITION)
        yaw = request.yaw_rad if request.yaw_rad is not None else self.yaw_ref
        self.control.planner_state = pl.hold(self.route.plan, request.point, yaw)
        return await self._idle()

    async def _velocity(self, request: Request) -> Request | None:
        from companion.mission.limits import point_problem
        self._set_phase(Phase.SPEED)
        self._speed_mode(request.velocity, self.estimator.estimate().position_ned_m[2])
        odometry = self.estimator.odometry

        def leave() -> bool:
            est = self.estimator.estimate()
            return (not self._flying_ok() or self.clock.now_s() - self.velocity_target_s > VELOCITY_TIMEOUT_S
                    or point_problem(self.profile, est.position_ned_m, odometry) is not None)

        if not await self._until(leave, None, "a command", interruptible=True):
            return self._interruption()
        self._check_flying()
        here = self.estimator.estimate().position_ned_m
        why = point_problem(self.profile, here, odometry)
        log.warning("speed mode ended: %s; hovering", why[1] if why else
                    f"no velocity target for {VELOCITY_TIMEOUT_S:g} s")
        return None

    def _speed_mode(self, velocity_ned_m_s, down_m: float) -> None:
        """SPEED mode at ``velocity_ned_m_s``, holding altitude ``down_m``; restarts the target timeout."""
        self.control.planner_state = pl.PlannerState(self.route.plan, speed_mode(velocity_ned_m_s, down_m), self.yaw_ref)
        self.velocity_target_s = self.clock.now_s()

    async def _return(self, request: Request) -> Request | None:
        """Back to the take-off point (the odometry origin) at the current height, then land."""
        self._set_phase(Phase.RETURNING)
        home = (0.0, 0.0, self.estimator.estimate().position_ned_m[2])
        self.control.planner_state = pl.hold(self.route.plan, home, self.yaw_ref)
        clearance = self.profile.planner.checkpoint_clearance_m
        if not await self._until(lambda: self._settled_at(home, clearance) or not self._flying_ok(), 120.0,
                                 "the take-off point", interruptible=True):
            return self._interruption()
        self._check_flying()
        return Request(Action.LAND)

    async def _land(self) -> FlightOutcome:
        self._set_phase(Phase.LANDING)
        self.control.planner_state = None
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
        if self.control.policy.response is Response.RETURN:
            return FlightOutcome(False, Phase.LANDED, f"returned to the take-off point and landed: "
                                                      f"{self.control.policy.reason}", self._trajectory_time())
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
        """Leave the vehicle landing, or in the autopilot's own hold (the policy's ``hold``): stop commanding
        first, then tell it."""
        self.control.planner_state = None
        driver = self.driver
        response = self.control.policy.response
        try:
            if response is Response.HOLD and await self._hand_over():
                return
            if driver.mode in (DroneMode.MOVING, DroneMode.TAKING_OFF, DroneMode.HOVERING):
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

    async def _hand_over(self) -> bool:
        """The policy's ``hold``: a vehicle still under offboard control goes into the autopilot's own hold (PX4
        AUTO.LOITER, ArduPilot GUIDED); one the autopilot (its failsafe) or a pilot already has is left as it is;
        either way the companion commands it no more. False when that cannot be done (the hold refused; the
        vehicle landed): the caller lands it, or there is nothing to hand over."""
        driver = self.driver
        if driver.mode in (DroneMode.IDLE, DroneMode.EMERGENCY):
            return False
        before = self.phase
        self._set_phase(Phase.HANDED_OVER)   # decided: nothing is commanded from here on
        if driver.mode is DroneMode.MOVING:
            try:
                await driver.hover()
            except DriverError as exc:
                log.error("the autopilot refused its own hold (%s): landing instead", exc)
                self.control.policy.hold_refused(str(exc))
                self._set_phase(before)
                return False
            log.warning("handed over: the autopilot holds the vehicle on its own estimate; the companion commands "
                        "it no more (%s)", self.control.policy.reason)
        else:
            log.warning("handed over: the vehicle stays in the autopilot's %s (its own failsafe, or a pilot); the "
                        "companion commands it no more", driver.mode.value)
        return True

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
        n = len(self.route.plan)
        while True:
            await self.clock.sleep_until(self.clock.now_s() + PROGRESS_PERIOD_S)
            est, sp = self.estimator.estimate(), self.control.last_setpoint
            if est is None or sp is None:
                continue
            speed = math.hypot(est.velocity_ned_m_s[0], est.velocity_ned_m_s[1])
            progress_log.info("t=%5.1f s  %-8s wp %3d/%d  pos (%6.2f, %6.2f, %5.2f) m  speed %.2f m/s  plan %.2f m/s",
                              self._trajectory_time(), sp.fsm_state.value,
                              min(self.control.planner_state.memory.true_next_k if self.control.planner_state else 0, n - 1), n - 1,
                              *est.position_ned_m, speed, sp.planned_speed_m_s)
