"""Shared test fixtures. Real data comes from tests/data (vendored, provenance in its README)."""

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


@pytest.fixture(scope="session")
def pretest01_path() -> Path:
    from tests.datafiles import data_file
    return data_file("mavwork-flight-2013-01-04/PreTest01.txt")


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
