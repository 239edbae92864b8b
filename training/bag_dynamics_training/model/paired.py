# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Sparse graph nets of one architecture run as one: an APM and a PPM (or more nets) on the graph they share.

A two-stage step runs an APM and a PPM over the same graph. On one scene (a
node's single rollout) each of their small GEMMs and elementwise ops costs
its dispatch far more than its arithmetic, so :class:`PairedNet` runs S such
nets with every tensor stacked on a leading model dimension, (S, rows,
features): one batched GEMM (``baddbmm``) per layer for all, 1/S of the ops.
A mixed-horizon rollout's anchor runs the h=1 step and the h=5 step from the
same state, one graph: there the nets of both horizons run as one pass
(predictor.py), each with the scene's global features of its own horizon.

:func:`pair` stacks each set of weights once and makes the nets' parameters
views of the stack, so a saved bundle holds every weight once; a
:meth:`PairedNet.sliced` part of a stack (two of its four nets) is a view of it too.
The stacked computation is the nets' own (the same layers, features and
sums), not a new model: outputs equal to float rounding (batched GEMM and an
unfused LayerNorm affine sum in another order). It follows the sparse net's
inference (graph_net.py): the edge layer's bias and global term in each
node's receiver row, an edge's two rows summed as one bag, GEMMs adding into
that sum in place, received edges summed as bags of consecutive rows (edges
ordered by receiver, checked), masked sums as batched GEMMs; and every
weight is kept in the layout its GEMM takes, so a pass makes no views of
its parameters (on one scene, dispatch is most of the cost).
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
    check_receiver_order,
    layer_norm_by_gemm,
    receiver_starts,
)
from bag_dynamics_training.model.modules import SceneGraphModel

__all__ = ["PairedNet", "can_pair", "pair", "unalias"]

# The leading dimension of every stacked tensor is S, the nets in the order :func:`pair` took them.


class StackedMLP(nn.Module):
    """:class:`~bag_dynamics_training.model.graph_net.MLP` layers of S nets on (S, rows, features)."""

    weights: list[Tensor]
    biases: list[Tensor]

    def __init__(self, weights: list[Tensor], biases: list[Tensor], norm: tuple[Tensor, Tensor, float] | None) -> None:
        super().__init__()
        # Shaped for the batched GEMMs once, not at every call (a transpose and an unsqueeze per layer were a
        # tenth of a single scene's ops): weights (S, in, out), biases (S, 1, out), norm (S, 1, features).
        self.weights = weights
        self.biases = biases
        self.layer_norm = norm is not None
        self.norm_weight, self.norm_bias, self.eps = norm if norm is not None else (torch.ones(0), torch.zeros(0), 0.0)
        self.gemm_rows = GEMM_NORM_ROWS

    def forward(self, x: Tensor) -> Tensor:
        for i in range(len(self.weights)):
            x = torch.relu_(torch.baddbmm(self.biases[i], x, self.weights[i]))
        if self.layer_norm:
            x = stacked_layer_norm(x, self.norm_weight, self.norm_bias, self.eps, self.gemm_rows)
        return x

    def sliced(self, start: int, stop: int) -> "StackedMLP":
        """The layers of nets ``start:stop`` of the stack (views)."""
        norm = (self.norm_weight[start:stop], self.norm_bias[start:stop], self.eps) if self.layer_norm else None
        return StackedMLP([w[start:stop] for w in self.weights], [b[start:stop] for b in self.biases], norm)


def stacked_layer_norm(x: Tensor, weight: Tensor, bias: Tensor, eps: float, gemm_rows: int) -> Tensor:
    """Each model's LayerNorm over the last dimension of (S, rows, features), as :class:`LayerNorm` computes it;
    ``weight`` and ``bias`` (S, 1, features)."""
    if x.shape[1] < gemm_rows:
        normalized = nn.functional.layer_norm(x, [x.shape[-1]], None, None, eps)
        return torch.addcmul(bias, normalized, weight)
    return layer_norm_by_gemm(x, weight, bias, eps)


