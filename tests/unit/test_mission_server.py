"""The mission protocol server (companion/mission/server.py), message by message. Every message crosses
real MAVLink 2 bytes (packed by one pymavlink instance, parsed by another) in both directions."""

import math

import numpy as np

import pytest

from companion.mission.items import mission_to_items
from companion.mission.limits import mission_problems
from companion.mission.mission_file import load_mission
from companion.mission.server import MissionServer
from drivers.mavlink.conventions import mavlink
from profiles import load_profile

GCS = (255, 190)
OTHER = (254, 190)
US = (1, 191)


class Wire:
    """Pack as one system, parse as another: what the server and the client see is what a socket carries."""

    def __init__(self):
        self.senders = {}
        self.parser = mavlink.MAVLink(None)

    def __call__(self, msg, source=GCS):
        sender = self.senders.setdefault(source, mavlink.MAVLink(None, srcSystem=source[0], srcComponent=source[1]))
        return self.parser.decode(bytearray(msg.pack(sender)))

    def replies(self, messages):
        return [self(m, US) for m in messages]


@pytest.fixture
def setup():
    profile = load_profile("sitl-quad")
    state = {"mission": load_mission("square"), "accepted": []}

    def accept(mission):
        if state.get("fail_store"):
            raise OSError("disk full")
        state["accepted"].append(mission)
        state["mission"] = mission

    server = MissionServer(lambda: state["mission"], accept, lambda m: mission_problems(profile, m, "vehicle"))
    return server, state, Wire()


def item_int(seq, x, y, z, frame=1, command=16, target=US, scale=1e4, p=(0, 0, 0, 0)):
    return mavlink.MAVLink_mission_item_int_message(*target, seq, frame, command, int(seq == 0), 1, *p,
                                                    int(round(x * scale)), int(round(y * scale)), z, 0)


def kinds(messages):
    return [m.get_type() for m in messages]


HEXAGON = [(0.0, 0.0, -2.0), (4.0, 0.0, -2.0), (6.0, 3.0, -2.5), (4.0, 6.0, -2.0), (0.0, 6.0, -2.0)]


def upload(server, wire, points, now=0.0, source=GCS, scale=1e4):
    out = wire.replies(server.handle(wire(mavlink.MAVLink_mission_count_message(*US, len(points), 0), source), now))
    for seq, p in enumerate(points):
        assert kinds(out)[0] == "MISSION_REQUEST_INT" and out[0].seq == seq, out
        assert (out[0].target_system, out[0].target_component) == source
        out = wire.replies(server.handle(wire(item_int(seq, *p, scale=scale), source), now))
    return out


def test_a_complete_upload_is_accepted_and_scaled_by_1e4(setup):
    server, state, wire = setup
    out = upload(server, wire, HEXAGON)
    assert kinds(out) == ["MISSION_ACK"] and out[0].type == mavlink.MAV_MISSION_ACCEPTED
    assert state["mission"].waypoints_ned_m == tuple(HEXAGON)  # 1e4 scaling: 0.1 mm resolution, exact here
    assert not state["mission"].periodic


def test_float_items_are_accepted_unscaled(setup):
    server, state, wire = setup
    server.handle(wire(mavlink.MAVLink_mission_count_message(*US, 2, 0)), 0.0)
    for seq, p in enumerate(HEXAGON[:2]):
        out = server.handle(wire(mavlink.MAVLink_mission_item_message(*US, seq, 1, 16, 0, 1, 0, 0, 0, 0, *p, 0)), 0.0)
    assert wire.replies(out)[0].type == mavlink.MAV_MISSION_ACCEPTED
    assert state["mission"].waypoints_ned_m == tuple(HEXAGON[:2])


def test_a_dropped_item_is_requested_again_and_the_upload_completes(setup):
    server, state, wire = setup
    server.handle(wire(mavlink.MAVLink_mission_count_message(*US, 3, 0)), 0.0)
    server.handle(wire(item_int(0, *HEXAGON[0])), 0.0)          # -> request 1
    assert server.poll(0.3) == []                                # within the 0.5 s item timeout
    again = wire.replies(server.poll(0.6))                       # item 1 was lost on the way
    assert kinds(again) == ["MISSION_REQUEST_INT"] and again[0].seq == 1
    server.handle(wire(item_int(1, *HEXAGON[1])), 0.7)
    out = wire.replies(server.handle(wire(item_int(2, *HEXAGON[2])), 0.7))
    assert out[0].type == mavlink.MAV_MISSION_ACCEPTED and len(state["mission"].waypoints_ned_m) == 3


def test_after_two_unanswered_int_requests_the_float_request_is_tried(setup):
    server, _, wire = setup
    first = wire.replies(server.handle(wire(mavlink.MAVLink_mission_count_message(*US, 2, 0)), 0.0))
    assert kinds(first) == ["MISSION_REQUEST_INT"]
    assert kinds(wire.replies(server.poll(0.6))) == ["MISSION_REQUEST_INT"]
    assert kinds(wire.replies(server.poll(1.2))) == ["MISSION_REQUEST"]  # a float-only client (old MAVProxy)


