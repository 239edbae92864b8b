# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Two sparse graph nets of one architecture run as one: an APM and a PPM on the graph they share.

A two-stage step runs an APM and a PPM over the same graph. On one scene (a
node's single rollout) each of their small GEMMs and elementwise ops costs
its dispatch far more than its arithmetic, so :class:`PairedNet` runs both
with every tensor stacked on a leading model dimension, (2, rows, features):
one batched GEMM (``baddbmm``) per layer for the two, half the ops.

:func:`pair` stacks each pair of weights once and makes the two nets'
parameters views of the stack, so a saved bundle holds every weight once.
The stacked computation is the nets' own (the same layers, features and
sums), not a new model: outputs equal to float rounding (batched GEMM and an
unfused LayerNorm affine sum in another order).
"""

# No `from __future__ import annotations`: TorchScript reads the class-level attribute annotations as types.
import torch
from torch import Tensor, nn

from bag_dynamics_training.model.graph_net import (
    GEMM_NORM_ROWS,
    MLP,
    EdgeMLP,
    LayerNorm,
    NodeMLP,
    SparseEncodeProcessDecode,
    layer_norm_by_gemm,
)
from bag_dynamics_training.model.modules import SceneGraphModel

__all__ = ["PairedNet", "can_pair", "pair", "unalias"]

# The leading dimension of every stacked tensor is 2: the first net's (an APM's), then the second's (a PPM's)
# (a literal in the scripted code: TorchScript reads no module globals).


class StackedMLP(nn.Module):
    """:class:`~bag_dynamics_training.model.graph_net.MLP` layers of two nets on (2, rows, features)."""

    weights: list[Tensor]
    biases: list[Tensor]

    def __init__(self, weights: list[Tensor], biases: list[Tensor], norm: tuple[Tensor, Tensor, float] | None) -> None:
        super().__init__()
        self.weights = weights  # (2, out, in) each
        self.biases = biases  # (2, out) each
        self.layer_norm = norm is not None
        self.norm_weight, self.norm_bias, self.eps = norm if norm is not None else (torch.ones(0), torch.zeros(0), 0.0)
        self.gemm_rows = GEMM_NORM_ROWS

    def forward(self, x: Tensor) -> Tensor:
        for i in range(len(self.weights)):
            x = torch.relu_(torch.baddbmm(self.biases[i].unsqueeze(1), x, self.weights[i].transpose(1, 2)))
        if self.layer_norm:
            x = stacked_layer_norm(x, self.norm_weight, self.norm_bias, self.eps, self.gemm_rows)
        return x


def stacked_layer_norm(x: Tensor, weight: Tensor, bias: Tensor, eps: float, gemm_rows: int) -> Tensor:
    """Each model's LayerNorm over the last dimension of (2, rows, features), as :class:`LayerNorm` computes it."""
    if x.shape[1] < gemm_rows:
        normalized = nn.functional.layer_norm(x, [x.shape[-1]], None, None, eps)
        return torch.addcmul(bias.unsqueeze(1), normalized, weight.unsqueeze(1))
    return layer_norm_by_gemm(x, weight.unsqueeze(1), bias.unsqueeze(1), eps)


class StackedNodeMLP(nn.Module):
    """:class:`NodeMLP` of two nets: the first layer's global part once per scene."""

    def __init__(self, first_weight: Tensor, first_bias: Tensor, split: int, rest: StackedMLP) -> None:
        super().__init__()
        self.first_weight, self.first_bias, self.split, self.rest = first_weight, first_bias, split, rest

    def forward(self, x: Tensor, globals_: Tensor) -> Tensor:
        """``x`` (2, B, N, F - G) and ``globals_`` (2, B, G) -> (2, B, N, out)."""
        b, n = x.shape[1], x.shape[2]
        per_scene = torch.baddbmm(self.first_bias.unsqueeze(1), globals_,
                                  self.first_weight[:, :, self.split :].transpose(1, 2))  # fmt: skip
        h = torch.baddbmm(per_scene.repeat_interleave(n, dim=1), x.reshape(2, b * n, x.shape[-1]),
                          self.first_weight[:, :, : self.split].transpose(1, 2))  # fmt: skip
        h = self.rest(torch.relu_(h))
        return h.view(2, b, n, h.shape[-1])