class StackedNodeMLP(nn.Module):
    """:class:`NodeMLP` of S nets: the first layer's global part once per scene."""

    def __init__(self, node_weight: Tensor, global_weight: Tensor, first_bias: Tensor, rest: StackedMLP) -> None:
        super().__init__()
        # The first layer's (S, in, out) columns for the node inputs and for the global ones; bias (S, 1, out).
        self.node_weight, self.global_weight, self.first_bias, self.rest = node_weight, global_weight, first_bias, rest

    def forward(self, x: Tensor, globals_: Tensor) -> Tensor:
        """``x`` (S, B, N, F - G) and ``globals_`` (S, B, G) -> (S, B, N, out)."""
        s, b, n = x.shape[0], x.shape[1], x.shape[2]
        per_scene = torch.baddbmm(self.first_bias, globals_, self.global_weight)  # (S, B, out)
        if b != 1:
            per_scene = per_scene.repeat_interleave(n, dim=1)
        # One scene: its (S, 1, out) term broadcasts over the nodes as the GEMM's bias.
        h = torch.baddbmm(per_scene, x.reshape(s, b * n, x.shape[-1]), self.node_weight)
        h = self.rest(torch.relu_(h))
        return h.view(s, b, n, h.shape[-1])

    def sliced(self, start: int, stop: int) -> "StackedNodeMLP":
        return StackedNodeMLP(self.node_weight[start:stop], self.global_weight[start:stop],
                              self.first_bias[start:stop], self.rest.sliced(start, stop))  # fmt: skip


class StackedSparseEdgeMLP(nn.Module):
    """:class:`~bag_dynamics_training.model.graph_net.SparseEdgeMLP` of S nets over one edge list, computed as
    it is: the first layer's bias and global term in each node's receiver row, every edge's receiver and sender
    rows summed as one bag of two, and the edge GEMMs adding into that sum in place."""

    def __init__(
        self, encoded_weight: Tensor, previous_weight: Tensor, bias: Tensor, per_node: Tensor, glob: Tensor,
        rest: StackedMLP,
    ) -> None:  # fmt: skip
        super().__init__()
        # (S, in, out): the first layer's columns for the encoder's edges e0 and the previous step's edges.
        self.encoded_weight, self.previous_weight = encoded_weight, previous_weight
        self.bias = bias  # (S, 1, out)
        self.per_node = per_node  # (S, F_node, 2 out): each node's receiver term, then its sender term
        self.glob = glob  # (S, G, out)
        self.rest = rest

    def sliced(self, start: int, stop: int) -> "StackedSparseEdgeMLP":
        return StackedSparseEdgeMLP(
            self.encoded_weight[start:stop], self.previous_weight[start:stop], self.bias[start:stop],
            self.per_node[start:stop], self.glob[start:stop], self.rest.sliced(start, stop),
        )  # fmt: skip

    @torch.jit.export
    def bags(self, receivers: Tensor, senders: Tensor, b: int, n: int, members: int) -> Tensor:
        """Each edge's two rows in :meth:`forward`'s table, for each of the ``members`` models (a model's rows
        follow the one's before it): the same at every processing step, so made once per pass."""
        bag = torch.stack([2 * receivers, 2 * senders + 1], dim=1)
        return torch.cat([bag + 2 * b * n * i for i in range(members)])

    def forward(self, encoded: Tensor, edges: Tensor, nodes: Tensor, globals_: Tensor, bags: Tensor,
                first: bool) -> Tensor:  # fmt: skip
        """``nodes`` (S, B, N, F); ``encoded`` (e0) and ``edges`` (S, E, F); ``bags`` from :meth:`bags`;
        ``first``: the first processing step (``edges`` are ``encoded``). The result (S, E, F_out)."""
        s, b, n = nodes.shape[0], nodes.shape[1], nodes.shape[2]
        width = self.bias.shape[-1]
        table = torch.bmm(nodes.reshape(s, b * n, nodes.shape[-1]), self.per_node)  # (S, B N, 2 out)
        per_scene = torch.baddbmm(self.bias, globals_, self.glob)  # (S, B, out)
        torch.narrow(table.view(s, b, n, 2 * width), 3, 0, width).add_(per_scene.unsqueeze(2))
        h = nn.functional.embedding_bag(bags, table.view(2 * s * b * n, width), mode="sum").view(s, -1, width)
        if first:  # the previous edges are e0 itself: (W_e0 + W_prev) e0, one GEMM (the sum a constant when frozen)
            h = h.baddbmm_(encoded, self.encoded_weight + self.previous_weight)
        else:
            h = h.baddbmm_(encoded, self.encoded_weight).baddbmm_(edges, self.previous_weight)
        return self.rest(torch.relu_(h))


