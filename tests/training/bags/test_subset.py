"""A subset bag holds exactly the first N episodes of its source, says so, and refuses what it cannot take."""

from __future__ import annotations

import numpy as np
import pytest
from bag_dynamics_training.bags import schema
from bag_dynamics_training.bags.convert import convert_task_file
from bag_dynamics_training.bags.read import read_bag
from bag_dynamics_training.bags.subset import META_SUBSET, subset_bag
from bag_dynamics_training.cli import main
from bag_dynamics_training.errors import DatasetError


@pytest.fixture
def bag(generated_file, tmp_path):
    path, _ = generated_file
    return convert_task_file(path, tmp_path / "bags", progress=False)


def test_the_first_episodes_are_kept_exactly(bag, tmp_path):
    source = read_bag(bag)
    out = subset_bag(bag, tmp_path / "small" / "s1_train", 3)
    small = read_bag(out)
    assert len(source.episodes) == 4 and len(small.episodes) == 3
    for a, b in zip(source.episodes[:3], small.episodes, strict=True):
        for name in ("keypoints", "grasped", "spheres", "sphere_radii", "controlled"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        assert a.controlled_radius == b.controlled_radius and a.meta == b.meta
    assert small.spec == source.spec and small.custom[schema.META_SPLIT] == "train"
    assert small.custom[schema.META_SOURCE] == source.custom[schema.META_SOURCE]
    assert small.custom[META_SUBSET] == f"{bag.name}: the first 3 of 4 episodes"


def test_it_refuses_more_episodes_than_the_bag_holds_and_an_existing_folder(bag, tmp_path):
    with pytest.raises(DatasetError, match="holds 4 episodes, so its first 5 cannot be taken"):
        subset_bag(bag, tmp_path / "big", 5)
    with pytest.raises(DatasetError, match="so its first 0 cannot be taken"):
        subset_bag(bag, tmp_path / "none", 0)
    assert not (tmp_path / "big").exists() and not (tmp_path / "none").exists()
    subset_bag(bag, tmp_path / "two", 2)
    with pytest.raises(DatasetError, match="already exists"):
        subset_bag(bag, tmp_path / "two", 1)
    assert len(read_bag(tmp_path / "two").episodes) == 2  # left as it was


def test_the_command_writes_the_subset(bag, tmp_path, capsys):
    assert main(["subset", str(bag), "--episodes", "2", "--out", str(tmp_path / "cli")]) == 0
    assert capsys.readouterr().out.strip() == str(tmp_path / "cli")
    assert len(read_bag(tmp_path / "cli").episodes) == 2
