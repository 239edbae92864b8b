# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""The action-aware baselines: linear least-squares models of the same inputs
the graph nets see, the sceptic's test of whether a net learned more than
linear kinematics (shared/reference/learned-simulator-practice.md).

* :class:`LinearDynamics`, one step fed back: per keypoint k one map
  ``x_k(t+1) - x_k(t) = [v, a, o, 1] W_k`` with v = x_k(t) - x_k(t-1) (its last
  displacement), a = c(t+1) - c(t) (the controlled object's step), o = c(t) -
  x_k(t) (its offset from the controlled object): 10 x 3 numbers per keypoint.
  Spheres have no identity: one map is shared by every sphere slot.
* :class:`LinearFollow`, open loop from frame 0: per keypoint
  ``x_k(t) - x_k(0) = A_k (c(t) - c(0))`` with A_k 3 x 3 (spheres: one A).

Both are fitted on a task's training split (ridge-regularised least squares,
float64) when a bundle is exported and travel in its manifest
(``baselines``), like the damped-velocity factors.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Self

import numpy as np

from bag_dynamics_training.bags.read import EpisodeArrays
from bag_dynamics_training.errors import DatasetError

LINEAR_DYNAMICS = "linear-dynamics"
LINEAR_FOLLOW = "linear-follow"
FEATURES = 10  # v (3), a (3), o (3), 1
RIDGE = 1e-9  # relative to the features' mean square: keeps a keypoint that never moves solvable


