"""Small scenes and models for the model tests."""

from __future__ import annotations

import pytest
import torch
from bag_dynamics_training.model.config import ModelConfig
from bag_dynamics_training.scene import SceneBatch

SMALL = ModelConfig(processing_steps=2)
SMALL_HISTORY = ModelConfig(processing_steps=2, motion_history=True)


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
    kp = 0.1 * torch.randn(batch, keypoints, 3, generator=g)
    grasped = torch.rand(batch, keypoints, generator=g) > 0.7
    sp = 0.1 * torch.randn(batch, spheres, 3, generator=g)
    radii = 0.02 + 0.03 * torch.rand(batch, spheres, generator=g)
    start = 0.1 * torch.randn(batch, 3, generator=g)
    end = 0.1 * torch.randn(batch, 3, generator=g)
    return SceneBatch(
        keypoints=kp,
        grasped=grasped,
        connectivity=connectivity,
        spheres=sp,
        sphere_radii=radii,
        sphere_mask=mask,
        action_start=start,
        action_end=end,
        action_radius=torch.full((batch,), 0.03),
        previous_keypoints=kp - 0.01 * torch.randn(batch, keypoints, 3, generator=g),
        previous_spheres=sp - 0.01 * torch.randn(batch, spheres, 3, generator=g),
    )


@pytest.fixture
def scene():
    return make_scene(3, 2)
