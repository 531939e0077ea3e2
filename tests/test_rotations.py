import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from dexfruit.rotations import matrix_to_rot6d, quat_to_matrix, rot6d_to_matrix

quats = st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda q: np.linalg.norm(q) > 0.1)


@given(quats)
def test_rot6d_round_trip(q):
    matrix = quat_to_matrix(np.array(q))
    np.testing.assert_allclose(matrix @ matrix.T, np.eye(3), atol=1e-9)
    np.testing.assert_allclose(rot6d_to_matrix(matrix_to_rot6d(matrix)), matrix, atol=1e-9)


def test_rot6d_is_first_two_rows():
    matrix = quat_to_matrix(np.array([0.9, 0.1, -0.3, 0.2]))
    np.testing.assert_array_equal(matrix_to_rot6d(matrix), np.r_[matrix[0], matrix[1]])


def test_degenerate_rot6d_is_refused():
    with pytest.raises(ValueError, match="zero"):
        rot6d_to_matrix(np.zeros(6))
    with pytest.raises(ValueError, match="parallel"):
        rot6d_to_matrix(np.array([1.0, 0, 0, 2.0, 0, 0]))
