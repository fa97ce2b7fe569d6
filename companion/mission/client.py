"""The ground side, for ``companion mission ...``, ``companion param ...`` and ``companion command ...``:
a small MAVLink client that talks to the companion (system 1, component 191 by default) over any
connection the project's links speak (udpin/udpout/tcp/serial).

It sends MISSION_ITEM_INT with the spec's scaling (local x, y in metres * 1e4), answers the server's
MISSION_REQUEST_INT and MISSION_REQUEST alike, re-requests download items that do not come, and
reports the server's STATUSTEXT reason with every failure.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time

from companion.mission.items import MissionItem, item_from_message, item_message
from drivers.mavlink.conventions import COMPANION_COMPONENT_ID, mavlink
from drivers.mavlink.link import MavlinkLink

log = logging.getLogger("companion.client")

GCS_SYSTEM, GCS_COMPONENT = 255, mavlink.MAV_COMP_ID_MISSIONPLANNER  # 190, what ground stations use


class ClientError(RuntimeError):
    pass


class GroundClient:
    def __init__(self, connection: str, target_system: int = 1, target_component: int = COMPANION_COMPONENT_ID,
                 timeout_s: float = 5.0, retries: int = 5, progress=None, signing=None):
        """``signing`` (drivers.mavlink.signing.SigningConfig): sign what is sent, accept only signed answers."""
        self.link = MavlinkLink(connection, GCS_SYSTEM, GCS_COMPONENT, signing=signing)
        self.target = (target_system, target_component)
        self.timeout_s, self.retries = timeout_s, retries
        self.progress = progress or (lambda text: None)
        self.statustexts: list[str] = []
        self._last_chunk_id = 0
        self._inbox: asyncio.Queue = asyncio.Queue()
        self._tasks: list[asyncio.Task] = []

    async def __aenter__(self) -> "GroundClient":
        await self.link.open()
        self._tasks = [asyncio.get_running_loop().create_task(self._pump()),
                       asyncio.get_running_loop().create_task(self._heartbeat())]
        try:
            await self._expect(lambda m: m.get_type() == "HEARTBEAT", self.timeout_s,
                               f"no heartbeat from {self.target[0]}/{self.target[1]} on {self.link.connection}")
        except ClientError as exc:
            raise ClientError(f"{exc}{self._signing_hint()}") from None
        return self

    def _signing_hint(self) -> str:
        signing = self.link.signing
        if signing is None:
            return (" (a companion that requires signing answers only signed frames: --signing-key KEYFILE, "
                    "docs/security.md)")
        if signing.dropped["unsigned"]:
            return (f" ({signing.dropped['unsigned']} unsigned frames came and were dropped: that companion does not "
                    "sign; --signing-key none talks to it unsigned)")
        if signing.dropped["bad_signature"]:
            return f" ({signing.dropped['bad_signature']} frames signed with another key came and were dropped)"
        return ""

    async def __aexit__(self, *exc) -> None:
        for task in self._tasks:
            task.cancel()
        self.link.close()

    async def _heartbeat(self) -> None:
        while True:
            self.link.send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                                             0, 0, mavlink.MAV_STATE_ACTIVE, 3))
            await asyncio.sleep(0.5)

    async def _pump(self) -> None:
        while True:
            msg = await self.link.recv()
            if (msg.get_srcSystem(), msg.get_srcComponent()) != self.target:
                continue
            if msg.get_type() == "STATUSTEXT":
                text = (msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")).rstrip("\x00")
                chunk_id = getattr(msg, "id", 0)
                if chunk_id and getattr(msg, "chunk_seq", 0) > 0 and self._last_chunk_id == chunk_id and self.statustexts:
                    self.statustexts[-1] += text  # MAVLink 2 chunks of one long text
                else:
                    self.statustexts.append(text)
                self._last_chunk_id = chunk_id
                continue
            self._inbox.put_nowait(msg)

    def _reason(self) -> str:
        return f": {' '.join(self.statustexts[-4:])}" if self.statustexts else ""

    async def _expect(self, match, timeout_s: float, error: str | None = None):
        """The next message matching ``match`` within ``timeout_s`` (None, or ClientError(error), on timeout)."""
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                if error:
                    raise ClientError(error)
                return None
            try:
                msg = await asyncio.wait_for(self._inbox.get(), left)
            except TimeoutError:
                continue
            if match(msg):
                return msg

    # ---- missions --------------------------------------------------------------------------------
    async def upload(self, items: list[MissionItem]) -> None:
        count = len(items)
        self.statustexts.clear()
        self.link.send(mavlink.MAVLink_mission_count_message(*self.target, count, 0))
        sent = set()
        while True:
            msg = await self._expect(lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"),
                                     self.timeout_s)
            if msg is None:
                raise ClientError(f"upload: no answer for {self.timeout_s:g} s after {len(sent)} of {count} items"
                                  + self._reason())
            if msg.get_type() == "MISSION_ACK":
                if msg.type == mavlink.MAV_MISSION_ACCEPTED:
                    self.progress(f"upload: {count} items accepted")
                    return
                await asyncio.sleep(0.1)  # the STATUSTEXT with the reason follows the ACK
                raise ClientError(f"upload rejected: {mavlink.enums['MAV_MISSION_RESULT'][msg.type].name}"
                                  + self._reason())
            if not 0 <= msg.seq < count:
                continue
            # MISSION_REQUEST asks for a float item (unscaled), MISSION_REQUEST_INT for a scaled one
            self.link.send(item_message(items[msg.seq], self.target, msg.get_type() == "MISSION_REQUEST_INT"))
            if msg.seq not in sent:
                sent.add(msg.seq)
                self.progress(f"upload: item {msg.seq + 1}/{count}")

    async def download(self) -> list[MissionItem]:
        count_msg = None
        for _ in range(self.retries):
            self.link.send(mavlink.MAVLink_mission_request_list_message(*self.target, 0))
            count_msg = await self._expect(lambda m: m.get_type() == "MISSION_COUNT", self.timeout_s / self.retries)
            if count_msg is not None:
                break
        if count_msg is None:
            raise ClientError("download: no MISSION_COUNT" + self._reason())
        items = []
        while len(items) < count_msg.count:
            seq = len(items)
            msg = None
            for _ in range(self.retries):
                self.link.send(mavlink.MAVLink_mission_request_int_message(*self.target, seq, 0))
                msg = await self._expect(lambda m: m.get_type() == "MISSION_ITEM_INT" and m.seq == seq,
                                         self.timeout_s / self.retries)
                if msg is not None:
                    break
            if msg is None:
                raise ClientError(f"download: item {seq} of {count_msg.count} never came" + self._reason())
            items.append(item_from_message(msg))
            self.progress(f"download: item {seq + 1}/{count_msg.count}")
        self.link.send(mavlink.MAVLink_mission_ack_message(*self.target, mavlink.MAV_MISSION_ACCEPTED, 0))
        return items

    async def clear(self) -> None:
        self.statustexts.clear()
        self.link.send(mavlink.MAVLink_mission_clear_all_message(*self.target, 0))
        ack = await self._expect(lambda m: m.get_type() == "MISSION_ACK", self.timeout_s, "clear: no MISSION_ACK")
        if ack.type != mavlink.MAV_MISSION_ACCEPTED:
            raise ClientError(f"clear rejected: {mavlink.enums['MAV_MISSION_RESULT'][ack.type].name}" + self._reason())

    # ---- parameters ------------------------------------------------------------------------------
    @staticmethod
    def _param_name(msg) -> str:
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
        return name.rstrip("\x00")

    async def param_list(self) -> dict[str, float]:
        values: dict[str, float] = {}
        total = None
        for _ in range(self.retries):
            self.link.send(mavlink.MAVLink_param_request_list_message(*self.target))
            while True:
                msg = await self._expect(lambda m: m.get_type() == "PARAM_VALUE", 1.0)
                if msg is None:
                    break
                values[self._param_name(msg)] = float(msg.param_value)
                total = msg.param_count
                if len(values) >= total:
                    return values
        if total is None:
            raise ClientError("param list: no PARAM_VALUE" + self._reason())
        raise ClientError(f"param list: {len(values)} of {total} values came")

    async def param_get(self, name: str) -> float:
        for _ in range(self.retries):
            self.link.send(mavlink.MAVLink_param_request_read_message(*self.target, name.encode(), -1))
            msg = await self._expect(lambda m: m.get_type() == "PARAM_VALUE" and self._param_name(m) == name,
                                     self.timeout_s / self.retries)
            if msg is not None:
                return float(msg.param_value)
        raise ClientError(f"param {name}: no answer (unknown parameter?)" + self._reason())

    async def param_set(self, name: str, value: float) -> float:
        """Set and confirm; ClientError with the companion's reason if the value was not taken."""
        self.statustexts.clear()
        for _ in range(self.retries):
            self.link.send(mavlink.MAVLink_param_set_message(*self.target, name.encode(), value,
                                                             mavlink.MAV_PARAM_TYPE_REAL32))
            msg = await self._expect(lambda m: m.get_type() == "PARAM_VALUE" and self._param_name(m) == name,
                                     self.timeout_s / self.retries)
            if msg is None:
                if self.statustexts:
                    break
                continue
            if math.isclose(msg.param_value, value, rel_tol=1e-6, abs_tol=1e-6):
                return float(msg.param_value)
            await asyncio.sleep(0.05)
            raise ClientError(f"param {name} = {value:g} rejected, still {msg.param_value:g}" + self._reason())
        raise ClientError(f"param {name}: not set" + self._reason())

    # ---- commands --------------------------------------------------------------------------------
    async def command(self, command: int, *params: float) -> None:
        self.statustexts.clear()
        p = list(params) + [0.0] * (7 - len(params))
        for attempt in range(self.retries):
            self.link.send(mavlink.MAVLink_command_long_message(*self.target, command, attempt, *p))
            ack = await self._expect(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command,
                                     self.timeout_s / self.retries)
            if ack is None:
                continue
            if ack.result == mavlink.MAV_RESULT_ACCEPTED:
                return
            await asyncio.sleep(0.05)
            raise ClientError(f"{mavlink.enums['MAV_CMD'][command].name}: "
                              f"{mavlink.enums['MAV_RESULT'][ack.result].name}" + self._reason())
        raise ClientError(f"{mavlink.enums['MAV_CMD'][command].name}: no COMMAND_ACK" + self._reason())

    async def position_target(self, north_m: float, east_m: float, down_m: float, wait_s: float = 1.0) -> None:
        """SET_POSITION_TARGET_LOCAL_NED (position only). It has no acknowledgement: a refusal comes as a
        STATUSTEXT, so wait ``wait_s`` for one."""
        self.statustexts.clear()
        mask = 0b110111111000  # use x, y, z; ignore velocity, acceleration, yaw, yaw rate
        self.link.send(mavlink.MAVLink_set_position_target_local_ned_message(
            0, *self.target, mavlink.MAV_FRAME_LOCAL_NED, mask, north_m, east_m, down_m, 0, 0, 0, 0, 0, 0, 0, 0))
        await asyncio.sleep(wait_s)
        refused = [t for t in self.statustexts if t.startswith("position target rejected")]
        if refused:
            raise ClientError(refused[0])
