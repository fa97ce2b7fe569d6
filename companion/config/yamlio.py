"""YAML reading that remembers where each value came from.

PyYAML's ``safe_load`` forgets line numbers and silently keeps the last of duplicate keys. Here the
document is composed into nodes, converted to plain Python values by hand, and every key path
(``envelope.v_at_max_m_s``, ``waypoints[2][1]``) is mapped to its 1-based line so that validation
errors can point at the line. Duplicate keys are an error.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from companion.config.errors import ConfigError, Problem

LineMap = dict[str, int]

# libyaml's parser where PyYAML was built with it (its wheels are): the same nodes and marks, about ten times
# faster on a 10,000-waypoint mission; the pure-Python one otherwise.
_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def join_path(parent: str, key: str | int) -> str:
    """Key path notation used in every error message."""
    if isinstance(key, int):
        return f"{parent}[{key}]"
    return f"{parent}.{key}" if parent else str(key)


def _convert(node: yaml.Node, path: str, lines: LineMap, constructor: yaml.constructor.SafeConstructor,
             source: str) -> Any:
    lines[path] = node.start_mark.line + 1
    if isinstance(node, yaml.MappingNode):
        result: dict[str, Any] = {}
        for key_node, value_node in node.value:
            key = constructor.construct_object(key_node, deep=True)
            if not isinstance(key, str):
                raise ConfigError.single(source, path, f"keys must be strings, got {key!r}", key_node.start_mark.line + 1)
            if key in result:
                raise ConfigError.single(source, join_path(path, key), "duplicate key", key_node.start_mark.line + 1)
            result[key] = _convert(value_node, join_path(path, key), lines, constructor, source)
        return result
    if isinstance(node, yaml.SequenceNode):
        return [_convert(item, join_path(path, i), lines, constructor, source) for i, item in enumerate(node.value)]
    if node.tag == _FLOAT_TAG and "_" not in node.value and ":" not in node.value:
        try:
            return float(node.value)  # what the constructor gives for a plain decimal; it handles the rest
        except ValueError:
            pass
    elif node.tag == _INT_TAG and node.value.lstrip("-").isdigit() and str(int(node.value)) == node.value:
        return int(node.value)  # a plain decimal integer (not YAML 1.1's octal 010, hex, or 1_000)
    return constructor.construct_object(node, deep=True)


_FLOAT_TAG, _INT_TAG = "tag:yaml.org,2002:float", "tag:yaml.org,2002:int"


def load_yaml_text(text: str, source: str) -> tuple[Any, LineMap]:
    """Parse YAML text; return (plain data, key path -> line). Raises ConfigError naming the line."""
    try:
        node = yaml.compose(text, Loader=_LOADER)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark is not None else None
        raise ConfigError(source, [Problem("", f"not valid YAML: {exc.problem or exc}", line)]) from exc
    except yaml.YAMLError as exc:
        raise ConfigError(source, [Problem("", f"not valid YAML: {exc}")]) from exc
    if node is None:
        raise ConfigError(source, [Problem("", "the file is empty")])
    lines: LineMap = {}
    constructor = yaml.constructor.SafeConstructor()
    try:
        data = _convert(node, "", lines, constructor, source)
    except yaml.constructor.ConstructorError as exc:
        mark = exc.problem_mark
        raise ConfigError(source, [Problem("", f"not valid YAML: {exc.problem}",
                                           mark.line + 1 if mark else None)]) from exc
    return data, lines


def load_yaml_file(path: str | Path) -> tuple[Any, LineMap]:
    """Read and parse a YAML file; errors name the file."""
    file_path = Path(path)
    try:
        text = file_path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(str(file_path), [Problem("", f"cannot read file: {exc.strerror or exc}")]) from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(str(file_path), [Problem("", f"not UTF-8 text: {exc}")]) from exc
    return load_yaml_text(text, str(file_path))


def shipped_names(directory: Path) -> list[str]:
    """Names of the YAML files shipped in ``directory``."""
    return sorted(p.stem for p in directory.glob("*.yaml"))


def resolve_named_file(name_or_path: str | Path, directory: Path, kind: str) -> Path:
    """A path to a YAML file, or the name of one shipped in ``directory`` (profiles, missions)."""
    candidate = Path(name_or_path)
    if candidate.suffix in (".yaml", ".yml") or candidate.exists():
        return candidate
    shipped = directory / f"{name_or_path}.yaml"
    if shipped.exists():
        return shipped
    names = ", ".join(shipped_names(directory))
    raise ConfigError(str(name_or_path), [Problem("", f"no such {kind}; shipped: {names}")])
