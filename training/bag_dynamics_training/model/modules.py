# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""APM and PPM: the scene -> graph step and the two graph-network modules.

Both take the :class:`~bag_dynamics_training.scene.SceneBatch` tensors (in
that order) and build the graph themselves, the way the reference did:

* positions are moved into the action-local frame, whose origin is the
  controlled object's current position ``action_start``;
* node features (5, or 8 with ``motion_history``): local position, radius
  (``keypoint_radius`` for keypoints), flag (1 free, 0 grasped; spheres 1),
  and with history each node's displacement over the previous step;
* edge features (4) for every receiver r and sender s, self edges included:
  position of r minus position of s, physical-connection flag (keypoint
  connectivity; 0 for any edge touching a sphere);
* global features (4): the controlled object's motion over the horizon
  (``action_end - action_start``) and its radius.

Every feature group and the PPM's target go through a :class:`Normalizer`
whose statistics come from the training data (:meth:`fit_normalization`) and
are buffers, so they travel in checkpoints and in the TorchScript bundle:
callers pass plain metres. The pushing effector is not a node. Outputs are
returned in the input frame.
"""

from __future__ import annotations

from collections.abc import Iterable

import torch
from torch import Tensor, nn

from bag_dynamics_training.model.config import ModelConfig
from bag_dynamics_training.model.graph_net import EncodeProcessDecode

NODE_FEATURES = 5
HISTORY_FEATURES = 3
EDGE_FEATURES = 4
GLOBAL_FEATURES = 4
# A feature whose spread in the training data is below this is constant
# there (a flag that never changes): it is centred but not scaled.
MIN_STD = 1e-6


class Normalizer(nn.Module):
    """(x - mean) / std per feature, with statistics fitted once and frozen."""

    def __init__(self, size: int) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(size))
        self.register_buffer("std", torch.ones(size))
        self.register_buffer("fitted", torch.zeros((), dtype=torch.bool))

    def forward(self, x: Tensor) -> Tensor:
        return (x - self.mean) / self.std

    @torch.jit.export
    def inverse(self, x: Tensor) -> Tensor:
        return x * self.std + self.mean

    def set_statistics(self, total: Tensor, squares: Tensor, count: float) -> None:
        """From sums of x and x**2 over ``count`` samples (float64)."""
        mean = total / count
        std = (squares / count - mean**2).clamp(min=0).sqrt()
        std = torch.where(std < MIN_STD, torch.ones_like(std), std)
        self.mean.copy_(mean.to(self.mean.dtype))
        self.std.copy_(std.to(self.std.dtype))
        self.fitted.fill_(True)

    def statistics(self) -> dict[str, list[float]]:
        return {"mean": self.mean.tolist(), "std": self.std.tolist()}


class _Moments:
    """Masked running sums of x and x**2 over the last dimension's features."""

    def __init__(self) -> None:
        self.total: Tensor | None = None
        self.squares: Tensor | None = None
        self.count = 0.0

    def add(self, x: Tensor, mask: Tensor) -> None:
        x = x.double().reshape(-1, x.shape[-1])
        w = mask.double().reshape(-1, 1)
        total, squares = (x * w).sum(0), (x * x * w).sum(0)
        self.total = total if self.total is None else self.total + total
        self.squares = squares if self.squares is None else self.squares + squares
        self.count += float(w.sum())

    def into(self, normalizer: Normalizer) -> None:
        if self.total is None or self.squares is None or self.count == 0:
            raise ValueError("no samples to fit normalization statistics on")
        normalizer.set_statistics(self.total, self.squares, self.count)


