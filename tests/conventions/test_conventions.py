"""Meta-tests of the house style (docs in ../shared/docs/STYLE.md)."""

import ast
import dataclasses
import re
import typing
from pathlib import Path

import pytest

import companion.messages as messages
from companion.config.schema import file_key
from profiles.schema import Profile

REPO = Path(__file__).resolve().parents[2]
UNIT_SUFFIX = re.compile(r"_(m|m_s|m_s2|rad|rad_s|s|hz|px|norm|pct|per_s|per_m|per_rad|per_m_s|kg|w|wh|v|x)$")  # x: a ratio, "times"
PURE_PACKAGES = ["companion/planning", "companion/control", "companion/estimation", "sitl/dynamics.py"]


def float_fields(cls):
    hints = typing.get_type_hints(cls)
    for field in dataclasses.fields(cls):
        tp = hints[field.name]
        args = typing.get_args(tp)
        if tp is float or (float in args) or (args and all(a is float for a in args if a is not type(None))):
            yield field.name, tp
        inner = [a for a in args if a is not type(None)] or [tp]
        if dataclasses.is_dataclass(inner[0]):
            yield from ((f"{field.name}.{n}", t) for n, t in float_fields(inner[0]))


def message_classes():
    return [obj for obj in vars(messages).values() if dataclasses.is_dataclass(obj) and obj.__module__ == messages.__name__]


@pytest.mark.parametrize("cls", message_classes(), ids=lambda c: c.__name__)
def test_message_float_fields_carry_units(cls):
    for name, _ in float_fields(cls):
        assert UNIT_SUFFIX.search(name), f"{cls.__name__}.{name} has no unit suffix"
    assert cls.__dataclass_params__.frozen


EXEMPT_PROFILE_KEYS = {"kp", "ki", "kd", "tilt_accel_gain", "distortion", "value"}  # gains: unit per loop (docs/profiles.md); OpenCV distortion coefficients are dimensionless; sim.autopilot_params.value is in the autopilot parameter's own unit (cm/s, s, a bitmask)


def test_profile_float_keys_carry_units():
    for name, _ in float_fields(Profile):
        leaf = name.rsplit(".", 1)[-1]
        if leaf in EXEMPT_PROFILE_KEYS:
            continue
        assert UNIT_SUFFIX.search(leaf) or leaf.endswith("_probability"), f"profile key {name} has no unit suffix"
        assert not file_key(leaf).endswith("_rad"), name


def python_files(relative):
    path = REPO / relative
    return [path] if path.is_file() else sorted(path.rglob("*.py"))


@pytest.mark.parametrize("relative", PURE_PACKAGES)
def test_math_modules_import_no_asyncio_time_or_logging(relative):
    banned = {"asyncio", "time", "logging", "socket", "threading"}
    for path in python_files(relative):
        if path.name == "node.py":
            continue
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [alias.name.split(".")[0] for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module.split(".")[0]]
            assert not banned.intersection(names), f"{path.relative_to(REPO)} imports {banned.intersection(names)}"


def test_no_print_outside_the_cli():
    for package in ("companion", "drivers", "sitl", "profiles"):
        for path in python_files(package):
            if path.name == "cli.py":
                continue
            tree = ast.parse(path.read_text())
            calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", None) == "print"]
            assert not calls, f"print() in {path.relative_to(REPO)}"


def test_docs_profiles_lists_every_key():
    from companion.config.schema import describe
    text = (REPO / "docs" / "profiles.md").read_text()
    missing = [key for key, *_ in describe(Profile) if f"`{key}`" not in text]
    assert not missing, f"docs/profiles.md lacks {missing}"


def test_docs_sitl_lists_every_scenario_key():
    from companion.config.schema import describe
    from sitl.scenario import Scenario
    text = (REPO / "docs" / "sitl.md").read_text()
    missing = [key for key, *_ in describe(Scenario) if f"`{key}`" not in text]
    assert not missing, f"docs/sitl.md lacks {missing}"


def test_the_systemd_unit_runs_a_valid_command_line():
    import shlex

    from companion.cli import build_parser
    unit = (REPO / "systemd" / "companion.service").read_text()
    env = dict(line.split("=", 2)[1:] for line in unit.splitlines() if line.startswith("Environment=")
               and "=" in line.split("=", 1)[1])
    exec_start = next(line.split("=", 1)[1] for line in unit.splitlines() if line.startswith("ExecStart="))
    for name, value in env.items():
        exec_start = exec_start.replace("${" + name + "}", value).replace("$" + name, value)
    argv = shlex.split(exec_start)
    assert argv[0].endswith("/companion") and argv[1] == "run"
    args = build_parser().parse_args(argv[1:])
    assert args.wait_for_start and args.then == "hover" and args.state_dir == "/var/lib/companion"


def test_the_systemd_unit_verifies_and_its_exposure_is_below_4(tmp_path):
    """Issue 17: `systemd-analyze verify` finds nothing wrong with the unit and `systemd-analyze security` rates its
    sandbox below 4.0 ("OK"); skipped where systemd's tools are not installed."""
    import shutil
    import subprocess

    analyze = shutil.which("systemd-analyze")
    if analyze is None:
        pytest.skip("systemd-analyze is not installed")
    companion = shutil.which("companion") or "/usr/bin/true"   # verify wants ExecStart's program to exist
    unit = tmp_path / "companion.service"
    unit.write_text((REPO / "systemd" / "companion.service").read_text().replace("/usr/local/bin/companion", companion))
    verify = subprocess.run([analyze, "verify", str(unit)], capture_output=True, text=True, timeout=60)
    problems = [line for line in (verify.stdout + verify.stderr).splitlines() if line.strip()]
    assert verify.returncode == 0 and not problems, problems
    security = subprocess.run([analyze, "security", "--offline=yes", str(unit)], capture_output=True, text=True,
                              timeout=60)
    level = re.search(r"Overall exposure level for companion.service: (\d+\.\d+)", security.stdout)
    assert level is not None, security.stdout + security.stderr
    assert float(level.group(1)) < 4.0, security.stdout


def test_docs_ground_station_lists_every_parameter():
    from companion.params import PARAMS
    text = (REPO / "docs" / "ground-station.md").read_text()
    missing = [p.name for p in PARAMS if f"| `{p.name}` | `{p.key}` |" not in text]
    assert not missing, f"docs/ground-station.md lacks {missing}"
