"""What the companion keeps across restarts (``--state-dir``): the uploaded mission and the parameters
set over MAVLink. Every write is atomic, so a crash or a power loss mid-write leaves the previous file
intact: the new content goes to a temporary file in the same directory, is flushed and fsync'ed, and
only then renamed over the old one (``os.replace`` is atomic on POSIX file systems); the directory is
fsync'ed so the rename itself survives a power loss. A leftover temporary file from an interrupted
write is ignored and removed at the next start.

Files: ``mission.yaml`` (the project's mission format; absent = no mission) and ``params.yaml``
(name: value for every parameter set over MAVLink, applied over the profile at start).
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import yaml

from companion.config import ConfigError, load_yaml_file

log = logging.getLogger("companion.store")

MISSION_FILE, PARAMS_FILE = "mission.yaml", "params.yaml"
TMP_PREFIX = ".tmp-"


def default_state_dir() -> Path:
    base = os.environ.get("XDG_STATE_HOME") or os.path.join(os.path.expanduser("~"), ".local", "state")
    return Path(base) / "companion"


def atomic_write_text(path: Path, text: str) -> None:
    """Replace ``path`` with ``text`` so that readers (and a reboot) see the old or the new file, never a mix."""
    path = Path(path)
    tmp = path.with_name(f"{TMP_PREFIX}{path.name}.{os.getpid()}")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class StateStore:
    def __init__(self, directory: Path):
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        for leftover in self.directory.glob(TMP_PREFIX + "*"):
            log.warning("removing %s, left by an interrupted write (the previous file is intact)", leftover)
            leftover.unlink(missing_ok=True)

    @property
    def mission_path(self) -> Path:
        return self.directory / MISSION_FILE

    @property
    def params_path(self) -> Path:
        return self.directory / PARAMS_FILE

    def load_mission(self):
        """The stored mission, or None (no file, or a file that does not validate: logged, left in place)."""
        from companion.mission.mission_file import load_mission
        if not self.mission_path.exists():
            return None
        try:
            return load_mission(self.mission_path)
        except ConfigError as exc:
            log.error("stored mission not loaded:\n%s", exc)
            return None

    def save_mission(self, mission) -> None:
        from companion.mission.mission_file import mission_yaml
        if mission is None:
            if self.mission_path.exists():
                self.mission_path.unlink()
            return
        atomic_write_text(self.mission_path, "# written by companion (mission upload); companion mission show FILE\n"
                          + mission_yaml(mission))

    def load_params(self) -> dict[str, float]:
        if not self.params_path.exists():
            return {}
        try:
            data, _ = load_yaml_file(self.params_path)
        except ConfigError as exc:
            log.error("stored parameters not loaded:\n%s", exc)
            return {}
        if not isinstance(data, dict):
            log.error("stored parameters not loaded: %s is not a mapping", self.params_path)
            return {}
        return {str(k): v for k, v in data.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}

    def save_params(self, values: dict[str, float]) -> None:
        atomic_write_text(self.params_path, "# parameters set over MAVLink (companion param set); applied over the "
                                            "profile at start\n" + yaml.safe_dump(dict(sorted(values.items()))))
