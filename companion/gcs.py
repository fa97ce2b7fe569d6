"""The companion's face to ground stations: component 191 answers the mission protocol, the parameter
protocol, commands and position targets, on the ``--gcs`` link and on the autopilot link (a ground
station routed through the autopilot or mavlink-router reaches the companion there too).

Addressing: a message is ours when its target_system is 0 or ours and its target_component is 191
(MAV_COMP_ID_ONBOARD_COMPUTER); on the dedicated ``--gcs`` link target_component 0 (broadcast) is
ours too, since nothing else listens there. Replies go back on the link the request came from.

Sent: HEARTBEAT (ONBOARD_CONTROLLER, on the --gcs link; the driver sends it on the autopilot link),
MISSION_CURRENT at 1 Hz, MISSION_ITEM_REACHED on each waypoint, COMMAND_ACK, PARAM_VALUE, STATUSTEXT
(why something was refused, and "companion: PHASE" at each phase change).

Commands (COMMAND_LONG): MAV_CMD_MISSION_START (param1 = first item), MAV_CMD_DO_PAUSE_CONTINUE
(param1 0 = pause/hover, 1 = continue), MAV_CMD_NAV_LAND, MAV_CMD_NAV_RETURN_TO_LAUNCH,
MAV_CMD_DO_CHANGE_SPEED (param2 m/s; -1 no change; -2 back to the envelope), MAV_CMD_DO_SET_MISSION_CURRENT.
SET_POSITION_TARGET_LOCAL_NED (local or body frames, ``target_to_local``): a position (position mode)
or, with the position bits ignored, a horizontal velocity (speed mode; it must be repeated at least
every second, else the vehicle hovers).
"""

from __future__ import annotations

import asyncio
import logging
import math
import time

from companion.app import Action, Companion
from companion.mission.limits import mission_problems, point_problem
from companion.mission.server import MissionServer, mission_current
from companion.params import ParamServer
from drivers.mavlink.conventions import COMPANION_COMPONENT_ID, mavlink, statustexts
from drivers.mavlink.link import MavlinkLink

log = logging.getLogger("companion.gcs")

MISSION_MESSAGES = {"MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_REQUEST_LIST", "MISSION_REQUEST",
                    "MISSION_REQUEST_INT", "MISSION_ACK", "MISSION_CLEAR_ALL", "MISSION_WRITE_PARTIAL_LIST"}
PARAM_MESSAGES = {"PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"}
# SET_POSITION_TARGET_LOCAL_NED type_mask bits
IGNORE_POSITION = 0b111
IGNORE_VELOCITY = 0b111 << 3
IGNORE_YAW = 1 << 10


