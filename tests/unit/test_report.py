"""The report's path metrics (companion/report.py) on degenerate paths."""

import numpy as np
import pytest

from companion.report import path_distance_and_tangent


def test_a_one_point_path_measures_the_distance_to_it_with_no_direction():
    points = np.array([[1.0, 0.0, -2.0], [1.0, 0.3, -2.4]])
    dist, tangent, _ = path_distance_and_tangent(points, np.array([[1.0, 0.0, -2.0]]))
    assert dist == pytest.approx([0.0, 0.5]) and not tangent.any()


def test_a_segment_gives_the_distance_to_it_and_its_direction():
    dist, tangent, _ = path_distance_and_tangent(np.array([[2.0, 1.0, 0.0]]), np.array([[0.0, 0.0, 0.0], [4.0, 0.0, 0.0]]))
    assert dist == pytest.approx([1.0]) and tangent[0] == pytest.approx([1.0, 0.0, 0.0])


def test_no_path_is_an_error_that_says_so():
    with pytest.raises(ValueError, match="no planned path"):
        path_distance_and_tangent(np.zeros((1, 3)), np.zeros((0, 3)))


def _line(x0, x1, n, y=0.0):
    x = np.linspace(x0, x1, n)
    return np.column_stack([x, np.full(n, y), np.full(n, -2.0)])


def test_an_out_and_back_measures_the_return_leg_against_itself():
    # Issue 13: the globally nearest point of the return leg is as often on the outbound leg (the same line), and
    # the report once counted the return at -2 m/s (v_mean 0.00 on a 40 m corridor). The vehicle stops 0.2 m
    # short of the far end, then flies back, 0.1 m to the side.
    path = np.vstack([_line(0.0, 20.0, 401), _line(20.0, 0.0, 401)[1:]])
    points = np.vstack([_line(0.0, 19.8, 200, 0.1), _line(19.8, 0.0, 200, 0.1)])
    velocities = np.vstack([np.tile([1.0, 0.0, 0.0], (200, 1)), np.tile([-1.0, 0.0, 0.0], (200, 1))])
    dist, tangent, _ = path_distance_and_tangent(points, path, np.arange(400) * 0.1, velocities)
    along = np.einsum("ij,ij->i", velocities, tangent)
    assert dist == pytest.approx(np.full(400, 0.1))
    assert (along == pytest.approx(np.ones(400))), np.flatnonzero(along < 0.99)


def test_a_crossing_and_the_next_lap_are_measured_against_the_leg_being_flown():
    # A figure of two legs crossing at (5, 0), flown twice: at the crossing both legs are equally near; the
    # reference stays on the one being flown, and each lap on its own lap (the tangent says which leg).
    one = np.vstack([_line(0.0, 10.0, 101), [[10.0, 0.0, -2.0]]])
    across = np.column_stack([np.full(101, 5.0), np.linspace(-5.0, 5.0, 101), np.full(101, -2.0)])
    lap = np.vstack([one[:-1], [[10.0, -5.0, -2.0]], across, [[0.0, 5.0, -2.0]]])
    path = np.vstack([lap, lap, [[0.0, 0.0, -2.0]]])
    dense = np.vstack([np.linspace(path[i], path[i + 1], 20, endpoint=False) for i in range(len(path) - 1)])
    segments = np.diff(path, axis=0)
    expected = np.repeat(segments / np.linalg.norm(segments, axis=1)[:, None], 20, axis=0)
    # moving along each leg (at its first point, the corner, the velocity says which of the two legs it is on)
    dist, tangent, _ = path_distance_and_tangent(dense, path, np.arange(len(dense)) * 0.02, expected)
    assert dist == pytest.approx(np.zeros(len(dense)), abs=1e-9)
    assert tangent == pytest.approx(expected)


def test_the_wind_summary_compares_the_estimate_with_the_true_wind_at_the_end_and_over_the_flight():
    from companion.report import wind_series, wind_summary
    flight = {"wind_n_m_s": ["", "1.0", "2.0"], "wind_e_m_s": ["", "0.0", "1.0"], "wind_std_m_s": ["", "0.8", "0.3"]}
    rows = np.array([False, True, True])   # the trajectory-mode rows
    series = wind_series(flight, rows)
    truth = np.array([[1.0, 0.0], [2.0, 0.0]])
    summary = wind_summary(series, truth)
    assert summary["end_ne_m_s"] == [2.0, 1.0] and summary["end_std_m_s"] == 0.3
    assert summary["error_end_m_s"] == pytest.approx(1.0)
    assert summary["error_rms_m_s"] == pytest.approx(np.sqrt(0.5))   # errors 0 and 1
    assert wind_summary(series, None)["error_end_m_s"] is None       # a real flight: no truth to compare with
    assert wind_series({"t_s": []}, rows) is None                    # a log from before the wind was estimated
