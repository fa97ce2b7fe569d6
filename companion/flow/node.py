"""The flow node: frames in, FlowSamples out, with the OpenCV work in a worker thread.

The reader keeps only the newest frame waiting (a one-slot mailbox): when the worker is still busy
with the previous one, the older waiting frame is dropped and counted, never queued without bound,
so the control loop never waits on the camera. Frame stamps are the vehicle's clock; they are
mapped to the companion's clock with the offset measured on the attitude telemetry.
"""

from __future__ import annotations

import asyncio
import bisect
import dataclasses
import logging
import math
from collections import deque
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np

from companion.flow.velocity import FlowEstimator, FrameMotion, FrameSizeError
from companion.geometry import euler_rates_to_body
from companion.messages import AttitudeSample, FlowSample

log = logging.getLogger("companion.flow")

HISTORY_S = 2.0
ATTITUDE_WAIT_S = 0.05            # at most this long for the attitude to cover a frame's capture time
TIME_QUANTUM_S = 1e-3             # autopilots stamp attitude in whole milliseconds (time_boot_ms)
QUALITY_TAU_S = 0.2


class AttitudeHistory:
    """Recent attitude samples on the vehicle's clock: the attitude at a frame's capture time (interpolated)
    and the mean gyro rates over a frame interval (trapezoidal, interpolated at the ends). Frames carry the
    vehicle's capture time, so both sit on one time base and network latency does not enter."""

    def __init__(self):
        self._t: deque[float] = deque()
        self._samples: deque[AttitudeSample] = deque()
        self.updated = asyncio.Event()   # set by each new sample (the flow node waits on it)

    def add(self, sample: AttitudeSample) -> None:
        t = sample.vehicle_time_s if sample.vehicle_time_s is not None else sample.stamp_s
        if self._t and t <= self._t[-1]:
            return  # duplicate or reordered
        self._t.append(t)
        self._samples.append(sample)
        self.updated.set()
        while self._t and t - self._t[0] > HISTORY_S:
            self._t.popleft()
            self._samples.popleft()

    @property
    def latest_time_s(self) -> float | None:
        """Vehicle time of the newest sample."""
        return self._t[-1] if self._t else None

    @property
    def latest(self) -> AttitudeSample | None:
        return self._samples[-1] if self._samples else None

    def _values(self, t: float, fields) -> np.ndarray | None:
        if not self._t:
            return None
        times = self._t
        i = bisect.bisect_left(times, t)
        if i <= 0 or i >= len(times):
            s = self._samples[0 if i <= 0 else -1]
            return np.array([getattr(s, f) for f in fields])
        a, b = self._samples[i - 1], self._samples[i]
        w = (t - times[i - 1]) / (times[i] - times[i - 1])
        return np.array([(1 - w) * getattr(a, f) + w * getattr(b, f) for f in fields])

    def attitude_at(self, vehicle_time_s: float) -> tuple[float, float] | None:
        """(roll, pitch) at a vehicle time, interpolated."""
        v = self._values(vehicle_time_s, ("roll_rad", "pitch_rad"))
        return None if v is None else (float(v[0]), float(v[1]))

    def _yaw_at(self, t: float) -> float:
        """The yaw at a vehicle time, interpolated across the +-pi wrap."""
        times = self._t
        i = bisect.bisect_left(times, t)
        if i <= 0 or i >= len(times):
            return self._samples[0 if i <= 0 else -1].yaw_rad
        a, b = self._samples[i - 1], self._samples[i]
        w = (t - times[i - 1]) / (times[i] - times[i - 1])
        return a.yaw_rad + w * math.remainder(b.yaw_rad - a.yaw_rad, 2 * math.pi)

    def rotation_rates(self, t0_s: float, t1_s: float) -> tuple[float, float, float]:
        """Mean body rates over [t0, t1] from the attitude's change between them: the rotation the camera made
        between two frames, exactly, where the gyro's samples give it with their noise and their timing (at 7 m of
        height a rate error of 0.03 rad/s is 0.2 m/s of flow; a SITL flight's gyro rates matched the true
        rotation best 5 ms late, and flying on them the hexagon's legs at 5.5-8.5 m oscillated at 2.5 Hz)."""
        if not self._t or t1_s <= t0_s:
            return (0.0, 0.0, 0.0)
        roll0, pitch0 = self.attitude_at(t0_s)
        roll1, pitch1 = self.attitude_at(t1_s)
        dt = t1_s - t0_s
        yaw_rate = math.remainder(self._yaw_at(t1_s) - self._yaw_at(t0_s), 2 * math.pi) / dt
        return euler_rates_to_body(0.5 * (roll0 + roll1), 0.5 * (pitch0 + pitch1), (roll1 - roll0) / dt,
                                   (pitch1 - pitch0) / dt, yaw_rate)

    def mean_rates(self, t0_s: float, t1_s: float) -> tuple[float, float, float]:
        """Mean body rates over [t0, t1] (vehicle time)."""
        fields = ("roll_rate_rad_s", "pitch_rate_rad_s", "yaw_rate_rad_s")
        if not self._t or t1_s <= t0_s:
            return (0.0, 0.0, 0.0)
        knots = [t0_s] + [t for t in self._t if t0_s < t < t1_s] + [t1_s]
        values = [self._values(t, fields) for t in knots]
        area = sum(0.5 * (values[k] + values[k + 1]) * (knots[k + 1] - knots[k]) for k in range(len(knots) - 1))
        mean = area / (t1_s - t0_s)
        return (float(mean[0]), float(mean[1]), float(mean[2]))

    def vehicle_offset_s(self) -> float | None:
        """companion clock - vehicle clock, from the latest attitude sample."""
        s = self.latest
        return None if s is None or s.vehicle_time_s is None else s.stamp_s - s.vehicle_time_s


