"""Small scenes and models for the model tests."""

from __future__ import annotations

import pytest
import torch
from bag_dynamics_training.model.config import ModelConfig
from bag_dynamics_training.scene import SceneBatch

SMALL = ModelConfig(processing_steps=2)


def make_scene(
    batch: int, spheres: int, keypoints: int = 4, seed: int = 0, valid: list[int] | None = None
) -> SceneBatch:
    g = torch.Generator().manual_seed(seed)
    connectivity = torch.zeros(keypoints, keypoints, dtype=torch.bool)
    for i in range(keypoints - 1):
        connectivity[i, i + 1] = connectivity[i + 1, i] = True
    mask = torch.ones(batch, spheres, dtype=torch.bool)
    if valid is not None:
        for b, n in enumerate(valid):
            mask[b, n:] = False
    return SceneBatch(
        keypoints=0.1 * torch.randn(batch, keypoints, 3, generator=g),
        grasped=torch.rand(batch, keypoints, generator=g) > 0.7,
        connectivity=connectivity,
        spheres=0.1 * torch.randn(batch, spheres, 3, generator=g),
        sphere_radii=0.02 + 0.03 * torch.rand(batch, spheres, generator=g),
        sphere_mask=mask,
        action_start=0.1 * torch.randn(batch, 3, generator=g),
        action_end=0.1 * torch.randn(batch, 3, generator=g),
        action_radius=torch.full((batch,), 0.03),
    )


@pytest.fixture
def scene():
    return make_scene(3, 2)