class GroundStationLink:
    def __init__(self, app: Companion, system_id: int, gcs_links: list[MavlinkLink], vehicle_link: MavlinkLink | None,
                 *, int_scale: float = 1e4, param_commit=None):
        self.app, self.system_id = app, system_id
        self.gcs_links, self.vehicle_link = gcs_links, vehicle_link
        self.missions = MissionServer(lambda: app.mission, app.set_mission, self._validate, int_scale=int_scale)
        self.params = ParamServer(lambda: app.pending_profile or app.profile, param_commit or self._commit_param)
        self.commands_handled = 0
        app.serve_ground(self)

    # ---- routing -------------------------------------------------------------------------------
    def is_ours(self, msg, link) -> bool:
        system = getattr(msg, "target_system", None)
        component = getattr(msg, "target_component", None)
        if system is None or component is None:
            return False
        if system not in (0, self.system_id):
            return False
        return component == COMPANION_COMPONENT_ID or (component == 0 and link is not self.vehicle_link)

    def feed(self, msg, link) -> None:
        """One message from ``link``: answer it there if it is for us."""
        if msg.get_type() == "HEARTBEAT" and msg.type == mavlink.MAV_TYPE_GCS:
            self.app.heard_from_ground()
        if not self.is_ours(msg, link):
            return
        self.app.heard_from_ground()
        kind = msg.get_type()
        try:
            if kind in MISSION_MESSAGES:
                replies = self.missions.handle(msg, time.monotonic())
            elif kind in PARAM_MESSAGES:
                replies = self.params.handle(msg)
            elif kind == "COMMAND_LONG":
                replies = self._command(msg)
            elif kind == "MISSION_SET_CURRENT":
                why = self.app.set_current(msg.seq)
                replies = statustexts(mavlink.MAV_SEVERITY_WARNING, why) if why else [self._mission_current()]
            elif kind == "SET_POSITION_TARGET_LOCAL_NED":
                why = self._position_target(msg)
                if why:
                    log.warning("position target from %d/%d rejected: %s", msg.get_srcSystem(), msg.get_srcComponent(),
                                why)
                replies = statustexts(mavlink.MAV_SEVERITY_WARNING, f"position target rejected: {why}") if why else []
            else:
                return
        except Exception:  # noqa: BLE001 - whatever a ground station sends must not take the flight down
            log.exception("%s from %d/%d not handled", kind, msg.get_srcSystem(), msg.get_srcComponent())
            return
        for reply in replies:
            link.send(reply)

    def broadcast(self, msg) -> None:
        for link in self.gcs_links + ([self.vehicle_link] if self.vehicle_link else []):
            link.send(msg)

    async def run(self) -> None:
        """Read the --gcs links; heartbeat and MISSION_CURRENT at 1 Hz; mission-protocol retries at 20 Hz."""
        async with asyncio.TaskGroup() as tg:
            for link in self.gcs_links:
                tg.create_task(self._read(link))
            tg.create_task(self._housekeeping())

    async def _read(self, link: MavlinkLink) -> None:
        while True:
            self.feed(await link.recv(), link)

    async def _housekeeping(self) -> None:
        next_status = 0.0
        while True:
            now = time.monotonic()
            for reply in self.missions.poll(now):
                self.broadcast(reply)
            if now >= next_status:
                next_status = now + 1.0
                heartbeat = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                                              mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                                              mavlink.MAV_STATE_ACTIVE, 3)
                for link in self.gcs_links:
                    link.send(heartbeat)
                self.broadcast(self._mission_current())
            await asyncio.sleep(0.05)

    # ---- missions and parameters -----------------------------------------------------------------
    def _validate(self, mission):
        return mission_problems(self.app.profile, mission, self.app.odometry)

    def _mission_current(self):
        mission = self.app.mission
        total = len(mission.waypoints_ned_m) + (1 if mission.periodic else 0) if mission else 0
        return mission_current(self.app.current_seq, total, self.app.mission_state())

    def item_reached(self, seq: int) -> None:
        log.info("mission item %d reached", seq)
        self.broadcast(mavlink.MAVLink_mission_item_reached_message(seq))
        self.broadcast(self._mission_current())

    def phase_changed(self, phase) -> None:
        for msg in statustexts(mavlink.MAV_SEVERITY_INFO, f"companion: {phase.value}"):
            self.broadcast(msg)

    def integrity_changed(self, response, text: str) -> None:
        """The failsafe policy's changes (companion.policy), as STATUSTEXT: slowing down a warning, returning home,
        landing and handing over to the autopilot's hold critical."""
        severity = {"fly": mavlink.MAV_SEVERITY_INFO, "slow": mavlink.MAV_SEVERITY_WARNING,
                    "return": mavlink.MAV_SEVERITY_CRITICAL, "land": mavlink.MAV_SEVERITY_CRITICAL,
                    "hold": mavlink.MAV_SEVERITY_CRITICAL}[response.value]
        for msg in statustexts(severity, f"companion: {text}"):
            self.broadcast(msg)

    def _commit_param(self, profile, name: str, value: float) -> None:
        from companion.params import param_values
        store = self.app.store
        if store is not None:
            stored = store.load_params()
            stored[name] = param_values(profile)[name]
            store.save_params(stored)
        self.app.set_profile(profile)
        log.info("parameter %s = %g (applied at the next control cycle)", name, value)

    # ---- commands --------------------------------------------------------------------------------
    def _command(self, msg) -> list:
        cmd, p = msg.command, (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        app = self.app
        result, why = mavlink.MAV_RESULT_ACCEPTED, None
        if cmd == mavlink.MAV_CMD_MISSION_START:
            first = int(p[0]) if math.isfinite(p[0]) and p[0] > 0 else 0
            why = app.command(Action.START, seq=first)
        elif cmd == mavlink.MAV_CMD_DO_PAUSE_CONTINUE:
            if p[0] not in (0.0, 1.0):
                result, why = mavlink.MAV_RESULT_DENIED, f"param1 must be 0 (pause) or 1 (continue), got {p[0]:g}"
            else:
                why = app.command(Action.PAUSE if p[0] == 0.0 else Action.CONTINUE)
        elif cmd == mavlink.MAV_CMD_NAV_LAND:
            why = app.command(Action.LAND)
        elif cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            why = app.command(Action.RETURN)
        elif cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            speed = p[1]
            if speed == -1.0:
                pass
            elif speed == -2.0:
                if app.set_speed_cap(None):
                    log.info("speed: back to the envelope")
            elif math.isfinite(speed) and speed > 0.0:
                if app.set_speed_cap(speed):   # a repeated command changes nothing and says nothing
                    log.info("speed capped at %.2f m/s (the envelope still applies)", speed)
            else:
                result, why = mavlink.MAV_RESULT_DENIED, f"speed {speed:g} m/s must be > 0 (-1 no change, -2 default)"
        elif cmd == mavlink.MAV_CMD_DO_SET_MISSION_CURRENT:
            why = app.set_current(int(p[0]) if math.isfinite(p[0]) else -1)
            if why:
                result = mavlink.MAV_RESULT_DENIED
        else:
            result = mavlink.MAV_RESULT_UNSUPPORTED
        if why and result == mavlink.MAV_RESULT_ACCEPTED:
            result = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        self.commands_handled += 1
        name = mavlink.enums["MAV_CMD"][cmd].name if cmd in mavlink.enums["MAV_CMD"] else str(cmd)
        log.info("command %s from %d/%d: %s%s", name, msg.get_srcSystem(), msg.get_srcComponent(),
                 mavlink.enums["MAV_RESULT"][result].name, f" ({why})" if why else "")
        replies = [mavlink.MAVLink_command_ack_message(cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())]
        if why:
            replies += statustexts(mavlink.MAV_SEVERITY_WARNING, f"{name}: {why}")
        return replies

    def _position_target(self, msg) -> str | None:
        app = self.app
        if msg.coordinate_frame not in TARGET_FRAMES:
            return (f"frame {msg.coordinate_frame}: use 1 LOCAL_NED, 7 LOCAL_OFFSET_NED, 8 BODY_NED, "
                    "9 BODY_OFFSET_NED or 12 BODY_FRD")
        est = app.estimate()
        if est is None:
            return "no estimate yet"
        mask = msg.type_mask
        yaw = None if mask & IGNORE_YAW or not math.isfinite(msg.yaw) else float(msg.yaw)
        use_position, use_velocity = not mask & IGNORE_POSITION, not mask & IGNORE_VELOCITY
        if not (use_position or use_velocity):
            return "neither position nor velocity given (type_mask ignores both)"
        values = (msg.x, msg.y, msg.z) if use_position else (msg.vx, msg.vy, 0.0)
        if not all(math.isfinite(v) for v in values):
            return f"{'position' if use_position else 'velocity'} {values} is not finite"
        point, velocity = target_to_local(msg.coordinate_frame, values if use_position else None,
                                          None if use_position else values, est.position_ned_m, est.yaw_rad)
        if use_position:
            why = point_problem(app.profile, point, app.odometry)
            if why:
                return why[1]
            return app.command(Action.GOTO, point=point, yaw_rad=yaw)
        return app.command(Action.VELOCITY, velocity=velocity)


TARGET_FRAMES = (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_OFFSET_NED, mavlink.MAV_FRAME_BODY_NED,
                 mavlink.MAV_FRAME_BODY_OFFSET_NED, mavlink.MAV_FRAME_BODY_FRD)


def target_to_local(frame: int, position, velocity, here_ned_m, yaw_rad: float):
    """A SET_POSITION_TARGET_LOCAL_NED position or velocity in ``frame`` -> local NED (position, velocity).

    LOCAL_NED: as given. LOCAL_OFFSET_NED: position relative to the vehicle, NED axes. BODY_NED (8): position as
    LOCAL_NED, velocity in the vehicle's heading frame (x forward, y right). BODY_OFFSET_NED (9) and BODY_FRD
    (12): both relative to the vehicle in its heading frame. Horizontal axes turn with the yaw only: a
    multirotor's "forward" for a target is where it points, not where its tilt points; z stays down."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)

    def turn(v):
        return (c * v[0] - s * v[1], s * v[0] + c * v[1], v[2])

    body_axes = frame in (mavlink.MAV_FRAME_BODY_OFFSET_NED, mavlink.MAV_FRAME_BODY_FRD)
    relative = body_axes or frame == mavlink.MAV_FRAME_LOCAL_OFFSET_NED
    point = None
    if position is not None:
        offset = turn(position) if body_axes else tuple(position)
        point = tuple(float(a + b) for a, b in zip(here_ned_m, offset)) if relative else tuple(map(float, offset))
    vel = None
    if velocity is not None:
        vel = tuple(map(float, turn(velocity) if (body_axes or frame == mavlink.MAV_FRAME_BODY_NED) else velocity))
    return point, vel
