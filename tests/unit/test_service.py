"""The sd_notify protocol (companion/service.py) against a real unix datagram socket, as systemd's NOTIFY_SOCKET:
readiness once past connecting, a status per phase, watchdog pings only while the control loop is healthy."""

from __future__ import annotations

import asyncio
import socket

import pytest

from companion.service import Notifier, serve


@pytest.fixture
def notify_socket(tmp_path):
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    path = tmp_path / "notify"
    sock.bind(str(path))
    sock.setblocking(False)
    yield str(path), sock
    sock.close()


def received(sock) -> list[str]:
    out = []
    while True:
        try:
            out.append(sock.recv(4096).decode())
        except BlockingIOError:
            return out


def test_without_notify_socket_nothing_is_sent(monkeypatch):
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    notifier = Notifier()
    assert not notifier.enabled and notifier.notify(READY=1) is False


def test_ready_status_and_watchdog_pings_that_stop_while_the_loop_is_unhealthy(notify_socket):
    path, sock = notify_socket
    notifier = Notifier(path, watchdog_usec="200000")
    # what the flight goes through, one step per pass of serve(): its phase and whether the loop keeps time
    script = [("connecting", True), ("connecting", True), ("waiting", True), ("waiting", True),
              ("waiting", False), ("waiting", False), ("waiting", True), ("taking_off", True)]
    state = {"i": 0}
    batches = []

    async def step(_seconds):
        batches.append(received(sock))
        state["i"] += 1
        if state["i"] >= len(script):
            raise asyncio.CancelledError

    with pytest.raises(asyncio.CancelledError):
        asyncio.run(serve(notifier, lambda: script[state["i"]][0], lambda: script[state["i"]][1], sleep=step))
    assert batches[0] == ["STATUS=connecting", "WATCHDOG=1"]              # not ready while connecting
    assert batches[2] == ["STATUS=waiting", "READY=1", "WATCHDOG=1"]      # ready once waiting on the ground
    assert batches[3] == ["WATCHDOG=1"]
    assert batches[4] == [] and batches[5] == []                           # the loop stalled: no pings
    assert batches[6] == ["WATCHDOG=1"]                                    # keeping time again
    assert batches[7] == ["STATUS=taking_off", "WATCHDOG=1"]               # READY only once


def test_an_abstract_socket_name_and_the_ping_period_from_watchdog_usec(tmp_path):
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0companion-test-notify-%d" % id(tmp_path))
    try:
        notifier = Notifier("@companion-test-notify-%d" % id(tmp_path), watchdog_usec="3000000")
        assert notifier.watchdog_s == 3.0
        assert notifier.notify(STOPPING=1, STATUS="landed: mission complete")
        assert sock.recv(4096).decode() == "STOPPING=1\nSTATUS=landed: mission complete"
    finally:
        sock.close()
