"""The composition root: one asyncio process, one TaskGroup (ARCHITECTURE.md), wiring the nodes of
companion/nodes/, each with one job:

- driver I/O (``driver.run``): telemetry in, heartbeats and the command timeout;
- the estimator node (``nodes.estimator``): fuses each telemetry sample as it arrives (attitude, body
  velocity, altitude) and, flying on the camera, each flow sample of the flow node;
- the control loop (``nodes.control``): a cycle on each fused velocity or position, the profile's
  ``control.rate_hz`` as a floor: the integrity monitor's verdict and the failsafe policy's response,
  planner + mid-level controller -> ``driver.move``, one row of ``flight.csv``;
- the route (``nodes.route``) and the odometry envelope (``nodes.envelope``) it flies with;
- the mission executor (``nodes.executor``): connect, take off, position mode onto the first waypoint,
  fly the route (trajectory mode), hold, land; ground-station commands; progress lines while it flies;
- the ground-station link (companion.gcs) and the lockstep client (companion.lockstep), when there.

Failures end in a landing or a hand-over to the autopilot's own hold, never a stale setpoint: a stop request
(SIGINT/SIGTERM), an error, a vehicle that leaves offboard control or a lost link are answered by the failsafe
policy (companion.policy, the profile's ``integrity.on_*`` keys), and the executor carries it out before the
process exits.

:class:`Companion` is what the rest of the program talks to (companion.flight, companion.gcs): it builds
the nodes, runs them, and passes ground-station commands to the node whose job they are.
"""

from __future__ import annotations

import asyncio
import gc
import logging
import signal

from companion import service
from companion.clock import Clock
from companion.estimation.fusion import ODOMETRY_SOURCES
from companion.logs import FlightLog
from companion.messages import StateEstimate
from companion.mission.mission_file import Mission
from companion.nodes.control import ControlLoop, CycleTiming
from companion.nodes.estimator import EstimatorNode, Measurement
from companion.nodes.executor import AIRBORNE, ON_ROUTE, Action, Executor, FlightOutcome, Phase, Request
from companion.nodes.route import RouteNode
from companion.policy import Trigger
from drivers.base import DroneDriver

__all__ = ["AIRBORNE", "ON_ROUTE", "Action", "Companion", "CycleTiming", "FlightOutcome", "Measurement", "Phase",
           "Request"]

log = logging.getLogger("companion.app")


async def guarded(name: str, coro, on_failure) -> None:
    """Run the node ``coro``; if it fails (an exception nothing in it expected: a bug, a library's surprise),
    log it and ``on_failure(text)``. A failing node ends the flight safely instead of tearing down the TaskGroup,
    the control loop and the executor's landing with it."""
    try:
        await coro
    except asyncio.CancelledError:
        raise
    except Exception as exc:  # noqa: BLE001 - whatever a node raises, the vehicle must be left safe
        log.exception("the %s node failed", name)
        on_failure(f"the {name} node failed: {type(exc).__name__}: {exc}")


