"""The MAVLink parameters (companion/params.py): names, validation by the profile's rules, the protocol."""

import math

import pytest

from companion.params import BY_NAME, PARAMS, ParamServer, param_values, with_param, with_params
from drivers.mavlink.conventions import mavlink
from profiles import load_profile

US = (1, 191)


def wire(msg, source=(255, 190)):
    return mavlink.MAVLink(None).decode(bytearray(msg.pack(mavlink.MAVLink(None, srcSystem=source[0],
                                                                            srcComponent=source[1]))))


@pytest.fixture
def server():
    state = {"profile": load_profile("ardrone2"), "commits": []}

    def commit(profile, name, value):
        state["commits"].append((name, value))
        state["profile"] = profile

    return ParamServer(lambda: state["profile"], commit), state


def test_every_name_fits_mavlink_and_maps_to_a_profile_key():
    assert all(len(p.name) <= 16 for p in PARAMS)  # PARAM_VALUE.param_id is char[16]
    values = param_values(load_profile("ardrone2"))
    assert set(values) == set(BY_NAME)
    env = load_profile("ardrone2").envelope
    assert values["V_AT_MAX"] == env.v_at_max_m_s and values["R_CONF"] == env.r_conf_m
    for name in ("V_CT_MAX", "V_AT_Z_MAX", "V_CT_Z_MAX", "V_STALL_TURN", "T_RV_MAX", "A_XY_MAX", "A_TURN_MAX"):
        assert name in values  # the paper's whole parameter set, plus a_turn_max


def test_list_and_read_by_name_and_index(server):
    srv, state = server
    listed = [wire(m, US) for m in srv.handle(wire(mavlink.MAVLink_param_request_list_message(*US)))]
    assert [m.param_index for m in listed] == list(range(len(PARAMS)))
    assert all(m.param_count == len(PARAMS) and m.param_type == mavlink.MAV_PARAM_TYPE_REAL32 for m in listed)
    by_name = wire(srv.handle(wire(mavlink.MAVLink_param_request_read_message(*US, b"R_CONF", -1)))[0], US)
    assert by_name.param_id == "R_CONF" and by_name.param_value == pytest.approx(state["profile"].envelope.r_conf_m)
    by_index = wire(srv.handle(wire(mavlink.MAVLink_param_request_read_message(*US, b"", 0)))[0], US)
    assert by_index.param_id == PARAMS[0].name
    assert srv.handle(wire(mavlink.MAVLink_param_request_read_message(*US, b"NOPE", -1))) == []


def test_a_valid_set_is_committed_and_answered_with_the_new_value(server):
    srv, state = server
    out = [wire(m, US) for m in srv.handle(wire(mavlink.MAVLink_param_set_message(*US, b"V_AT_MAX", 0.7, 9)))]
    assert [m.get_type() for m in out] == ["PARAM_VALUE"] and out[0].param_value == pytest.approx(0.7)
    assert state["commits"] == [("V_AT_MAX", pytest.approx(0.7))]
    assert state["profile"].envelope.v_at_max_m_s == pytest.approx(0.7, rel=1e-6)  # REAL32 on the wire


@pytest.mark.parametrize("name, value, reason", [
    ("V_AT_MAX", 25.0, "envelope.v_at_max_m_s: must be <= 20"),                    # the range
    ("V_AT_MAX", 5.0, "v_at_max_m_s + v_ct_max_m_s"),                              # the paper's sum rule
    ("R_CONF", 0.0, "envelope.r_conf_m: must be >= 0.01"),
    ("A_XY_MAX", 12.0, "more than the tilt limit allows"),                         # profile-level rule
    ("T_RV_MAX", math.nan, "not a finite number"),
])
def test_a_rejected_set_answers_the_unchanged_value_and_says_why(server, name, value, reason):
    srv, state = server
    before = param_values(state["profile"])[name]
    out = [wire(m, US) for m in srv.handle(wire(mavlink.MAVLink_param_set_message(*US, name.encode(), value, 9)))]
    assert out[-1].get_type() == "PARAM_VALUE" and out[-1].param_value == pytest.approx(before)
    text = "".join(m.text for m in out if m.get_type() == "STATUSTEXT")
    assert text.startswith(f"{name} ") and reason in text
    assert state["commits"] == []


def test_a_turn_max_zero_means_same_as_a_xy_max():
    profile = with_param(load_profile("ardrone2"), "A_TURN_MAX", 0.0)
    assert profile.envelope.a_turn_max_m_s2 is None and param_values(profile)["A_TURN_MAX"] == 0.0


def test_stored_values_are_applied_one_by_one_and_bad_ones_reported():
    profile, rejected = with_params(load_profile("ardrone2"), {"V_AT_MAX": 0.6, "V_CT_MAX": 99.0, "GONE": 1.0})
    assert profile.envelope.v_at_max_m_s == 0.6
    assert set(rejected) == {"V_CT_MAX", "GONE"} and "must be <= 20" in rejected["V_CT_MAX"]