def dynamics_features(current: np.ndarray, previous: np.ndarray, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """(..., P, 3) points now and one step before, (..., 3) controlled object now
    and one step later -> features (..., P, 10)."""
    step = np.broadcast_to((end - start)[..., None, :], current.shape)
    offset = start[..., None, :] - current
    ones = np.ones((*current.shape[:-1], 1), current.dtype)
    return np.concatenate([current - previous, step, offset, ones], axis=-1)


def _solve(gram: np.ndarray, cross: np.ndarray) -> np.ndarray:
    """Ridge solution of (G + lambda I) W = C over leading dims."""
    scale = np.trace(gram, axis1=-2, axis2=-1)[..., None, None] / gram.shape[-1]
    eye = np.eye(gram.shape[-1])
    return np.linalg.solve(gram + RIDGE * np.maximum(scale, 1e-30) * eye, cross)


def _check(episodes: Sequence[EpisodeArrays], what: str) -> int:
    if not episodes:
        raise DatasetError(f"{what}: no training episodes to fit on")
    k = episodes[0].keypoints.shape[1]
    for e in episodes:
        if e.keypoints.shape[1] != k:
            raise DatasetError(f"{what}: episode {e.meta.get('name')!r} has {e.keypoints.shape[1]} keypoints, not {k}")
    return k


@dataclass(frozen=True)
class _LinearMaps:
    """One map per keypoint (K, F, 3) and one for every sphere (F, 3), F = ``inputs``."""

    keypoint_maps: np.ndarray
    sphere_map: np.ndarray
    inputs = 0  # F, per subclass

    def __post_init__(self) -> None:
        f = self.inputs
        if self.keypoint_maps.ndim != 3 or self.keypoint_maps.shape[1:] != (f, 3):
            raise DatasetError(f"keypoint_maps has shape {self.keypoint_maps.shape}, expected (K, {f}, 3)")
        if self.sphere_map.shape != (f, 3):
            raise DatasetError(f"sphere_map has shape {self.sphere_map.shape}, expected ({f}, 3)")

    def to_dict(self) -> dict[str, list]:
        return {"keypoint_maps": self.keypoint_maps.tolist(), "sphere_map": self.sphere_map.tolist()}

    @classmethod
    def from_dict(cls, data: dict) -> Self:
        try:
            return cls(np.asarray(data["keypoint_maps"], np.float64), np.asarray(data["sphere_map"], np.float64))
        except (KeyError, TypeError, ValueError) as error:
            raise DatasetError(f"{cls.__name__} record: {error}") from error


@dataclass(frozen=True)
class LinearDynamics(_LinearMaps):
    """Per-keypoint linear one-step model; ``keypoint_maps`` (K, 10, 3),
    ``sphere_map`` (10, 3)."""

    inputs = FEATURES

    @classmethod
    def fit(cls, episodes: Sequence[EpisodeArrays]) -> LinearDynamics:
        """Least squares over every (t - 1, t, t + 1) of the episodes, t >= 1
        (the frames every model is scored on)."""
        k = _check(episodes, "linear dynamics")
        gram, cross = np.zeros((k, FEATURES, FEATURES)), np.zeros((k, FEATURES, 3))
        sphere_gram, sphere_cross = np.zeros((FEATURES, FEATURES)), np.zeros((FEATURES, 3))
        for e in episodes:
            c = e.controlled.astype(np.float64)
            for points, is_sphere in ((e.keypoints, False), (e.spheres, True)):
                x = points.astype(np.float64)
                if x.shape[1] == 0 or x.shape[0] < 3:
                    continue
                f = dynamics_features(x[1:-1], x[:-2], c[1:-1], c[2:])  # (F-2, P, 10)
                d = x[2:] - x[1:-1]
                if is_sphere:
                    sphere_gram += np.einsum("tpi,tpj->ij", f, f)
                    sphere_cross += np.einsum("tpi,tpj->ij", f, d)
                else:
                    gram += np.einsum("tpi,tpj->pij", f, f)
                    cross += np.einsum("tpi,tpj->pij", f, d)
        sphere_map = _solve(sphere_gram, sphere_cross) if sphere_gram.any() else np.zeros((FEATURES, 3))
        return cls(_solve(gram, cross), sphere_map)

    def step(
        self, keypoints: np.ndarray, previous_keypoints: np.ndarray, spheres: np.ndarray,
        previous_spheres: np.ndarray, start: np.ndarray, end: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
        """One step for batches: keypoints (B, K, 3), spheres (B, M, 3), start/end (B, 3)."""
        fk = dynamics_features(keypoints.astype(np.float64), previous_keypoints, start, end)
        fs = dynamics_features(spheres.astype(np.float64), previous_spheres, start, end)
        kp = keypoints + np.einsum("bki,kij->bkj", fk, self.keypoint_maps)
        sp = spheres + fs @ self.sphere_map
        return kp.astype(np.float32), sp.astype(np.float32)

    def rollout(self, keypoints: np.ndarray, spheres: np.ndarray, trajectory: np.ndarray, steps: int,
                previous_keypoints: np.ndarray | None = None,
                previous_spheres: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
        """Its own predictions fed back: (B, T, K, 3), (B, T, M, 3) after steps
        1..T of ``trajectory`` (B, >= T + 1, 3); at rest unless a previous state is given."""
        if trajectory.shape[1] < steps + 1:
            raise DatasetError(f"a {steps}-step rollout needs {steps + 1} trajectory points, got {trajectory.shape[1]}")
        kp, sp = keypoints, spheres
        prev_kp = keypoints if previous_keypoints is None else previous_keypoints
        prev_sp = spheres if previous_spheres is None else previous_spheres
        out_k, out_s = [], []
        for t in range(steps):
            next_kp, next_sp = self.step(kp, prev_kp, sp, prev_sp, trajectory[:, t], trajectory[:, t + 1])
            prev_kp, prev_sp, kp, sp = kp, sp, next_kp, next_sp
            out_k.append(kp)
            out_s.append(sp)
        return np.stack(out_k, axis=1), np.stack(out_s, axis=1)


@dataclass(frozen=True)
class LinearFollow(_LinearMaps):
    """Open-loop linear follow of the controlled object: ``keypoint_maps``
    (K, 3, 3), ``sphere_map`` (3, 3)."""

    inputs = 3

    @classmethod
    def fit(cls, episodes: Sequence[EpisodeArrays]) -> LinearFollow:
        k = _check(episodes, "linear follow")
        gram, cross = np.zeros((k, 3, 3)), np.zeros((k, 3, 3))
        sphere_gram, sphere_cross = np.zeros((3, 3)), np.zeros((3, 3))
        for e in episodes:
            u = (e.controlled[1:] - e.controlled[:1]).astype(np.float64)  # (F-1, 3)
            dk = (e.keypoints[1:] - e.keypoints[:1]).astype(np.float64)
            gram += np.einsum("ti,tj->ij", u, u)[None]
            cross += np.einsum("ti,tkj->kij", u, dk)
            if e.spheres.shape[1]:
                ds = (e.spheres[1:] - e.spheres[:1]).astype(np.float64)
                sphere_gram += np.einsum("ti,tj->ij", u, u) * ds.shape[1]
                sphere_cross += np.einsum("ti,tmj->ij", u, ds)
        sphere_map = _solve(sphere_gram, sphere_cross) if sphere_gram.any() else np.zeros((3, 3))
        return cls(_solve(gram, cross), sphere_map)

    def rollout(self, keypoints: np.ndarray, spheres: np.ndarray, trajectory: np.ndarray,
                steps: int) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
        """Positions after steps 1..T: (B, T, K, 3), (B, T, M, 3)."""
        if trajectory.shape[1] < steps + 1:
            raise DatasetError(f"a {steps}-step rollout needs {steps + 1} trajectory points, got {trajectory.shape[1]}")
        u = (trajectory[:, 1 : steps + 1] - trajectory[:, :1]).astype(np.float64)  # (B, T, 3)
        kp = keypoints[:, None] + np.einsum("bti,kij->btkj", u, self.keypoint_maps)
        sp = spheres[:, None] + (u @ self.sphere_map)[:, :, None]
        return kp.astype(np.float32), sp.astype(np.float32)


@dataclass(frozen=True)
class LinearBaselines:
    """Both linear baselines of one task, as a bundle carries them."""

    dynamics: LinearDynamics
    follow: LinearFollow

    @classmethod
    def fit(cls, episodes: Sequence[EpisodeArrays]) -> LinearBaselines:
        return cls(LinearDynamics.fit(episodes), LinearFollow.fit(episodes))

    def to_dict(self) -> dict[str, dict]:
        return {LINEAR_DYNAMICS: self.dynamics.to_dict(), LINEAR_FOLLOW: self.follow.to_dict()}

    @classmethod
    def from_dict(cls, data: dict) -> LinearBaselines:
        if LINEAR_DYNAMICS not in data or LINEAR_FOLLOW not in data:
            raise DatasetError(f"linear baselines record needs {LINEAR_DYNAMICS!r} and {LINEAR_FOLLOW!r}")
        return cls(LinearDynamics.from_dict(data[LINEAR_DYNAMICS]), LinearFollow.from_dict(data[LINEAR_FOLLOW]))
