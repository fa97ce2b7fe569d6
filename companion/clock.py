"""The injected clock: the only source of time for nodes (pure math takes time as an argument).

``RealClock`` follows the monotonic wall clock for flights; ``SimClock`` is virtual time that moves
only when advanced, so the same node code runs faster than real time or in lockstep with the SITL
(``companion.lockstep``). Every wait in flight code goes through ``sleep_until`` or ``wait_for``,
never asyncio's own timers, so nothing depends on the wall clock in lockstep.
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
import time
from typing import Protocol

from companion.slices import finish


class Clock(Protocol):
    def now_s(self) -> float:
        """Monotonic time in seconds."""

    async def sleep_until(self, t_s: float) -> None:
        """Return once ``now_s() >= t_s``."""

    async def wait_for(self, awaitable, timeout_s: float):
        """The result of ``awaitable``, or TimeoutError once ``timeout_s`` of this clock has passed."""

    async def run_steps(self, steps):
        """The result of a sliced computation (a generator that yields between slices, returning its result), run
        so that no other task waits long for it: see each clock."""


WALL_TIMEOUT_FLOOR_S = 0.3  # a sped-up clock's timeouts never drop below this in wall time
# Wall time a sliced computation runs before it lets the event loop run: a control cycle waits at most about
# this plus one slice (a re-plan's slices are < 1 ms) behind it, within issue 11's 2 ms.
SLICE_BUDGET_S = 0.0005


async def _with_timer(awaitable, timer, timeout_s: float):
    """``awaitable``'s result, or TimeoutError when ``timer`` ends first. Not ``asyncio.wait_for``: in Python 3.11
    it can swallow a cancellation that arrives as the awaitable completes, and a cancelled loop then runs on
    (a landed flight once never exited)."""
    task = asyncio.ensure_future(awaitable)
    timer = asyncio.ensure_future(timer)
    try:
        done, _ = await asyncio.wait({task, timer}, return_when=asyncio.FIRST_COMPLETED)
    except asyncio.CancelledError:
        task.cancel()
        raise
    finally:
        timer.cancel()
    if task in done:
        return task.result()
    task.cancel()
    raise TimeoutError(f"no answer within {timeout_s:g} s")


class RealClock:
    """Monotonic wall-clock time, optionally sped up: ``speedup`` seconds of clock per wall second.

    ``speedup = 1`` is a flight. The SITL and the companion run with the same ``speedup`` to fly
    faster than real time as two processes; each keeps its own origin, and logs align on the
    vehicle's boot time (see ``companion.logs``).
    """

    def __init__(self, speedup: float = 1.0) -> None:
        if not speedup > 0.0:
            raise ValueError(f"speedup must be positive, got {speedup!r}")
        self.speedup = speedup
        self._origin = time.monotonic()

    def now_s(self) -> float:
        return (time.monotonic() - self._origin) * self.speedup

    async def sleep_until(self, t_s: float) -> None:
        """Always yields to the event loop, even when ``t_s`` has passed: a loop catching up still lets
        its I/O run (a late SITL once failsafed on setpoints waiting in its socket)."""
        await asyncio.sleep(max((t_s - self.now_s()) / self.speedup, 0.0))

    async def wait_for(self, awaitable, timeout_s: float):
        """Sped up, the timeout shrinks with the speedup but not below WALL_TIMEOUT_FLOOR_S of wall time:
        an answer's network and processing time does not shrink with it."""
        wall_s = max(timeout_s / self.speedup, min(timeout_s, WALL_TIMEOUT_FLOOR_S))
        return await _with_timer(awaitable, asyncio.sleep(wall_s), timeout_s)

    async def run_steps(self, steps):
        """Slices for about SLICE_BUDGET_S of wall time, then at least as long for the event loop (a timer, not
        a bare yield: the tasks a measurement wakes run before the next slices, not after them), until done.
        The control loop and the links keep running while a long route is planned, at under half the pace."""
        while True:
            until = time.perf_counter() + SLICE_BUDGET_S
            try:
                while time.perf_counter() < until:
                    next(steps)
            except StopIteration as done:
                return done.value
            await asyncio.sleep(SLICE_BUDGET_S)


class SimClock:
    """Virtual time. Sleepers wake in time order when :meth:`advance_to` moves the clock past them."""

    def __init__(self, start_s: float = 0.0) -> None:
        self._now = start_s
        self._sleepers: list[tuple[float, int, asyncio.Future]] = []
        self._order = itertools.count()

    def now_s(self) -> float:
        return self._now

    async def sleep_until(self, t_s: float) -> None:
        if t_s <= self._now:
            await asyncio.sleep(0)
            return
        future = asyncio.get_running_loop().create_future()
        heapq.heappush(self._sleepers, (t_s, next(self._order), future))
        await future

    async def wait_for(self, awaitable, timeout_s: float):
        return await _with_timer(awaitable, self.sleep_until(self._now + timeout_s), timeout_s)

    async def run_steps(self, steps):
        """All at once: simulated time stands still meanwhile (in lockstep the SITL waits), so the result comes at
        the same simulated instant whatever the machine's speed, and flights stay deterministic."""
        return finish(steps)

    def next_wakeup_s(self) -> float | None:
        while self._sleepers and self._sleepers[0][2].done():  # cancelled sleepers
            heapq.heappop(self._sleepers)
        return self._sleepers[0][0] if self._sleepers else None

    async def advance_to(self, t_s: float, settle=None) -> None:
        """Move time forward to ``t_s``, waking every sleeper due on the way, in order; ``settle()`` (if given)
        is awaited after each wake-up, so the woken task and whatever it starts run before the next one."""
        if t_s < self._now:
            raise ValueError(f"time cannot go back ({t_s} < {self._now})")
        while (wake := self.next_wakeup_s()) is not None and wake <= t_s:
            due, _, future = heapq.heappop(self._sleepers)
            self._now = due
            future.set_result(None)
            if settle is not None:
                await settle()
            else:
                await asyncio.sleep(0)  # let the woken task run before the next one
        self._now = t_s
