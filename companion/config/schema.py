"""A small typed schema for configuration dataclasses.

Each configuration section is a frozen dataclass whose numeric fields are declared with
:func:`spec` (unit, range, description). :func:`from_mapping` turns plain YAML data into the
dataclass, checking types, ranges, unknown keys and each class's cross-field ``problems()`` rule,
and reports every problem with its key path and line.

Angles: a field named ``*_rad`` (or ``*_rad_s``) is written in files as ``*_deg`` (``*_deg_s``)
and converted here, the one place where file degrees become internal radians. Its range in
:func:`spec` is given in the file's unit (degrees).
"""

from __future__ import annotations

import dataclasses
import difflib
import enum
import math
import types
import typing
from typing import Any

from companion.config.errors import ConfigError, Problem
from companion.config.yamlio import LineMap, join_path
from companion.units import deg_to_rad, rad_to_deg

_RAD_SUFFIXES = (("_rad_s", "_deg_s"), ("_rad", "_deg"))


def spec(default: Any = dataclasses.MISSING, *, unit: str = "", minimum: float | None = None,
         maximum: float | None = None, exclusive_minimum: bool = False, doc: str = "") -> Any:
    """Declare a configuration field: default, unit (as written in the file), range and description."""
    metadata = {"unit": unit, "minimum": minimum, "maximum": maximum,
                "exclusive_minimum": exclusive_minimum, "doc": doc}
    if isinstance(default, (list, dict)):
        raise TypeError("mutable defaults are not allowed; use a tuple")
    if dataclasses.is_dataclass(default):
        return dataclasses.field(default_factory=lambda: default, metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def file_key(field_name: str) -> str:
    """The key under which an internal field is written in files (radians are written as degrees)."""
    for internal, external in _RAD_SUFFIXES:
        if field_name.endswith(internal):
            return field_name[: -len(internal)] + external
    return field_name


def _is_angle(field_name: str) -> bool:
    return any(field_name.endswith(internal) for internal, _ in _RAD_SUFFIXES)


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


class _Loader:
    def __init__(self, source: str, lines: LineMap):
        self.source = source
        self.lines = lines
        self.problems: list[Problem] = []

    def problem(self, path: str, message: str) -> None:
        line = self.lines.get(path)
        if line is None:  # a missing key: point at its parent mapping
            parent = path.rsplit(".", 1)[0] if "." in path else ""
            line = self.lines.get(parent)
        self.problems.append(Problem(path, message, line))

    def value(self, tp: Any, raw: Any, path: str, meta: dict[str, Any], angle: bool) -> Any:
        origin = typing.get_origin(tp)
        if origin in (typing.Union, types.UnionType):
            args = [a for a in typing.get_args(tp) if a is not type(None)]
            if raw is None:
                return None
            if len(args) != 1:
                raise TypeError(f"unsupported union {tp}")
            return self.value(args[0], raw, path, meta, angle)
        if dataclasses.is_dataclass(tp):
            if not isinstance(raw, dict):
                self.problem(path, f"expected a mapping (section {tp.__name__}), got {type(raw).__name__}")
                return dataclasses.MISSING
            return self.dataclass(tp, raw, path)
        if origin is tuple:
            args = typing.get_args(tp)
            if not isinstance(raw, list):
                self.problem(path, f"expected a list, got {type(raw).__name__}")
                return dataclasses.MISSING
            if (not angle and all(a is float for a in args) and len(raw) == len(args) and not meta.get("unit")
                    and meta.get("minimum") is None and meta.get("maximum") is None
                    and all(type(x) in (int, float) and math.isfinite(x) for x in raw)):
                return tuple(float(x) for x in raw)  # a plain point (a waypoint): what the item-by-item checks give
            if len(args) == 2 and args[1] is Ellipsis:
                items = [self.value(args[0], item, join_path(path, i), meta, angle) for i, item in enumerate(raw)]
            else:
                if len(raw) != len(args):
                    self.problem(path, f"expected {len(args)} items, got {len(raw)}")
                    return dataclasses.MISSING
                items = [self.value(a, item, join_path(path, i), meta, angle) for i, (a, item) in enumerate(zip(args, raw))]
            if any(item is dataclasses.MISSING for item in items):
                return dataclasses.MISSING
            return tuple(items)
        if isinstance(tp, type) and issubclass(tp, enum.Enum):
            choices = [m.value for m in tp]
            if raw not in choices:
                self.problem(path, f"expected one of {', '.join(map(str, choices))}; got {raw!r}")
                return dataclasses.MISSING
            return tp(raw)
        if tp is bool:
            if not isinstance(raw, bool):
                self.problem(path, f"expected true or false, got {raw!r}")
                return dataclasses.MISSING
            return raw
        if tp is str:
            if not isinstance(raw, str):
                self.problem(path, f"expected text, got {raw!r}")
                return dataclasses.MISSING
            return raw
        if tp in (float, int):
            if isinstance(raw, bool) or not isinstance(raw, (int, float)):
                self.problem(path, f"expected a number, got {raw!r}")
                return dataclasses.MISSING
            if tp is int and not isinstance(raw, int):
                self.problem(path, f"expected an integer, got {raw!r}")
                return dataclasses.MISSING
            if not math.isfinite(raw):
                self.problem(path, f"must be finite, got {raw!r}")
                return dataclasses.MISSING
            unit = f" {meta.get('unit')}" if meta.get("unit") else ""
            low, high = meta.get("minimum"), meta.get("maximum")
            if low is not None and (raw < low or (meta.get("exclusive_minimum") and raw == low)):
                relation = ">" if meta.get("exclusive_minimum") else ">="
                self.problem(path, f"must be {relation} {low}{unit}, got {raw}")
                return dataclasses.MISSING
            if high is not None and raw > high:
                self.problem(path, f"must be <= {high}{unit}, got {raw}")
                return dataclasses.MISSING
            value = deg_to_rad(float(raw)) if angle else raw
            return float(value) if tp is float else value
        raise TypeError(f"unsupported field type {tp!r} at {path}")

    def dataclass(self, cls: type, raw: dict[str, Any], path: str) -> Any:
        hints = typing.get_type_hints(cls)
        fields = {file_key(f.name): f for f in dataclasses.fields(cls) if f.init}
        for key in raw:
            if key not in fields:
                close = difflib.get_close_matches(key, list(fields), n=1)
                hint = f"; did you mean '{close[0]}'?" if close else f"; known keys: {', '.join(sorted(fields))}"
                self.problem(join_path(path, key), f"unknown key{hint}")
        values: dict[str, Any] = {}
        before = len(self.problems)
        for key, field in fields.items():
            key_path = join_path(path, key)
            if key not in raw:
                if field.default is dataclasses.MISSING and field.default_factory is dataclasses.MISSING:
                    self.problem(key_path, f"missing required key ({field.metadata.get('doc') or _type_name(hints[field.name])})")
                continue
            value = self.value(hints[field.name], raw[key], key_path, dict(field.metadata), _is_angle(field.name))
            if value is not dataclasses.MISSING:
                values[field.name] = value
        if len(self.problems) > before:
            return dataclasses.MISSING
        instance = cls(**values)
        rule = getattr(instance, "problems", None)
        if rule is not None:
            for rel_key, message in rule():
                self.problem(join_path(path, rel_key), message)
            if len(self.problems) > before:
                return dataclasses.MISSING
        return instance


def from_mapping(cls: type, data: Any, source: str, lines: LineMap | None = None) -> Any:
    """Build and validate the dataclass ``cls`` from plain data; raise ConfigError listing every problem."""
    loader = _Loader(source, lines or {})
    if not isinstance(data, dict):
        raise ConfigError(source, [Problem("", f"expected a mapping at the top level, got {type(data).__name__}", 1)])
    result = loader.dataclass(cls, data, "")
    if loader.problems:
        raise ConfigError(source, loader.problems)
    return result


def to_mapping(instance: Any) -> dict[str, Any]:
    """Inverse of :func:`from_mapping`: plain data in file units (degrees), ready for YAML."""
    result: dict[str, Any] = {}
    for field in dataclasses.fields(instance):
        value = getattr(instance, field.name)
        result[file_key(field.name)] = _plain(value, _is_angle(field.name))
    return result


def _plain(value: Any, angle: bool) -> Any:
    if dataclasses.is_dataclass(value):
        return to_mapping(value)
    if isinstance(value, tuple):
        return [_plain(v, angle) for v in value]
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, float) and angle:
        return round(rad_to_deg(value), 9)  # 75.00000000000001 -> 75.0 in written files
    return value


def describe(cls: type, prefix: str = "") -> list[tuple[str, str, str, str, str]]:
    """Rows (key, unit, range, default, description) for documentation and ``--help`` tables."""
    rows = []
    hints = typing.get_type_hints(cls)
    for field in dataclasses.fields(cls):
        key = join_path(prefix, file_key(field.name))
        tp = hints[field.name]
        inner = [a for a in typing.get_args(tp) if a is not type(None)] or [tp]
        if dataclasses.is_dataclass(inner[0]):
            rows.extend(describe(inner[0], key))
            continue
        meta = field.metadata
        low, high = meta.get("minimum"), meta.get("maximum")
        bounds = f"{'>' if meta.get('exclusive_minimum') else '>='} {low}" if low is not None else ""
        if high is not None:
            bounds = f"{bounds}, <= {high}" if bounds else f"<= {high}"
        if field.default is not dataclasses.MISSING:
            default = _plain(field.default, _is_angle(field.name))
            default_text = "required" if default is dataclasses.MISSING else repr(default)
        else:
            default_text = "required"
        rows.append((key, meta.get("unit", ""), bounds, default_text, meta.get("doc", "")))
    return rows