class StackedSparseEdgeMLP(nn.Module):
    """:class:`~bag_dynamics_training.model.graph_net.SparseEdgeMLP` of two nets over one edge list."""

    def __init__(
        self, edge_weight: Tensor, edge_bias: Tensor, per_node: Tensor, glob: Tensor, static_edge: int,
        rest: StackedMLP,
    ) -> None:  # fmt: skip
        super().__init__()
        self.edge_weight, self.edge_bias = edge_weight, edge_bias  # (2, W, F_edge), (2, W)
        self.per_node = per_node  # (2, 2 W, F_node): the receiver rows, then the sender rows
        self.glob = glob  # (2, W, G)
        self.static_edge = static_edge
        self.rest = rest

    def static(self, encoded_edges: Tensor) -> Tensor:
        return torch.baddbmm(self.edge_bias.unsqueeze(1), encoded_edges,
                             self.edge_weight[:, :, : self.static_edge].transpose(1, 2))  # fmt: skip

    @torch.jit.export
    def bags(self, receivers: Tensor, senders: Tensor, b: int, n: int) -> Tensor:
        """Each edge's rows in :meth:`forward`'s table, for both models (the second model's rows follow the
        first's): the same at every processing step, so made once per pass."""
        scene = torch.div(receivers, n, rounding_mode="floor")
        bag = torch.stack([2 * receivers, 2 * senders + 1, 2 * b * n + scene], dim=1)
        return torch.cat([bag, bag + (2 * b * n + b)])

    def forward(self, static: Tensor, edges: Tensor, nodes: Tensor, globals_: Tensor, bags: Tensor) -> Tensor:
        """``nodes`` (2, B, N, F); ``static`` and ``edges`` (2, E, F); ``bags`` from :meth:`bags`; the
        result (2, E, F_out)."""
        b, n = nodes.shape[1], nodes.shape[2]
        width = static.shape[-1]
        per_node = torch.bmm(nodes.reshape(2, b * n, nodes.shape[-1]), self.per_node.transpose(1, 2))
        table = torch.cat([per_node.reshape(2, 2 * b * n, width),
                           torch.bmm(globals_, self.glob.transpose(1, 2))], dim=1)  # fmt: skip
        bias = nn.functional.embedding_bag(bags, table.reshape(-1, width), mode="sum")
        bias = bias.view(2, -1, width).add_(static)
        dynamic = self.edge_weight[:, :, self.static_edge :]
        return self.rest(torch.relu_(torch.baddbmm(bias, edges, dynamic.transpose(1, 2))))


class PairedNet(nn.Module):
    """Two :class:`SparseEncodeProcessDecode` nets (and their input normalizers) as one stacked pass.

    :meth:`forward` takes one graph's raw features and returns both nets'
    last node outputs, (2, B, N, outputs): the first net's in ``[0, ..., :its
    outputs]``, the second's in ``[1]``. An unpaired placeholder (:meth:`none`)
    holds no layers and is never run."""

    norms: list[Tensor]

    def __init__(self, layers: dict[str, object] | None = None) -> None:
        super().__init__()
        self.paired = layers is not None
        empty = StackedMLP([], [], None)
        layers = layers or {}
        self.steps = int(layers.get("steps", 0))  # type: ignore[call-overload]
        self.norms = layers.get("norms", [torch.zeros(0)] * 6)
        self.node_encoder = layers.get("node_encoder", empty)
        self.edge_encoder = layers.get("edge_encoder", empty)
        self.global_encoder = layers.get("global_encoder", empty)
        self.edge_model = layers.get("edge_model", StackedSparseEdgeMLP(*[torch.zeros(0)] * 4, 0, empty))
        self.node_model = layers.get("node_model", StackedNodeMLP(torch.zeros(0), torch.zeros(0), 0, empty))
        self.global_model = layers.get("global_model", empty)
        self.node_decoder = layers.get("node_decoder", empty)
        self.head_weight: Tensor = layers.get("head_weight", torch.zeros(0))  # type: ignore[assignment]
        self.head_bias: Tensor = layers.get("head_bias", torch.zeros(0))  # type: ignore[assignment]

    @staticmethod
    def none() -> "PairedNet":
        return PairedNet(None)

    def forward(
        self, nodes: Tensor, edges: Tensor, globals_: Tensor, node_mask: Tensor, receivers: Tensor, senders: Tensor
    ) -> Tensor:
        """Raw graph features (a :meth:`SceneGraphModel.graph`) -> (2, B, N, outputs)."""
        b, n = nodes.shape[0], nodes.shape[1]
        node_mean, node_std, edge_mean, edge_std, global_mean, global_std = self.norms
        v0 = (nodes.reshape(1, b * n, nodes.shape[-1]) - node_mean.unsqueeze(1)) / node_std.unsqueeze(1)
        e0 = (edges.unsqueeze(0) - edge_mean.unsqueeze(1)) / edge_std.unsqueeze(1)
        g0 = (globals_.unsqueeze(0) - global_mean.unsqueeze(1)) / global_std.unsqueeze(1)
        mask = node_mask.to(nodes.dtype)
        v0 = self.node_encoder(v0).view(2, b, n, -1)
        e0 = self.edge_encoder(e0)
        g0 = self.global_encoder(g0)
        static = self.edge_model.static(e0)
        bags = self.edge_model.bags(receivers, senders, b, n)
        v, e, g = v0, e0, g0
        for _ in range(self.steps):
            e = self.edge_model(static, e, torch.cat([v0, v], dim=-1), torch.cat([g0, g], dim=-1), bags)
            received = torch.zeros(2, b * n, e.shape[-1], dtype=e.dtype, device=e.device)
            received = received.index_add(1, receivers, e).view(2, b, n, e.shape[-1])
            g_in = torch.cat([g0, g], dim=-1)
            v = self.node_model(torch.cat([received, v0, v], dim=-1), g_in)
            edge_sum = torch.einsum("pbnh,bn->pbh", received, mask)
            node_sum = torch.einsum("pbnh,bn->pbh", v, mask)
            g = self.global_model(torch.cat([edge_sum, node_sum, g_in], dim=-1))
        decoded = self.node_decoder(v.reshape(2, b * n, v.shape[-1]))
        out = torch.baddbmm(self.head_bias.unsqueeze(1), decoded, self.head_weight.transpose(1, 2))
        return out.view(2, b, n, out.shape[-1])


