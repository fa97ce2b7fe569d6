"""MAVLink 2 signing on ground-station links (drivers/mavlink/signing.py): frames signed by pymavlink itself (its
own signing code, as MAVProxy uses it) are accepted; unsigned, wrongly signed, replayed, stale and not allowed
ones are dropped and counted; the key file and the timestamp file behave as the docs say. Over real UDP sockets:
a signing link answers only a peer that signs."""

from __future__ import annotations

import asyncio
import os
import socket
import stat
import time

import pytest
from pymavlink import mavutil

from drivers.mavlink.conventions import mavlink
from drivers.mavlink.link import MavlinkLink
from drivers.mavlink.signing import (NEW_STREAM_WINDOW, RESTART_MARGIN, UNITS_PER_S, LinkSigning, SigningConfig,
                                     SigningError, TimestampStore, passphrase_key, read_key_file, timestamp_now,
                                     write_key_file)

PASSPHRASE = "correct-horse-battery-staple"
KEY = passphrase_key(PASSPHRASE)


def sender(key: bytes | None, system: int = 255, component: int = 190, timestamp: int | None = None,
           link_id: int = 1) -> mavlink.MAVLink:
    """A pymavlink MAVLink object that signs as MAVProxy's 'signing key' does (or not at all, key None)."""
    mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id
        mav.signing.timestamp = timestamp_now() if timestamp is None else timestamp
    return mav


def frame(mav: mavlink.MAVLink) -> bytes:
    return mavlink.MAVLink_param_request_list_message(1, 191).pack(mav)


def parsed(buf: bytes):
    messages = mavlink.MAVLink(None).parse_buffer(buf)
    assert messages and len(messages) == 1
    return messages[0]


@pytest.fixture
def signing(tmp_path):
    return LinkSigning(SigningConfig(KEY, store=TimestampStore(tmp_path / "signing.timestamp")),
                       mavlink.MAVLink(None, srcSystem=1, srcComponent=191))


def test_the_key_is_the_sha256_of_the_passphrase_as_mavproxy_derives_it():
    from MAVProxy.modules.mavproxy_signing import SigningModule
    assert KEY == SigningModule.passphrase_to_key(None, PASSPHRASE)


def test_frames_signed_by_pymavlink_are_accepted_and_each_kind_of_bad_frame_is_dropped_and_counted(signing):
    good = sender(KEY)
    assert signing.check(parsed(frame(good))) is None
    assert signing.check(parsed(frame(good))) is None            # the next one, a newer timestamp
    assert signing.check(parsed(frame(sender(None)))) == "unsigned"
    assert signing.check(parsed(frame(sender(passphrase_key("wrong"))))) == "bad_signature"
    replay = frame(good)
    assert signing.check(parsed(replay)) is None
    assert signing.check(parsed(replay)) == "replayed"           # the same bytes again
    # a new stream (another link id) more than a minute behind our timestamp: a recording played back
    old = sender(KEY, link_id=7, timestamp=signing.mav.signing.timestamp - NEW_STREAM_WINDOW - UNITS_PER_S)
    assert signing.check(parsed(frame(old))) == "replayed"
    # one bit of the payload changed: the signature no longer matches
    tampered = bytearray(frame(good))
    tampered[10] ^= 0x01
    assert signing.check(parsed(_recrc(bytes(tampered)))) == "bad_signature"
    assert signing.summary() == {"accepted": 3, "unsigned": 1, "bad_signature": 2, "replayed": 2, "not_allowed": 0}


def _recrc(buf: bytes) -> bytes:
    """A tampered frame with its CRC made right again, so it reaches the signature check as an attacker's would
    (MAVLink 2: a 10-byte header, the payload, the CRC over both but the start byte plus the message's CRC extra,
    then the 13-byte signature block)."""
    from pymavlink.dialects.v20.ardupilotmega import mavlink_map, x25crc
    end = 10 + buf[1]
    crc = x25crc(buf[1:end])
    crc.accumulate(bytes([mavlink_map[buf[7] | buf[8] << 8 | buf[9] << 16].crc_extra]))
    return buf[:end] + crc.crc.to_bytes(2, "little") + buf[end + 2:]


def test_a_forged_frame_with_a_future_timestamp_does_not_lock_out_the_ground_station(signing):
    # pymavlink's own check records the stream's timestamp before comparing the signature: one forged frame
    # stamped far ahead would make every genuine frame after it "old". Here the stream only advances on a good one.
    good = sender(KEY)
    assert signing.check(parsed(frame(good))) is None
    forged = sender(passphrase_key("attacker"), timestamp=good.signing.timestamp + 10 ** 9)
    assert signing.check(parsed(frame(forged))) == "bad_signature"
    assert signing.check(parsed(frame(good))) is None
    # pymavlink's parser with the key, given the same two frames, then rejects the genuine one
    victim = mavlink.MAVLink(None)
    victim.signing.secret_key = KEY
    with pytest.raises(mavlink.MAVError, match="signature"):
        victim.parse_buffer(frame(forged))
    with pytest.raises(mavlink.MAVError, match="signature"):
        victim.parse_buffer(frame(good))


