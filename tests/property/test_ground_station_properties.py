"""Property tests of the ground-station inputs. The mission server: whatever two clients send, in any order,
with any values and any delays, it never raises, and the mission in force changes only with an ACCEPTED
answer, to a mission that is valid for the profile. Parameters: any value either gives a profile a file
could hold, or a ConfigError saying why."""

import math

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from companion.mission.limits import mission_problems
from companion.mission.mission_file import load_mission
from companion.mission.server import MissionServer
from companion.params import PARAMS, param_values, with_param
from drivers.mavlink.conventions import mavlink
from profiles import load_profile

PROFILE = load_profile("sitl-quad")
US = (1, 191)
value = st.one_of(st.floats(-100, 100), st.just(math.nan), st.just(math.inf), st.floats(-1e6, 1e6))
seq = st.integers(0, 6)
frame = st.sampled_from([1, 1, 1, 4, 7, 2, 3, 0])
command = st.sampled_from([16, 16, 16, 177, 21, 20])


def _item(s, f, c, x, y, z, as_int):
    if as_int and not (math.isfinite(x) and math.isfinite(y)):
        as_int = False
    if as_int:
        return mavlink.MAVLink_mission_item_int_message(*US, s, f, c, 0, 1, 0, -1 if c == 177 else 0, 0, 0,
                                                        max(-2**31, min(2**31 - 1, int(x * 1e4))),
                                                        max(-2**31, min(2**31 - 1, int(y * 1e4))), z, 0)
    return mavlink.MAVLink_mission_item_message(*US, s, f, c, 0, 1, 0, -1 if c == 177 else 0, 0, 0, x, y, z, 0)


operation = st.one_of(
    st.tuples(st.just("count"), st.integers(0, 6), st.integers(0, 1)),
    st.tuples(st.just("item"), st.tuples(seq, frame, command, value, value, value, st.booleans()), st.integers(0, 1)),
    st.tuples(st.just("poll"), st.floats(0.0, 2.0), st.just(0)),
    st.tuples(st.just("ack"), st.integers(0, 15), st.integers(0, 1)),
    st.tuples(st.just("list"), st.just(0), st.integers(0, 1)),
    st.tuples(st.just("request"), seq, st.integers(0, 1)),
    st.tuples(st.just("clear"), st.just(0), st.integers(0, 1)),
)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(operation, max_size=40))
def test_the_mission_changes_only_on_an_accepted_upload_to_a_valid_mission(ops):
    state = {"mission": load_mission("square")}
    server = MissionServer(lambda: state["mission"], lambda m: state.update(mission=m),
                           lambda m: mission_problems(PROFILE, m, "vehicle"))
    sender = {k: mavlink.MAVLink(None, srcSystem=255 - k, srcComponent=190) for k in (0, 1)}
    parser = mavlink.MAVLink(None)
    now = 0.0
    for kind, arg, client in ops:
        if kind == "count":
            msg = mavlink.MAVLink_mission_count_message(*US, arg, 0)
        elif kind == "item":
            msg = _item(*arg)
        elif kind == "ack":
            msg = mavlink.MAVLink_mission_ack_message(*US, arg, 0)
        elif kind == "list":
            msg = mavlink.MAVLink_mission_request_list_message(*US, 0)
        elif kind == "request":
            msg = mavlink.MAVLink_mission_request_int_message(*US, arg, 0)
        elif kind == "clear":
            msg = mavlink.MAVLink_mission_clear_all_message(*US, 0)
        before = state["mission"]
        if kind == "poll":
            now += arg
            replies = server.poll(now)
        else:
            replies = server.handle(parser.decode(bytearray(msg.pack(sender[client]))), now)
        accepted = any(r.get_type() == "MISSION_ACK" and r.type == mavlink.MAV_MISSION_ACCEPTED for r in replies)
        if state["mission"] is not before:
            assert accepted, (kind, replies)
            if state["mission"] is not None:
                assert mission_problems(PROFILE, state["mission"], "vehicle") == []
                assert all(all(math.isfinite(v) for v in p) for p in state["mission"].waypoints_ned_m)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from([p.name for p in PARAMS]),
       st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-50, 50)))
def test_a_parameter_set_either_gives_a_valid_profile_or_a_config_error(name, value):
    from companion.config import ConfigError, from_mapping
    from companion.config.schema import to_mapping
    try:
        profile = with_param(PROFILE, name, value)
    except ConfigError as exc:
        assert exc.problems  # says why
        return
    assert from_mapping(type(profile), to_mapping(profile), "again") == profile  # what a file could hold
    assert math.isclose(param_values(profile)[name], value, abs_tol=1e-12)  # and it reads back as set
