"""Shared test fixtures. Real data comes from tests/data (vendored, provenance in its README)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

# Property tests draw the same examples on every run and machine (derandomize: examples from a fixed seed,
# no example database carried between runs), so a failure is the code's, reproducible by anyone.
# HYPOTHESIS_PROFILE=explore runs them with fresh random examples, to search wider by hand.
settings.register_profile("deterministic", derandomize=True, database=None)
settings.register_profile("explore", derandomize=False, database=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "deterministic"))

REPO = Path(__file__).resolve().parents[1]

# Flights started by tests keep their state (uploads, parameters) away from the user's own
# ~/.local/state/companion (tests that need a state directory pass --state-dir explicitly), and each
# pytest-xdist worker has its own, so flights running side by side never share one.
if "COMPANION_TEST_STATE" not in os.environ:
    import tempfile
    os.environ["COMPANION_TEST_STATE"] = tempfile.mkdtemp(prefix="companion-test-state-")
os.environ["XDG_STATE_HOME"] = os.path.join(os.environ["COMPANION_TEST_STATE"],
                                            os.environ.get("PYTEST_XDIST_WORKER", "main"))
os.makedirs(os.environ["XDG_STATE_HOME"], exist_ok=True)


def pytest_configure(config) -> None:
    """With PYTHONDONTWRITEBYTECODE set (as on this project's CI machines) no interpreter caches what it compiles,
    and the suite starts over 200 (companion, its SITL, the CLI): each compiled the project's modules again,
    0.1-0.15 s of CPU apiece. Compiled once here instead (the controller, before the workers start); Python still
    reads a cache it did not write, and checks it against the source's time stamp as usual."""
    import sys
    if sys.dont_write_bytecode and not hasattr(config, "workerinput"):
        import compileall
        for package in ("companion", "drivers", "sitl", "profiles"):
            compileall.compile_dir(REPO / package, quiet=1)


def pytest_xdist_auto_num_workers(config) -> int:
    """``-n auto`` (pyproject's addopts): one worker per core. Lockstep flights only slow down on a loaded
    machine, but the flights paced on the wall clock (the real-time path, SIGSTOP and SIGKILL rows, the
    driver against the paced SITL) need CPU to spare: with two workers per core the integrity monitor rightly
    landed a starved paced flight ("telemetry handled 252 ms later than usual") about one run in three
    (docs/results.md: the suite's time)."""
    return os.cpu_count() or 1


def pytest_collection_modifyitems(config, items) -> None:
    """Tests that share a module-scoped fixture (a flight flown once for several tests, a companion that
    several tests talk to in turn) run on one worker (``--dist loadgroup``), so the fixture is set up once
    and tests that build on each other's state find it."""
    for item in items:
        definitions = getattr(getattr(item, "_fixtureinfo", None), "name2fixturedefs", {})
        for name in item.fixturenames:
            defs = definitions.get(name) or ()
            if defs and defs[-1].scope == "module":
                item.add_marker(pytest.mark.xdist_group(f"{item.module.__name__}::{name}"))
                break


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
    """A UDP/TCP port free on loopback right now, never one another worker or flight was just given
    (``companion.flight.free_port``: drawn below the kernel's ephemeral range)."""
    from companion.flight import free_port as draw
    return draw()


# Children that step in lockstep, or do not fly at all, run at this lower CPU priority (nice +10, a tenth of a
# default process's share when the cores are contended). A lockstep flight only slows down when starved, while a
# flight paced on the wall clock at --speedup 3 turns a 90 ms wait for a core into 260 ms of simulated time, and
# the integrity monitor rightly lands it (control.max_lateness_s 250 ms): CI saw it once in a few runs with the
# two workers' lockstep flights beside a paced one. Paced children keep the default priority.
BACKGROUND_NICE = 10


def is_paced(args) -> bool:
    """Whether ``companion`` with these arguments runs on the wall clock (demo --no-lockstep; sitl or run
    without --lockstep)."""
    args = list(args)
    command = args[0] if args else ""
    if command == "demo":
        return "--no-lockstep" in args
    return command in ("sitl", "run") and "--lockstep" not in args


def _child_priority(args) -> dict:
    return {} if is_paced(args) else {"preexec_fn": lambda: os.nice(BACKGROUND_NICE)}


def companion_popen(*args: str, **kw):
    """``python -m companion.cli ARGS`` as a child process (``subprocess.Popen`` keywords pass through),
    lockstep and offline commands at the lower BACKGROUND_NICE priority."""
    import subprocess
    import sys
    return subprocess.Popen([sys.executable, "-m", "companion.cli", *args], **_child_priority(args), **kw)


def companion_run(*args: str, **kw):
    """``companion_popen`` run to its end (``subprocess.run`` keywords pass through)."""
    import subprocess
    import sys
    return subprocess.run([sys.executable, "-m", "companion.cli", *args], **_child_priority(args), **kw)
