"""APM and PPM: the scene -> graph step and the two graph-network modules.

Both take the :class:`~bag_dynamics_training.scene.SceneBatch` tensors (in
that order) and build the graph themselves, the way the reference did:

* positions are moved into the action-local frame, whose origin is the
  controlled object's current position ``action_start``;
* node features (5): local position, radius (``keypoint_radius`` for
  keypoints), flag (1 free, 0 grasped; spheres 1);
* edge features (4) for every receiver r and sender s, self edges included:
  position of r minus position of s, physical-connection flag (keypoint
  connectivity; 0 for any edge touching a sphere);
* global features (4): the controlled object's motion over the horizon
  (``action_end - action_start``) and its radius.

The pushing effector is not a node. Outputs are returned in the input frame.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from bag_dynamics_training.model.config import ModelConfig
from bag_dynamics_training.model.graph_net import EncodeProcessDecode

NODE_FEATURES = 5
EDGE_FEATURES = 4
GLOBAL_FEATURES = 4


class SceneGraphModel(nn.Module):
    """Builds the graph of a scene and runs the encode-process-decode net."""

    def __init__(self, config: ModelConfig, node_out: int) -> None:
        super().__init__()
        self.keypoint_radius = float(config.keypoint_radius)
        self.net = EncodeProcessDecode(NODE_FEATURES, EDGE_FEATURES, GLOBAL_FEATURES, node_out, config)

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
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """(nodes (B, N, 5), edges (B, N, N, 4), globals (B, 4), node mask (B, N))."""
        b, k = keypoints.shape[0], keypoints.shape[1]
        m = spheres.shape[1]
        origin = action_start.unsqueeze(1)
        positions = torch.cat([keypoints, spheres], dim=1) - origin
        radius = torch.cat([torch.full_like(keypoints[..., 0], self.keypoint_radius), sphere_radii], dim=1)
        flag = torch.cat([1.0 - grasped.to(keypoints.dtype), torch.ones_like(sphere_radii)], dim=1)
        nodes = torch.cat([positions, radius.unsqueeze(-1), flag.unsqueeze(-1)], dim=-1)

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
    ) -> list[Tensor]:
        """Raw node outputs (B, N, out) after each processing step (for the loss)."""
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
        )
        return self.net(nodes, edges, globals_, mask)


class PositionModel(SceneGraphModel):
    """PPM: every node's position ``horizon`` steps later."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__(config, node_out=3)
        self.predict_displacement = bool(config.predict_displacement)

    @torch.jit.export
    def to_positions(self, output: Tensor, current: Tensor, action_start: Tensor) -> Tensor:
        """A node output (B, N, 3) -> positions (B, N, 3) in the input frame."""
        if self.predict_displacement:
            return current + output
        return action_start.unsqueeze(1) + output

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
        )
        current = torch.cat([keypoints, spheres], dim=1)
        positions = self.to_positions(outputs[-1], current, action_start)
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
        )
        moving = torch.softmax(outputs[-1], dim=-1)[..., 1]
        k = keypoints.shape[1]
        return moving[:, :k], moving[:, k:]