def test_the_allow_list_drops_other_systems_even_correctly_signed(tmp_path):
    signing = LinkSigning(SigningConfig(KEY, allowed_systems=frozenset({255})), mavlink.MAVLink(None, 1, 191))
    assert signing.check(parsed(frame(sender(KEY, system=255)))) is None
    assert signing.check(parsed(frame(sender(KEY, system=42)))) == "not_allowed"


def test_outgoing_frames_are_signed_and_verify_with_pymavlinks_own_check(signing):
    out = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID,
                                            0, 0, mavlink.MAV_STATE_ACTIVE, 3).pack(signing.mav)
    receiver = mavlink.MAVLink(None)
    receiver.signing.secret_key = KEY
    msg = receiver.parse_buffer(out)[0]
    assert msg.get_signed() and receiver.signing.goodsig_count == 1


def test_the_timestamp_never_goes_backwards_across_a_restart_even_with_a_clock_set_back(tmp_path, monkeypatch):
    store = TimestampStore(tmp_path / "signing.timestamp")
    first = LinkSigning(SigningConfig(KEY, store=store), mavlink.MAVLink(None, 1, 191))
    ahead = timestamp_now() + 3600 * UNITS_PER_S   # e.g. learnt from a ground station with the right time
    first.mav.signing.timestamp = ahead
    first.close()
    assert int((tmp_path / "signing.timestamp").read_text()) == ahead
    # a board without a real-time clock reboots to 1970: its own clock would start at 0
    monkeypatch.setattr(time, "time", lambda: 0.0)
    again = LinkSigning(SigningConfig(KEY, store=TimestampStore(tmp_path / "signing.timestamp")),
                        mavlink.MAVLink(None, 1, 191))
    assert again.mav.signing.timestamp == ahead + RESTART_MARGIN


def test_keygen_files_are_private_and_an_open_or_malformed_key_file_is_refused(tmp_path):
    path = tmp_path / "state" / "signing.key"
    write_key_file(path, PASSPHRASE)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert read_key_file(path) == KEY
    with pytest.raises(SigningError, match="exists already"):
        write_key_file(path, "another")
    os.chmod(path, 0o644)
    with pytest.raises(SigningError, match="readable by others"):
        read_key_file(path)
    os.chmod(path, 0o600)
    path.write_text("two\nlines\n")
    with pytest.raises(SigningError, match="one line"):
        read_key_file(path)
    with pytest.raises(SigningError, match="one word"):
        write_key_file(tmp_path / "k", "two words")
    with pytest.raises(SigningError, match="ASCII"):
        write_key_file(tmp_path / "k", "pässword")
    with pytest.raises(SigningError, match="No such file"):
        read_key_file(tmp_path / "missing.key")


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def mavlink2(monkeypatch):
    """mavutil speaking MAVLink 2 (signing needs it; mavutil picks its dialect from MAVLINK20), put back after."""
    monkeypatch.setenv("MAVLINK20", "1")
    mavutil.set_dialect("ardupilotmega")
    yield
    monkeypatch.delenv("MAVLINK20")
    mavutil.set_dialect("ardupilotmega")


def test_over_udp_a_signing_link_answers_only_a_peer_that_signs(tmp_path, mavlink2):
    # The companion's side is a MavlinkLink (udpin, signing); the ground stations are pymavlink's mavutil
    # connections, one set up with mavutil's own setup_signing (as MAVProxy does), one without.
    port = _free_udp_port()

    async def scenario():
        link = MavlinkLink(f"udpin:127.0.0.1:{port}", 1, 191,
                           signing=SigningConfig(KEY, store=TimestampStore(tmp_path / "signing.timestamp")))
        await link.open()
        plain = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=254, dialect="ardupilotmega")
        signed = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255, dialect="ardupilotmega")
        signed.setup_signing(KEY, sign_outgoing=True)
        for conn in (plain, signed):
            conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        got = await asyncio.wait_for(link.recv(), 2.0)
        await asyncio.sleep(0.2)   # the unsigned one, had it been let through, would be queued by now
        assert got.get_srcSystem() == 255 and link.messages.empty()
        link.send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                                    mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
        await asyncio.sleep(0.2)
        reply = signed.recv_match(type="HEARTBEAT", blocking=True, timeout=2)
        leaked = plain.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        link.close()
        plain.close()
        signed.close()
        return got, reply, leaked, link.signing.summary()

    got, reply, leaked, summary = asyncio.run(_with_timeout(scenario()))
    assert reply is not None and reply.get_signed(), "the signed ground station gets the signed reply"
    assert leaked is None, "nothing is sent to a peer that never signed"
    assert summary["accepted"] == 1 and summary["unsigned"] == 1, summary


async def _with_timeout(coro):
    return await asyncio.wait_for(coro, 20)
