"""The AR.Drone's CONFIG acknowledgement handshake (docs/protocols.md A.2), without I/O: the driver feeds it the
navdata state bits and the time, and sends the commands it returns.

One CONFIG at a time: send ``AT*CONFIG``; wait until the drone sets state bit 6 (command ACK); send
``AT*CTRL=<seq>,5,0`` every 50 ms until the bit is clear again; only then the next CONFIG (node-ar-drone's
UdpControl, the SDK's ardrone_control.c). A CONFIG not acknowledged within 0.5 s (node-ar-drone's timeout)
is sent again, up to ``attempts`` times, then reported as failed with its key; an ACK bit that does not clear
within ``clear_timeout_s`` also fails the key. An ACK bit already set before a CONFIG (left by an earlier
session) is cleared first, so a stale ACK is never taken for this one.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from drivers.ardrone.at import CTRL_ACK, AtEncoder
from drivers.ardrone.navdata import State


@dataclass(frozen=True, slots=True)
class ConfigResult:
    key: str
    value: object
    ok: bool
    reason: str = ""


class ConfigHandshake:
    def __init__(self, encoder: AtEncoder, ack_timeout_s: float = 0.5, ctrl_period_s: float = 0.05,
                 clear_timeout_s: float = 1.0, attempts: int = 3):
        self.encoder = encoder
        self.ack_timeout_s, self.ctrl_period_s = ack_timeout_s, ctrl_period_s
        self.clear_timeout_s, self.attempts = clear_timeout_s, attempts
        self._queue: deque[tuple[str, object]] = deque()
        self._current: tuple[str, object] | None = None
        self._phase = "idle"            # idle | clear_before | sent | clearing
        self._since_s = 0.0             # when the current phase started
        self._last_ctrl_s = -1e9
        self._tries = 0
        self.results: list[ConfigResult] = []

    def put(self, key: str, value) -> None:
        """Queue ``key = value``; the encoder checks both now, so a bad one raises before anything is queued."""
        AtEncoder().config(key, value)
        self._queue.append((key, value))

    @property
    def idle(self) -> bool:
        return self._current is None and not self._queue

    def _ctrl(self, now_s: float) -> list[str]:
        if now_s - self._last_ctrl_s >= self.ctrl_period_s - 1e-9:
            self._last_ctrl_s = now_s
            return [self.encoder.ctrl(CTRL_ACK)]
        return []

    def _finish(self, ok: bool, reason: str = "") -> None:
        key, value = self._current
        self.results.append(ConfigResult(key, value, ok, reason))
        self._current, self._phase = None, "idle"

    def poll(self, now_s: float, state: State | None) -> list[str]:
        """The commands to send at ``now_s`` given the latest navdata state (None: no navdata yet)."""
        ack = state is not None and bool(state & State.COMMAND_ACK)
        if self._current is None:
            if not self._queue:
                return []
            self._current, self._tries = self._queue.popleft(), 0
            self._phase, self._since_s = ("clear_before" if ack else "idle"), now_s
        if self._phase == "clear_before":
            if ack:
                if now_s - self._since_s > self.clear_timeout_s:
                    self._finish(False, f"the drone's ACK bit stayed set for {self.clear_timeout_s:g} s before it")
                    return []
                return self._ctrl(now_s)
            self._phase = "idle"
        if self._phase == "idle":
            self._tries += 1
            self._phase, self._since_s = "sent", now_s
            return [self.encoder.config(*self._current)]
        if self._phase == "sent":
            if ack:
                self._phase, self._since_s, self._last_ctrl_s = "clearing", now_s, -1e9
                return self._ctrl(now_s)
            if now_s - self._since_s > self.ack_timeout_s:
                if self._tries >= self.attempts:
                    self._finish(False, f"not acknowledged after {self._tries} tries of {self.ack_timeout_s:g} s")
                    return []
                self._phase = "idle"
                return self.poll(now_s, state)
            return []
        # clearing: CTRL 5 until the ACK bit is clear
        if not ack:
            self._finish(True)
            return self.poll(now_s, state)
        if now_s - self._since_s > self.clear_timeout_s:
            self._finish(False, f"the drone's ACK bit did not clear within {self.clear_timeout_s:g} s")
            return []
        return self._ctrl(now_s)