class Companion:
    def __init__(self, profile, driver: DroneDriver, clock: Clock, mission: Mission | None, flight_log: FlightLog | None,
                 odometry: str = "vehicle", frame_source=None, *, wait_for_start: bool = False,
                 then: str = "land", lockstep=None):
        """``odometry``: "vehicle" fuses the vehicle's own velocity; "vehicle-position" its velocity and its
        position estimate; "flow" the camera's optical flow from ``frame_source`` (and ignores the vehicle's),
        with the odometry envelope on the speed (companion.estimation.fusion).
        ``wait_for_start``: stay on the ground until a ground station sends MAV_CMD_MISSION_START;
        ``then``: after the route, "land" or "hover" (and wait for commands); ``lockstep``: a
        companion.lockstep.LockstepClient driving ``clock`` (then ``frame_source`` is its held frames)."""
        if odometry not in ODOMETRY_SOURCES:
            raise ValueError(f"odometry must be one of {', '.join(ODOMETRY_SOURCES)}, got {odometry!r}")
        if odometry == "flow" and frame_source is None:
            raise ValueError("odometry 'flow' needs a frame source")
        self.driver, self.clock, self.flight_log, self.lockstep = driver, clock, flight_log, lockstep
        self.estimator = EstimatorNode(profile, driver, clock, odometry, frame_source, flight_log, lockstep)
        driver.attach_estimate(self.estimator.estimate)
        self.route = RouteNode(profile, clock)
        self.control = ControlLoop(profile, driver, clock, self.estimator, self.route, flight_log)
        self.executor = Executor(driver, clock, self.estimator, self.route, self.control, mission, flight_log,
                                 wait_for_start=wait_for_start, then=then)
        self.control.flight = self.executor
        self.control.request_stop = self.executor.request_stop
        if lockstep is not None:
            lockstep.busy, lockstep.wait_idle = self.estimator.busy, self.estimator.wait_idle
        self.ground = None                         # companion.gcs.GroundStationLink, when ground stations are served
        self.notifier = service.Notifier()         # systemd's NOTIFY_SOCKET (a no-op without it)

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
                loop.add_signal_handler(sig, self.executor.request_stop, sig.name)
            except (NotImplementedError, RuntimeError):  # not the main thread
                pass
        nodes = {"driver": self.driver.run(), "estimator": self.estimator.run(), "control": self.control.run()}
        if self.estimator.flow_node is not None:
            nodes["flow"] = self.estimator.flow_node.run()
        if self.ground is not None:
            nodes["ground"] = self.ground.run()
        if self.notifier.enabled:
            nodes["service"] = service.serve(self.notifier, lambda: self.executor.phase.value, self.loop_healthy)
        try:
            async with asyncio.TaskGroup() as tg:
                helpers = [tg.create_task(guarded(name, coro, self._node_failed), name=name)
                           for name, coro in nodes.items()]
                if self.lockstep is not None:   # a broken lockstep ends the run: the simulation stops with it
                    helpers.append(tg.create_task(self.lockstep.run(), name="lockstep"))
                outcome = await tg.create_task(self.executor.execute(), name="executor")
                # the vehicle is left safe (landed, or held by its autopilot): systemd may stop the service now
                self.notifier.notify(STOPPING=1, STATUS=f"{self.executor.phase.value}: {outcome.message}")
                for task in helpers:
                    task.cancel()
            self.estimator.report()
        finally:
            self.route.cancel()
            for sig in (signal.SIGINT, signal.SIGTERM):
                try:
                    loop.remove_signal_handler(sig)
                except (NotImplementedError, RuntimeError):
                    pass
            if self.flight_log is not None:
                self.flight_log.close()
        return outcome

    def loop_healthy(self) -> bool:
        """The control loop keeps time: its last cycle is no later than ``control.max_lateness_s`` past when the
        next was due (what the service watchdog pings on, companion.service)."""
        return self.control.behind_s() <= self.profile.control.max_lateness_s

    def _node_failed(self, text: str) -> None:
        """A node stopped on an error: in flight the policy lands with it as the reason; on the ground the
        flight ends there."""
        self.executor.request_stop(text, Trigger.NODE_FAILED)

    # ---- what ground stations (companion.gcs) ask and set ---------------------------------------------
    @property
    def profile(self):
        """The profile in force."""
        return self.control.profile

    @property
    def pending_profile(self):
        """Parameters set over MAVLink, not yet applied (they apply at the next control cycle)."""
        return self.control.pending_profile

    def set_profile(self, profile) -> None:
        self.control.pending_profile = profile

    def set_speed_cap(self, speed_m_s: float | None) -> bool:
        return self.control.set_speed_cap(speed_m_s)

    @property
    def odometry(self) -> str:
        return self.estimator.odometry

    def estimate(self) -> StateEstimate | None:
        return self.estimator.estimate()

    @property
    def mission(self) -> Mission | None:
        return self.executor.mission

    def set_mission(self, mission: Mission | None) -> None:
        self.executor.set_mission(mission)

    def set_current(self, seq: int) -> str | None:
        return self.executor.set_current(seq)

    def command(self, action: Action, **kw) -> str | None:
        return self.executor.command(action, **kw)

    def mission_state(self) -> int:
        return self.executor.mission_state()

    @property
    def current_seq(self) -> int:
        return self.executor.current_seq

    def heard_from_ground(self) -> None:
        self.executor.heard_from_ground()

    @property
    def store(self):
        """companion.store.StateStore: where accepted uploads and parameter sets persist (None: nowhere)."""
        return self.executor.store

    @store.setter
    def store(self, store) -> None:
        self.executor.store = store

    @property
    def gcs_timeout_s(self) -> float | None:
        """Hovering idle with no ground station heard this long: land (None: never)."""
        return self.executor.gcs_timeout_s

    @gcs_timeout_s.setter
    def gcs_timeout_s(self, timeout_s: float | None) -> None:
        self.executor.gcs_timeout_s = timeout_s

    def serve_ground(self, ground) -> None:
        """Serve ground stations through ``ground`` (companion.gcs.GroundStationLink): it runs with the flight and
        is told the items reached, the phase changes and the failsafe's decisions."""
        self.ground = ground
        self.executor.on_item_reached = ground.item_reached
        self.executor.on_phase = ground.phase_changed
        self.control.on_integrity = ground.integrity_changed
