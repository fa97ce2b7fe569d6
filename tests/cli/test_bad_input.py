"""Bad input gets a clear error (issue 17): every malformed file of tests/data/bad-input/ (its README lists the
classes), a device, a directory and an oversized file, given to every command that reads one, exits 2 naming
the file and what is wrong, never with a traceback or a hang (each run is bounded by a timeout)."""

import os
import subprocess

import pytest

from tests.conftest import REPO, companion_run

DATA = REPO / "tests" / "data" / "bad-input"
COMMANDS = {"plan": ("plan",), "mission show": ("mission", "show"), "profile check": ("profile", "check"),
            "sitl scenario": ("sitl", "--duration", "0.1", "--scenario")}
# what each file's message must say (a part of it), whatever the command
SAYS = {"deep-nesting.yaml": "nest", "deep-nesting.plan": "nest",
        "binary.plan": "not UTF-8 text", "alias-bomb.yaml": "aliases of YAML anchors",
        "profile-alias-bomb.yaml": "aliases of YAML anchors", "empty.yaml": "empty", "not-yaml.yaml": "not valid YAML"}
# files only some commands must refuse: the others read them as what they are (a mission shown as it is)
ONLY = {"far-leg.yaml": ("plan",), "huge-number.yaml": ("plan",), "nan-waypoint.yaml": ("plan", "mission show"),
        "unknown-key.yaml": ("plan", "mission show"), "wrong-type.yaml": ("plan", "mission show")}
CASES = [(name, command) for name in sorted(p.name for p in DATA.iterdir() if p.name != "README.md")
         for command in COMMANDS if command in ONLY.get(name, COMMANDS)
         and not (command == "sitl scenario" and name.endswith(".plan"))]


def _run(command: str, path) -> subprocess.CompletedProcess:
    return companion_run(*COMMANDS[command], str(path), capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize("name, command", CASES, ids=[f"{c}-{n}" for n, c in CASES])
def test_a_malformed_file_is_refused_with_its_name_and_what_is_wrong(name, command):
    result = _run(command, DATA / name)
    assert result.returncode == 2, result.stdout + result.stderr
    assert "Traceback" not in result.stderr, result.stderr
    assert f"{DATA / name}" in result.stderr or name in result.stderr, result.stderr
    if name in SAYS:
        assert SAYS[name] in result.stderr, result.stderr


@pytest.mark.parametrize("command", list(COMMANDS))
def test_a_device_a_directory_and_an_oversized_file_are_refused(command, tmp_path):
    big = tmp_path / "big.yaml"
    with open(big, "wb") as f:
        f.truncate(17 * 1024 * 1024)   # sparse: 17 MB of zeros over the 16 MB limit, on no disk
    for path, says in (("/dev/zero", "not a regular file"), (tmp_path, "Is a directory"),
                       (big, "MB a file read here may be")):
        result = _run(command, path)
        assert result.returncode == 2 and says in result.stderr and "Traceback" not in result.stderr, \
            (path, result.stderr)


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads any file")
def test_an_unreadable_file_is_refused(tmp_path):
    secret = tmp_path / "secret.yaml"
    secret.write_text("mission_version: 1\n")
    secret.chmod(0)
    result = _run("plan", secret)
    assert result.returncode == 2 and "Permission denied" in result.stderr
