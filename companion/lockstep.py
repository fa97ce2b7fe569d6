"""Lockstep with the SITL: simulated time advances only when the companion has consumed each step.

As PX4's lockstep and ArduPilot's JSON interface do, the simulator and the flight code take turns:

1. the SITL integrates one tick (10 ms), sends that tick's MAVLink telemetry and camera frame as
   usual, then a STEP on the lockstep channel (TCP): the simulated time ``t``, how many MAVLink
   frames it has sent on the companion's link so far, and how many camera frames;
2. the companion waits until it has received that many of each (they come on other sockets: the
   counts say when all have arrived), advances its clock to ``t`` (every timer due by then wakes, in
   time order, each running until it waits again), then *releases* the held messages and frames to
   the driver and the flow node, lets everything they cause run to quiescence (the EKF fuses, a
   measurement-driven control cycle runs, the flow worker thread finishes), and answers DONE with
   ``t`` and how many MAVLink frames it has sent;
3. meanwhile the SITL has integrated the next tick (the two work in parallel, one step apart); it
   waits until it has received and handled that many, then announces that tick. A command the
   companion sends at step k is handled at the end of tick k + 1 and acts from then on: a fixed
   10-20 ms transport delay, as over a real link.

Nothing in between depends on the wall clock, so the same seed gives the same flight on any machine
under any load, as fast as the two processes can go. Inputs become visible at the step they belong
to: a message sent during tick k is stamped with the companion's clock at ``t_k`` (a causal 0-10 ms
delay, as over a real link).

Wire format (little-endian): STEP = b"LSTP", uint64 t_us, uint32 mavlink_sent, uint32 frames_sent;
DONE = b"LDON", uint64 t_us, uint32 mavlink_sent.
"""

from __future__ import annotations

import asyncio
import logging
import struct
import time
from collections import deque
from dataclasses import dataclass

from companion.clock import SimClock

log = logging.getLogger("companion.lockstep")

STEP = struct.Struct("<4sQII")
DONE = struct.Struct("<4sQI")
STEP_MAGIC, DONE_MAGIC = b"LSTP", b"LDON"
QUIET_YIELDS = 3           # consecutive idle passes of the event loop that count as quiescent
ARRIVAL_TIMEOUT_S = 10.0   # wall seconds to wait for the inputs a STEP announces (loopback never takes this long)


class LockstepError(Exception):
    """The lockstep peer broke the protocol, or announced inputs that never arrived."""


@dataclass(frozen=True, slots=True)
class Step:
    t_s: float
    mavlink_sent: int
    frames_sent: int


def encode_step(t_s: float, mavlink_sent: int, frames_sent: int) -> bytes:
    return STEP.pack(STEP_MAGIC, round(t_s * 1e6), mavlink_sent & 0xFFFFFFFF, frames_sent & 0xFFFFFFFF)


def decode_step(data: bytes) -> Step:
    magic, t_us, sent, frames = STEP.unpack(data)
    if magic != STEP_MAGIC:
        raise LockstepError(f"bad STEP magic {magic!r}")
    return Step(t_us / 1e6, sent, frames)


def encode_done(t_s: float, mavlink_sent: int) -> bytes:
    return DONE.pack(DONE_MAGIC, round(t_s * 1e6), mavlink_sent & 0xFFFFFFFF)


def decode_done(data: bytes) -> tuple[float, int]:
    magic, t_us, sent = DONE.unpack(data)
    if magic != DONE_MAGIC:
        raise LockstepError(f"bad DONE magic {magic!r}")
    return t_us / 1e6, sent


class Tally:
    """A count that a task can wait on until it reaches a target: woken by the ``add`` that gets it there, so
    neither side of the lockstep spins (a spinning process takes the core from the one it waits for)."""

    def __init__(self) -> None:
        self.value = 0
        self._waiters: list[tuple[int, asyncio.Future]] = []

    def add(self, n: int = 1) -> None:
        self.value += n
        if self._waiters:
            waiting = []
            for target, future in self._waiters:
                if target <= self.value:
                    if not future.done():
                        future.set_result(None)
                else:
                    waiting.append((target, future))
            self._waiters = waiting

    async def reached(self, target: int, timeout_s: float) -> bool:
        """Wait until the count is at least ``target``; False when ``timeout_s`` wall seconds pass first."""
        if self.value >= target:
            return True
        future = asyncio.get_running_loop().create_future()
        entry = (target, future)
        self._waiters.append(entry)
        try:
            async with asyncio.timeout(timeout_s):
                await future
        except TimeoutError:
            return False
        finally:
            if entry in self._waiters:
                self._waiters.remove(entry)
        return True


class Held:
    """Inputs held back until the lockstep releases them: ``put`` as they arrive, ``release(n)`` makes the
    first ``n`` received (in arrival order) available to ``deliver``."""

    def __init__(self, deliver):
        self.deliver = deliver
        self._held: deque = deque()
        self.arrived = Tally()
        self.released = 0

    @property
    def received(self) -> int:
        return self.arrived.value

    def put(self, item) -> None:
        self._held.append(item)
        self.arrived.add()

    def release(self, upto: int) -> None:
        while self.released < upto and self._held:
            self.deliver(self._held.popleft())
            self.released += 1


class HeldFrames:
    """A frame source whose frames are held until released (for the flow node in lockstep)."""

    def __init__(self, source):
        self.source = source
        self._ready: asyncio.Queue = asyncio.Queue()
        self.held = Held(self._ready.put_nowait)

    async def pump(self) -> None:
        async for frame in self.source.frames():
            self.held.put(frame)

    async def frames(self):
        while True:
            yield await self._ready.get()

    @property
    def pending(self) -> int:
        return self._ready.qsize()