class SceneGraphModel(nn.Module):
    """Builds the graph of a scene and runs the encode-process-decode net."""

    def __init__(self, config: ModelConfig, node_out: int) -> None:
        super().__init__()
        self.keypoint_radius = float(config.keypoint_radius)
        self.motion_history = bool(config.motion_history)
        node_in = NODE_FEATURES + (HISTORY_FEATURES if self.motion_history else 0)
        self.node_norm = Normalizer(node_in)
        self.edge_norm = Normalizer(EDGE_FEATURES)
        self.global_norm = Normalizer(GLOBAL_FEATURES)
        self.net = EncodeProcessDecode(node_in, EDGE_FEATURES, GLOBAL_FEATURES, node_out, config)

    @torch.jit.export
    def graph(
        self,
        keypoints: Tensor,
        grasped: Tensor,
        connectivity: Tensor,
        spheres: Tensor,
        sphere_radii: Tensor,
        sphere_mask: Tensor,
        action_start: Tensor,
        action_end: Tensor,
        action_radius: Tensor,
        previous_keypoints: Tensor,
        previous_spheres: Tensor,
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Raw features in metres: (nodes (B, N, 5 or 8), edges (B, N, N, 4),
        globals (B, 4), node mask (B, N))."""
        b, k = keypoints.shape[0], keypoints.shape[1]
        m = spheres.shape[1]
        origin = action_start.unsqueeze(1)
        current = torch.cat([keypoints, spheres], dim=1)
        positions = current - origin
        radius = torch.cat([torch.full_like(keypoints[..., 0], self.keypoint_radius), sphere_radii], dim=1)
        flag = torch.cat([1.0 - grasped.to(keypoints.dtype), torch.ones_like(sphere_radii)], dim=1)
        parts = [positions, radius.unsqueeze(-1), flag.unsqueeze(-1)]
        if self.motion_history:
            parts.append(current - torch.cat([previous_keypoints, previous_spheres], dim=1))
        nodes = torch.cat(parts, dim=-1)

        n = k + m
        connected = torch.zeros(n, n, dtype=keypoints.dtype, device=keypoints.device)
        connected[:k, :k] = connectivity.to(keypoints.dtype)
        difference = positions.unsqueeze(2) - positions.unsqueeze(1)  # [b, receiver, sender]
        edges = torch.cat([difference, connected.expand(b, n, n).unsqueeze(-1)], dim=-1)

        globals_ = torch.cat([action_end - action_start, action_radius.unsqueeze(-1)], dim=-1)
        mask = torch.cat([torch.ones_like(grasped), sphere_mask], dim=1)
        return nodes, edges, globals_, mask

    @torch.jit.export
    def step_outputs(
        self,
        keypoints: Tensor,
        grasped: Tensor,
        connectivity: Tensor,
        spheres: Tensor,
        sphere_radii: Tensor,
        sphere_mask: Tensor,
        action_start: Tensor,
        action_end: Tensor,
        action_radius: Tensor,
        previous_keypoints: Tensor,
        previous_spheres: Tensor,
    ) -> list[Tensor]:
        """Raw node outputs (B, N, out) after each processing step (normalized
        units: the loss is taken on them)."""
        nodes, edges, globals_, mask = self.graph(
            keypoints,
            grasped,
            connectivity,
            spheres,
            sphere_radii,
            sphere_mask,
            action_start,
            action_end,
            action_radius,
            previous_keypoints,
            previous_spheres,
        )
        # Padded nodes may hold anything finite; normalized they stay finite.
        return self.net(self.node_norm(nodes), self.edge_norm(edges), self.global_norm(globals_), mask)

    def fit_normalization(self, batches: Iterable[tuple[tuple[Tensor, ...], Tensor]]) -> None:
        """Fit every normalizer on (scene inputs, target positions (B, N, 3))
        batches of the training data, clean (without noise)."""
        moments = {"node": _Moments(), "edge": _Moments(), "global": _Moments()}
        target_sums: dict[str, Tensor] = {}
        with torch.no_grad():
            for inputs, target in batches:
                nodes, edges, globals_, mask = self.graph(*inputs)
                moments["node"].add(nodes, mask)
                moments["edge"].add(edges, mask.unsqueeze(2) & mask.unsqueeze(1))
                moments["global"].add(globals_, torch.ones_like(globals_[:, 0], dtype=torch.bool))
                self._add_target(target, inputs, mask, target_sums)
        moments["node"].into(self.node_norm)
        moments["edge"].into(self.edge_norm)
        moments["global"].into(self.global_norm)
        self._fit_target(target_sums)

    def _add_target(self, target: Tensor, inputs: tuple[Tensor, ...], mask: Tensor, sums: dict[str, Tensor]) -> None:
        pass

    def _fit_target(self, sums: dict[str, Tensor]) -> None:
        pass

    def normalization(self) -> dict[str, dict[str, list[float]]]:
        return {
            "node": self.node_norm.statistics(),
            "edge": self.edge_norm.statistics(),
            "global": self.global_norm.statistics(),
        }


class PositionModel(SceneGraphModel):
    """PPM: every node's position ``horizon`` steps later."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__(config, node_out=3)
        self.predict_displacement = bool(config.predict_displacement)
        self.velocity_residual = bool(config.velocity_residual)
        self.target_norm = Normalizer(3)
        # c of the damped-velocity base (fitted with the normalizers; 0 without velocity_residual).
        self.register_buffer("velocity_factor", torch.zeros(()))

    def _load_from_state_dict(self, state_dict: dict, prefix: str, *args: object, **kwargs: object) -> None:
        # Checkpoints from before velocity_residual existed have no factor: theirs is 0.
        state_dict.setdefault(prefix + "velocity_factor", torch.zeros(()))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    @torch.jit.export
    def to_positions(self, output: Tensor, current: Tensor, previous: Tensor, action_start: Tensor) -> Tensor:
        """A normalized node output (B, N, 3) -> positions (B, N, 3) in the input frame."""
        value = self.target_norm.inverse(output)
        if self.predict_displacement:
            return current + self.velocity_factor * (current - previous) + value
        return action_start.unsqueeze(1) + value

    @torch.jit.export
    def normalized_target(self, target: Tensor, current: Tensor, previous: Tensor, action_start: Tensor) -> Tensor:
        """Target positions (B, N, 3) -> the head's normalized target."""
        if self.predict_displacement:
            return self.target_norm(target - current - self.velocity_factor * (current - previous))
        return self.target_norm(target - action_start.unsqueeze(1))

    def _add_target(self, target: Tensor, inputs: tuple[Tensor, ...], mask: Tensor, sums: dict[str, Tensor]) -> None:
        current = torch.cat([inputs[0], inputs[3]], dim=1)
        previous = torch.cat([inputs[9], inputs[10]], dim=1)
        change = target - current if self.predict_displacement else target - inputs[6].unsqueeze(1)
        w = mask.double().unsqueeze(-1)
        d, v = change.double() * w, (current - previous).double() * w
        batch = {"n": w.sum(), "d": d.sum((0, 1)), "dd": (d * d).sum((0, 1)), "v": v.sum((0, 1)),
                 "vv": (v * v).sum((0, 1)), "dv": (d * v).sum((0, 1))}  # fmt: skip
        for key, value in batch.items():
            sums[key] = sums[key] + value if key in sums else value

    def _fit_target(self, sums: dict[str, Tensor]) -> None:
        if not sums:
            raise ValueError("no samples to fit the target statistics on")
        s = sums
        c = float(s["dv"].sum() / s["vv"].sum().clamp(min=1e-30)) if self.velocity_residual else 0.0
        self.velocity_factor.fill_(c)
        # Moments of the residual r = d - c v, per component, from the sums.
        self.target_norm.set_statistics(s["d"] - c * s["v"], s["dd"] - 2 * c * s["dv"] + c * c * s["vv"], float(s["n"]))

    def normalization(self) -> dict[str, dict[str, list[float]]]:
        stats = {**super().normalization(), "target": self.target_norm.statistics()}
        stats["target"]["velocity_factor"] = [float(self.velocity_factor)]
        return stats

    def forward(
        self,
        keypoints: Tensor,
        grasped: Tensor,
        connectivity: Tensor,
        spheres: Tensor,
        sphere_radii: Tensor,
        sphere_mask: Tensor,
        action_start: Tensor,
        action_end: Tensor,
        action_radius: Tensor,
        previous_keypoints: Tensor,
        previous_spheres: Tensor,
    ) -> tuple[Tensor, Tensor]:
        """(keypoints (B, K, 3), spheres (B, M, 3)) ``horizon`` steps later."""
        outputs = self.step_outputs(
            keypoints,
            grasped,
            connectivity,
            spheres,
            sphere_radii,
            sphere_mask,
            action_start,
            action_end,
            action_radius,
            previous_keypoints,
            previous_spheres,
        )
        current = torch.cat([keypoints, spheres], dim=1)
        previous = torch.cat([previous_keypoints, previous_spheres], dim=1)
        positions = self.to_positions(outputs[-1], current, previous, action_start)
        k = keypoints.shape[1]
        return positions[:, :k], positions[:, k:]


class ActivityModel(SceneGraphModel):
    """APM: the probability that each node moves within the horizon."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__(config, node_out=2)

    def forward(
        self,
        keypoints: Tensor,
        grasped: Tensor,
        connectivity: Tensor,
        spheres: Tensor,
        sphere_radii: Tensor,
        sphere_mask: Tensor,
        action_start: Tensor,
        action_end: Tensor,
        action_radius: Tensor,
        previous_keypoints: Tensor,
        previous_spheres: Tensor,
    ) -> tuple[Tensor, Tensor]:
        """(keypoints (B, K), spheres (B, M)): P(moved) per node."""
        outputs = self.step_outputs(
            keypoints,
            grasped,
            connectivity,
            spheres,
            sphere_radii,
            sphere_mask,
            action_start,
            action_end,
            action_radius,
            previous_keypoints,
            previous_spheres,
        )
        moving = torch.softmax(outputs[-1], dim=-1)[..., 1]
        k = keypoints.shape[1]
        return moving[:, :k], moving[:, k:]
