"""The companion's MAVLink parameters: the paper's configurable set and the envelope settings, each a
profile key under a MAVLink name of at most 16 characters (documented in docs/missions.md).

A set is validated with the profile's own rules (ranges and cross-field rules such as
v_at_max + v_ct_max <= v_xy_max): the whole profile is rebuilt with the new value by the same loader
that reads profile files, so a parameter can never hold a value a profile file could not.
``A_TURN_MAX = 0`` means "same as A_XY_MAX" (the profile's null).

The server side is sans-IO: ``ParamServer.handle(msg)`` returns the messages to send
(PARAM_VALUE, and a STATUSTEXT saying why a set was rejected).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from companion.config import ConfigError, from_mapping
from companion.config.schema import to_mapping
from drivers.mavlink.conventions import mavlink, statustexts


@dataclass(frozen=True, slots=True)
class Param:
    name: str      # MAVLink param_id, <= 16 characters
    key: str       # profile key path (file units)
    doc: str


PARAMS: tuple[Param, ...] = (
    Param("V_AT_MAX", "envelope.v_at_max_m_s", "along-track speed saturation v_at_max, m/s"),
    Param("V_CT_MAX", "envelope.v_ct_max_m_s", "cross-track speed saturation v_ct_max, m/s"),
    Param("V_XY_MAX", "envelope.v_xy_max_m_s", "horizontal speed reference limit (>= V_AT_MAX + V_CT_MAX), m/s"),
    Param("V_AT_Z_MAX", "envelope.v_at_z_max_m_s", "along-track vertical speed saturation, m/s"),
    Param("V_CT_Z_MAX", "envelope.v_ct_z_max_m_s", "cross-track vertical speed saturation, m/s"),
    Param("V_Z_MAX", "envelope.v_z_max_m_s", "vertical speed command limit (>= V_AT_Z_MAX + V_CT_Z_MAX), m/s"),
    Param("R_CONF", "envelope.r_conf_m", "R_conf: turn clearance and waypoint merge distance, m"),
    Param("V_STALL_TURN", "envelope.v_stall_turn_m_s", "speed at a stall turn, m/s"),
    Param("T_RV_MAX", "envelope.t_rv_max_s", "speed-loop 95 % response time (the planner brakes its lag early), s"),
    Param("A_XY_MAX", "envelope.a_xy_max_m_s2", "along-track acceleration limit, m/s^2"),
    Param("A_TURN_MAX", "envelope.a_turn_max_m_s2", "centripetal acceleration limit in turns, m/s^2 (0 = A_XY_MAX)"),
    Param("FLOW_MARGIN", "flow.envelope_margin_norm", "fraction of the flow's measurable speed to fly at, 0..1"),
    Param("FLOW_LOWQ", "flow.low_quality_norm", "flow quality below which the flow counts as poor, 0..1"),
    Param("FLOW_LOWQ_SPD", "flow.low_quality_speed_m_s", "speed limit while the flow is poor, m/s"),
    Param("FLOW_MIN_H", "flow.min_height_m", "lowest height of the flow's altitude band, m"),
    Param("FLOW_MAX_H", "flow.max_height_m", "highest height of the flow's altitude band, m"),
    Param("FLOW_LOST_LAND", "flow.lost_land_after_s", "no good flow for this long: land, s"),
    Param("FENCE_RADIUS", "geofence.radius_m", "geofence radius around the origin, m"),
    Param("FENCE_ALT_MAX", "geofence.max_altitude_m", "geofence ceiling, m"),
    Param("FENCE_ALT_MIN", "geofence.min_altitude_m", "geofence floor: lowest waypoint or position target, m"),
)
BY_NAME = {p.name: p for p in PARAMS}
NULL_AS_ZERO = {"A_TURN_MAX"}
assert all(len(p.name) <= 16 for p in PARAMS)


def _get(mapping: dict, key: str):
    for part in key.split("."):
        mapping = mapping[part]
    return mapping


def _set(mapping: dict, key: str, value) -> None:
    *parents, last = key.split(".")
    for part in parents:
        mapping = mapping[part]
    mapping[last] = value


def param_values(profile) -> dict[str, float]:
    data = to_mapping(profile)
    out = {}
    for p in PARAMS:
        value = _get(data, p.key)
        out[p.name] = 0.0 if value is None else float(value)
    return out


def with_param(profile, name: str, value: float):
    """The profile with parameter ``name`` set to ``value``; raises KeyError for an unknown name and
    ConfigError (naming the key and the rule) for a value the profile's rules reject."""
    param = BY_NAME[name]
    data = to_mapping(profile)
    if not math.isfinite(value):
        from companion.config import Problem
        raise ConfigError(f"parameter {name}", [Problem(param.key, f"{value} is not a finite number")])
    _set(data, param.key, None if (name in NULL_AS_ZERO and value == 0.0) else float(value))
    return from_mapping(type(profile), data, f"parameter {name}")


def with_params(profile, values: dict[str, float]):
    """Apply stored parameters one by one; returns (profile, {name: reason} for those rejected)."""
    rejected = {}
    for name, value in values.items():
        try:
            profile = with_param(profile, name, float(value))
        except KeyError:
            rejected[name] = "unknown parameter"
        except ConfigError as exc:
            rejected[name] = "; ".join(p.message for p in exc.problems)
    return profile, rejected


def _name(param_id) -> str:
    text = param_id if isinstance(param_id, str) else param_id.decode(errors="replace")
    return text.rstrip("\x00")


class ParamServer:
    """PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET against the profile returned by ``get_profile``;
    an accepted set calls ``commit(new_profile, name, value)`` (which persists and applies it) before the
    PARAM_VALUE answer goes out, so the answer is only the new value once it is in force."""

    def __init__(self, get_profile: Callable, commit: Callable):
        self.get_profile, self.commit = get_profile, commit

    def _value(self, name: str, values: dict[str, float]):
        index = next(i for i, p in enumerate(PARAMS) if p.name == name)
        return mavlink.MAVLink_param_value_message(name.encode(), values[name], mavlink.MAV_PARAM_TYPE_REAL32,
                                                   len(PARAMS), index)

    def handle(self, msg) -> list:
        kind = msg.get_type()
        values = param_values(self.get_profile())
        if kind == "PARAM_REQUEST_LIST":
            return [self._value(p.name, values) for p in PARAMS]
        if kind == "PARAM_REQUEST_READ":
            name = _name(msg.param_id)
            if msg.param_index >= 0 and not name:
                name = PARAMS[msg.param_index].name if msg.param_index < len(PARAMS) else ""
            elif 0 <= msg.param_index < len(PARAMS) and name not in BY_NAME:
                name = PARAMS[msg.param_index].name
            return [self._value(name, values)] if name in BY_NAME else []
        if kind == "PARAM_SET":
            name = _name(msg.param_id)
            if name not in BY_NAME:
                return statustexts(mavlink.MAV_SEVERITY_WARNING, f"param {name}: unknown parameter")
            value = float(msg.param_value)
            try:
                profile = with_param(self.get_profile(), name, value)
            except ConfigError as exc:
                why = "; ".join(f"{p.path}: {p.message}" if p.path else p.message for p in exc.problems)
                return statustexts(mavlink.MAV_SEVERITY_WARNING, f"{name} {value:g} rejected: {why}") + \
                    [self._value(name, values)]
            try:
                self.commit(profile, name, value)
            except OSError as exc:
                return statustexts(mavlink.MAV_SEVERITY_ERROR, f"{name} not stored: {exc}") + \
                    [self._value(name, values)]
            return [self._value(name, param_values(profile))]
        return []

