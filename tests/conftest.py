"""Shared test fixtures. Real data comes from ../shared/fixtures (a copy lies beside every clone)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

# Flights started by tests keep their state (uploads, parameters) away from the user's own
# ~/.local/state/companion (tests that need a state directory pass --state-dir explicitly).
if "COMPANION_TEST_STATE" not in os.environ:
    import tempfile
    os.environ["COMPANION_TEST_STATE"] = tempfile.mkdtemp(prefix="companion-test-state-")
    os.environ["XDG_STATE_HOME"] = os.environ["COMPANION_TEST_STATE"]
SHARED = Path(os.environ.get("COMPANION_SHARED_DIR", REPO.parent / "shared"))


@pytest.fixture(scope="session")
def pretest01_path() -> Path:
    path = SHARED / "fixtures" / "mavwork-flight-2013-01-04" / "PreTest01.txt"
    if not path.exists():
        pytest.fail(f"fixture missing: {path} (set COMPANION_SHARED_DIR to the shared/ folder)")
    return path


@pytest.fixture(scope="session")
def pretest01_records(pretest01_path):
    from companion.replay.mavwork_log import read_mavwork_log
    return read_mavwork_log(pretest01_path)


@pytest.fixture
def free_port() -> int:
    """A UDP/TCP port free on loopback right now (tests run in parallel with other tools)."""
    import socket
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
