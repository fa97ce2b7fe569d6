"""Validated configuration files: a line-aware YAML reader and a typed, range-checked schema."""

from companion.config.errors import ConfigError, Problem
from companion.config.schema import from_mapping, spec, to_mapping
from companion.config.yamlio import load_yaml_file, load_yaml_text

__all__ = ["ConfigError", "Problem", "from_mapping", "spec", "to_mapping", "load_yaml_file", "load_yaml_text"]
