# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""The scene contract: what the graph models take in, batched, and one scene's state.

A scene is the bag's keypoints, the free spheres and the controlled object's
motion over the prediction horizon, all in one input frame (REP 103 metres).
Three types carry it, one per layer:

* :class:`SceneTensors`: the tensors inside the TorchScript modules (a
  NamedTuple, which TorchScript compiles); the modules take one and read its
  fields by name. The exported predictor's public methods (``step``,
  ``rollout``, ``forward``) take the same tensors positionally, in this
  order: that is the bundle's calling convention, stable across bundles.
* :class:`SceneBatch`: the checked builder of :class:`SceneTensors` that
  training, evaluation and benchmarks construct; shapes and dtypes are checked
  when one is built, the way graph_nets' ``GraphsTuple`` is.
* :class:`SceneState`: one scene's state as numpy arrays (no action), checked
  the same way: what the node's adapter, the planner, replay and
  :func:`~bag_dynamics_training.model.candidates.rollout_candidates` pass.

B scenes, K keypoints (the same K and connectivity for the whole batch: one
task, one keypoint spec), M sphere slots (padded):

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
previous_       (B, K, 3)   float32  keypoint positions one time step (the bundle's
 keypoints                           ``time_step``) earlier: the motion history of
                                     models with ``motion_history``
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
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from bag_dynamics_training.errors import BagDynamicsError


class SceneError(BagDynamicsError, ValueError):
    """A scene's tensors do not have the documented shapes or dtypes."""


_FLOAT = torch.float32


# The functional form: class-syntax fields would be strings here (postponed annotations), which
# TorchScript cannot resolve inside containers such as list[SceneTensors] (pytorch#95858).
SCENE_FIELDS = ("keypoints", "grasped", "connectivity", "spheres", "sphere_radii", "sphere_mask", "action_start",
                "action_end", "action_radius", "previous_keypoints", "previous_spheres")  # fmt: skip
SceneTensors = NamedTuple("SceneTensors", [(name, Tensor) for name in SCENE_FIELDS])
SceneTensors.__doc__ = """The scene tensors of the table above, unchecked (TorchScript has no
construction hook): build them through :class:`SceneBatch` outside the modules."""


@dataclass(frozen=True)
class SceneBatch:
    """B scenes, checked at construction; :meth:`tensors` is what the modules take."""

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

    def tensors(self) -> SceneTensors:
        """What the modules take; as a tuple, the predictor's positional order."""
        return SceneTensors(*(getattr(self, f.name) for f in fields(self)))

    def to(self, device: torch.device | str) -> SceneBatch:
        return SceneBatch(*(t.to(device) for t in self.tensors()))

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


@dataclass(frozen=True)
class SceneState:
    """One scene's state, numpy, checked at construction: K keypoints and M
    spheres in one frame (metres). Arrays are taken as float32 (bool for
    ``grasped``), C-contiguous; the previous fields are the state one time
    step earlier, the current ones again for a scene at rest."""

    keypoints: np.ndarray  # float32 (K, 3)
    grasped: np.ndarray  # bool (K,)
    spheres: np.ndarray  # float32 (M, 3)
    sphere_radii: np.ndarray  # float32 (M,)
    previous_keypoints: np.ndarray  # float32 (K, 3)
    previous_spheres: np.ndarray  # float32 (M, 3)

    def __post_init__(self) -> None:
        for f in fields(self):
            dtype = np.bool_ if f.name == "grasped" else np.float32
            object.__setattr__(self, f.name, np.ascontiguousarray(getattr(self, f.name), dtype=dtype))
        if self.keypoints.ndim != 2 or self.keypoints.shape[1] != 3:
            raise SceneError(f"SceneState.keypoints has shape {self.keypoints.shape}, expected (K, 3)")
        if self.spheres.ndim != 2 or self.spheres.shape[1] != 3:
            raise SceneError(f"SceneState.spheres has shape {self.spheres.shape}, expected (M, 3)")
        k, m = self.keypoints.shape[0], self.spheres.shape[0]
        expected = {"grasped": (k,), "sphere_radii": (m,), "previous_keypoints": (k, 3), "previous_spheres": (m, 3)}
        for name, shape in expected.items():
            if getattr(self, name).shape != shape:
                raise SceneError(
                    f"SceneState.{name} has shape {getattr(self, name).shape}, expected {shape} (K={k}, M={m})"
                )

    @classmethod
    def at_rest(cls, keypoints: np.ndarray, grasped: np.ndarray, spheres: np.ndarray, radii: np.ndarray) -> SceneState:
        return cls(keypoints, grasped, spheres, radii, keypoints, spheres)

    @property
    def num_keypoints(self) -> int:
        return self.keypoints.shape[0]

    @property
    def num_spheres(self) -> int:
        return self.spheres.shape[0]

    @property
    def is_at_rest(self) -> bool:
        """Whether the previous state is the current one (no motion history)."""
        return bool(np.array_equal(self.previous_keypoints, self.keypoints)
                    and np.array_equal(self.previous_spheres, self.spheres))  # fmt: skip

    def repeated(self, count: int, device: torch.device | str = "cpu") -> dict[str, Tensor]:
        """The state as batched tensors, ``count`` copies: the predictor's
        keypoints, grasped, spheres, sphere_radii, sphere_mask (all valid),
        previous_keypoints and previous_spheres."""

        def repeat(array: np.ndarray) -> Tensor:
            return torch.from_numpy(np.broadcast_to(array[None], (count, *array.shape)).copy()).to(device)

        batched = {f.name: repeat(getattr(self, f.name)) for f in fields(self)}
        batched["sphere_mask"] = torch.ones(count, self.num_spheres, dtype=torch.bool, device=device)
        return batched