class PairedNet(nn.Module):
    """S :class:`SparseEncodeProcessDecode` nets (and their input normalizers) as one stacked pass.

    :meth:`forward` takes one graph's raw features and returns every net's
    last node outputs, (S, B, N, outputs): net i's in ``[i, ..., :its
    outputs]``. An unpaired placeholder (:meth:`none`) holds no layers and is
    never run."""

    norms: list[Tensor]

    def __init__(self, layers: dict[str, object] | None = None) -> None:
        super().__init__()
        self.paired = layers is not None
        empty = StackedMLP([], [], None)
        layers = layers or {}
        self.steps = int(layers.get("steps", 0))  # type: ignore[call-overload]
        self.members = int(layers.get("members", 0))  # type: ignore[call-overload]  # S
        self.norms = layers.get("norms", [torch.zeros(0)] * 6)  # (S, 1, features) each
        self.node_encoder = layers.get("node_encoder", empty)
        self.edge_encoder = layers.get("edge_encoder", empty)
        self.global_encoder = layers.get("global_encoder", empty)
        self.edge_model = layers.get("edge_model", StackedSparseEdgeMLP(*[torch.zeros(0)] * 5, empty))
        self.node_model = layers.get("node_model", StackedNodeMLP(*[torch.zeros(0)] * 3, empty))
        self.global_model = layers.get("global_model", empty)
        self.node_decoder = layers.get("node_decoder", empty)
        self.head_weight: Tensor = layers.get("head_weight", torch.zeros(0))  # type: ignore[assignment]
        self.head_bias: Tensor = layers.get("head_bias", torch.zeros(0))  # type: ignore[assignment]

    @staticmethod
    def none() -> "PairedNet":
        return PairedNet(None)

    def sliced(self, start: int, stop: int) -> "PairedNet":
        """Nets ``start:stop`` of this stack as a :class:`PairedNet` of their own, every tensor a view of this
        one's (a bundle still holds each weight once)."""
        if not self.paired or not 0 <= start < stop <= self.members:
            raise ValueError(f"nets {start}:{stop} of a stack of {self.members}")
        layers = ("node_encoder", "edge_encoder", "global_encoder", "edge_model", "node_model", "global_model",
                  "node_decoder")  # fmt: skip
        return PairedNet({
            "steps": self.steps, "members": stop - start, "norms": [t[start:stop] for t in self.norms],
            **{name: getattr(self, name).sliced(start, stop) for name in layers},
            "head_weight": self.head_weight[start:stop], "head_bias": self.head_bias[start:stop],
        })  # fmt: skip

    def forward(
        self, nodes: Tensor, edges: Tensor, globals_: Tensor, node_mask: Tensor, receivers: Tensor, senders: Tensor
    ) -> Tensor:
        """Raw graph features (a :meth:`SceneGraphModel.graph`) -> (S, B, N, outputs). ``globals_`` (B, G) are
        every net's, or (S, B, G) each net's own (the nets of two horizons see two actions' globals)."""
        check_receiver_order(receivers)
        s, b, n = self.members, nodes.shape[0], nodes.shape[1]
        node_mean, node_std, edge_mean, edge_std, global_mean, global_std = self.norms
        v0 = (nodes.reshape(1, b * n, nodes.shape[-1]) - node_mean) / node_std
        e0 = (edges.unsqueeze(0) - edge_mean) / edge_std
        if globals_.dim() == 2:
            globals_ = globals_.unsqueeze(0)
        g0 = (globals_ - global_mean) / global_std
        v0 = self.node_encoder(v0).view(s, b, n, -1)
        e0 = self.edge_encoder(e0)
        g0 = self.global_encoder(g0)
        # Made once per pass. A node's received edges are consecutive rows (edges are ordered by receiver):
        # one bag each, a model's after the one's before it, the same sums as index_add's.
        bags = self.edge_model.bags(receivers, senders, b, n, s)
        starts = receiver_starts(receivers, b * n)
        starts = torch.cat([starts + receivers.shape[0] * i for i in range(s)])
        rows = torch.arange(s * receivers.shape[0], device=edges.device)
        # The masked sums over a scene's nodes as one batched GEMM, (S B, 1, N) x (S B, N, F).
        mask = node_mask.to(nodes.dtype).unsqueeze(0).expand(s, b, n).reshape(s * b, 1, n)
        v, e, g = v0, e0, g0
        for step in range(self.steps):
            e = self.edge_model(e0, e, torch.cat([v0, v], dim=-1), torch.cat([g0, g], dim=-1), bags, step == 0)
            width = e.shape[-1]
            received = nn.functional.embedding_bag(rows, e.view(-1, width), starts, mode="sum").view(s, b, n, width)
            g_in = torch.cat([g0, g], dim=-1)
            v = self.node_model(torch.cat([received, v0, v], dim=-1), g_in)
            edge_sum = torch.bmm(mask, received.view(s * b, n, width)).view(s, b, width)
            node_sum = torch.bmm(mask, v.view(s * b, n, v.shape[-1])).view(s, b, v.shape[-1])
            g = self.global_model(torch.cat([edge_sum, node_sum, g_in], dim=-1))
        decoded = self.node_decoder(v.view(s, b * n, v.shape[-1]))
        out = torch.baddbmm(self.head_bias, decoded, self.head_weight)
        return out.view(s, b, n, out.shape[-1])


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
    """Stacks the nets' tensors in the layouts the stacked layers use and makes each net's own parameter
    (or buffer) a view of its part of the stack."""

    def __init__(self, modules: tuple[nn.Module, ...]) -> None:
        self.modules = modules

    def _tensors(self, path: str, rows: int | None) -> tuple[list[nn.Module], str, list[Tensor]]:
        where, leaf = path.rsplit(".", 1)
        owners = [module.get_submodule(where) for module in self.modules]
        tensors = [getattr(owner, leaf).detach() for owner in owners]
        if rows is not None:  # padded with zero rows to that many
            tensors = [torch.cat([t, t.new_zeros(rows - t.shape[0], *t.shape[1:])]) for t in tensors]
        return owners, leaf, tensors

    def row(self, path: str, rows: int | None = None) -> Tensor:
        """The nets' vector at ``path`` (a bias, a LayerNorm's or a normalizer's) as (S, 1, features)."""
        owners, leaf, tensors = self._tensors(path, rows)
        stacked = torch.stack(tensors)
        for i, owner in enumerate(owners):
            _bind(owner, leaf, stacked[i, : getattr(owner, leaf).shape[0]])
        return stacked.unsqueeze(1)

    def linear(self, path: str, rows: int | None = None) -> Tensor:
        """The nets' weight (out, in) at ``path`` as (S, in, out), the right operand of a batched GEMM: a
        transposed view of the (S, out, in) stack, so that each net's own weight stays as it was (its GEMMs,
        hence its rounding, in a batch of more scenes than are paired are the same as unpaired)."""
        owners, leaf, tensors = self._tensors(path, rows)
        stacked = torch.stack(tensors)
        for i, owner in enumerate(owners):
            _bind(owner, leaf, stacked[i, : getattr(owner, leaf).shape[0]])
        return stacked.transpose(1, 2)

    def joined(self, paths: tuple[str, str]) -> Tensor:
        """Two weights (out_a, in), (out_b, in) of each net side by side as (S, in, out_a + out_b) (a view)."""
        parts = [[m.get_submodule(p.rsplit(".", 1)[0]).weight.detach() for p in paths] for m in self.modules]
        stacked = torch.stack([torch.cat(p) for p in parts])
        for i, module in enumerate(self.modules):
            start = 0
            for path, t in zip(paths, parts[i], strict=True):
                _bind(module.get_submodule(path.rsplit(".", 1)[0]), "weight", stacked[i, start : start + t.shape[0]])
                start += t.shape[0]
        return stacked.transpose(1, 2)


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
    weights = [stack.linear(f"{path}.{names[id(m)]}.weight") for m in chosen]
    biases = [stack.row(f"{path}.{names[id(m)]}.bias") for m in chosen]
    if norm is None:
        return StackedMLP(weights, biases, None)
    where = f"{path}.{names[id(norm)]}"
    return StackedMLP(weights, biases, (stack.row(f"{where}.weight"), stack.row(f"{where}.bias"), float(norm.eps)))


