"""Task files for the data-path tests, in the published and the generated layout."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from bag_dynamics_training.frames import UNITY
from bag_dynamics_training.hdf5_layout import write_task_file
from bag_dynamics_training.keypoints import published_spec
from bag_dynamics_training.synthetic import random_trajectory
from bag_dynamics_training.tasks import task
from support import SMALL_SPEC


@pytest.fixture
def published_file(tmp_path: Path):
    """Task 3 (circle, sphere inside), published layout: Unity frame, no frame attribute."""
    rng = np.random.default_rng(1)
    t = task(3)
    trajectories = [
        random_trajectory(rng, t, published_spec(), index=i, frames=12, num_spheres=1 + i) for i in range(3)
    ]
    path = write_task_file(
        tmp_path / "published" / t.file_name("test"),
        trajectories,
        frame=UNITY,
        mark_frame=False,
        generated=False,
    )
    return path, trajectories


@pytest.fixture
def generated_file(tmp_path: Path):
    """Task 1 (pushing), generated layout: REP 103, seeds, keypoint spec beside."""
    rng = np.random.default_rng(2)
    t = task(1)
    trajectories = [random_trajectory(rng, t, SMALL_SPEC, index=i, frames=10, num_spheres=2) for i in range(4)]
    folder = tmp_path / "generated"
    path = write_task_file(folder / t.file_name("train"), trajectories)
    (folder / "keypoint_spec.json").write_text(SMALL_SPEC.to_json())
    return path, trajectories
