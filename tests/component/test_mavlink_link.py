"""The MAVLink link over real sockets and a real pty (drivers/mavlink/link.py)."""

import asyncio
import os

import pytest
from pymavlink import mavutil

from drivers.mavlink.conventions import mavlink
from drivers.mavlink.link import MavlinkLink, TlogWriter, parse_connection


def heartbeat():
    return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 3, 3)


@pytest.mark.parametrize("text, kind", [("udpin:0.0.0.0:14540", "udpin"), ("mavlink:udpout:127.0.0.1:14550", "udpout"),
                                        ("udp:127.0.0.1:1", "udpin"), ("tcpin:127.0.0.1:5760", "tcpin"),
                                        ("tcp:localhost:5760", "tcp"), ("/dev/ttyAMA0:921600", "serial"),
                                        ("serial:/dev/ttyUSB0:57600", "serial")])
def test_connection_strings(text, kind):
    assert parse_connection(text).kind == kind


@pytest.mark.parametrize("text, message", [("udpin:host:port", "port 'port' is not a number"),
                                           ("bogus:1.2.3.4:5", "unknown kind 'bogus'"),
                                           ("udpout:127.0.0.1:70000", "out of range"),
                                           ("/dev/ttyS0:12345", "unsupported baud rate 12345")])
def test_bad_connection_strings_name_the_problem(text, message):
    with pytest.raises(ValueError, match=message):
        parse_connection(text)


async def _exchange(server_url, client_url):
    server = await MavlinkLink(server_url, 1, 1).open()
    client = await MavlinkLink(client_url, 2, 191).open()
    try:
        client.send(heartbeat())  # udpin learns its peer from the first datagram
        got = await asyncio.wait_for(server.recv(), 2.0)
        server.send(mavlink.MAVLink_attitude_message(1234, 0.1, -0.2, 0.3, 0.0, 0.0, 0.0))
        back = await asyncio.wait_for(client.recv(), 2.0)
        return got, back
    finally:
        client.close()
        server.close()


@pytest.mark.parametrize("server, client", [("udpin:127.0.0.1:{port}", "udpout:127.0.0.1:{port}"),
                                            ("tcpin:127.0.0.1:{port}", "tcp:127.0.0.1:{port}")])
def test_round_trip_over_loopback(server, client, free_port):
    got, back = asyncio.run(_exchange(server.format(port=free_port), client.format(port=free_port)))
    assert got.get_type() == "HEARTBEAT" and got.get_srcSystem() == 2 and got.get_srcComponent() == 191
    assert back.get_type() == "ATTITUDE" and back.pitch == pytest.approx(-0.2) and back.get_srcSystem() == 1


def test_serial_over_a_pty_with_garbage_between_packets():
    master, slave = os.openpty()

    async def run():
        link = await MavlinkLink(f"serial:{os.ttyname(slave)}:57600", 1, 191).open()
        try:
            other = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
            packet = heartbeat().pack(other)
            # noise, a whole packet, a corrupted packet (bad CRC), and a packet split across writes
            corrupted = bytearray(packet)
            corrupted[-1] ^= 0xFF
            os.write(master, b"\x00\x13garbage" + packet + bytes(corrupted) + packet[:5])
            await asyncio.sleep(0.05)
            os.write(master, packet[5:])
            first = await asyncio.wait_for(link.recv(), 2.0)
            second = await asyncio.wait_for(link.recv(), 2.0)
            link.send(mavlink.MAVLink_command_ack_message(400, 0))
            await asyncio.sleep(0.05)
            reply = os.read(master, 1024)
            return first, second, link.bad_packets, reply
        finally:
            link.close()

    try:
        first, second, bad, reply = asyncio.run(run())
    finally:
        os.close(master)
        os.close(slave)
    assert first.get_type() == second.get_type() == "HEARTBEAT"
    assert bad >= 1  # the corrupted packet and the noise are counted, never raised
    parsed = mavlink.MAVLink(None).parse_buffer(reply)
    assert parsed and parsed[0].get_type() == "COMMAND_ACK" and parsed[0].command == 400