class FlowNode:
    def __init__(self, profile, source, history: AttitudeHistory, height_m, on_sample, clock, drop_when_busy=True,
                 climb_m_s=None):
        """``height_m()`` gives the current height above the ground, ``climb_m_s()`` (optional) the estimated
        climb rate; ``on_sample(FlowSample, frame)`` consumes results. ``drop_when_busy``: keep only the newest
        waiting frame (real time); in lockstep every frame is processed (the lockstep waits for the worker)."""
        cv2.setNumThreads(1)   # OpenCV's own threads cost 28 % more CPU per frame and compete with the loop
        self.estimator = FlowEstimator(profile.camera, profile.flow)
        self.recorder = None            # companion.flow.frames.FrameRecorder: every frame processed, to disk
        self.source, self.history, self.height_m, self.on_sample = source, history, height_m, on_sample
        self.climb_m_s = climb_m_s
        self.clock, self.drop_when_busy = clock, drop_when_busy
        self.processing = False        # a frame taken from the mailbox and not finished
        self.awaiting_attitude = False  # ... but waiting for the attitude that covers it (an input, not work)
        self.idle = asyncio.Event()     # set while nothing can progress without new input
        self.idle.set()
        self.frames_in = self.frames_dropped = self.frames_processed = self.frames_rejected = 0
        self.last_sample: FlowSample | None = None
        self.last_motion: FrameMotion | None = None
        self.last_good_s: float | None = None
        self.quality_norm = 0.0            # smoothed sample quality
        self._quality_t: float | None = None
        self.low_quality_norm = profile.flow.low_quality_norm
        self.last_frame_time_s: float | None = None
        self._mailbox: asyncio.Queue = asyncio.Queue(maxsize=1)
        self._previous: tuple[float, float, float, float] | None = None  # stamp, roll, pitch, height
        self._restarted = False         # the tracks were restarted (a rejected frame) since the last frame processed
        self._last_image: np.ndarray | None = None   # the last 8-bit image taken, to see a frozen camera
        self.frames_frozen = 0          # of frames_rejected: identical to the one before
        self._frozen_run = 0
        self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="flow")

    async def run(self) -> None:
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._read())
                tg.create_task(self._process())
        finally:
            self._worker.shutdown(wait=False, cancel_futures=True)
            if self.recorder is not None:
                self.recorder.close()

    @property
    def busy(self) -> bool:
        """Work in hand that needs no new input: a frame computing or ready to compute. A frame waiting for
        its attitude is not: in lockstep that attitude comes with a later step (a deadlock otherwise)."""
        return not self.awaiting_attitude and (self.processing or not self._mailbox.empty())

    @property
    def can_take_frame(self) -> bool:
        """A frame given now would be taken (the mailbox has room), not held until this node takes the next one."""
        return not self._mailbox.full()

    async def wait_idle(self) -> None:
        await self.idle.wait()

    async def _read(self) -> None:
        async for frame in self.source.frames():
            self.frames_in += 1
            if self._mailbox.full() and self.drop_when_busy:
                self._mailbox.get_nowait()
                self.frames_dropped += 1
            await self._mailbox.put(frame)   # waits only when not dropping (lockstep)
            self.idle.clear()

    async def _attitude_covers(self, vehicle_time_s: float) -> None:
        """Frames and attitude arrive on different links: wait (at most ATTITUDE_WAIT_S of the clock) until the
        attitude reaches the frame's capture time, to the autopilot's millisecond, so derotation never
        extrapolates."""
        deadline = self.clock.now_s() + ATTITUDE_WAIT_S
        while (latest := self.history.latest_time_s) is None or latest < vehicle_time_s - TIME_QUANTUM_S:
            left = deadline - self.clock.now_s()
            if left <= 0:
                return
            self.history.updated.clear()
            self.awaiting_attitude = True
            self.idle.set()
            try:
                await self.clock.wait_for(self.history.updated.wait(), left)
            except TimeoutError:
                return
            finally:
                self.awaiting_attitude = False
                self.idle.clear()

    async def _process(self) -> None:
        while True:
            if self._mailbox.empty():
                self.idle.set()
            frame = await self._mailbox.get()
            self.processing = True
            try:
                await self._process_frame(frame)
            finally:
                self.processing = False

    def _reject(self, frame, why: str) -> None:
        """A frame the flow cannot use: counted and logged (the first, then every 100th), never raised (one bad
        frame must not end the flight); the next frame starts the tracks afresh."""
        self.frames_rejected += 1
        if self.frames_rejected == 1 or self.frames_rejected % 100 == 0:
            log.warning("camera frame %s rejected (%d so far): %s", frame.seq, self.frames_rejected, why)
        self.estimator.reset()
        self._previous = None
        self._restarted = True

    def _frozen(self, image: np.ndarray) -> bool:
        """The image equals the one before, pixel for pixel: a camera or driver delivering its last buffer again
        (a stalled V4L2 stream, a hung encoder). Its flow would be exactly zero with every feature agreeing, the
        best quality there is, while the vehicle moves; so it is no sample. Says so when it starts and ends."""
        frozen = (self._last_image is not None and image.shape == self._last_image.shape
                  and np.array_equal(image, self._last_image))
        self._last_image = image
        if frozen:
            self.frames_frozen += 1
            self._frozen_run += 1
            if self._frozen_run == 1:
                log.warning("camera frozen: a frame identical to the one before (no flow while it lasts)")
        elif self._frozen_run:
            log.info("camera moving again after %d identical frames", self._frozen_run)
            self._frozen_run = 0
        return frozen

    async def _process_frame(self, frame) -> None:
        loop = asyncio.get_running_loop()
        image = frame.image
        if getattr(frame, "problem", None):
            self._reject(frame, frame.problem)
            return
        if not isinstance(image, np.ndarray) or image.ndim != 2 or image.dtype != np.uint8:
            self._reject(frame, "not an 8-bit grey image")
            return
        if self._frozen(image):
            self._reject(frame, "identical to the frame before: a frozen camera (a sensor's noise never repeats "
                                "a frame; its zero motion would read as a stop)")
            return
        offset = self.history.vehicle_offset_s()
        if frame.companion_clock:  # a camera read by the companion: its stamp is the companion's clock
            if offset is None:
                return
            frame = dataclasses.replace(frame, vehicle_time_s=frame.vehicle_time_s - offset, companion_clock=False)
        await self._attitude_covers(frame.vehicle_time_s)
        offset = self.history.vehicle_offset_s()
        attitude = self.history.attitude_at(frame.vehicle_time_s)
        height = self.height_m()
        if offset is None or attitude is None or height is None:
            return  # no attitude yet: the frame cannot be placed in time
        t = frame.vehicle_time_s
        if self._previous is None:
            motion = FrameMotion(attitude[0], attitude[1], (0.0, 0.0, 0.0), height, height)
        else:
            t0, roll0, pitch0, h0 = self._previous
            climb = self.climb_m_s() if self.climb_m_s is not None else None
            if climb is not None:
                # The height change over the interval from the estimated climb rate, not as the difference of two
                # height estimates: their jitter (a rangefinder update between the frames moves the estimate by
                # up to 4 cm) reads as expansion of the image, spreading the features' velocities and biasing
                # their mean (a SITL flight's samples: p50 error 0.038 -> 0.025 m/s, `companion flow`).
                h0 = height - climb * (t - t0)
            motion = FrameMotion(roll0, pitch0, self.history.rotation_rates(t0, t), h0, height)
        self._previous = (t, attitude[0], attitude[1], height)
        self.last_motion, self.last_frame_time_s = motion, t
        # Intervals on the vehicle's clock (capture times); only the result moves to the companion's clock
        # (its offset jitters with the link's latency, which must not enter the frame interval).
        if self.recorder is not None:
            self.recorder.write(t, frame.image, restarted=self._restarted)
        self._restarted = False
        try:
            sample = await loop.run_in_executor(self._worker, self.estimator.process, frame.image, t, motion)
        except FrameSizeError as exc:
            self._reject(frame, str(exc))
            return
        except (cv2.error, ValueError, ArithmeticError) as exc:
            self._reject(frame, f"the flow failed on it: {exc}")
            return
        self.frames_processed += 1
        if sample is not None:
            sample = dataclasses.replace(sample, stamp_s=sample.stamp_s + offset)
            if self._quality_t is None:
                self.quality_norm = sample.quality_norm
            else:  # first-order smoothing with time constant QUALITY_TAU_S
                a = 1.0 - math.exp(-max(sample.stamp_s - self._quality_t, 0.0) / QUALITY_TAU_S)
                self.quality_norm += a * (sample.quality_norm - self.quality_norm)
            self._quality_t = sample.stamp_s
            if sample.quality_norm >= self.low_quality_norm:
                self.last_good_s = sample.stamp_s
            self.last_sample = sample
            self.on_sample(sample, frame)
