# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Coordinate frames of the data.

bag_dynamics works in REP 103 (metres, right-handed, x forward, y left, z up).
The published dataset comes from Unity (left-handed, x right, y up, z forward);
files this project generates with MuJoCo are already z up and right-handed.
An HDF5 file names its frame in the ``frame`` attribute; the published files
have none and are Unity's.
"""

from __future__ import annotations

import numpy as np

from bag_dynamics_training.errors import DatasetError

REP103 = "rep103"  # right-handed, z up (MuJoCo and ROS)
UNITY = "unity"  # left-handed, y up (the published files)
FRAMES = (REP103, UNITY)

# REP 103 x = Unity z (forward), y = -Unity x (left), z = Unity y (up). Its
# determinant is -1: the change of handedness.
UNITY_TO_REP103 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def to_rep103(vectors: np.ndarray, frame: str) -> np.ndarray:
    """Positions or velocities (..., 3) in ``frame`` -> REP 103, same dtype."""
    if frame == REP103:
        return vectors
    if frame == UNITY:
        return (vectors @ UNITY_TO_REP103.T).astype(vectors.dtype, copy=False)
    raise DatasetError(f"unknown coordinate frame {frame!r}: expected one of {', '.join(FRAMES)}")


def from_rep103(vectors: np.ndarray, frame: str) -> np.ndarray:
    """The inverse of :func:`to_rep103`."""
    if frame == REP103:
        return vectors
    if frame == UNITY:
        return (vectors @ UNITY_TO_REP103).astype(vectors.dtype, copy=False)
    raise DatasetError(f"unknown coordinate frame {frame!r}: expected one of {', '.join(FRAMES)}")