def _linears(module: nn.Module) -> tuple[list[nn.Linear], LayerNorm | None]:
    layers = list(module.children())
    return [m for m in layers if isinstance(m, nn.Linear)], next((m for m in layers if isinstance(m, LayerNorm)), None)


def can_pair(first: SceneGraphModel, second: SceneGraphModel) -> bool:
    """Whether the two models' nets are sparse nets of one architecture (their heads aside)."""
    nets = (first.net, second.net)
    if not all(type(net) is SparseEncodeProcessDecode for net in nets) or nets[0].steps != nets[1].steps:
        return False
    shapes = [{name: p.shape for name, p in net.named_parameters() if not name.startswith("head.")} for net in nets]
    norms = [[b.shape for b in (m.node_norm.mean, m.edge_norm.mean, m.global_norm.mean)] for m in (first, second)]
    heads = [net.head.weight.shape[1] for net in nets]
    return shapes[0] == shapes[1] and norms[0] == norms[1] and heads[0] == heads[1]


class _Stacker:
    """Stacks the two nets' tensors and makes each net's own parameter (or buffer) a view of its row."""

    def __init__(self, modules: tuple[nn.Module, nn.Module]) -> None:
        self.modules = modules

    def __call__(self, path: str, rows: int | None = None) -> Tensor:
        """The two nets' tensor at ``path`` stacked, (2, ...); ``rows``: padded with zero rows to that many."""
        where, leaf = path.rsplit(".", 1)
        owners = [module.get_submodule(where) for module in self.modules]
        tensors = [getattr(owner, leaf).detach() for owner in owners]
        if rows is not None:
            tensors = [torch.cat([t, t.new_zeros(rows - t.shape[0], *t.shape[1:])]) for t in tensors]
        stacked = torch.stack(tensors)
        for i, owner in enumerate(owners):
            _bind(owner, leaf, stacked[i, : getattr(owner, leaf).shape[0]])
        return stacked

    def joined(self, paths: tuple[str, str]) -> Tensor:
        """Two weights of each net one above the other ((2, rows_a + rows_b, ...)), both nets' views of it."""
        parts = [[m.get_submodule(p.rsplit(".", 1)[0]).weight.detach() for p in paths] for m in self.modules]
        stacked = torch.stack([torch.cat(p) for p in parts])
        for i, module in enumerate(self.modules):
            start = 0
            for path, t in zip(paths, parts[i], strict=True):
                _bind(module.get_submodule(path.rsplit(".", 1)[0]), "weight", stacked[i, start : start + t.shape[0]])
                start += t.shape[0]
        return stacked


