"""The MAVLink mission protocol, server side (the companion is the "drone"), sans-IO.

``handle(msg, now_s)`` and ``poll(now_s)`` return the messages to send back; the caller owns the links.
Times are wall-clock seconds (``time.monotonic``): protocol timeouts are about the network, not the
simulation.

Upload (MISSION_COUNT -> MISSION_REQUEST_INT -> MISSION_ITEM(_INT) ... -> MISSION_ACK):
- items are requested one at a time with MISSION_REQUEST_INT; an unanswered request is re-sent every
  ``item_timeout_s`` up to ``retries`` times, and after two unanswered MISSION_REQUEST_INT the
  deprecated MISSION_REQUEST is sent instead, for clients that only speak float items; both
  MISSION_ITEM_INT and MISSION_ITEM are accepted whatever was asked;
- an out-of-order item is dropped and the expected one re-requested; a duplicate is ignored;
- the upload is a transaction: every item is checked as it arrives (frame, command, finite values)
  and the whole mission at the end (the profile's geofence and altitude band, via ``validate``);
  any problem ends the upload with a MISSION_ACK naming the MAV_MISSION_RESULT and a STATUSTEXT
  naming the item and the reason, and the mission in force does not change. Only a complete, valid
  upload is handed to ``accept`` (which persists it atomically and swaps it in); then ACCEPTED;
- a client that goes silent mid-upload times out after the retries: the upload is dropped, the old
  mission is kept; MISSION_COUNT from another client during an upload is DENIED (busy);
- ``count = 0`` and MISSION_CLEAR_ALL clear the mission; MISSION_WRITE_PARTIAL_LIST (a partial update)
  is refused with UNSUPPORTED: a mission only ever changes as a whole.
Download: MISSION_REQUEST_LIST -> MISSION_COUNT; MISSION_REQUEST_INT is answered with MISSION_ITEM_INT,
MISSION_REQUEST with MISSION_ITEM (unscaled metres).

Integer scaling: MISSION_ITEM_INT carries local x and y as metres * 1e4 (common.xml, the devguide).
MAVProxy and ArduPilot's tools scale every positional command by 1e7 whatever the frame
(mavlink-conventions.md 2.2); ``int_scale = 1e7`` serves them (``--local-int-scale 1e7``), and with the
default 1e4 their waypoints land thousands of metres away, outside the geofence, and are rejected
with a hint.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Callable

from companion.config import ConfigError
from companion.mission.items import (RESULT_INVALID, RESULT_X, SPEC_INT_SCALE, ItemProblem, MissionItem,
                                     item_from_message, item_message, item_problem, mission_from_items,
                                     mission_to_items)
from drivers.mavlink.conventions import mavlink, statustexts

log = logging.getLogger("companion.mission.server")

LEGACY_INT_SCALE = 1e7
MISSION_TYPE = mavlink.MAV_MISSION_TYPE_MISSION


@dataclass
class _Upload:
    client: tuple[int, int]
    count: int
    started_s: float
    items: list = field(default_factory=list)
    deadline_s: float = 0.0
    unanswered: int = 0


@dataclass
class _Download:
    client: tuple[int, int]
    items: list
    deadline_s: float


def _result_name(result: int) -> str:
    return mavlink.enums["MAV_MISSION_RESULT"][result].name


class MissionServer:
    def __init__(self, get_mission: Callable, accept: Callable, validate: Callable, *,
                 int_scale: float = SPEC_INT_SCALE, item_timeout_s: float = 0.5, retries: int = 5,
                 download_timeout_s: float = 5.0, max_items: int = 1000):
        """``get_mission()`` -> the Mission in force (or None); ``accept(mission_or_None)`` persists and swaps
        (raises OSError if it cannot store it); ``validate(mission)`` -> list of ItemProblem."""
        if int_scale not in (SPEC_INT_SCALE, LEGACY_INT_SCALE):
            raise ValueError(f"int_scale must be 1e4 (MAVLink spec) or 1e7 (MAVProxy), got {int_scale:g}")
        self.get_mission, self.accept, self.validate = get_mission, accept, validate
        self.int_scale = int_scale
        self.item_timeout_s, self.retries = item_timeout_s, retries
        self.download_timeout_s, self.max_items = download_timeout_s, max_items
        self.upload: _Upload | None = None
        self.download: _Download | None = None
        self.uploads_accepted = self.uploads_rejected = self.uploads_timed_out = 0
        self.last_outcome = ""

    # ---- helpers ------------------------------------------------------------------------------
    @staticmethod
    def _ack(client, result: int):
        return mavlink.MAVLink_mission_ack_message(client[0], client[1], result, MISSION_TYPE)

    def _request(self, up: _Upload, now_s: float) -> list:
        up.deadline_s = now_s + self.item_timeout_s
        seq = len(up.items)
        if up.unanswered >= 2:  # a client that ignores MISSION_REQUEST_INT (float-only, old MAVProxy)
            return [mavlink.MAVLink_mission_request_message(*up.client, seq, MISSION_TYPE)]
        return [mavlink.MAVLink_mission_request_int_message(*up.client, seq, MISSION_TYPE)]

    def _fail(self, client, result: int, text: str) -> list:
        self.upload = None
        self.uploads_rejected += 1
        self.last_outcome = f"upload rejected: {text}"
        log.warning("mission %s (%s)", self.last_outcome, _result_name(result))
        return [self._ack(client, result)] + statustexts(mavlink.MAV_SEVERITY_WARNING, f"mission rejected: {text}")

    def _items(self) -> list[MissionItem]:
        mission = self.get_mission()
        return mission_to_items(mission) if mission is not None else []

    # ---- the protocol -------------------------------------------------------------------------
    def handle(self, msg, now_s: float) -> list:
        kind = msg.get_type()
        client = (msg.get_srcSystem(), msg.get_srcComponent())
        mission_type = getattr(msg, "mission_type", MISSION_TYPE)
        if kind == "MISSION_COUNT":
            return self._count(msg, client, mission_type, now_s)
        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            return self._item(msg, client, mission_type, now_s)
        if kind == "MISSION_REQUEST_LIST":
            return self._request_list(client, mission_type, now_s)
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            return self._serve_item(msg, client, mission_type, kind == "MISSION_REQUEST_INT", now_s)
        if kind == "MISSION_ACK":
            if self.upload is not None and self.upload.client == client:
                log.warning("mission upload cancelled by the client (%s)", _result_name(msg.type))
                self.upload = None
            elif self.download is not None and self.download.client == client:
                self.download = None
            return []
        if kind == "MISSION_WRITE_PARTIAL_LIST":  # MAVProxy's 'wp update': would break the transaction rule
            return [mavlink.MAVLink_mission_ack_message(*client, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)] + \
                statustexts(mavlink.MAV_SEVERITY_WARNING, "partial mission updates are not supported: upload the "
                                                          "whole mission")
        if kind == "MISSION_CLEAR_ALL":
            if mission_type not in (MISSION_TYPE, mavlink.MAV_MISSION_TYPE_ALL):
                return [mavlink.MAVLink_mission_ack_message(*client, mavlink.MAV_MISSION_ACCEPTED, mission_type)]
            return self._commit(client, None, "cleared")
        return []

    def _commit(self, client, mission, what: str) -> list:
        try:
            self.accept(mission)
        except OSError as exc:
            return self._fail(client, mavlink.MAV_MISSION_ERROR, f"not stored ({exc}); the previous mission is kept")
        self.upload = None
        self.last_outcome = what
        if mission is not None:
            self.uploads_accepted += 1
        log.info("mission %s", what)
        return [self._ack(client, mavlink.MAV_MISSION_ACCEPTED)]

    def _count(self, msg, client, mission_type, now_s) -> list:
        if mission_type != MISSION_TYPE:
            return [mavlink.MAVLink_mission_ack_message(*client, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)]
        up = self.upload
        if up is not None and up.client != client:
            return [self._ack(client, mavlink.MAV_MISSION_DENIED)] + statustexts(
                mavlink.MAV_SEVERITY_WARNING, f"mission upload from {up.client[0]}/{up.client[1]} in progress")
        if msg.count == 0:
            return self._commit(client, None, "cleared (an upload of 0 items)")
        if msg.count > self.max_items:
            return self._fail(client, mavlink.MAV_MISSION_NO_SPACE, f"{msg.count} items, at most {self.max_items}")
        self.upload = _Upload(client, msg.count, now_s)
        log.info("mission upload of %d items from %d/%d", msg.count, *client)
        return self._request(self.upload, now_s)

    def _item(self, msg, client, mission_type, now_s) -> list:
        up = self.upload
        if up is None or up.client != client or mission_type != MISSION_TYPE:
            return []  # not our transfer: no stray ACKs (qgroundcontrol#6129)
        expected = len(up.items)
        if msg.seq != expected:
            if msg.seq > expected:  # out of order: dropped, the expected one asked for again
                return self._request(up, now_s)
            return []  # a duplicate of an item already stored (our request was re-sent)
        up.unanswered = 0
        item = item_from_message(msg, self.int_scale)
        problem = item_problem(item, up.count)
        if problem is not None:
            return self._fail(client, problem.result, f"item {problem.seq}: {problem.message}")
        up.items.append(item)
        if len(up.items) < up.count:
            return self._request(up, now_s)
        return self._finish(up, msg.get_type() == "MISSION_ITEM_INT")

    def _finish(self, up: _Upload, int_items: bool) -> list:
        try:
            mission = mission_from_items(up.items, f"upload from {up.client[0]}/{up.client[1]}", "uploaded")
        except ConfigError as exc:
            return self._fail(up.client, RESULT_INVALID, "; ".join(f"{p.path}: {p.message}" for p in exc.problems))
        problems: list[ItemProblem] = self.validate(mission)
        if problems:
            first = problems[0]
            hint = ""
            if int_items and self.int_scale == SPEC_INT_SCALE and first.result == RESULT_X:  # out of the fence
                hint = (" (a client scaling local x/y by 1e7, like MAVProxy, needs --local-int-scale 1e7 or "
                        "'set wp_use_mission_int 0')")
            return self._fail(up.client, first.result, f"item {first.seq}: {first.message}{hint}")
        return self._commit(up.client, mission, f"upload of {len(up.items)} items accepted")

    def _request_list(self, client, mission_type, now_s) -> list:
        if mission_type != MISSION_TYPE:  # no fences or rally points here
            return [mavlink.MAVLink_mission_count_message(*client, 0, mission_type)]
        items = self._items()
        self.download = _Download(client, items, now_s + self.download_timeout_s) if items else None
        return [mavlink.MAVLink_mission_count_message(*client, len(items), MISSION_TYPE)]

    def _serve_item(self, msg, client, mission_type, as_int: bool, now_s) -> list:
        if mission_type != MISSION_TYPE:
            return []
        down = self.download
        if down is not None and down.client == client:
            items = down.items
            down.deadline_s = now_s + self.download_timeout_s
        else:
            items = self._items()
        if not 0 <= msg.seq < len(items):
            return [self._ack(client, mavlink.MAV_MISSION_INVALID_SEQUENCE)]
        return [item_message(items[msg.seq], client, as_int, self.int_scale)]

    def poll(self, now_s: float) -> list:
        """Re-send an unanswered request; drop an upload whose client went silent (the old mission stays)."""
        if self.download is not None and now_s > self.download.deadline_s:
            self.download = None
        up = self.upload
        if up is None or now_s < up.deadline_s:
            return []
        if up.unanswered < self.retries:
            up.unanswered += 1
            return self._request(up, now_s)
        self.upload = None
        self.uploads_timed_out += 1
        self.last_outcome = (f"upload from {up.client[0]}/{up.client[1]} timed out at item {len(up.items)} of "
                             f"{up.count}; the previous mission is kept")
        log.warning("mission %s", self.last_outcome)
        return [self._ack(up.client, mavlink.MAV_MISSION_OPERATION_CANCELLED)]


def mission_current(seq: int, total: int, state: int):
    """MISSION_CURRENT (MISSION_STATE_* in ``state``)."""
    return mavlink.MAVLink_mission_current_message(seq, total, state, 0)
