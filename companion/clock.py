"""The injected clock: the only source of time for nodes (pure math takes time as an argument).

``RealClock`` follows the monotonic wall clock for flights; ``SimClock`` is virtual time that moves
only when advanced, so the same node code runs faster than real time or in lockstep with the SITL.
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
import time
from typing import Protocol


class Clock(Protocol):
    def now_s(self) -> float:
        """Monotonic time in seconds."""

    async def sleep_until(self, t_s: float) -> None:
        """Return once ``now_s() >= t_s``."""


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
        delay = (t_s - self.now_s()) / self.speedup
        if delay > 0.0:
            await asyncio.sleep(delay)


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

    def next_wakeup_s(self) -> float | None:
        while self._sleepers and self._sleepers[0][2].done():  # cancelled sleepers
            heapq.heappop(self._sleepers)
        return self._sleepers[0][0] if self._sleepers else None

    async def advance_to(self, t_s: float) -> None:
        """Move time forward to ``t_s``, waking every sleeper due on the way, in order."""
        if t_s < self._now:
            raise ValueError(f"time cannot go back ({t_s} < {self._now})")
        while (wake := self.next_wakeup_s()) is not None and wake <= t_s:
            due, _, future = heapq.heappop(self._sleepers)
            self._now = due
            future.set_result(None)
            await asyncio.sleep(0)  # let the woken task run before the next one
        self._now = t_s
