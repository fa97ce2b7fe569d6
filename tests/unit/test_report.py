"""The report's path metrics (companion/report.py) on degenerate paths."""

import numpy as np
import pytest

from companion.report import path_distance_and_tangent


def test_a_one_point_path_measures_the_distance_to_it_with_no_direction():
    points = np.array([[1.0, 0.0, -2.0], [1.0, 0.3, -2.4]])
    dist, tangent = path_distance_and_tangent(points, np.array([[1.0, 0.0, -2.0]]))
    assert dist == pytest.approx([0.0, 0.5]) and not tangent.any()


def test_a_segment_gives_the_distance_to_it_and_its_direction():
    dist, tangent = path_distance_and_tangent(np.array([[2.0, 1.0, 0.0]]), np.array([[0.0, 0.0, 0.0], [4.0, 0.0, 0.0]]))
    assert dist == pytest.approx([1.0]) and tangent[0] == pytest.approx([1.0, 0.0, 0.0])


def test_no_path_is_an_error_that_says_so():
    with pytest.raises(ValueError, match="no planned path"):
        path_distance_and_tangent(np.zeros((1, 3)), np.zeros((0, 3)))