def pair(first: SceneGraphModel, *others: SceneGraphModel) -> PairedNet:
    """The :class:`PairedNet` of two or more models, each of which :func:`can_pair` with the first, in this
    order; their parameters become views of its stacks."""
    if not others or not all(can_pair(first, other) for other in others):
        raise ValueError("only two or more sparse nets of one architecture pair")
    models = (first, *others)
    stack = _Stacker(models)
    norms = [stack.row(f"{name}_norm.{stat}") for name in ("node", "edge", "global") for stat in ("mean", "std")]
    net = first.net
    core = net.core
    edge: EdgeMLP = core.edge_model
    node: NodeMLP = core.node_model
    assert isinstance(net.node_encoder, MLP) and isinstance(node, NodeMLP)
    edge_weight = stack.linear("net.core.edge_model.edge.weight")  # (S, e0 + previous, out)
    edge_model = StackedSparseEdgeMLP(
        edge_weight[:, : edge.static_edge], edge_weight[:, edge.static_edge :],
        stack.row("net.core.edge_model.edge.bias"),
        stack.joined(("net.core.edge_model.receiver.weight", "net.core.edge_model.sender.weight")),
        stack.linear("net.core.edge_model.glob.weight"), _mlp(stack, "net.core.edge_model.rest", edge.rest),
    )  # fmt: skip
    node_weight = stack.linear("net.core.node_model.net.0.weight")  # (S, node inputs + globals, out)
    node_model = StackedNodeMLP(
        node_weight[:, : node.split], node_weight[:, node.split :], stack.row("net.core.node_model.net.0.bias"),
        _mlp(stack, "net.core.node_model.net", node.net, skip_first=True),
    )  # fmt: skip
    rows = max(m.net.head.weight.shape[0] for m in models)
    return PairedNet({
        "steps": net.steps, "members": len(models), "norms": norms,
        "node_encoder": _mlp(stack, "net.node_encoder.net", net.node_encoder.net),
        "edge_encoder": _mlp(stack, "net.edge_encoder.net", net.edge_encoder.net),
        "global_encoder": _mlp(stack, "net.global_encoder.net", net.global_encoder.net),
        "edge_model": edge_model, "node_model": node_model,
        "global_model": _mlp(stack, "net.core.global_model.net", core.global_model.net),
        "node_decoder": _mlp(stack, "net.node_decoder.net", net.node_decoder.net),
        "head_weight": stack.linear("net.head.weight", rows), "head_bias": stack.row("net.head.bias", rows),
    })  # fmt: skip


# The stacked classes' tensors that are neither parameters nor buffers (TorchScript attributes).
TENSOR_ATTRIBUTES = ("norm_weight", "norm_bias", "node_weight", "global_weight", "first_bias", "encoded_weight",
                     "previous_weight", "bias", "per_node", "glob", "head_weight",
                     "head_bias")  # fmt: skip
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