def test_udp_datagrams_of_malformed_mavlink_never_swallow_a_real_one(free_port):
    """The SITL's mavlink_flood packets (noise, bad CRCs, truncated frames, unknown ids and flags), one datagram
    each, before every real frame: each real frame arrives, and nothing else does. Without dropping what a
    datagram leaves unparsed, a truncated header swallowed the next datagram's frame."""
    import numpy as np

    from sitl.server import deliverable, malformed_packet

    async def run():
        server = await MavlinkLink(f"udpin:127.0.0.1:{free_port}", 1, 1).open()
        client = await MavlinkLink(f"udpout:127.0.0.1:{free_port}", 2, 191).open()
        rng = np.random.default_rng(0)
        got, unknown = [], 0
        try:
            for k in range(200):
                garbage = malformed_packet(rng, heartbeat().pack(client.mav))
                unknown += deliverable(garbage)
                client.inject(garbage)
                client.send(mavlink.MAVLink_attitude_message(k, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
                if k % 20 == 19:
                    await asyncio.sleep(0.01)   # let the receiver keep up (loopback drops nothing at this rate)
            while len(got) < 200 + unknown:
                got.append(await asyncio.wait_for(server.recv(), 2.0))
            await asyncio.sleep(0.05)
            return got, unknown, server.messages.qsize(), server.bad_packets
        finally:
            client.close()
            server.close()

    got, unknown, extra, bad = asyncio.run(run())
    assert [m.time_boot_ms for m in got if m.get_type() == "ATTITUDE"] == list(range(200)) and extra == 0
    # frames of ids no dialect has carry no checkable CRC: delivered as unknown (the driver ignores them)
    assert all(m.get_type().startswith("UNKNOWN_") for m in got if m.get_type() != "ATTITUDE")
    assert sum(m.get_type() != "ATTITUDE" for m in got) == unknown > 0
    assert bad >= 200 - unknown   # every other malformed datagram is counted, never raised


def test_tlog_is_readable_by_pymavlink(tmp_path, free_port):
    path = tmp_path / "flight.tlog"

    async def run():
        server = await MavlinkLink(f"udpin:127.0.0.1:{free_port}", 1, 1).open()
        client = await MavlinkLink(f"udpout:127.0.0.1:{free_port}", 2, 191, tlog=TlogWriter(path)).open()
        client.send(heartbeat())
        await asyncio.wait_for(server.recv(), 2.0)
        server.send(mavlink.MAVLink_attitude_message(10, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0))
        await asyncio.wait_for(client.recv(), 2.0)
        client.close()
        server.close()

    asyncio.run(run())
    log = mavutil.mavlink_connection(str(path))
    types = []
    while (msg := log.recv_match()) is not None:
        types.append(msg.get_type())
    assert types == ["HEARTBEAT", "ATTITUDE"]


def test_parser_state_is_bounded_per_source_address(free_port):
    # One pymavlink parser per source address: a stream of datagrams from ever new (spoofable) addresses must not
    # grow the process. 200 real UDP senders, each its own port: the link keeps the 16 newest, answers them all.
    import socket

    from drivers.mavlink.link import MAX_PARSERS, MAX_PEERS

    async def scenario():
        link = await MavlinkLink(f"udpin:127.0.0.1:{free_port}", 1, 191).open()
        frame = heartbeat().pack(mavlink.MAVLink(None, srcSystem=255, srcComponent=190))
        senders = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(200)]
        try:
            for s in senders:
                s.sendto(frame, ("127.0.0.1", free_port))
                await asyncio.sleep(0)
            for _ in range(200):
                await asyncio.wait_for(link.recv(), 2.0)
            return len(link._parsers), len(link._peers)
        finally:
            for s in senders:
                s.close()
            link.close()

    parsers, peers = asyncio.run(scenario())
    assert parsers == MAX_PARSERS and peers == MAX_PEERS
