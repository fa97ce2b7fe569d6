"""The fault-injection matrix's rows marked ``test`` (sitl/faults.yaml), each flown by ``companion demo`` in
lockstep with the fault injected by the SITL, and judged against its ground truth (sitl/fault_matrix.py): the
expected reaction within its stated time, landed and disarmed at the end, inside the geofence, never a fall.
benchmarks/faults.py flies every row (docs/results.md)."""

from __future__ import annotations

import pytest

from sitl.fault_matrix import MATRIX, fly, load_rows

pytestmark = pytest.mark.slow
ROWS = [r for r in load_rows() if r.test]


@pytest.mark.parametrize("row", ROWS, ids=[r.name for r in ROWS])
def test_a_fault_of_the_matrix_ends_as_it_should(row, tmp_path):
    result = fly(row, tmp_path)
    assert result.passed, (result.problems, result.outcome, tmp_path)


def test_the_matrix_is_well_formed_and_its_faults_load_as_scenarios(tmp_path):
    from sitl.fault_matrix import scenario_file
    rows = load_rows()
    assert len(rows) >= 10 and len({r.name for r in rows}) == len(rows)
    for k, row in enumerate(rows):
        scenario_file(row, (tmp_path / str(k)).mkdir() or tmp_path / str(k))   # validated like any scenario
    bad = tmp_path / "bad.yaml"
    bad.write_text(MATRIX.read_text().replace("\n    expect: land", "\n    expect: crash", 1))
    with pytest.raises(ValueError, match="expect must be one of"):
        load_rows(bad)


def test_a_mission_or_parameter_changed_by_the_fault_fails_the_row():
    from sitl.fault_matrix import held_changes
    start = {"mission": "ab12", "params": {"V_AT_MAX": 2.0, "R_CONF": 0.25}}
    assert held_changes({"start": start, "end": dict(start)}) == []
    assert held_changes({"start": start, "end": {"mission": "ff00", "params": {"V_AT_MAX": 0.5, "R_CONF": 0.25}}}) \
        == ["the mission", "V_AT_MAX"]
    assert held_changes({"start": start}) == ["no record of the mission and parameters held"]


def test_a_stop_is_timed_from_the_last_cycle_before_the_pause():
    from sitl.fault_matrix import stop_started_s
    cycles = [{"t_s": f"{t:.2f}"} for t in [19.0, 19.5, 20.0, 20.5, 21.0, 21.02, 24.0, 24.02, 24.04]]
    assert stop_started_s(cycles, 20.0) == 21.02   # stopped after the cycle at 21.02 s, running again at 24.0 s
    assert stop_started_s(cycles[:3], 20.0) == 20.0