def _bind(owner: nn.Module, leaf: str, view: Tensor) -> None:
    """Make ``owner``'s parameter or buffer ``leaf`` the view ``view`` of a stack (no gradient: inference only)."""
    if leaf in owner._parameters:
        setattr(owner, leaf, nn.Parameter(view, requires_grad=False))
    else:
        setattr(owner, leaf, view)


def _mlp(stack: _Stacker, path: str, module: nn.Module, skip_first: bool = False) -> StackedMLP:
    linears, norm = _linears(module)
    names = {id(m): name for name, m in module.named_children()}
    chosen = linears[1:] if skip_first else linears
    weights = [stack(f"{path}.{names[id(m)]}.weight") for m in chosen]
    biases = [stack(f"{path}.{names[id(m)]}.bias") for m in chosen]
    if norm is None:
        return StackedMLP(weights, biases, None)
    where = f"{path}.{names[id(norm)]}"
    return StackedMLP(weights, biases, (stack(f"{where}.weight"), stack(f"{where}.bias"), float(norm.eps)))


def pair(first: SceneGraphModel, second: SceneGraphModel) -> PairedNet:
    """The :class:`PairedNet` of two models (:func:`can_pair`); their parameters become views of its stacks."""
    if not can_pair(first, second):
        raise ValueError("only two sparse nets of one architecture pair")
    models = (first, second)
    stack = _Stacker(models)
    norms = [stack(f"{name}_norm.{stat}") for name in ("node", "edge", "global") for stat in ("mean", "std")]
    net = first.net
    core = net.core
    edge: EdgeMLP = core.edge_model
    node: NodeMLP = core.node_model
    assert isinstance(net.node_encoder, MLP) and isinstance(node, NodeMLP)
    edge_model = StackedSparseEdgeMLP(
        stack("net.core.edge_model.edge.weight"), stack("net.core.edge_model.edge.bias"),
        stack.joined(("net.core.edge_model.receiver.weight", "net.core.edge_model.sender.weight")),
        stack("net.core.edge_model.glob.weight"), edge.static_edge,
        _mlp(stack, "net.core.edge_model.rest", edge.rest),
    )  # fmt: skip
    node_model = StackedNodeMLP(
        stack("net.core.node_model.net.0.weight"), stack("net.core.node_model.net.0.bias"), node.split,
        _mlp(stack, "net.core.node_model.net", node.net, skip_first=True),
    )  # fmt: skip
    rows = max(m.net.head.weight.shape[0] for m in models)
    return PairedNet({
        "steps": net.steps, "norms": norms,
        "node_encoder": _mlp(stack, "net.node_encoder.net", net.node_encoder.net),
        "edge_encoder": _mlp(stack, "net.edge_encoder.net", net.edge_encoder.net),
        "global_encoder": _mlp(stack, "net.global_encoder.net", net.global_encoder.net),
        "edge_model": edge_model, "node_model": node_model,
        "global_model": _mlp(stack, "net.core.global_model.net", core.global_model.net),
        "node_decoder": _mlp(stack, "net.node_decoder.net", net.node_decoder.net),
        "head_weight": stack("net.head.weight", rows), "head_bias": stack("net.head.bias", rows),
    })  # fmt: skip


# The stacked classes' tensors that are neither parameters nor buffers (TorchScript attributes).
TENSOR_ATTRIBUTES = ("norm_weight", "norm_bias", "first_weight", "first_bias", "edge_weight", "edge_bias",
                     "per_node", "glob", "head_weight", "head_bias")  # fmt: skip
LIST_ATTRIBUTES = ("weights", "biases", "norms")


def unalias(module: torch.jit.ScriptModule) -> None:
    """Give every tensor of a loaded scripted module its own storage, in place.

    ``torch.jit.freeze`` refuses a module whose attributes share memory, as a
    paired predictor's parameters and stacks do (they are views, so that the
    file holds each weight once); frozen, the copies are its constants."""
    for _, sub in module.named_modules():
        c = sub._c
        for name, value in list(sub.named_parameters(recurse=False)) + list(sub.named_buffers(recurse=False)):
            c.setattr(name, value.detach().clone())
        for name in TENSOR_ATTRIBUTES + LIST_ATTRIBUTES:  # (an EdgeMLP's submodule is named glob too)
            value = c.getattr(name) if c.hasattr(name) else None
            if isinstance(value, Tensor):
                c.setattr(name, value.clone())
            elif isinstance(value, list):
                c.setattr(name, [t.clone() for t in value])
