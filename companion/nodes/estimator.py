"""The estimator node: every telemetry sample and every camera flow sample into the EKF (companion.estimation).

It starts the estimator at the odometry origin on the first attitude, fuses each sample as it arrives
(one bad sample is counted and logged, never raised), and sets ``measured`` when a horizontal velocity
or position was fused: the control loop runs a cycle on it. With the camera's flow it owns the flow
node (companion.flow.node) and the attitude history that derotates its frames.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import math
from collections import deque

import numpy as np

from companion.estimation.fusion import POSITION, VELOCITY, SampleFusion
from companion.estimation.state import VD
from companion.flow.node import AttitudeHistory, FlowNode
from companion.messages import AttitudeSample, BodyVelocitySample, FlowSample, StateEstimate
from companion.monitor import missing_sources

log = logging.getLogger("companion.estimator")

MIN_HEIGHT_M = 0.05   # the flow's scale never divides by less (on the ground the estimate reads about 0)
DELAY_WINDOW_S = 10.0  # the usual delay of the vehicle's telemetry: the least over this window


class InputDelay:
    """How much later than usual the vehicle's telemetry is handled: each attitude sample's arrival (this clock)
    minus its time on the vehicle's clock, over the least of the last DELAY_WINDOW_S (the link's own delay, and
    the offset of the two clocks). A starved process, or a link backed up, handles every sample late: its
    cycles then run on time after the inputs that trigger them, and only this shows it."""

    def __init__(self, window_s: float = DELAY_WINDOW_S):
        self.window_s = window_s
        self._least: deque[tuple[float, float]] = deque()   # (arrival, offset), offsets increasing
        self.latest_s: float | None = None

    def add(self, arrival_s: float, vehicle_time_s: float) -> None:
        offset = arrival_s - vehicle_time_s
        while self._least and self._least[-1][1] >= offset:
            self._least.pop()
        self._least.append((arrival_s, offset))
        while arrival_s - self._least[0][0] > self.window_s:
            self._least.popleft()
        self.latest_s = offset

    def delay_s(self) -> float | None:
        """The newest sample's delay beyond the least in the window (None before the first)."""
        return None if self.latest_s is None else self.latest_s - self._least[0][1]


@dataclasses.dataclass(frozen=True)
class Measurement:
    """The newest horizontal velocity or position fused: where from, which frame, captured and fused when."""

    source: str
    seq: int | None
    capture_s: float       # this clock (a flow sample: its frame's capture time; telemetry: its arrival)
    fused_s: float


