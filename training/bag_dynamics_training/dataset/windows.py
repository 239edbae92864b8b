# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Training windows for rollouts: S steps of horizon h from frame t.

:class:`WindowSamples` is a PyTorch ``Dataset`` over every (episode, t) with
t + S h inside the episode, t = 0 included: frame 0 of generated data is at
rest, so its previous state is frame 0 itself, as in every rollout the
models are scored on. A batch is a :class:`RolloutWindow`: the scene at t
(a :class:`~bag_dynamics_training.scene.SceneBatch` for the first step) and,
for each of the S steps, the controlled object's position and the true
state at its end.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch.utils.data import Dataset

from bag_dynamics_training.bags.read import EpisodeArrays
from bag_dynamics_training.dataset.samples import Sample, collate, sample_at
from bag_dynamics_training.errors import DatasetError
from bag_dynamics_training.keypoints import KeypointSpec
from bag_dynamics_training.scene import SceneBatch


@dataclass(frozen=True)
class RolloutWindow:
    """B windows of S steps: ``scene`` at the first frame; ``controlled``
    (B, S + 1, 3) the controlled object at each step's start and the last
    end; ``keypoints`` (B, S, K, 3) and ``spheres`` (B, S, M, 3) the truth
    after each step (sphere padding as in ``scene.sphere_mask``)."""

    scene: SceneBatch
    controlled: torch.Tensor
    keypoints: torch.Tensor
    spheres: torch.Tensor

    def __post_init__(self) -> None:
        b, k, m = self.scene.batch_size, self.scene.num_keypoints, self.scene.num_sphere_slots
        s = self.keypoints.shape[1] if self.keypoints.dim() == 4 else -1
        expected = {"controlled": (b, s + 1, 3), "keypoints": (b, s, k, 3), "spheres": (b, s, m, 3)}
        for name, shape in expected.items():
            if s < 1 or tuple(getattr(self, name).shape) != shape:
                raise DatasetError(f"{name} has shape {tuple(getattr(self, name).shape)}, expected {shape}")

    @property
    def steps(self) -> int:
        return self.keypoints.shape[1]

    @property
    def batch_size(self) -> int:
        return self.scene.batch_size

    def to(self, device: torch.device | str) -> RolloutWindow:
        return RolloutWindow(self.scene.to(device), self.controlled.to(device), self.keypoints.to(device),
                             self.spheres.to(device))  # fmt: skip


class WindowSamples(Dataset):
    """Every window of ``steps`` steps of ``horizon`` frames of the episodes."""

    def __init__(self, episodes: Sequence[EpisodeArrays], spec: KeypointSpec, horizon: int, steps: int) -> None:
        if horizon < 1 or steps < 1:
            raise DatasetError(f"horizon and steps must be >= 1, got {horizon} and {steps}")
        self.episodes = list(episodes)
        self.spec = spec
        self.horizon = horizon
        self.steps = steps
        self.connectivity = torch.from_numpy(spec.connectivity())
        span = horizon * steps
        self.index = [(e, t) for e, ep in enumerate(self.episodes) for t in range(0, ep.num_frames - span)]

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> tuple[Sample, np.ndarray, np.ndarray, np.ndarray]:
        e, t = self.index[i]
        ep, h = self.episodes[e], self.horizon
        frames = [t + j * h for j in range(1, self.steps + 1)]
        return sample_at(ep, t, h), ep.controlled[[t, *frames]], ep.keypoints[frames], ep.spheres[frames]

    def collate(self, items: Sequence[tuple[Sample, np.ndarray, np.ndarray, np.ndarray]]) -> RolloutWindow:
        scene, _ = collate([item[0] for item in items], self.connectivity)
        b, m = scene.batch_size, scene.num_sphere_slots
        spheres = np.zeros((b, self.steps, m, 3), np.float32)
        for i, item in enumerate(items):
            spheres[i, :, : item[3].shape[1]] = item[3]
        return RolloutWindow(
            scene=scene,
            controlled=torch.from_numpy(np.stack([item[1] for item in items]).astype(np.float32)),
            keypoints=torch.from_numpy(np.stack([item[2] for item in items]).astype(np.float32)),
            spheres=torch.from_numpy(spheres),
        )