class LockstepClient:
    """The companion's side: drives ``clock`` (a SimClock) from the SITL's steps.

    ``link_held`` / ``frames``: the held inputs of the MAVLink link and of the camera (or None);
    ``link_sent()``: how many MAVLink frames the companion has sent; ``busy()``: True while anything
    released is still being processed (queues not empty, the flow worker busy); ``wait_idle()``: an
    awaitable to use instead of spinning while ``busy()`` (e.g. the flow worker's thread)."""

    def __init__(self, connection: str, clock: SimClock, link_held: Held, link_sent, busy, frames: HeldFrames | None = None,
                 wait_idle=None):
        from drivers.mavlink.link import parse_connection  # the project's one connection-string parser

        endpoint = parse_connection(connection)
        if endpoint.kind != "tcp":
            raise ValueError(f"--lockstep {connection!r}: the lockstep channel is a TCP client (tcp:HOST:PORT)")
        self.host, self.port = endpoint.host, endpoint.port
        self.clock, self.link_held, self.link_sent, self.busy = clock, link_held, link_sent, busy
        self.frames, self.wait_idle = frames, wait_idle
        self.steps = 0
        self.wall_s = 0.0

    async def _connect(self, timeout_s: float = 30.0):
        deadline = time.monotonic() + timeout_s   # setting up: the SITL process may still be starting
        while True:
            try:
                return await asyncio.open_connection(self.host, self.port)
            except OSError:
                if time.monotonic() > deadline:
                    raise LockstepError(f"no lockstep SITL on {self.host}:{self.port} within {timeout_s:g} s") from None
                await asyncio.sleep(0.05)

    async def settle(self) -> None:
        """Let every task run until nothing released is left to process: no callback ready to run in the event
        loop (CPython's ``_ready`` queue, where asyncio puts woken tasks) and ``busy()`` false. Without that
        queue, QUIET_YIELDS idle passes count as quiescent."""
        loop = asyncio.get_running_loop()
        ready = getattr(loop, "_ready", None)
        quiet = 0
        while True:
            if self.busy():
                quiet = 0
                if self.wait_idle is not None:
                    await self.wait_idle()
                else:
                    await asyncio.sleep(0)
                continue
            if ready is not None and not ready:
                return
            quiet += 1
            if ready is None and quiet >= QUIET_YIELDS:
                return
            await asyncio.sleep(0)

    async def _arrived(self, step: Step) -> None:
        """Until the MAVLink frames and camera frames the step announces have all been received."""
        if not await self.link_held.arrived.reached(step.mavlink_sent, ARRIVAL_TIMEOUT_S):
            raise LockstepError(f"step {step.t_s:.2f} s: {step.mavlink_sent - self.link_held.received} MAVLink "
                                "messages announced but never received")
        if self.frames is not None and not await self.frames.held.arrived.reached(step.frames_sent, ARRIVAL_TIMEOUT_S):
            raise LockstepError(f"step {step.t_s:.2f} s: {step.frames_sent - self.frames.held.received} camera "
                                "frames announced but never received")

    async def run(self) -> None:
        reader, writer = await self._connect()
        log.info("lockstep with the SITL on %s:%d", self.host, self.port)
        started = time.monotonic()
        try:
            async with asyncio.TaskGroup() as tg:
                if self.frames is not None:
                    tg.create_task(self.frames.pump())
                while True:
                    try:
                        step = decode_step(await reader.readexactly(STEP.size))
                    except asyncio.IncompleteReadError:
                        raise LockstepError("the SITL closed the lockstep channel") from None
                    await self._arrived(step)
                    await self.clock.advance_to(step.t_s, settle=self.settle)
                    self.link_held.release(step.mavlink_sent)
                    if self.frames is not None:
                        self.frames.held.release(step.frames_sent)
                    await self.settle()
                    writer.write(encode_done(step.t_s, self.link_sent()))
                    self.steps += 1
                    self.wall_s = time.monotonic() - started
        finally:
            writer.close()


class LockstepServer:
    """The simulator's side of the channel (sitl/server.py, sitl/ardrone.py): ``await accept()`` waits for the
    companion; then each step ``await done(handled)`` (after the first) reads the companion's DONE for the step
    before and waits until ``handled`` (a Tally) counts every message the companion says it sent by then, and
    ``announce`` sends the next STEP."""

    def __init__(self, connection: str):
        from drivers.mavlink.link import parse_connection

        endpoint = parse_connection(connection)
        if endpoint.kind != "tcpin":
            raise ValueError(f"--lockstep {connection!r}: the simulator serves the lockstep channel (tcpin:HOST:PORT)")
        self.host, self.port = endpoint.host, endpoint.port
        self._server = self._reader = self._writer = None

    async def accept(self) -> None:
        connected: asyncio.Queue = asyncio.Queue()
        self._server = await asyncio.start_server(lambda r, w: connected.put_nowait((r, w)), self.host, self.port)
        log.info("lockstep: waiting for the companion on tcp %s:%d", self.host, self.port)
        self._reader, self._writer = await connected.get()

    async def done(self, handled: Tally) -> bool:
        """The companion's DONE, and every message it sent by then handled; False when it left."""
        try:
            t_s, sent = decode_done(await self._reader.readexactly(DONE.size))
        except (asyncio.IncompleteReadError, ConnectionError):
            log.info("lockstep: the companion closed the channel")
            return False
        if not await handled.reached(sent, ARRIVAL_TIMEOUT_S):
            raise LockstepError(f"t={t_s:.2f} s: {sent - handled.value} messages of the companion announced but "
                                "never received")
        return True

    def announce(self, t_s: float, sent: int, frames_sent: int = 0) -> None:
        self._writer.write(encode_step(t_s, sent, frames_sent))

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
        if self._server is not None:
            self._server.close()
