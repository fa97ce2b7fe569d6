"""MAVLink 2 message signing on ground-station links (https://mavlink.io/en/guide/message_signing.html).

The key is the SHA-256 of a passphrase, as MAVProxy (``signing key PASSPHRASE``) and QGroundControl derive it, so
a ground station is set up by typing the same passphrase. ``companion keygen`` writes a random one into the state
directory (``signing.key``, mode 0600); a key file anyone else may read is refused, as ssh refuses such keys.

Outgoing frames are signed by pymavlink (``MAVLink.signing``: the 13-byte block of link id, 48-bit timestamp and
the first 6 bytes of SHA-256(key + frame)). Incoming frames are checked here, not by pymavlink's parser: that
one records a stream's timestamp *before* it compares the signature, so one forged frame with a timestamp far in
the future would make every genuine frame after it "old" (tests/unit/test_signing.py shows it). Here a frame is
accepted only when

1. it is a MAVLink 2 frame with a signature block (else: ``unsigned``);
2. the signature matches the key (else: ``bad_signature``; compared in constant time);
3. its timestamp is newer than the last accepted one of its stream (link id, system, component), or, for a
   stream not seen before, not more than a minute behind this side's own timestamp (else: ``replayed``);
4. its source system is on the allow-list, when there is one (else: ``not_allowed``).

Only then does the stream's timestamp advance; this side's own timestamp follows the newest accepted one, as the
specification asks (a board without a real-time clock catches up with its ground station). The timestamp this
side signs with never goes backwards across restarts: it is written to ``signing.timestamp`` beside the key every
few seconds and at close, and a restart begins past the saved value by more than a save interval can use.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import os
import secrets
import stat
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

log = logging.getLogger("companion.signing")

EPOCH_2015_S = 1420070400            # the signing timestamp counts 10 us units from 2015-01-01 00:00 UTC
UNITS_PER_S = 100_000
NEW_STREAM_WINDOW = 60 * UNITS_PER_S  # a new stream may start at most a minute behind our timestamp (the spec)
SAVE_INTERVAL_S = 5.0                # wall seconds between writes of the timestamp file
RESTART_MARGIN = 10 * UNITS_PER_S    # a restart begins this far past the saved timestamp (> a save interval's use)
SIGNATURE_LEN = 13                   # link id (1), timestamp (6), signature (6)
KEY_FILE, TIMESTAMP_FILE = "signing.key", "signing.timestamp"
REASONS = ("unsigned", "bad_signature", "replayed", "not_allowed")


class SigningError(ValueError):
    """A key file that cannot be used (missing, unreadable, readable by others, empty)."""


def passphrase_key(passphrase: str) -> bytes:
    """The 32-byte secret key of a passphrase: SHA-256 of its ASCII bytes (MAVProxy's and QGroundControl's)."""
    try:
        return hashlib.sha256(passphrase.encode("ascii")).digest()
    except UnicodeEncodeError:
        raise SigningError("the passphrase must be ASCII (MAVProxy and QGroundControl hash its ASCII bytes)") from None


def timestamp_now(wall_s: float | None = None) -> int:
    """The signing timestamp of this instant (10 us units since 2015; 0 on a clock set before 2015)."""
    wall_s = time.time() if wall_s is None else wall_s
    return max(int((wall_s - EPOCH_2015_S) * UNITS_PER_S), 0)


def new_passphrase() -> str:
    """A random passphrase: 32 URL-safe characters (192 bits), easy to paste into a ground station."""
    return secrets.token_urlsafe(24)


def write_key_file(path: Path, passphrase: str, force: bool = False) -> None:
    """Write the passphrase to ``path`` with mode 0600 (created so, never readable by others in between)."""
    passphrase = passphrase.strip()
    passphrase_key(passphrase)   # ASCII, or refused before anything is written
    if not passphrase:
        raise SigningError("the passphrase is empty")
    if any(c.isspace() for c in passphrase):
        raise SigningError("the passphrase has a space in it: MAVProxy's 'signing key PASSPHRASE' takes one word")
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.exists() and not force:
        raise SigningError("a key exists already (--force replaces it; every ground station then needs the "
                           "new passphrase)")
    partial = path.with_name(path.name + ".part")
    partial.unlink(missing_ok=True)
    fd = os.open(partial, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(passphrase + "\n")
    partial.replace(path)


def read_key_file(path: Path) -> bytes:
    """The secret key from a key file; refused (SigningError) when others may read it or it is not a passphrase."""
    try:
        info = path.stat()
    except OSError as exc:
        raise SigningError(f"{path}: {exc.strerror or exc}") from None
    if not stat.S_ISREG(info.st_mode):
        raise SigningError(f"{path}: not a regular file")
    if info.st_mode & 0o077:
        raise SigningError(f"{path}: readable by others (mode {stat.S_IMODE(info.st_mode):04o}); "
                           f"run 'chmod 600 {path}'")
    if info.st_size > 4096:
        raise SigningError(f"{path}: {info.st_size} bytes, not a passphrase")
    try:
        text = path.read_text(encoding="ascii").strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise SigningError(f"{path}: {exc}") from None
    if not text or "\n" in text:
        raise SigningError(f"{path}: expected one line, the passphrase")
    return passphrase_key(text)


class TimestampStore:
    """The signing timestamp this side last used, in a file (shared by every link signing with the same key)."""

    def __init__(self, path: Path | None):
        self.path = path
        self._saved_at = -float("inf")

    def load(self) -> int | None:
        if self.path is None:
            return None
        try:
            return int(self.path.read_text().strip())
        except (OSError, ValueError):
            return None

    def start(self) -> int:
        """Where a link begins: now, or past the saved timestamp if that is later (a clock that went back)."""
        saved = self.load()
        return max(timestamp_now(), saved + RESTART_MARGIN if saved is not None else 0)

    def save(self, timestamp: int, force: bool = False) -> None:
        """Write ``timestamp`` (never a smaller one than the file holds) at most every SAVE_INTERVAL_S."""
        if self.path is None:
            return
        now = time.monotonic()
        if not force and now - self._saved_at < SAVE_INTERVAL_S:
            return
        self._saved_at = now
        saved = self.load()
        value = max(timestamp, saved or 0)
        partial = self.path.with_name(self.path.name + ".part")
        try:
            partial.write_text(f"{value}\n")
            partial.replace(self.path)
        except OSError as exc:
            log.warning("signing timestamp not saved to %s: %s", self.path, exc)


@dataclass(frozen=True)
class SigningConfig:
    """What a signing link needs: the key, an optional allow-list of source systems, where the timestamp lives."""

    key: bytes
    allowed_systems: frozenset[int] | None = None
    store: TimestampStore = field(default_factory=lambda: TimestampStore(None))
    link_id: int = 0

    @classmethod
    def from_key_file(cls, path: Path, allowed_systems=None, link_id: int = 0) -> "SigningConfig":
        return cls(read_key_file(path), frozenset(allowed_systems) if allowed_systems else None,
                   TimestampStore(path.with_name(TIMESTAMP_FILE)), link_id)


class LinkSigning:
    """One link's signing: signs what it sends (through its pymavlink MAVLink object), checks what it receives."""

    def __init__(self, config: SigningConfig, mav):
        self.config, self.mav = config, mav
        mav.signing.secret_key = config.key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = config.link_id
        mav.signing.timestamp = config.store.start()
        self.streams: dict[tuple[int, int, int], int] = {}
        self.accepted = 0
        self.dropped: Counter = Counter()

    def check(self, msg) -> str | None:
        """None when ``msg`` (a parsed frame) is accepted, else why not (one of REASONS); counted either way."""
        reason = self._verdict(msg)
        if reason is None:
            self.accepted += 1
        else:
            self.dropped[reason] += 1
        return reason

    def _verdict(self, msg) -> str | None:
        buf = bytes(msg.get_msgbuf())
        if len(buf) < 12 + SIGNATURE_LEN or buf[0] != 0xFD or not buf[2] & 0x01:
            return "unsigned"
        expected = hashlib.sha256(self.config.key + buf[:-6]).digest()[:6]
        if not hmac.compare_digest(expected, buf[-6:]):
            return "bad_signature"
        timestamp = int.from_bytes(buf[-12:-6], "little")
        stream = (buf[-SIGNATURE_LEN], msg.get_srcSystem(), msg.get_srcComponent())
        last = self.streams.get(stream)
        if last is not None and timestamp <= last:
            return "replayed"
        if last is None and timestamp + NEW_STREAM_WINDOW < self.mav.signing.timestamp:
            return "replayed"
        allowed = self.config.allowed_systems
        if allowed is not None and msg.get_srcSystem() not in allowed:
            return "not_allowed"
        self.streams[stream] = timestamp
        self.mav.signing.timestamp = max(self.mav.signing.timestamp, timestamp)
        return None

    def sent(self) -> None:
        """After each frame sent: keep the timestamp no slower than the clock, and saved now and then."""
        signing = self.mav.signing
        signing.timestamp = max(signing.timestamp, timestamp_now())
        self.config.store.save(signing.timestamp)

    def close(self) -> None:
        self.config.store.save(self.mav.signing.timestamp, force=True)

    def summary(self) -> dict:
        return {"accepted": self.accepted, **{reason: self.dropped.get(reason, 0) for reason in REASONS}}

    def describe(self) -> str:
        counts = self.summary()
        return (f"{counts['accepted']} signed accepted; dropped: {counts['unsigned']} unsigned, "
                f"{counts['bad_signature']} with a bad signature, {counts['replayed']} replayed or stale, "
                f"{counts['not_allowed']} from a system not allowed")


def parse_allow_list(text: str | None) -> frozenset[int] | None:
    """``--gcs-allow 255,250``: the source system ids allowed (None: any that signs); ValueError naming a bad one."""
    if not text:
        return None
    ids = set()
    for part in text.split(","):
        part = part.strip()
        if not part.isdigit() or not 1 <= int(part) <= 255:
            raise ValueError(f"{part!r} is not a MAVLink system id (1-255)")
        ids.add(int(part))
    return frozenset(ids)


def resolve_signing(mode: str, key_path: Path | None, allowed: frozenset[int] | None = None) -> SigningConfig | None:
    """The signing of ground-station links: ``off``; ``require`` (the key file must be usable); ``auto`` (require
    when the key file exists, else off). ``key_path`` None: no key file is known. Raises SigningError for a key
    file that cannot be used, or none where one is required."""
    if mode == "off" or (mode == "auto" and (key_path is None or not key_path.exists())):
        return None
    if key_path is None:
        raise SigningError("no key file: give --signing-key (or --state-dir with its signing.key)")
    return SigningConfig.from_key_file(key_path, allowed)
