"""Replays of the real 2013 flight log (tests/data/mavwork-flight-2013-01-04/PreTest01.txt.xz)."""

import math

import pytest

from companion.replay import pretest01
from profiles import load_profile


def test_planner_reproduces_the_logged_planned_speed(pretest01_records):
    result = pretest01.replay_planner(pretest01_records)
    # Issue 2 asks for >= 90 %; the notes' re-implementation got 93.2 % of 1560 samples. The rest are
    # thread-timing mismatches between the [EKF] speed and the [Control] sample (notes section 6).
    print(f"planner replay: {result.matched}/{result.samples} = {result.fraction:.1%} within 1e-3 m/s")
    assert result.samples > 1500
    assert result.fraction >= 0.90


def test_planned_turns_match_the_log(pretest01_records):
    plan = pretest01.replay_planner(pretest01_records).plan
    for wp in plan.waypoints:
        assert wp.turn_radius_m == pytest.approx(0.6036, abs=1e-4)
        assert wp.turn_speed_m_s == pytest.approx(0.5493, abs=1e-4)
        assert wp.straight_end_m == pytest.approx(2.3964, abs=1e-4)  # turn entry logged at x ~ 2.393
    # the logged TURN feed-forward is exactly V_turn
    turn_speeds = {round(math.hypot(r.number("vxfi"), r.number("vyfi")), 6) for r in pretest01_records
                   if r.tag == "Control" and r.fields.get("mode") == "tc_turn"}
    assert 0.549342 in turn_speeds


def test_ekf_track_follows_the_original_within_ten_percent_of_distance(pretest01_records):
    result = pretest01.replay_ekf(pretest01_records, load_profile("ardrone1"))
    print(f"EKF replay: {result.distance_m[-1]:.2f} m travelled, max difference {result.errors_m.max():.3f} m "
          f"({result.max_error_fraction:.1%}), final {result.errors_m[-1]:.3f} m ({result.final_error_fraction:.1%})")
    assert result.distance_m[-1] > 10.0  # the window really is the flown square
    assert result.max_error_fraction <= 0.10