def test_a_client_that_vanishes_mid_upload_times_out_and_the_old_mission_stays(setup):
    server, state, wire = setup
    old = state["mission"]
    server.handle(wire(mavlink.MAVLink_mission_count_message(*US, 4, 0)), 0.0)
    server.handle(wire(item_int(0, *HEXAGON[0])), 0.0)
    t, sent = 0.0, []
    while server.upload is not None and t < 10.0:
        t += 0.1
        sent += wire.replies(server.poll(t))
    # 5 retries: after the first request and one retry as MISSION_REQUEST_INT, the float MISSION_REQUEST
    assert kinds(sent) == ["MISSION_REQUEST_INT"] + ["MISSION_REQUEST"] * 4 + ["MISSION_ACK"]
    assert sent[-1].type == mavlink.MAV_MISSION_OPERATION_CANCELLED
    assert t == pytest.approx(3.0, abs=0.11)  # 6 item timeouts of 0.5 s
    assert state["mission"] is old and state["accepted"] == []
    assert "timed out at item 1 of 4" in server.last_outcome


def test_out_of_order_items_are_dropped_and_duplicates_ignored(setup):
    server, state, wire = setup
    server.handle(wire(mavlink.MAVLink_mission_count_message(*US, 3, 0)), 0.0)
    server.handle(wire(item_int(0, *HEXAGON[0])), 0.0)
    out = wire.replies(server.handle(wire(item_int(2, *HEXAGON[2])), 0.0))
    assert kinds(out) == ["MISSION_REQUEST_INT"] and out[0].seq == 1
    assert server.handle(wire(item_int(0, *HEXAGON[0])), 0.0) == []
    server.handle(wire(item_int(1, *HEXAGON[1])), 0.0)
    out = wire.replies(server.handle(wire(item_int(2, *HEXAGON[2])), 0.0))
    assert out[0].type == mavlink.MAV_MISSION_ACCEPTED


@pytest.mark.parametrize("item, result, reason", [
    (mavlink.MAVLink_mission_item_message(*US, 1, 1, 16, 0, 1, 0, 0, 0, 0, math.nan, 0, -2, 0),  # float items carry NaN
     mavlink.MAV_MISSION_INVALID_PARAM5_X, "item 1: x = nan is not a finite"),
    (item_int(1, 1, 1, math.inf), mavlink.MAV_MISSION_INVALID_PARAM7, "item 1: z = inf is not a finite"),
    (item_int(1, 47.39, 8.54, 20, frame=3, scale=1e7), mavlink.MAV_MISSION_UNSUPPORTED_FRAME,
     "item 1: global frame 3 needs GPS"),
    (item_int(1, 0, 0, -2, command=21), mavlink.MAV_MISSION_UNSUPPORTED, "item 1: unsupported command 21"),
])
def test_an_invalid_item_rejects_the_whole_upload_with_the_reason(setup, item, result, reason):
    server, state, wire = setup
    old = state["mission"]
    server.handle(wire(mavlink.MAVLink_mission_count_message(*US, 3, 0)), 0.0)
    server.handle(wire(item_int(0, *HEXAGON[0])), 0.0)
    out = wire.replies(server.handle(wire(item), 0.0))
    assert kinds(out)[0] == "MISSION_ACK" and out[0].type == result
    text = "".join(m.text for m in out[1:])
    assert text.startswith("mission rejected: ") and reason in text
    assert state["mission"] is old and server.upload is None
    assert server.handle(wire(item_int(2, *HEXAGON[2])), 0.0) == []  # the transfer is over: no stray ACK


def test_a_mission_outside_the_geofence_is_rejected_and_mavproxy_scaling_gets_a_hint(setup):
    server, state, wire = setup
    old = state["mission"]
    out = upload(server, wire, [(0, 0, -2), (60, 0, -2)])
    assert out[0].type == mavlink.MAV_MISSION_INVALID_PARAM5_X
    assert "item 1: 60.0 m from the origin is outside the geofence" in "".join(m.text for m in out[1:])
    # MAVProxy sends local x, y * 1e7: 5 m arrives as 5000 m at the spec's 1e4
    out = upload(server, wire, [(0, 0, -2), (5, 0, -2)], scale=1e7)
    text = "".join(m.text for m in out[1:])
    assert "5000.0 m from the origin" in text and "--local-int-scale 1e7" in text
    assert state["mission"] is old


def test_with_legacy_scaling_mavproxy_style_items_are_metres(setup):
    server, state, wire = setup
    server.int_scale = 1e7
    out = upload(server, wire, HEXAGON, scale=1e7)
    assert out[0].type == mavlink.MAV_MISSION_ACCEPTED
    assert np.allclose(state["mission"].waypoints_ned_m, HEXAGON)


def test_an_upload_that_cannot_be_stored_keeps_the_old_mission(setup):
    server, state, wire = setup
    old, state["fail_store"] = state["mission"], True
    out = upload(server, wire, HEXAGON)
    assert out[0].type == mavlink.MAV_MISSION_ERROR and "disk full" in "".join(m.text for m in out[1:])
    assert state["mission"] is old


