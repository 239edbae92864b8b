# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""The scene contract: what the graph models take in, batched.

A scene is the bag's keypoints, the free spheres and the controlled object's
motion over the prediction horizon, all in one input frame (REP 103 metres).
Every model, the training loop and the ROS node pass scenes as a
:class:`SceneBatch`; shapes are checked when one is built, the way graph_nets'
``GraphsTuple`` is. B scenes, K keypoints (the same K and connectivity for the
whole batch: one task, one keypoint spec), M sphere slots (padded):

==============  ==========  =======  =====================================================
field           shape       dtype    meaning
==============  ==========  =======  =====================================================
keypoints       (B, K, 3)   float32  keypoint positions
grasped         (B, K)      bool     keypoint held in place by a gripper
connectivity    (K, K)      bool     physical connection between keypoints (symmetric)
spheres         (B, M, 3)   float32  sphere centres; rows where ``sphere_mask`` is False
                                     are padding and never influence a valid node
sphere_radii    (B, M)      float32  sphere radii (> 0 where valid)
sphere_mask     (B, M)      bool     which sphere slots hold a sphere
action_start    (B, 3)      float32  controlled object's position now
action_end      (B, 3)      float32  its position ``horizon`` steps later
action_radius   (B,)        float32  its radius (the effector's, or 1e-5 for a handle)
previous_       (B, K, 3)   float32  keypoint positions one step (0.1 s) earlier: the
 keypoints                           motion history of models with ``motion_history``
previous_       (B, M, 3)   float32  sphere centres one step earlier
 spheres
==============  ==========  =======  =====================================================

A scene at rest has its current positions as previous ones. Models without
motion history (the paper's reference variant) ignore both previous fields.

The models build node, edge and global features from these themselves (in the
action-local frame) and return positions in the input frame.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch

from bag_dynamics_training.errors import BagDynamicsError


class SceneError(BagDynamicsError, ValueError):
    """A scene's tensors do not have the documented shapes or dtypes."""


_FLOAT = torch.float32


@dataclass(frozen=True)
class SceneBatch:
    keypoints: torch.Tensor
    grasped: torch.Tensor
    connectivity: torch.Tensor
    spheres: torch.Tensor
    sphere_radii: torch.Tensor
    sphere_mask: torch.Tensor
    action_start: torch.Tensor
    action_end: torch.Tensor
    action_radius: torch.Tensor
    previous_keypoints: torch.Tensor
    previous_spheres: torch.Tensor

    def __post_init__(self) -> None:
        if self.keypoints.dim() != 3 or self.keypoints.shape[-1] != 3:
            raise SceneError(f"keypoints has shape {tuple(self.keypoints.shape)}, expected (B, K, 3)")
        if self.spheres.dim() != 3 or self.spheres.shape[-1] != 3:
            raise SceneError(f"spheres has shape {tuple(self.spheres.shape)}, expected (B, M, 3)")
        b, k = self.keypoints.shape[:2]
        m = self.spheres.shape[1]
        if self.spheres.shape[0] != b:
            raise SceneError(f"spheres has batch size {self.spheres.shape[0]}, keypoints {b}")
        expected = {
            "keypoints": ((b, k, 3), _FLOAT),
            "grasped": ((b, k), torch.bool),
            "connectivity": ((k, k), torch.bool),
            "spheres": ((b, m, 3), _FLOAT),
            "sphere_radii": ((b, m), _FLOAT),
            "sphere_mask": ((b, m), torch.bool),
            "action_start": ((b, 3), _FLOAT),
            "action_end": ((b, 3), _FLOAT),
            "action_radius": ((b,), _FLOAT),
            "previous_keypoints": ((b, k, 3), _FLOAT),
            "previous_spheres": ((b, m, 3), _FLOAT),
        }
        for name, (shape, dtype) in expected.items():
            value = getattr(self, name)
            if tuple(value.shape) != shape:
                raise SceneError(f"{name} has shape {tuple(value.shape)}, expected {shape} (B={b}, K={k}, M={m})")
            if value.dtype != dtype:
                raise SceneError(f"{name} has dtype {value.dtype}, expected {dtype}")
        if not torch.equal(self.connectivity, self.connectivity.T):
            raise SceneError("connectivity is not symmetric")

    @property
    def batch_size(self) -> int:
        return self.keypoints.shape[0]

    @property
    def num_keypoints(self) -> int:
        return self.keypoints.shape[1]

    @property
    def num_sphere_slots(self) -> int:
        return self.spheres.shape[1]

    def inputs(self) -> tuple[torch.Tensor, ...]:
        """The tensors in the order the models' ``forward`` takes them."""
        return tuple(getattr(self, f.name) for f in fields(self))

    def to(self, device: torch.device | str) -> SceneBatch:
        return SceneBatch(*(t.to(device) for t in self.inputs()))

    def replace(self, **changes: torch.Tensor) -> SceneBatch:
        """A copy with some fields replaced (checked again)."""
        return SceneBatch(**{f.name: changes.get(f.name, getattr(self, f.name)) for f in fields(self)})


@dataclass(frozen=True)
class SceneTargets:
    """Ground truth ``horizon`` steps later: keypoints (B, K, 3), spheres (B, M, 3)."""

    keypoints: torch.Tensor
    spheres: torch.Tensor

    def to(self, device: torch.device | str) -> SceneTargets:
        return SceneTargets(self.keypoints.to(device), self.spheres.to(device))
