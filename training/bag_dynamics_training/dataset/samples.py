# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Training samples for horizon h: (frame t, frame t + h) pairs of an episode.

:class:`HorizonSamples` is a PyTorch ``Dataset`` over every (episode, t) with
t - 1 and t + h inside the episode (frame t - 1 is the motion history, so
every model and baseline is scored on the same frames); :func:`collate` stacks samples into a
:class:`~bag_dynamics_training.scene.SceneBatch` and its
:class:`~bag_dynamics_training.scene.SceneTargets`, padding the spheres of
scenes with fewer of them (``sphere_mask`` tells the models which are real).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch.utils.data import Dataset

from bag_dynamics_training.bags.read import EpisodeArrays
from bag_dynamics_training.errors import DatasetError
from bag_dynamics_training.keypoints import KeypointSpec
from bag_dynamics_training.scene import SceneBatch, SceneTargets


@dataclass(frozen=True)
class Sample:
    """One (t, t + h) pair, numpy, unbatched. M spheres."""

    keypoints: np.ndarray  # (K, 3) at t
    grasped: np.ndarray  # (K,)
    spheres: np.ndarray  # (M, 3) at t
    sphere_radii: np.ndarray  # (M,)
    action_start: np.ndarray  # (3,) controlled object at t
    action_end: np.ndarray  # (3,) at t + h
    action_radius: float
    target_keypoints: np.ndarray  # (K, 3) at t + h
    target_spheres: np.ndarray  # (M, 3) at t + h
    previous_keypoints: np.ndarray  # (K, 3) at t - 1
    previous_spheres: np.ndarray  # (M, 3) at t - 1


def sample_at(episode: EpisodeArrays, t: int, horizon: int) -> Sample:
    """The pair (t, t + horizon) of an episode; its history is frame t - 1, or frame 0 itself for t = 0
    (generated recordings start at rest)."""
    before = max(t - 1, 0)
    return Sample(
        keypoints=episode.keypoints[t],
        grasped=episode.grasped[t],
        spheres=episode.spheres[t],
        sphere_radii=episode.sphere_radii[t],
        action_start=episode.controlled[t],
        action_end=episode.controlled[t + horizon],
        action_radius=episode.controlled_radius,
        target_keypoints=episode.keypoints[t + horizon],
        target_spheres=episode.spheres[t + horizon],
        previous_keypoints=episode.keypoints[before],
        previous_spheres=episode.spheres[before],
    )


class HorizonSamples(Dataset):
    """Every (t, t + h) pair of the given episodes, for one keypoint spec."""

    def __init__(self, episodes: Sequence[EpisodeArrays], spec: KeypointSpec, horizon: int) -> None:
        if horizon < 1:
            raise DatasetError(f"horizon must be >= 1, got {horizon}")
        self.episodes = list(episodes)
        self.spec = spec
        self.horizon = horizon
        self.connectivity = torch.from_numpy(spec.connectivity())
        for episode in self.episodes:
            if episode.keypoints.shape[1] != spec.num_keypoints:
                raise DatasetError(
                    f"episode {episode.meta.get('name')!r} has {episode.keypoints.shape[1]} keypoints, "
                    f"the spec {spec.num_keypoints}"
                )
        self.index = [(e, t) for e, ep in enumerate(self.episodes) for t in range(1, ep.num_frames - horizon)]

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> Sample:
        e, t = self.index[i]
        return sample_at(self.episodes[e], t, self.horizon)

    def collate(self, samples: Sequence[Sample]) -> tuple[SceneBatch, SceneTargets]:
        return collate(samples, self.connectivity)


def collate(samples: Sequence[Sample], connectivity: torch.Tensor) -> tuple[SceneBatch, SceneTargets]:
    """Stack samples, padding spheres to the most any sample has."""
    b = len(samples)
    m = max(s.spheres.shape[0] for s in samples)
    spheres = np.zeros((b, m, 3), np.float32)
    target_spheres = np.zeros((b, m, 3), np.float32)
    previous_spheres = np.zeros((b, m, 3), np.float32)
    radii = np.ones((b, m), np.float32)  # padding gets a harmless radius
    mask = np.zeros((b, m), bool)
    for i, s in enumerate(samples):
        n = s.spheres.shape[0]
        spheres[i, :n], target_spheres[i, :n], previous_spheres[i, :n] = s.spheres, s.target_spheres, s.previous_spheres
        radii[i, :n], mask[i, :n] = s.sphere_radii, True

    def stack(name: str, dtype: type = np.float32) -> torch.Tensor:
        return torch.from_numpy(np.stack([getattr(s, name) for s in samples]).astype(dtype))

    batch = SceneBatch(
        keypoints=stack("keypoints"),
        grasped=stack("grasped", bool),
        connectivity=connectivity,
        spheres=torch.from_numpy(spheres),
        sphere_radii=torch.from_numpy(radii),
        sphere_mask=torch.from_numpy(mask),
        action_start=stack("action_start"),
        action_end=stack("action_end"),
        action_radius=torch.tensor([s.action_radius for s in samples], dtype=torch.float32),
        previous_keypoints=stack("previous_keypoints"),
        previous_spheres=torch.from_numpy(previous_spheres),
    )
    return batch, SceneTargets(keypoints=stack("target_keypoints"), spheres=torch.from_numpy(target_spheres))
