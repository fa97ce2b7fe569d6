"""The systemd service protocol (sd_notify(3)): readiness, status, the watchdog, stopping.

Under systemd with ``Type=notify`` the service manager passes a unix datagram socket in ``NOTIFY_SOCKET`` (a path,
or an abstract name starting with ``@``) and, with ``WatchdogSec=``, the interval in ``WATCHDOG_USEC``. The
companion sends, each as one datagram of ``KEY=VALUE`` lines:

- ``READY=1`` once the autopilot link is up and the flight has got past connecting (waiting on the ground for a
  ground station, or taking off); ``systemctl start`` returns then, and ``After=`` units start after it;
- ``STATUS=PHASE: ...`` at every phase change (``systemctl status`` shows it);
- ``WATCHDOG=1`` every half interval, **only while the control loop is healthy**: it ran a cycle within
  ``control.max_lateness_s`` of when it was due. A loop that stalls (a hang, a blocked call, a starved process)
  stops the pings, and systemd kills and restarts the service when the interval passes (``Restart=always``); the
  restarted companion never takes control of a vehicle already flying (docs/failsafe.md), so the autopilot's
  own offboard-loss failsafe holds or lands it;
- ``STOPPING=1`` when the flight is over and the vehicle was left safe (landed, or handed over to the autopilot's
  hold).

Without ``NOTIFY_SOCKET`` (a terminal, the simulator, the tests) nothing is sent. The protocol is a 20-line socket
write; no dependency is needed for it (python-systemd needs libsystemd's headers to build, which a companion
computer's Python environment often lacks).
"""

from __future__ import annotations

import asyncio
import logging
import os
import socket

log = logging.getLogger("companion.service")


class Notifier:
    """Writes sd_notify datagrams to ``NOTIFY_SOCKET`` (``socket_path``; None: from the environment, and a no-op
    when that is unset)."""

    def __init__(self, socket_path: str | None = None, watchdog_usec: str | None = None):
        path = socket_path if socket_path is not None else os.environ.get("NOTIFY_SOCKET")
        self.address = None
        if path:
            self.address = "\0" + path[1:] if path.startswith("@") else path
        usec = watchdog_usec if watchdog_usec is not None else os.environ.get("WATCHDOG_USEC")
        try:
            self.watchdog_s = int(usec) / 1e6 if usec else None
        except ValueError:
            log.warning("WATCHDOG_USEC=%r is not a number of microseconds: no watchdog pings", usec)
            self.watchdog_s = None
        self._socket = None
        self.sent: list[str] = []   # what was sent (the last few), for logs and tests

    @property
    def enabled(self) -> bool:
        return self.address is not None

    def notify(self, **fields) -> bool:
        """Send ``KEY=VALUE`` lines (e.g. ``READY=1``); False when there is no socket or the send failed."""
        if self.address is None:
            return False
        text = "\n".join(f"{key}={value}" for key, value in fields.items())
        try:
            if self._socket is None:
                self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._socket.sendto(text.encode(), self.address)
        except OSError as exc:
            log.warning("sd_notify %s to %r failed: %s", text.replace("\n", " "), self.address, exc)
            return False
        self.sent = (self.sent + [text])[-20:]
        return True

    def close(self) -> None:
        if self._socket is not None:
            self._socket.close()
            self._socket = None


READY_PHASES = ("waiting", "taking_off", "to_start", "trajectory", "holding", "landing", "landed")


async def serve(notifier: Notifier, phase, healthy, sleep=asyncio.sleep) -> None:
    """The service side of a flight: READY=1 once ``phase()`` (the executor's phase, a string) is past connecting,
    STATUS= at each phase change, WATCHDOG=1 every half watchdog interval while ``healthy()`` (at most every
    second without a watchdog, for the status). Runs until cancelled."""
    if not notifier.enabled:
        return
    ready = False
    last_phase = None
    was_healthy = True
    period_s = min(notifier.watchdog_s / 2.0, 1.0) if notifier.watchdog_s else 1.0
    while True:
        now_phase = phase()
        if now_phase != last_phase:
            notifier.notify(STATUS=f"{now_phase}")
            last_phase = now_phase
        if not ready and now_phase in READY_PHASES:
            ready = notifier.notify(READY=1)
        if notifier.watchdog_s:
            is_healthy = healthy()
            if is_healthy:
                notifier.notify(WATCHDOG=1)
            elif was_healthy:
                log.error("the control loop is not keeping time: no more watchdog pings (systemd restarts the "
                          "service %.1f s after the last one)", notifier.watchdog_s)
            was_healthy = is_healthy
        await sleep(period_s)
