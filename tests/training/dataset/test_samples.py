import numpy as np
import pytest
import torch
from bag_dynamics_training.bags.convert import convert_task_file
from bag_dynamics_training.dataset.cache import load_episodes
from bag_dynamics_training.dataset.samples import HorizonSamples
from bag_dynamics_training.errors import DatasetError
from bag_dynamics_training.hdf5_layout import write_task_file
from bag_dynamics_training.synthetic import random_trajectory
from bag_dynamics_training.tasks import task
from support import SMALL_SPEC
from torch.utils.data import DataLoader


@pytest.fixture
def mixed_bag(tmp_path):
    rng = np.random.default_rng(5)
    trajectories = [
        random_trajectory(rng, task(1), SMALL_SPEC, index=i, frames=8, num_spheres=n) for i, n in enumerate((1, 3))
    ]
    folder = tmp_path / "gen"
    path = write_task_file(folder / task(1).file_name("train"), trajectories)
    (folder / "keypoint_spec.json").write_text(SMALL_SPEC.to_json())
    return load_episodes(convert_task_file(path, tmp_path / "bags", progress=False)), trajectories


@pytest.mark.parametrize("horizon", [1, 5])
def test_samples_pair_t_with_t_plus_h(mixed_bag, horizon):
    contents, trajectories = mixed_bag
    samples = HorizonSamples(contents.episodes, contents.spec, horizon)
    assert len(samples) == 2 * (8 - horizon - 1)  # t = 1 .. 7 - horizon: frame t - 1 is the history
    last = samples[len(samples) - 1]  # episode 1, t = 7 - horizon
    t = 7 - horizon
    indices = list(SMALL_SPEC.keypoint_indices)
    np.testing.assert_array_equal(last.keypoints, trajectories[1].cloth[t, indices])
    np.testing.assert_array_equal(last.target_keypoints, trajectories[1].cloth[t + horizon, indices])
    np.testing.assert_array_equal(last.action_end, trajectories[1].effector[t + horizon, :3])
    np.testing.assert_array_equal(last.previous_keypoints, trajectories[1].cloth[t - 1, indices])
    first = samples[0]  # episode 0, t = 1
    np.testing.assert_array_equal(first.keypoints, trajectories[0].cloth[1, indices])
    np.testing.assert_array_equal(first.previous_keypoints, trajectories[0].cloth[0, indices])
    np.testing.assert_array_equal(first.previous_spheres, trajectories[0].rigid[0, :1, :3])


def test_batches_pad_spheres_with_a_mask(mixed_bag):
    contents, trajectories = mixed_bag
    samples = HorizonSamples(contents.episodes, contents.spec, 1)
    loader = DataLoader(samples, batch_size=12, shuffle=False, collate_fn=samples.collate)
    batch, targets = next(iter(loader))
    assert batch.batch_size == 12 and batch.num_sphere_slots == 3
    assert batch.sphere_mask[0].tolist() == [True, False, False]  # episode 0 has one sphere
    assert batch.sphere_mask[6].tolist() == [True, True, True]
    assert (batch.spheres[0, 1:] == 0).all() and (targets.spheres[0, 1:] == 0).all()
    assert (batch.previous_spheres[0, 1:] == 0).all()
    assert batch.connectivity.dtype == torch.bool and batch.connectivity.shape == (6, 6)
    np.testing.assert_array_equal(targets.spheres[6].numpy(), trajectories[1].rigid[2, :, :3])  # episode 1, t = 1
    np.testing.assert_array_equal(batch.previous_spheres[6].numpy(), trajectories[1].rigid[0, :, :3])


def test_bad_horizon_and_spec(mixed_bag):
    contents, _ = mixed_bag
    with pytest.raises(DatasetError, match="horizon must be >= 1"):
        HorizonSamples(contents.episodes, contents.spec, 0)
    from bag_dynamics_training.keypoints import published_spec

    with pytest.raises(DatasetError, match="has 6 keypoints, the spec 31"):
        HorizonSamples(contents.episodes, published_spec(), 1)
