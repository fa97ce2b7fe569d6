"""Vehicle profiles shipped with companion (``ardrone2``, ``ardrone1``, ``pelican``, ``sitl-quad``) and their loader."""

from __future__ import annotations

from pathlib import Path

from companion.config import from_mapping, load_yaml_file
from companion.config.yamlio import resolve_named_file, shipped_names
from profiles.schema import Profile

PROFILE_DIR = Path(__file__).resolve().parent


def shipped_profiles() -> list[str]:
    """Names of the profiles shipped with the package."""
    return shipped_names(PROFILE_DIR)


def resolve_profile_path(name_or_path: str | Path) -> Path:
    """A shipped profile name (``ardrone2``) or a path to a YAML file."""
    return resolve_named_file(name_or_path, PROFILE_DIR, "profile")


def load_profile(name_or_path: str | Path) -> Profile:
    """Load and validate a profile; raises ConfigError naming the file, key and line of every problem."""
    path = resolve_profile_path(name_or_path)
    data, lines = load_yaml_file(path)
    return from_mapping(Profile, data, str(path), lines)


__all__ = ["Profile", "load_profile", "shipped_profiles", "resolve_profile_path", "PROFILE_DIR"]
