import numpy as np
import pytest
from bag_dynamics_training.errors import DatasetError
from bag_dynamics_training.frames import REP103, UNITY, UNITY_TO_REP103, from_rep103, to_rep103


def test_unity_axes_map_to_rep103():
    up, forward, right = np.eye(3)[[1, 2, 0]]  # Unity y, z, x
    np.testing.assert_array_equal(to_rep103(up, UNITY), [0, 0, 1])
    np.testing.assert_array_equal(to_rep103(forward, UNITY), [1, 0, 0])
    np.testing.assert_array_equal(to_rep103(right, UNITY), [0, -1, 0])  # right is -y (y is left)
    assert np.linalg.det(UNITY_TO_REP103) == pytest.approx(-1.0)  # handedness flips


def test_round_trip_and_identity():
    v = np.random.default_rng(0).normal(size=(4, 5, 3)).astype(np.float32)
    np.testing.assert_allclose(from_rep103(to_rep103(v, UNITY), UNITY), v, atol=1e-7)
    assert to_rep103(v, UNITY).dtype == np.float32
    assert to_rep103(v, REP103) is v
    with pytest.raises(DatasetError, match="unknown coordinate frame 'y-up'"):
        to_rep103(v, "y-up")