def test_a_second_client_is_denied_while_an_upload_runs(setup):
    server, _, wire = setup
    server.handle(wire(mavlink.MAVLink_mission_count_message(*US, 3, 0)), 0.0)
    out = wire.replies(server.handle(wire(mavlink.MAVLink_mission_count_message(*US, 2, 0), OTHER), 0.0))
    assert out[0].type == mavlink.MAV_MISSION_DENIED and (out[0].target_system, out[0].target_component) == OTHER
    assert server.upload.client == GCS


def test_download_answers_int_and_float_requests_and_periodic_ends_with_do_jump(setup):
    server, state, wire = setup
    square = state["mission"]
    count = wire.replies(server.handle(wire(mavlink.MAVLink_mission_request_list_message(*US, 0)), 0.0))[0]
    assert count.get_type() == "MISSION_COUNT" and count.count == len(square.waypoints_ned_m) + 1
    one = wire.replies(server.handle(wire(mavlink.MAVLink_mission_request_int_message(*US, 1, 0)), 0.0))[0]
    assert (one.get_type(), one.frame, one.command) == ("MISSION_ITEM_INT", 1, 16)
    assert (one.x, one.y, one.z) == (round(square.waypoints_ned_m[1][0] * 1e4), round(square.waypoints_ned_m[1][1] * 1e4),
                                     pytest.approx(square.waypoints_ned_m[1][2]))
    flt = wire.replies(server.handle(wire(mavlink.MAVLink_mission_request_message(*US, 1, 0)), 0.0))[0]
    assert flt.get_type() == "MISSION_ITEM" and (flt.x, flt.y) == pytest.approx(square.waypoints_ned_m[1][:2])
    jump = wire.replies(server.handle(wire(mavlink.MAVLink_mission_request_int_message(*US, 4, 0)), 0.0))[0]
    assert (jump.command, jump.param1, jump.param2) == (177, 0, 2)  # back to item 0, twice more: 3 laps
    bad = wire.replies(server.handle(wire(mavlink.MAVLink_mission_request_int_message(*US, 9, 0)), 0.0))[0]
    assert bad.get_type() == "MISSION_ACK" and bad.type == mavlink.MAV_MISSION_INVALID_SEQUENCE


def test_uploading_what_was_downloaded_gives_the_same_mission(setup):
    server, state, wire = setup
    square = state["mission"]
    items = mission_to_items(square)
    out = wire.replies(server.handle(wire(mavlink.MAVLink_mission_count_message(*US, len(items), 0)), 0.0))
    for item in items:
        assert out[0].seq == item.seq
        msg = mavlink.MAVLink_mission_item_int_message(*US, item.seq, item.frame, item.command, item.current, 1,
                                                       *item.params, int(round(item.x * 1e4)), int(round(item.y * 1e4)),
                                                       item.z, 0)
        out = wire.replies(server.handle(wire(msg), 0.0))
    assert out[0].type == mavlink.MAV_MISSION_ACCEPTED
    back = state["mission"]
    assert (back.periodic, back.laps) == (True, 3)
    assert np.allclose(back.waypoints_ned_m, square.waypoints_ned_m)


def test_clear_and_other_mission_types(setup):
    server, state, wire = setup
    out = wire.replies(server.handle(wire(mavlink.MAVLink_mission_clear_all_message(*US, 0)), 0.0))
    assert out[0].type == mavlink.MAV_MISSION_ACCEPTED and state["mission"] is None
    count = wire.replies(server.handle(wire(mavlink.MAVLink_mission_request_list_message(*US, 0)), 0.0))[0]
    assert count.count == 0
    fence = wire.replies(server.handle(wire(mavlink.MAVLink_mission_count_message(*US, 4, 1)), 0.0))[0]
    assert fence.type == mavlink.MAV_MISSION_UNSUPPORTED and fence.mission_type == 1  # no fence uploads


def test_a_partial_update_is_refused_whole_missions_only(setup):
    server, state, wire = setup
    old = state["mission"]
    out = wire.replies(server.handle(wire(mavlink.MAVLink_mission_write_partial_list_message(*US, 1, 2, 0)), 0.0))
    assert out[0].type == mavlink.MAV_MISSION_UNSUPPORTED and "upload the whole mission" in out[1].text + out[2].text
    assert state["mission"] is old


def test_targets_below_the_geofence_floor_or_above_its_ceiling_are_refused():
    from companion.mission.limits import RESULT_Z, point_problem
    from profiles import load_profile
    profile = load_profile("sitl-quad")
    assert point_problem(profile, (2.0, 1.0, -2.5), "vehicle") is None
    code, why = point_problem(profile, (2.0, 1.0, 5.0), "vehicle")      # z is down: 5 m under the ground
    assert code == RESULT_Z and "below the geofence floor" in why and "min_altitude_m = 0.3" in why
    assert point_problem(profile, (0.0, 0.0, -0.1), "vehicle")[0] == RESULT_Z
    assert "above the geofence" in point_problem(profile, (0.0, 0.0, -11.0), "vehicle")[1]