class EstimatorNode:
    def __init__(self, profile, driver, clock, odometry: str, frame_source=None, flight_log=None, lockstep=None):
        """``odometry``: companion.estimation.fusion.ODOMETRY_SOURCES; "flow" needs ``frame_source``.
        ``lockstep``: every frame is processed (the lockstep waits for the worker) instead of the newest only."""
        self.driver, self.clock, self.odometry, self.flight_log = driver, clock, odometry, flight_log
        self.lockstep = lockstep
        self.history = AttitudeHistory()
        self.flow_node = (FlowNode(profile, frame_source, self.history, self.height_m, self.fuse_flow, clock,
                                   drop_when_busy=lockstep is None, climb_m_s=self.climb_m_s)
                          if odometry == "flow" else None)
        self.fusion = SampleFusion(profile, odometry)
        self.measured = asyncio.Event()   # a horizontal velocity or position was fused: a control cycle runs
        self.last_measurement: Measurement | None = None
        self.bad_samples = 0
        self.input_delay = InputDelay()

    async def run(self) -> None:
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

    def estimate(self) -> StateEstimate | None:
        """The estimate now (predicted to this clock's time); None before the first attitude."""
        if self.estimator is None:
            return None
        self._landed_from_the_vehicle()
        self.estimator.predict_to(self.clock.now_s(), self.attitude.yaw_rate_rad_s if self.attitude else None)
        return self.estimator.estimate()

    def _landed_from_the_vehicle(self) -> None:
        """The EKF's model of the air needs to know when the ground holds the vehicle (ekf: grounded)."""
        status = self.driver.status
        if self.fusion.estimator is not None and status is not None:
            self.fusion.estimator.landed = status.landed

    def fuse(self, sample, seq: int | None = None, capture_s: float | None = None) -> None:
        """Fuse one telemetry sample (the estimator starts at the odometry origin on the first attitude). A fused
        horizontal velocity or position triggers a control cycle (``measured``); ``seq`` and ``capture_s`` (on
        this clock) say which frame it came from, for the latency columns of flight.csv."""
        if isinstance(sample, AttitudeSample):
            self.history.add(sample)
            if sample.vehicle_time_s is not None:
                self.input_delay.add(sample.stamp_s, sample.vehicle_time_s)
            if self.fusion.estimator is None:
                log.info("estimator started at the odometry origin, yaw %.1f deg", math.degrees(sample.yaw_rad))
        before = self.fusion.fused_s.copy()
        self._landed_from_the_vehicle()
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

    def height_m(self) -> float | None:
        """The estimated height above the take-off point, at least MIN_HEIGHT_M (None before the first attitude)."""
        if self.estimator is None:
            return None
        return max(-float(self.estimator.x[2]), MIN_HEIGHT_M)

    def climb_m_s(self) -> float | None:
        """The estimated climb rate (up positive; None before the first attitude)."""
        if self.estimator is None:
            return None
        return -float(self.estimator.x[VD])

    def missing_sources(self) -> list[str]:
        """What the flight needs and the EKF is not getting (companion.monitor); empty when all is there."""
        return missing_sources(self.fusion, self.odometry, self.clock.now_s(), self.driver.why_missing)

    def flow_lost_s(self, since_s: float | None) -> float | None:
        """How long no good flow sample came (from ``since_s``, the route's start, if none ever did; None: not
        flying on the camera): the integrity monitor's flow check (``flow.lost_land_after_s``)."""
        if self.flow_node is None:
            return None
        if self.flow_node.last_good_s is None:
            return 0.0 if since_s is None else self.clock.now_s() - since_s
        return self.clock.now_s() - self.flow_node.last_good_s

    # ---- lockstep (companion.lockstep): what still has to run before the SITL's next step -------------
    def busy(self) -> bool:
        link = getattr(self.driver, "link", None)
        frames = self.lockstep.frames if self.lockstep is not None else None
        # Held frames are work only while the flow node can take one: with its one-slot mailbox full and its frame
        # waiting for the attitude that covers it (an input of a later step), nothing can progress before the
        # next step, and counting them spun the event loop for ever (an ArduPilot SITL's first frames come
        # before its first ATTITUDE).
        frames_movable = frames is not None and frames.pending > 0 and (self.flow_node is None
                                                                       or self.flow_node.can_take_frame)
        return (not self.driver.telemetry.empty() or (link is not None and not link.messages.empty())
                or (self.flow_node is not None and self.flow_node.busy) or frames_movable)

    async def wait_idle(self) -> None:
        """While the flow worker thread computes, wait for it instead of spinning the event loop."""
        if self.flow_node is not None and self.flow_node.busy:
            await self.flow_node.wait_idle()
        else:
            await asyncio.sleep(0)

    def report(self) -> None:
        """At the end of the flight: what the flow node and the EKF turned away."""
        if self.flow_node is not None:
            n = self.flow_node
            log.info("flow: %d frames in, %d processed, %d dropped while the worker was busy, %d rejected "
                     "(%d identical to the frame before)", n.frames_in, n.frames_processed, n.frames_dropped,
                     n.frames_rejected, n.frames_frozen)
        if self.estimator is not None and self.estimator.rejections:
            log.info("estimator rejections: %s", ", ".join(f"{name} {why.value if hasattr(why, 'value') else why}: "
                                                          f"{count}" for (name, why), count in
                                                          sorted(self.estimator.rejections.items(), key=str)))
