"""One MAVLink connection over asyncio, used by the MAVLink driver and by the SITL endpoint.

Connection strings (the part after ``mavlink:`` in a driver URI), as in pymavlink/MAVProxy:

- ``udpin:HOST:PORT`` (alias ``udp:``): listen; reply to every peer that has sent to us;
- ``udpout:HOST:PORT``: send to HOST:PORT from an ephemeral port (PX4 SITL's style);
- ``tcpin:HOST:PORT``: accept TCP clients; ``tcp:HOST:PORT``: connect to a TCP server;
- ``serial:/dev/ttyX:BAUD`` or ``/dev/ttyX:BAUD``: a serial port (or a pty), raw 8N1.

Bytes are parsed by pymavlink's generated parser (MAVLink 1 and 2 accepted, MAVLink 2 sent);
malformed bytes are skipped and counted, never raised. Every message in and out can be written to a
telemetry log (``.tlog``: 8-byte big-endian microseconds since the epoch + the raw packet), the
format MAVProxy, QGroundControl and ``pymavlink.mavutil`` read.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import struct
import termios
import time
from dataclasses import dataclass
from pathlib import Path

from drivers.mavlink.conventions import mavlink
from drivers.serial_port import BAUDS, make_raw, release

log = logging.getLogger("companion.mavlink")

MAX_PEERS = 16     # UDP peers answered on a udpin link (the oldest forgotten beyond)
MAX_PARSERS = 16   # parsers kept, one per source address (the oldest forgotten beyond: a stream of spoofed
                   # source addresses must not grow the process)



@dataclass(frozen=True, slots=True)
class Endpoint:
    kind: str  # udpin, udpout, tcpin, tcp, serial
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 57600


def parse_connection(text: str) -> Endpoint:
    """Parse a connection string; raises ValueError naming what is wrong."""
    if text.startswith("mavlink:"):
        text = text[len("mavlink:"):]
    if text.startswith("serial:") or text.startswith("/"):
        rest = text[len("serial:"):] if text.startswith("serial:") else text
        device, _, baud = rest.partition(":")
        if not device:
            raise ValueError(f"connection {text!r}: no serial device")
        try:
            rate = int(baud) if baud else 57600
        except ValueError:
            raise ValueError(f"connection {text!r}: baud rate {baud!r} is not a number") from None
        if rate not in BAUDS:
            raise ValueError(f"connection {text!r}: unsupported baud rate {rate}; use one of {sorted(BAUDS)}")
        return Endpoint("serial", device=device, baud=rate)
    kind, _, rest = text.partition(":")
    kind = {"udp": "udpin"}.get(kind, kind)
    if kind not in ("udpin", "udpout", "tcpin", "tcp"):
        raise ValueError(f"connection {text!r}: unknown kind {kind!r}; use udpin, udpout, tcpin, tcp or serial")
    host, _, port = rest.rpartition(":")
    try:
        number = int(port)
    except ValueError:
        raise ValueError(f"connection {text!r}: port {port!r} is not a number") from None
    if not 0 < number < 65536:
        raise ValueError(f"connection {text!r}: port {number} out of range")
    return Endpoint(kind, host=host or "127.0.0.1", port=number)


class TlogWriter:
    """Appends packets to a .tlog file (timestamp in microseconds since the epoch, big-endian)."""

    def __init__(self, path: Path):
        self._file = open(path, "ab", buffering=64 * 1024)

    def write(self, packet: bytes) -> None:
        self._file.write(struct.pack(">Q", int(time.time() * 1e6)) + packet)

    def close(self) -> None:
        self._file.close()


class MavlinkLink:
    """A MAVLink connection: ``send(msg)`` packs and writes; received messages are put on ``messages``."""

    def __init__(self, connection: str, source_system: int, source_component: int,
                 tlog: TlogWriter | None = None, queue_size: int = 2000, signing=None):
        """``signing``: a drivers.mavlink.signing.SigningConfig: sign what is sent, accept only frames signed with
        its key (the others are dropped and counted in ``self.signing``), and on UDP answer only peers that
        sent one."""
        self.endpoint = parse_connection(connection)
        self.connection = connection
        self.mav = mavlink.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
        self.signing = None
        if signing is not None:
            from drivers.mavlink.signing import LinkSigning
            self.signing = LinkSigning(signing, self.mav)
        self.tlog = tlog
        self.messages: asyncio.Queue = asyncio.Queue(maxsize=queue_size)
        self.bad_packets = 0
        self.dropped_messages = 0
        self.sent = 0
        self.unsent = 0
        self.received = 0
        self.held = None   # companion.lockstep.Held: in lockstep, messages wait there until released
        self._batch: list[bytes] | None = None
        self._parsers: dict[object, mavlink.MAVLink] = {}
        self._peers: dict[object, object] = {}  # key -> writer (transport / stream writer / fd)
        self._transport = None
        self._server = None
        self._fd: int | None = None
        self._closed = False
        self.is_open = False
        self._reader_task = None

    # ---- opening -----------------------------------------------------------------------------
    async def open(self) -> "MavlinkLink":
        loop = asyncio.get_running_loop()
        ep = self.endpoint
        if ep.kind == "udpin":
            self._transport, _ = await loop.create_datagram_endpoint(lambda: _Udp(self), local_addr=(ep.host, ep.port))
        elif ep.kind == "udpout":
            self._transport, _ = await loop.create_datagram_endpoint(lambda: _Udp(self), remote_addr=(ep.host, ep.port))
            self._peers[(ep.host, ep.port)] = None
        elif ep.kind == "tcpin":
            self._server = await asyncio.start_server(self._tcp_client, ep.host, ep.port)
        elif ep.kind == "tcp":
            reader, writer = await asyncio.open_connection(ep.host, ep.port)
            self._peers[writer.get_extra_info("peername")] = writer  # sendable at once
            self._reader_task = asyncio.get_running_loop().create_task(self._tcp_read(reader, writer))
        else:
            self._open_serial(loop)
        self.is_open = True
        log.debug("opened %s", self.connection)
        return self

    def _open_serial(self, loop) -> None:
        ep = self.endpoint
        fd = os.open(ep.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            make_raw(fd, ep.baud)
        except termios.error:
            pass  # not a tty (a FIFO in tests): raw bytes still work
        self._fd = fd
        self._peers["serial"] = fd
        loop.add_reader(fd, self._serial_readable)

    def _serial_readable(self) -> None:
        try:
            data = os.read(self._fd, 4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            log.warning("serial %s: %s", self.endpoint.device, exc)
            return
        self.feed(data, "serial")

    async def _tcp_client(self, reader, writer) -> None:
        await self._tcp_read(reader, writer)

    async def _tcp_read(self, reader, writer) -> None:
        key = writer.get_extra_info("peername")
        self._peers[key] = writer
        try:
            while data := await reader.read(4096):
                self.feed(data, key)
        except (ConnectionError, asyncio.CancelledError):
            pass
        finally:
            self._peers.pop(key, None)
            self._parsers.pop(key, None)
            writer.close()

    # ---- receiving ---------------------------------------------------------------------------
    def feed(self, data: bytes, peer: object) -> int:
        """Parse bytes from ``peer``; complete messages go to the queue (oldest dropped when full). Returns how many
        were accepted (on a signing link, only correctly signed ones are)."""
        parser = self._parsers.get(peer)
        if parser is None:
            if len(self._parsers) >= MAX_PARSERS:   # one per source address: forget the oldest source's
                self._parsers.pop(next(iter(self._parsers)))
            parser = self._parsers[peer] = mavlink.MAVLink(None)
            parser.robust_parsing = True
        accepted = 0
        try:
            messages = parser.parse_buffer(data) or []
        except mavlink.MAVError:
            self.bad_packets += 1
            messages = []
        if self.endpoint.kind in ("udpin", "udpout") and parser.buf_len() > 0:
            # A datagram carries whole frames (PX4's and ArduPilot's UDP links send them so): what is left is a
            # truncated or malformed frame, dropped here, or it would swallow the start of the next datagram.
            self.bad_packets += 1
            parser.buf, parser.buf_index = bytearray(), 0
            parser.expected_length = mavlink.HEADER_LEN_V1 + 2   # pymavlink's initial state
        for msg in messages:
            if msg.get_type() == "BAD_DATA":
                self.bad_packets += 1
                continue
            if self.signing is not None and (why := self.signing.check(msg)) is not None:
                if self.signing.dropped[why] in (1, 10, 100, 1000, 10000):
                    log.warning("%s: %s %s from %s dropped (%s so far): the link requires signing", self.connection,
                                why.replace("_", " "), msg.get_type(), peer, self.signing.dropped[why])
                continue
            accepted += 1
            self.received += 1
            if self.tlog is not None:
                self.tlog.write(msg.get_msgbuf())
            if self.held is not None:
                self.held.put(msg)
            else:
                self._enqueue(msg)
        return accepted

    def _enqueue(self, msg) -> None:
        if self.messages.full():
            self.messages.get_nowait()
            self.dropped_messages += 1
        self.messages.put_nowait(msg)

    def hold(self):
        """Lockstep: hold received messages until ``held.release(n)``; returns the Held."""
        from companion.lockstep import Held

        self.held = Held(self._enqueue)
        return self.held

    async def recv(self):
        return await self.messages.get()

    # ---- sending -----------------------------------------------------------------------------
    @property
    def has_peer(self) -> bool:
        return bool(self._peers)

    def send(self, msg) -> None:
        """Pack ``msg`` with this link's system/component id and sequence number and write it to every peer."""
        if not self._closed:
            self._write(msg.pack(self.mav))
            if self.signing is not None:
                self.signing.sent()

    def send_frame(self, build) -> None:
        """Write a frame this link's pymavlink dialect cannot pack (PX4's EVENT): ``build(seq)`` returns its
        bytes for the next sequence number."""
        if not self._closed:
            self._write(build(self.mav.seq))

    @contextlib.contextmanager
    def batch(self):
        """Frames sent inside go out together, one datagram (or write) per peer when the block ends: a tick's
        telemetry costs one system call, as PX4 packs its MAVLink stream into datagrams."""
        self._batch = []
        try:
            yield
        finally:
            frames, self._batch = self._batch, None
            if frames:
                self._send_bytes(b"".join(frames))

    def _write(self, buf: bytes) -> None:
        self.mav.seq = (self.mav.seq + 1) % 256
        if self.tlog is not None:
            self.tlog.write(buf)
        if not self._peers:
            self.unsent += 1   # udpin before anyone has spoken to us: nobody to send to
            return
        self.sent += 1         # frames written to the peers (the lockstep counts them)
        if self._batch is not None:
            self._batch.append(buf)
            return
        self._send_bytes(buf)

    def _send_bytes(self, buf: bytes) -> None:
        for key, writer in list(self._peers.items()):
            try:
                if self.endpoint.kind in ("udpin", "udpout"):
                    self._transport.sendto(buf, None if self.endpoint.kind == "udpout" else key)
                elif self.endpoint.kind == "serial":
                    os.write(writer, buf)
                else:
                    writer.write(buf)
            except (BlockingIOError, ConnectionError, OSError) as exc:
                log.debug("send to %s failed: %s", key, exc)

    def _remember_peer(self, addr) -> None:
        if len(self._peers) >= MAX_PEERS:  # forget the oldest peer
            self._peers.pop(next(iter(self._peers)))
        self._peers[addr] = None

    def inject(self, buf: bytes, frames: int = 0) -> None:
        """Bytes that are not a frame of this link (the SITL's mavlink_flood fault): written to every peer as they
        are, not logged; ``frames``: how many messages a parser will deliver from them (counted as sent, for the
        lockstep)."""
        if not self._closed and self._peers:
            self.sent += frames
            self._send_bytes(buf)

    def close(self) -> None:
        self._closed = True
        if self.signing is not None:
            self.signing.close()
        if self._transport is not None:
            self._transport.close()
        if self._server is not None:
            self._server.close()
        if self._reader_task is not None:
            self._reader_task.cancel()
        for writer in self._peers.values():
            if hasattr(writer, "close"):
                writer.close()
        if self._fd is not None:
            release(self._fd)
            self._fd = None
        if self.tlog is not None:
            self.tlog.close()
            self.tlog = None


class _Udp(asyncio.DatagramProtocol):
    def __init__(self, link: MavlinkLink):
        self.link = link

    def datagram_received(self, data: bytes, addr) -> None:
        link = self.link
        new = link.endpoint.kind == "udpin" and addr not in link._peers
        if new and link.signing is None:
            link._remember_peer(addr)
        accepted = link.feed(data, addr)
        if new and link.signing is not None and accepted:
            link._remember_peer(addr)   # signing: only a peer that has sent a signed frame is answered

    def error_received(self, exc) -> None:  # ICMP port unreachable on loopback when the peer is not up yet
        log.debug("udp: %s", exc)
