"""YAML reading that remembers where each value came from.

PyYAML's ``safe_load`` forgets line numbers and silently keeps the last of duplicate keys. Here the
document is composed into nodes, converted to plain Python values by hand, and every key path
(``envelope.v_at_max_m_s``, ``waypoints[2][1]``) is mapped to its 1-based line so that validation
errors can point at the line. Duplicate keys are an error.

Input is bounded (issue 17): a file is read only if it is a regular file of at most ``MAX_FILE_BYTES`` of UTF-8
text (``read_text_file``, for every file the commands read: not ``/dev/zero``, a pipe or a binary file); a YAML
document may nest ``MAX_DEPTH`` levels, reuse an anchor ``MAX_ALIASES`` times and expand to ``MAX_VALUES`` values
(an alias bomb of nine levels of nine aliases would expand to 387 million). Each is a ConfigError naming the file
and what was too much, never a traceback, a hang or the memory running out.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from companion.config.errors import ConfigError, Problem

LineMap = dict[str, int]

MAX_FILE_BYTES = 16 * 1024 * 1024   # a 100,000-waypoint mission is about 4 MB of YAML
MAX_DEPTH = 64                      # the profiles nest 4 levels, missions 3
MAX_ALIASES = 100                   # anchors reused (the shipped files use none)
MAX_VALUES = 2_000_000              # values after the aliases are expanded: 100,000 waypoints of 3 are 400,000


def read_text_file(path: str | Path, errors: str = "strict") -> str:
    """The text of a regular file of at most MAX_FILE_BYTES, UTF-8 (``errors``: the decoder's, e.g. "replace" for
    a format whose comments may carry another encoding); ConfigError naming the file and why otherwise."""
    import os
    import stat

    source = str(path)
    try:
        info = os.stat(path)
    except OSError as exc:
        raise ConfigError(source, [Problem("", f"cannot read file: {exc.strerror or exc}")]) from None
    if stat.S_ISDIR(info.st_mode):
        raise ConfigError(source, [Problem("", "cannot read file: Is a directory")])
    if not stat.S_ISREG(info.st_mode):
        raise ConfigError(source, [Problem("", "not a regular file (a device, a pipe or a socket): give a file")])
    if info.st_size > MAX_FILE_BYTES:
        raise ConfigError(source, [Problem("", f"{info.st_size / 1e6:.1f} MB: larger than the "
                                               f"{MAX_FILE_BYTES / 1e6:.0f} MB a file read here may be")])
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ConfigError(source, [Problem("", f"cannot read file: {exc.strerror or exc}")]) from None
    if len(data) > MAX_FILE_BYTES:
        raise ConfigError(source, [Problem("", f"larger than the {MAX_FILE_BYTES / 1e6:.0f} MB a file read here may be")])
    try:
        return data.decode("utf-8", errors=errors)
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise ConfigError(source, [Problem("", f"not UTF-8 text (byte {exc.start} is {data[exc.start]:#04x}): a "
                                               "binary file?", line)]) from None


class _Budget:
    """What one document may take: its values after expanding aliases, and its aliases."""

    def __init__(self) -> None:
        self.values = 0
        self.aliases = 0
        self.seen: set[int] = set()

# libyaml's parser where PyYAML was built with it (its wheels are): the same nodes and marks, about ten times
# faster on a 10,000-waypoint mission; the pure-Python one otherwise.
_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def join_path(parent: str, key: str | int) -> str:
    """Key path notation used in every error message."""
    if isinstance(key, int):
        return f"{parent}[{key}]"
    return f"{parent}.{key}" if parent else str(key)


def _convert(node: yaml.Node, path: str, lines: LineMap, constructor: yaml.constructor.SafeConstructor,
             source: str, budget: _Budget | None = None, depth: int = 0) -> Any:
    budget = budget if budget is not None else _Budget()
    line = node.start_mark.line + 1
    budget.values += 1
    if budget.values > MAX_VALUES:
        raise ConfigError.single(source, path, f"expands to more than {MAX_VALUES:,} values (YAML aliases?)", line)
    if depth > MAX_DEPTH:
        raise ConfigError.single(source, path if len(path) <= 40 else path[:40] + "...",
                                 f"nested deeper than {MAX_DEPTH} levels", line)
    if isinstance(node, (yaml.MappingNode, yaml.SequenceNode)):
        if id(node) in budget.seen:   # the same node again: an alias of an anchor
            budget.aliases += 1
            if budget.aliases > MAX_ALIASES:
                raise ConfigError.single(source, path, f"more than {MAX_ALIASES} aliases of YAML anchors", line)
        budget.seen.add(id(node))
    lines[path] = line
    if isinstance(node, yaml.MappingNode):
        result: dict[str, Any] = {}
        for key_node, value_node in node.value:
            key = constructor.construct_object(key_node, deep=True)
            if not isinstance(key, str):
                raise ConfigError.single(source, path, f"keys must be strings, got {key!r}", key_node.start_mark.line + 1)
            if key in result:
                raise ConfigError.single(source, join_path(path, key), "duplicate key", key_node.start_mark.line + 1)
            result[key] = _convert(value_node, join_path(path, key), lines, constructor, source, budget, depth + 1)
        return result
    if isinstance(node, yaml.SequenceNode):
        return [_convert(item, join_path(path, i), lines, constructor, source, budget, depth + 1)
                for i, item in enumerate(node.value)]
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
    except RecursionError:
        raise ConfigError(source, [Problem("", "not valid YAML: nested too deeply")]) from None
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
    return load_yaml_text(read_text_file(path), str(Path(path)))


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
