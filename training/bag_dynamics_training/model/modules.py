# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""APM and PPM: the scene -> graph step and the two graph-network modules.

Both take a :class:`~bag_dynamics_training.scene.SceneTensors` and build the
graph themselves, the way the reference did:

* positions are moved into the action-local frame, whose origin is the
  controlled object's current position ``action_start``;
* node features (5, or 8 with ``motion_history``): local position, radius
  (``keypoint_radius`` for keypoints), flag (1 free, 0 grasped; spheres 1),
  and with history each node's displacement over the previous step;
* edge features (4) for every receiver r and sender s, self edges included:
  position of r minus position of s, physical-connection flag (keypoint
  connectivity; 0 for any edge touching a sphere);
* edges: every ordered pair (``edges: full``, the paper's), or with
  ``edges: radius`` the keypoint connectivity plus every pair closer than
  ``edge_radius`` in world space, no self edges (MeshGraphNets' mesh and world
  edges), as an edge list with receiver and sender indices; with
  ``edge_distance: surface`` the radius bounds the gap between the nodes'
  surfaces (centre distance less both radii) instead;
* global features (4): the controlled object's motion over the horizon
  (``action_end - action_start``) and its radius;
* with ``mesh_space`` (MeshGraphNets' mesh space): nodes also carry their
  position in the bag's rest template (a buffer fitted on the training data:
  the mean frame-0 shape about its centroid; zeros for spheres) and a
  keypoint flag (4 more), edges the template offset of r and s and its norm
  (0 for edges touching a sphere) and the world offset's norm (5 more).

Every feature group and the PPM's target go through a :class:`Normalizer`
whose statistics come from the training data (:meth:`fit_normalization`) and
are buffers, so they travel in checkpoints and in the TorchScript bundle:
callers pass plain metres. The pushing effector is not a node. Outputs are
returned in the input frame.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import NamedTuple

import torch
from torch import Tensor, nn

from bag_dynamics_training.model.config import ModelConfig
from bag_dynamics_training.model.graph_net import EncodeProcessDecode, SparseEncodeProcessDecode
from bag_dynamics_training.scene import SceneTensors

# The parts of a scene's graph that a rollout does not change (:meth:`SceneGraphModel.static_graph`), B scenes
# of N nodes: node_fixed (B, N, 2) each node's radius and free flag; node_static (B, N, 4) its rest-template
# position and keypoint flag with mesh_space (else (B, N, 0)); pairs (N, N, P) per [receiver, sender] the
# connection flag and the template offset and its norm; mask (B, N) the node mask. Radius graphs also:
# candidates (B, N, N) the pairs an edge may join (no self edges, no padded node), connected (N, N) the physical
# connections, and with edge_distance surface reach2 (B, N, N) the squared centre distance below which two
# nodes' surfaces are closer than edge_radius; empty where unused. (The functional form, as SceneTensors.)
GRAPH_STATIC_FIELDS = ("node_fixed", "node_static", "pairs", "mask", "candidates", "connected", "reach2")
StaticGraph = NamedTuple("StaticGraph", [(name, Tensor) for name in GRAPH_STATIC_FIELDS])

NODE_FEATURES = 5
HISTORY_FEATURES = 3
MESH_NODE_FEATURES = 4
EDGE_FEATURES = 4
MESH_EDGE_FEATURES = 5
GLOBAL_FEATURES = 4
LINEAR_FEATURES = 10  # the linear prior's per-node features (model/linear.py): v, a, o, 1
# A feature whose spread in the training data is below this is constant
# there (a flag that never changes): it is centred but not scaled.
MIN_STD = 1e-6


def linear_features(current: Tensor, previous: Tensor, action_start: Tensor, action_end: Tensor) -> Tensor:
    """Per-node features of the linear prior (B, N, 10): last displacement, the
    controlled object's motion, the node's offset from it, 1 (model/linear.py)."""
    n = current.shape[1]
    step = (action_end - action_start).unsqueeze(1).expand(-1, n, -1)
    offset = action_start.unsqueeze(1) - current
    return torch.cat([current - previous, step, offset, torch.ones_like(current[..., :1])], dim=-1)


def _ridge(gram: Tensor, cross: Tensor) -> Tensor:
    """Least squares from sums (float64), ridge-regularised relative to the
    features' scale so that a node that never moves stays solvable."""
    scale = torch.diagonal(gram, dim1=-2, dim2=-1).mean(-1).clamp(min=1e-30)
    eye = torch.eye(gram.shape[-1], dtype=gram.dtype)
    return torch.linalg.solve(gram + 1e-9 * scale[..., None, None] * eye, cross)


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
        self.mesh_space = bool(config.mesh_space)
        self.radius_edges = config.edges == "radius"
        self.edge_radius = float(config.edge_radius)
        self.surface_edges = config.edge_distance == "surface"
        node_in = NODE_FEATURES + (HISTORY_FEATURES if self.motion_history else 0)
        node_in += MESH_NODE_FEATURES if self.mesh_space else 0
        edge_in = EDGE_FEATURES + (MESH_EDGE_FEATURES if self.mesh_space else 0)
        self.node_norm = Normalizer(node_in)
        self.edge_norm = Normalizer(edge_in)
        self.global_norm = Normalizer(GLOBAL_FEATURES)
        # The rest template (K, 3) of mesh_space models; its K comes with the data (fit_template or a checkpoint).
        self.register_buffer("template", torch.zeros(0, 3))
        net = SparseEncodeProcessDecode if self.radius_edges else EncodeProcessDecode
        self.net = net(node_in, edge_in, GLOBAL_FEATURES, node_out, config)

    def _load_from_state_dict(self, state_dict: dict, prefix: str, *args: object, **kwargs: object) -> None:
        # Buffers sized by the keypoint count take the checkpoint's size.
        for name in self._sized_buffers():
            key = prefix + name
            if key in state_dict and getattr(self, name).shape != state_dict[key].shape:
                setattr(self, name, torch.zeros_like(state_dict[key]))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def _sized_buffers(self) -> tuple[str, ...]:
        return ("template",)

    def fit_template(self, rest_keypoints: Tensor) -> None:
        """The rest template from frame-0 keypoints (E, K, 3) of the training
        episodes: their mean shape about the centroid."""
        centred = rest_keypoints.double() - rest_keypoints.double().mean(dim=1, keepdim=True)
        self.template = centred.mean(dim=0).to(self.template.dtype)

    @torch.jit.export
    def graph(self, scene: SceneTensors) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]:
        """Raw features in metres: (nodes (B, N, F_node), edges, globals (B, 4),
        node mask (B, N), receivers, senders). Full graph: edges (B, N, N,
        F_edge), no indices (empty). Radius graph: edges (E, F_edge) and their
        receivers and senders (E,), indices into the flattened nodes (B * N)."""
        return self.graph_with(scene, self.static_graph(scene))

    @torch.jit.export
    def static_graph(self, scene: SceneTensors) -> StaticGraph:
        """The parts of the scene's graph that come from what a rollout does not change (the keypoint
        connectivity, the rest template, the grasp flags, the spheres' radii and mask), made once per rollout
        instead of at every step: a :data:`StaticGraph`."""
        keypoints, spheres, like = scene.keypoints, scene.spheres, scene.keypoints
        b, k, m = keypoints.shape[0], keypoints.shape[1], spheres.shape[1]
        n = k + m
        template = torch.zeros(n, 3, dtype=like.dtype, device=like.device)
        node_static = torch.zeros(n, 0, dtype=like.dtype, device=like.device)
        if self.mesh_space:
            if self.template.shape[0] != k:
                raise ValueError(f"the rest template has {self.template.shape[0]} keypoints, the scene {k}")
            template[:k] = self.template.to(like.dtype)
            is_keypoint = torch.zeros(n, 1, dtype=like.dtype, device=like.device)
            is_keypoint[:k] = 1.0
            node_static = torch.cat([template, is_keypoint], dim=-1)
        connected = torch.zeros(n, n, dtype=like.dtype, device=like.device)
        connected[:k, :k] = scene.connectivity.to(like.dtype)
        pair_parts = [connected.unsqueeze(-1)]
        if self.mesh_space:
            both = torch.zeros(n, n, 1, dtype=like.dtype, device=like.device)
            both[:k, :k] = 1.0
            mesh = (template.unsqueeze(1) - template.unsqueeze(0)) * both
            pair_parts += [mesh, torch.linalg.vector_norm(mesh, dim=-1, keepdim=True)]
        pairs = torch.cat(pair_parts, dim=-1)
        radius = torch.cat([torch.full_like(keypoints[..., 0], self.keypoint_radius), scene.sphere_radii], dim=1)
        flag = torch.cat([1.0 - scene.grasped.to(like.dtype), torch.ones_like(scene.sphere_radii)], dim=1)
        mask = torch.cat([torch.ones_like(scene.grasped), scene.sphere_mask], dim=1)
        candidates = torch.zeros(0, dtype=torch.bool, device=like.device)
        physical = candidates
        reach2 = torch.zeros(0, dtype=like.dtype, device=like.device)
        if self.radius_edges:
            eye = torch.eye(n, dtype=torch.bool, device=like.device)
            candidates = ~eye & mask.unsqueeze(2) & mask.unsqueeze(1)
            physical = pairs[..., 0] > 0
            if self.surface_edges:
                reach2 = (self.edge_radius + radius.unsqueeze(2) + radius.unsqueeze(1)).square()
        return StaticGraph(
            torch.stack([radius, flag], dim=-1), node_static.expand(b, n, node_static.shape[-1]), pairs, mask,
            candidates, physical, reach2,
        )  # fmt: skip

    @torch.jit.export
    def graph_with(
        self, scene: SceneTensors, static: StaticGraph
    ) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]:
        """:meth:`graph` with its :meth:`static_graph` made already (once per rollout, for its scenes)."""
        keypoints, spheres = scene.keypoints, scene.spheres
        action_start = scene.action_start
        b = keypoints.shape[0]
        n = keypoints.shape[1] + spheres.shape[1]
        if static.node_fixed.shape[0] != b or static.node_fixed.shape[1] != n:
            raise ValueError(f"the static graph is of {static.node_fixed.shape[0]} scenes of "
                             f"{static.node_fixed.shape[1]} nodes, the scene of {b} of {n}")  # fmt: skip
        pairs = static.pairs
        origin = action_start.unsqueeze(1)
        current = torch.cat([keypoints, spheres], dim=1)
        positions = current - origin
        parts = [positions, static.node_fixed]
        if self.motion_history:
            parts.append(current - torch.cat([scene.previous_keypoints, scene.previous_spheres], dim=1))
        if self.mesh_space:
            parts.append(static.node_static)
        nodes = torch.cat(parts, dim=-1)

        receivers = torch.zeros(0, dtype=torch.long, device=keypoints.device)
        senders = receivers
        if self.radius_edges:
            # Squared distances as x^2 + y^2 + z^2 of three (b, n, n) planes: the same sums as
            # ``difference.square().sum(-1)`` over (b, n, n, 3), whose reduction over 3 wide rows was the graph
            # build's slowest op (0.25 ms per 32 scenes). Only the edges' differences are made, from the nodes.
            coordinates = positions.transpose(1, 2)
            squares = (coordinates.unsqueeze(3) - coordinates.unsqueeze(2)).square()  # (b, 3, receiver, sender)
            distance2 = squares[:, 0] + squares[:, 1] + squares[:, 2]
            if self.surface_edges:
                near = distance2 < static.reach2
            else:
                near = distance2 < self.edge_radius**2
            near = (near | static.connected) & static.candidates
            index = near.nonzero()  # (E, 3): scene, receiver, sender; row-major, so deterministic
            receivers = index[:, 0] * n + index[:, 1]
            senders = index[:, 0] * n + index[:, 2]
            flat = positions.reshape(b * n, 3)
            difference = flat.index_select(0, receivers) - flat.index_select(0, senders)
            pairs = pairs.reshape(n * n, -1).index_select(0, index[:, 1] * n + index[:, 2])
        else:
            difference = positions.unsqueeze(2) - positions.unsqueeze(1)  # [b, receiver, sender]
            pairs = pairs.expand(b, n, n, pairs.shape[-1])
        edge_parts = [difference, pairs[..., :1]]
        if self.mesh_space:
            edge_parts += [pairs[..., 1:], torch.linalg.vector_norm(difference, dim=-1, keepdim=True)]
        edges = torch.cat(edge_parts, dim=-1)

        return nodes, edges, self.globals_of(scene), static.mask, receivers, senders

    @torch.jit.export
    def globals_of(self, scene: SceneTensors) -> Tensor:
        """The graph's global features (B, 4): the action's displacement over the step and its radius. They
        alone differ between the graphs of the h=1 and the h=5 step from one state (predictor.py's anchors)."""
        return torch.cat([scene.action_end - scene.action_start, scene.action_radius.unsqueeze(-1)], dim=-1)

    @torch.jit.export
    def step_outputs(self, scene: SceneTensors) -> list[Tensor]:
        """Raw node outputs (B, N, out) after each processing step (normalized
        units: the loss is taken on them)."""
        return self.outputs(self.graph(scene), False)

    def outputs(self, graph: tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor], last_only: bool) -> list[Tensor]:
        """The net's outputs on :meth:`graph`'s features: every step's, or the last one's alone."""
        nodes, edges, globals_, mask, receivers, senders = graph
        # Padded nodes may hold anything finite; normalized they stay finite.
        return self.net(
            self.node_norm(nodes), self.edge_norm(edges), self.global_norm(globals_), mask, receivers, senders,
            last_only,
        )  # fmt: skip

    def builds_the_graph_of(self, other: SceneGraphModel) -> bool:
        """Whether :meth:`graph` gives ``other``'s features for every scene:
        the same settings and rest template (an APM and a PPM trained on one
        task's data have them), so a two-stage step builds one graph for both."""
        settings = ("keypoint_radius", "motion_history", "mesh_space", "radius_edges", "edge_radius", "surface_edges")
        return all(getattr(self, name) == getattr(other, name) for name in settings) and bool(
            self.template.shape == other.template.shape and torch.equal(self.template, other.template)
        )

    def fit_normalization(self, batches: Iterable[tuple[SceneTensors, Tensor]]) -> None:
        """Fit every normalizer on (scene, target positions (B, N, 3)) batches
        of the training data, clean (without noise)."""
        moments = {"node": _Moments(), "edge": _Moments(), "global": _Moments()}
        target_sums: dict[str, Tensor] = {}
        with torch.no_grad():
            for scene, target in batches:
                nodes, edges, globals_, mask, receivers, _ = self.graph(scene)
                moments["node"].add(nodes, mask)
                # A radius graph's edges are all between valid nodes.
                edge_mask = torch.ones_like(receivers, dtype=torch.bool) if self.radius_edges else (
                    mask.unsqueeze(2) & mask.unsqueeze(1))  # fmt: skip
                moments["edge"].add(edges, edge_mask)
                moments["global"].add(globals_, torch.ones_like(globals_[:, 0], dtype=torch.bool))
                self._add_target(target, scene, mask, target_sums)
        moments["node"].into(self.node_norm)
        moments["edge"].into(self.edge_norm)
        moments["global"].into(self.global_norm)
        self._fit_target(target_sums)

    def _add_target(self, target: Tensor, scene: SceneTensors, mask: Tensor, sums: dict[str, Tensor]) -> None:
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
        self.linear_prior = bool(config.linear_prior)
        self.target_norm = Normalizer(3)
        # c of the damped-velocity base (fitted with the normalizers; 0 without velocity_residual).
        self.register_buffer("velocity_factor", torch.zeros(()))
        # The linear prior's maps (fitted with the normalizers): per keypoint (K, 10, 3), one for spheres (10, 3).
        self.register_buffer("linear_keypoint", torch.zeros(0, LINEAR_FEATURES, 3))
        self.register_buffer("linear_sphere", torch.zeros(LINEAR_FEATURES, 3))

    def _sized_buffers(self) -> tuple[str, ...]:
        return ("template", "linear_keypoint")

    def _load_from_state_dict(self, state_dict: dict, prefix: str, *args: object, **kwargs: object) -> None:
        # Checkpoints from before velocity_residual and linear_prior existed have neither: theirs are 0.
        state_dict.setdefault(prefix + "velocity_factor", torch.zeros(()))
        state_dict.setdefault(prefix + "linear_keypoint", torch.zeros(0, LINEAR_FEATURES, 3))
        state_dict.setdefault(prefix + "linear_sphere", torch.zeros(LINEAR_FEATURES, 3))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    @torch.jit.export
    def prior_step(self, current: Tensor, previous: Tensor, action_start: Tensor, action_end: Tensor) -> Tensor:
        """The displacement (B, N, 3) the head's output corrects: the linear
        prior's, the damped velocity's, or zero."""
        if not self.linear_prior:
            return self.velocity_factor * (current - previous)
        k = self.linear_keypoint.shape[0]
        features = linear_features(current, previous, action_start, action_end)
        # Each keypoint's own map as one batched GEMM over keypoints: the einsum's sums (bitwise), 3x faster
        # on one scene, where a rollout step's ops cost their dispatch.
        keypoints = torch.bmm(features[:, :k].transpose(0, 1), self.linear_keypoint).transpose(0, 1)
        spheres = torch.matmul(features[:, k:], self.linear_sphere)
        return torch.cat([keypoints, spheres], dim=1)

    @torch.jit.export
    def to_positions(
        self, output: Tensor, current: Tensor, previous: Tensor, action_start: Tensor, action_end: Tensor
    ) -> Tensor:
        """A normalized node output (B, N, 3) -> positions (B, N, 3) in the input frame."""
        value = self.target_norm.inverse(output)
        if self.predict_displacement:
            return current + self.prior_step(current, previous, action_start, action_end) + value
        return action_start.unsqueeze(1) + value

    @torch.jit.export
    def normalized_target(
        self, target: Tensor, current: Tensor, previous: Tensor, action_start: Tensor, action_end: Tensor
    ) -> Tensor:
        """Target positions (B, N, 3) -> the head's normalized target."""
        if self.predict_displacement:
            return self.target_norm(target - current - self.prior_step(current, previous, action_start, action_end))
        return self.target_norm(target - action_start.unsqueeze(1))

    def _add_target(self, target: Tensor, scene: SceneTensors, mask: Tensor, sums: dict[str, Tensor]) -> None:
        current = torch.cat([scene.keypoints, scene.spheres], dim=1)
        previous = torch.cat([scene.previous_keypoints, scene.previous_spheres], dim=1)
        change = target - current if self.predict_displacement else target - scene.action_start.unsqueeze(1)
        w = mask.double().unsqueeze(-1)
        d, v = change.double() * w, (current - previous).double() * w
        batch = {"n": w.sum(), "d": d.sum((0, 1)), "dd": (d * d).sum((0, 1)), "v": v.sum((0, 1)),
                 "vv": (v * v).sum((0, 1)), "dv": (d * v).sum((0, 1))}  # fmt: skip
        if self.linear_prior:
            k = scene.keypoints.shape[1]
            f = linear_features(current.double(), previous.double(), scene.action_start.double(),
                                scene.action_end.double()) * w  # fmt: skip
            fk, dk, fs, ds = f[:, :k], d[:, :k], f[:, k:], d[:, k:]
            batch.update(
                kgram=torch.einsum("bki,bkj->kij", fk, fk), kcross=torch.einsum("bki,bkj->kij", fk, dk),
                kdd=(dk * dk).sum(0), sgram=torch.einsum("bmi,bmj->ij", fs, fs),
                scross=torch.einsum("bmi,bmj->ij", fs, ds), sdd=(ds * ds).sum((0, 1)),
            )  # fmt: skip
        for key, value in batch.items():
            sums[key] = sums[key] + value if key in sums else value

    def _fit_target(self, sums: dict[str, Tensor]) -> None:
        if not sums:
            raise ValueError("no samples to fit the target statistics on")
        s = sums
        if self.linear_prior:
            wk, ws = _ridge(s["kgram"], s["kcross"]), _ridge(s["sgram"], s["scross"])
            self.linear_keypoint = wk.to(self.linear_sphere.dtype)
            self.linear_sphere.copy_(ws.to(self.linear_sphere.dtype))
            # Moments of the residual r = d - f W per component, from the sums (f[..., 9] is the constant 1).
            first = (s["kcross"][:, 9] - torch.einsum("ki,kij->kj", s["kgram"][:, 9], wk)).sum(0)
            first = first + s["scross"][9] - s["sgram"][9] @ ws
            second = (s["kdd"] - 2 * torch.einsum("kij,kij->kj", wk, s["kcross"])
                      + torch.einsum("kij,kil,klj->kj", wk, s["kgram"], wk)).sum(0)  # fmt: skip
            second = second + s["sdd"] - 2 * (ws * s["scross"]).sum(0) + torch.einsum("ij,il,lj->j", ws, s["sgram"], ws)
            self.target_norm.set_statistics(first, second, float(s["n"]))
            return
        c = float(s["dv"].sum() / s["vv"].sum().clamp(min=1e-30)) if self.velocity_residual else 0.0
        self.velocity_factor.fill_(c)
        # Moments of the residual r = d - c v, per component, from the sums.
        self.target_norm.set_statistics(s["d"] - c * s["v"], s["dd"] - 2 * c * s["dv"] + c * c * s["vv"], float(s["n"]))

    def normalization(self) -> dict[str, dict[str, list[float]]]:
        stats = {**super().normalization(), "target": self.target_norm.statistics()}
        stats["target"]["velocity_factor"] = [float(self.velocity_factor)]
        return stats

    def forward(
        self, scene: SceneTensors, graph: tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor] | None = None
    ) -> tuple[Tensor, Tensor]:
        """(keypoints (B, K, 3), spheres (B, M, 3)) ``horizon`` steps later;
        ``graph``: the scene's :meth:`graph` if built already (by an APM of the
        same graph settings, :meth:`builds_the_graph_of`)."""
        if graph is None:
            graph = self.graph(scene)
        return self.from_output(scene, self.outputs(graph, True)[-1])

    def from_output(self, scene: SceneTensors, output: Tensor) -> tuple[Tensor, Tensor]:
        """(keypoints, spheres) from the net's last node output (B, N, 3), normalized."""
        current = torch.cat([scene.keypoints, scene.spheres], dim=1)
        previous = torch.cat([scene.previous_keypoints, scene.previous_spheres], dim=1)
        positions = self.to_positions(output, current, previous, scene.action_start, scene.action_end)
        k = scene.keypoints.shape[1]
        return positions[:, :k], positions[:, k:]


class ActivityModel(SceneGraphModel):
    """APM: the probability that each node moves within the horizon."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__(config, node_out=2)

    def forward(
        self, scene: SceneTensors, graph: tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor] | None = None
    ) -> tuple[Tensor, Tensor]:
        """(keypoints (B, K), spheres (B, M)): P(moved) per node; ``graph`` as
        :meth:`PositionModel.forward`'s."""
        if graph is None:
            graph = self.graph(scene)
        return self.from_output(scene, self.outputs(graph, True)[-1])

    def from_output(self, scene: SceneTensors, output: Tensor) -> tuple[Tensor, Tensor]:
        """(keypoints, spheres) P(moved) from the net's last node output (B, N, 2), logits."""
        moving = torch.softmax(output, dim=-1)[..., 1]
        k = scene.keypoints.shape[1]
        return moving[:, :k], moving[:, k:]
