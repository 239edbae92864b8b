"""Rollout windows: which frames a window holds, from frame 0 (at rest) on."""

import numpy as np
import pytest
from bag_dynamics_training.bags.read import EpisodeArrays
from bag_dynamics_training.dataset.windows import WindowSamples
from bag_dynamics_training.errors import DatasetError
from support import SMALL_SPEC


def _episode(frames: int, spheres: int) -> EpisodeArrays:
    k = SMALL_SPEC.num_keypoints
    t = np.arange(frames, dtype=np.float32)
    return EpisodeArrays(
        meta={"name": "e"},
        keypoints=np.broadcast_to(t[:, None, None], (frames, k, 3)).copy(),
        grasped=np.zeros((frames, k), bool),
        spheres=np.broadcast_to(100 + t[:, None, None], (frames, spheres, 3)).copy(),
        sphere_radii=np.full((frames, spheres), 0.03, np.float32),
        controlled=np.broadcast_to(1000 + t[:, None], (frames, 3)).copy(),
        controlled_radius=1e-5,
        controlled_object=1,
    )


def test_windows_hold_the_steps_of_their_horizon_and_start_at_rest():
    samples = WindowSamples([_episode(10, 1), _episode(8, 2)], SMALL_SPEC, horizon=2, steps=3)
    # Windows start at t = 0 .. F - 1 - S h.
    assert len(samples) == (10 - 6) + (8 - 6)
    window = samples.collate([samples[0], samples[5]])
    # Frame 0 is its own previous state; a later window's previous frame is t - 1.
    assert window.scene.previous_keypoints[0, 0, 0] == 0 and window.scene.keypoints[0, 0, 0] == 0
    assert window.scene.previous_keypoints[1, 0, 0] == 0 and window.scene.keypoints[1, 0, 0] == 1
    np.testing.assert_array_equal(window.controlled[0, :, 0].numpy(), [1000, 1002, 1004, 1006])
    np.testing.assert_array_equal(window.keypoints[1, :, 0, 0].numpy(), [3, 5, 7])
    # Spheres are padded to the batch's most; the mask says which are real.
    assert window.spheres.shape == (2, 3, 2, 3)
    assert window.scene.sphere_mask.tolist() == [[True, False], [True, True]]
    np.testing.assert_array_equal(window.spheres[0, :, 0, 0].numpy(), [102, 104, 106])
    assert window.steps == 3 and window.batch_size == 2


def test_bad_windows_are_refused():
    with pytest.raises(DatasetError, match="horizon and steps must be >= 1"):
        WindowSamples([_episode(5, 1)], SMALL_SPEC, horizon=1, steps=0)
    assert len(WindowSamples([_episode(5, 1)], SMALL_SPEC, horizon=2, steps=3)) == 0
