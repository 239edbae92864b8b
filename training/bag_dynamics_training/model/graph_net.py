# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Encode-process-decode graph networks: over a fully connected graph (dense)
and over a sparse edge list.

Every scene of a batch is a graph of N = K + M nodes (keypoints, then sphere
slots). Nodes are (B, N, F), globals (B, F), and a node mask (B, N) marks padded
sphere slots. Padded nodes and their edges are left out of every sum, so a
scene's result does not depend on how much padding its batch carries.

* Dense (:class:`EncodeProcessDecode`): all N * N directed edges, self edges
  included, as edges (B, N_receiver, N_sender, F).
* Sparse (:class:`SparseEncodeProcessDecode`): E edges (E, F) of the whole
  batch with ``receivers`` and ``senders`` (E,), indices into the flattened
  nodes (B * N), ordered by receiver (``receivers`` nondecreasing, the order
  in which ``nonzero`` lists a graph's edges); no edge touches a padded node.
  Received edges are summed with ``index_add`` in training, and in inference
  as bags of consecutive rows (``embedding_bag``; 3x faster, the same sums).

Both take ``(nodes, edges, globals, node_mask, receivers, senders)`` (the dense
net ignores the two indices), so a model builds either from one code path.

The blocks follow graph_nets: the core is a full graph-network block (edge
update from edge, receiver, sender and global; node update from the sum of
received edges, node and global; global update from the sums of all edges and
all nodes and the global). The first layer of the edge MLP is split into
per-node projections of the receiver and the sender, which is the same linear
map as applying it to the per-edge concatenation but never builds that
concatenation.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from bag_dynamics_training.model.config import ModelConfig

# Rows from which LayerNorm's inference takes its means by GEMM (measured: native 277 us, GEMM 203 us on
# 5,000 rows of 32; equal at about 1,000; native twice as fast on one scene's 33).
GEMM_NORM_ROWS = 1024


class LayerNorm(nn.LayerNorm):
    """``nn.LayerNorm`` over the last dimension whose inference on many rows
    takes the row means as matrix products: the native kernel is slower on
    the narrow rows (32 features) of a batch's edge tensors. Training runs
    the native kernel; the parameters are nn.LayerNorm's."""

    def __init__(self, features: int) -> None:
        super().__init__(features)
        self.gemm_rows = GEMM_NORM_ROWS  # TorchScript reads attributes, not module globals

    def forward(self, x: Tensor) -> Tensor:
        if self.training or x.requires_grad or x.dim() != 2 or x.shape[0] < self.gemm_rows:
            return nn.functional.layer_norm(x, self.normalized_shape, self.weight, self.bias, self.eps)
        return layer_norm_by_gemm(x, self.weight, self.bias, self.eps)


def layer_norm_by_gemm(x: Tensor, weight: Tensor, bias: Tensor, eps: float) -> Tensor:
    """LayerNorm over the last dimension with the row means as matrix products (``weight`` and ``bias``
    broadcast against ``x``): :class:`LayerNorm`'s inference on many rows, and the paired nets' (paired.py)."""
    averaging = torch.full((x.shape[-1], 1), 1.0 / x.shape[-1], dtype=x.dtype, device=x.device)
    centred = x - torch.matmul(x, averaging)
    scale = torch.rsqrt(torch.matmul(centred.square(), averaging) + eps)
    return torch.addcmul(bias, centred * scale, weight)


def add_product(bias: Tensor, x: Tensor, weight_t: Tensor) -> Tensor:
    """``bias + x @ weight_t`` for a matrix ``bias`` that is the caller's own: in place in inference, where
    TorchScript's executor splits an out-of-place ``addmm`` into a matmul and an add (DecomposeOps; measured
    in a 64 x 30 rollout: 0.67 against 0.39 ms per edge GEMM); out of place under autograd, where in place on
    a view makes backward clone the whole tensor (CopySlices)."""
    if bias.requires_grad or x.requires_grad or weight_t.requires_grad:
        return torch.addmm(bias, x, weight_t)
    return bias.addmm_(x, weight_t)


def check_receiver_order(receivers: Tensor) -> None:
    """Raise ValueError for edges not ordered by receiver: their sums in inference need it."""
    if receivers.shape[0] > 1 and bool((receivers[1:] < receivers[:-1]).any()):
        raise ValueError("edges must be ordered by receiver (receivers nondecreasing), as graph() lists them")


def receiver_starts(receivers: Tensor, nodes: int) -> Tensor:
    """The first row of each of ``nodes`` nodes' received edges (edges ordered by receiver): the offsets of
    their bags of consecutive rows, an empty bag where a node receives none."""
    counts = torch.bincount(receivers, minlength=nodes)
    return torch.cumsum(counts, 0) - counts


def relu_layers(inputs: int, sizes: tuple[int, ...], layer_norm: bool) -> tuple[list[nn.Module], int]:
    """Linear + ReLU per size (the last activated too), then LayerNorm; and the output width."""
    layers: list[nn.Module] = []
    for size in sizes:
        layers += [nn.Linear(inputs, size), nn.ReLU(inplace=True)]
        inputs = size
    if layer_norm:
        layers.append(LayerNorm(inputs))
    return layers, inputs


class MLP(nn.Module):
    """Linear + ReLU per layer (the last activated too), then LayerNorm."""

    def __init__(self, inputs: int, sizes: tuple[int, ...], layer_norm: bool) -> None:
        super().__init__()
        layers, self.out_features = relu_layers(inputs, sizes, layer_norm)
        self.net = nn.Sequential(*layers)

    def forward(self, x: Tensor) -> Tensor:
        # On 2-D rows: see EdgeMLP.forward on in-place ops and views.
        y = self.net(x.reshape(-1, x.shape[-1]))
        shape = list(x.shape)
        shape[-1] = y.shape[-1]
        return y.view(shape)


class NodeMLP(MLP):
    """The node model phi_v([received, v, u]) with the global part of its
    first layer applied once per scene: W [x, u] = W_x x + W_u u. The
    concatenation would copy u to every node and multiply it there (u is 2 x
    64 wide in the core, half of the layer's inputs). The parameters are
    :class:`MLP`'s, so checkpoints of either load into the other."""

    def __init__(self, inputs: int, globals_: int, sizes: tuple[int, ...], layer_norm: bool) -> None:
        super().__init__(inputs, sizes, layer_norm)
        self.split = inputs - globals_

    def forward(self, x: Tensor, globals_: Tensor) -> Tensor:  # type: ignore[override]
        """``x`` (B, N, F - G) and ``globals_`` (B, G) -> (B, N, out)."""
        b, n = x.shape[0], x.shape[1]
        first = self.net[0]
        # The per-scene term, node rows of it, is the GEMM's bias; 2-D throughout (see EdgeMLP.forward).
        per_scene = nn.functional.linear(globals_, first.weight[:, self.split :], first.bias)
        h = add_product(per_scene.repeat_interleave(n, dim=0), x.reshape(b * n, x.shape[-1]),
                        first.weight[:, : self.split].t())  # fmt: skip
        for i, layer in enumerate(self.net):
            if i > 0:
                h = layer(h)
        return h.view(b, n, h.shape[-1])


class EdgeMLP(nn.Module):
    """The edge model phi_e([e, v_receiver, v_sender, u]) with its first layer
    split: W [e, r, s, u] = W_e e + W_r r + W_s s + W_u u.

    In the core, e is [e0, e_prev] (encoder output, previous step's output):
    ``static`` is W_e0 e0 + b, the same at every processing step, so it is
    computed once per forward pass, not once per step."""

    def __init__(
        self, edge: int, node: int, glob: int, sizes: tuple[int, ...], layer_norm: bool, static_edge: int = 0
    ) -> None:
        super().__init__()
        first = sizes[0]
        self.static_edge = static_edge
        self.edge = nn.Linear(edge, first)
        self.receiver = nn.Linear(node, first, bias=False)
        self.sender = nn.Linear(node, first, bias=False)
        self.glob = nn.Linear(glob, first, bias=False)
        # The first layer's ReLU, then the remaining layers (state-dict keys rest.0, rest.1, ...).
        layers, self.out_features = relu_layers(first, sizes[1:], layer_norm)
        self.rest = nn.Sequential(nn.ReLU(inplace=True), *layers)

    def static(self, encoded_edges: Tensor) -> Tensor:
        """W_e0 e0 + b for the first ``static_edge`` edge inputs."""
        return nn.functional.linear(encoded_edges, self.edge.weight[:, : self.static_edge], self.edge.bias)

    def forward(self, static: Tensor, edges: Tensor, nodes: Tensor, globals_: Tensor) -> Tensor:
        # The edge tensors are the large ones and every pass over them is
        # memory bound: the per-receiver, per-sender and global terms join the
        # static one as the GEMM's bias, so the GEMM writes the first layer
        # once. Everything stays 2-D (E, F) until the end: an in-place op (the
        # ReLUs) on a 4-D view of a GEMM's output makes autograd clone the
        # whole edge tensor in backward (CopySlices): about 30% of a training step.
        b, n = nodes.shape[0], nodes.shape[1]
        width = static.shape[-1]
        per_receiver = self.receiver(nodes) + self.glob(globals_).unsqueeze(1)
        bias = (static.view(b, n, n, width) + per_receiver.unsqueeze(2)).add_(self.sender(nodes).unsqueeze(1))
        dynamic = self.edge.weight[:, self.static_edge :]
        h = add_product(bias.view(-1, width), edges.reshape(-1, edges.shape[-1]), dynamic.t())
        h = self.rest(h)
        return h.view(b, n, n, h.shape[-1])


class SparseEdgeMLP(EdgeMLP):
    """:class:`EdgeMLP` over an edge list: the per-node terms are gathered per edge, and the first layer's
    edge term is one GEMM over [e0, e_prev] (at the first step, where e_prev is e0, over e0 alone)."""

    def static(self, encoded_edges: Tensor) -> Tensor:
        """The encoder's edges themselves: :meth:`forward` applies W_e0 to them in its one GEMM, which costs
        less than a precomputed term added to every step's edge tensor."""
        return encoded_edges

    def forward(  # type: ignore[override]
        self,
        static: Tensor,
        edges: Tensor,
        nodes: Tensor,
        globals_: Tensor,
        receivers: Tensor,
        senders: Tensor,
        first: bool = False,
    ) -> Tensor:
        """``nodes`` (B, N, F); ``static`` (e0) and ``edges`` (E, F); the result (E, F_out). ``first``: the
        first processing step, whose ``edges`` are ``static``."""
        b, n = nodes.shape[0], nodes.shape[1]
        # Per node, its receiver term (with its scene's global term and the layer's bias, added per node,
        # not per edge) and its sender term: rows [0, B N) and [B N, 2 B N) of one table.
        flat = nodes.reshape(b * n, nodes.shape[-1])
        per_scene = nn.functional.linear(globals_, self.glob.weight, self.edge.bias)
        as_receiver = add_product(per_scene.repeat_interleave(n, dim=0), flat, self.receiver.weight.t())
        table = torch.cat([as_receiver, nn.functional.linear(flat, self.sender.weight)])
        # Each edge's two terms gathered and summed in one pass (a bag of two rows): half the time of
        # gathers and adds of whole edge tensors on the planner's batches.
        bag = torch.stack([receivers, senders + b * n], dim=1)
        bias = nn.functional.embedding_bag(bag, table, mode="sum")
        weight = self.edge.weight
        if first:  # W [e0, e0] = (W_e0 + W_prev) e0: one GEMM
            merged = weight[:, : self.static_edge] + weight[:, self.static_edge :]
            return self.rest(add_product(bias, static, merged.t()))
        # W [e0, e] as two GEMMs into one output: the concatenation [e0, e] would be another pass.
        bias = add_product(bias, static, weight[:, : self.static_edge].t())
        return self.rest(add_product(bias, edges, weight[:, self.static_edge :].t()))


class GraphNetBlock(nn.Module):
    """A full graph-network block with sum aggregation over unmasked elements.

    Sums weight each element by its mask (einsum, so no masked copy of the
    edge tensor is made); padded elements may hold any finite value, since
    they only ever reach other padded elements and masked sums."""

    def __init__(
        self, edge: int, node: int, glob: int, config: ModelConfig, static_edge: int, edge_mlp: type = EdgeMLP
    ) -> None:
        super().__init__()
        self.edge_model = edge_mlp(edge, node, glob, config.core_edge, config.layer_norm, static_edge)
        e = self.edge_model.out_features
        self.node_model = NodeMLP(e + node + glob, glob, config.core_node, config.layer_norm)
        v = self.node_model.out_features
        self.global_model = MLP(e + v + glob, config.core_global, config.layer_norm)

    def forward(
        self,
        static: Tensor,
        edges: Tensor,
        nodes: Tensor,
        globals_: Tensor,
        node_mask: Tensor,
        receivers: Tensor,
        senders: Tensor,
        first: bool = False,
    ) -> tuple[Tensor, Tensor, Tensor]:
        """``edges`` is the previous step's edge latent; ``static`` the edge
        model's :meth:`~EdgeMLP.static` of the encoder's edges; ``node_mask`` float (B, N); the
        dense graph has every edge, so ``receivers`` and ``senders`` are unused; ``first``: the
        first processing step (``edges`` are the encoder's)."""
        edges, received = self.edges_and_received(static, edges, nodes, globals_, node_mask, receivers, senders,
                                                  first)  # fmt: skip
        nodes = self.node_model(torch.cat([received, nodes], dim=-1), globals_)
        edge_sum = torch.einsum("brh,br->bh", received, node_mask)
        node_sum = torch.einsum("bnh,bn->bh", nodes, node_mask)
        globals_ = self.global_model(torch.cat([edge_sum, node_sum, globals_], dim=-1))
        return nodes, edges, globals_

    def edges_and_received(
        self,
        static: Tensor,
        edges: Tensor,
        nodes: Tensor,
        globals_: Tensor,
        node_mask: Tensor,
        receivers: Tensor,
        senders: Tensor,
        first: bool = False,
    ) -> tuple[Tensor, Tensor]:
        """The updated edges and, per node, the sum of the edges it receives (B, N, F)."""
        edges = self.edge_model(static, edges, nodes, globals_)
        return edges, torch.einsum("brsh,bs->brh", edges, node_mask)  # sum over valid senders


class SparseGraphNetBlock(GraphNetBlock):
    """:class:`GraphNetBlock` over an edge list (no edge touches a padded node)."""

    def __init__(self, edge: int, node: int, glob: int, config: ModelConfig, static_edge: int) -> None:
        super().__init__(edge, node, glob, config, static_edge, edge_mlp=SparseEdgeMLP)

    def edges_and_received(
        self,
        static: Tensor,
        edges: Tensor,
        nodes: Tensor,
        globals_: Tensor,
        node_mask: Tensor,
        receivers: Tensor,
        senders: Tensor,
        first: bool = False,
    ) -> tuple[Tensor, Tensor]:
        edges = self.edge_model(static, edges, nodes, globals_, receivers, senders, first)
        b, n = nodes.shape[0], nodes.shape[1]
        if edges.requires_grad:  # training: index_add's backward is one gather
            received = torch.zeros(b * n, edges.shape[-1], dtype=edges.dtype, device=edges.device)
            return edges, received.index_add(0, receivers, edges).view(b, n, edges.shape[-1])
        # A node's received edges are consecutive rows (edges are ordered by receiver): one bag each, the
        # same sums in the same order as index_add's.
        rows = torch.arange(edges.shape[0], device=edges.device)
        received = nn.functional.embedding_bag(rows, edges, receiver_starts(receivers, b * n), mode="sum")
        return edges, received.view(b, n, edges.shape[-1])


class EncodeProcessDecode(nn.Module):
    """Encoder (independent MLPs), ``processing_steps`` core blocks whose input
    is the encoder output concatenated with the previous core output, a
    decoder and a linear node head, applied after every step."""

    def __init__(
        self,
        node_in: int,
        edge_in: int,
        global_in: int,
        node_out: int,
        config: ModelConfig,
        block: type = GraphNetBlock,
    ) -> None:
        super().__init__()
        self.steps = config.processing_steps
        self.node_encoder = MLP(node_in, config.encoder_node, config.layer_norm)
        self.edge_encoder = MLP(edge_in, config.encoder_edge, config.layer_norm)
        self.global_encoder = MLP(global_in, config.encoder_global, config.layer_norm)
        v, e, g = (m.out_features for m in (self.node_encoder, self.edge_encoder, self.global_encoder))
        self.core = block(2 * e, 2 * v, 2 * g, config, static_edge=e)
        core_v = self.core.node_model.out_features
        core_e = self.core.edge_model.out_features
        core_g = self.core.global_model.out_features
        if (core_v, core_e, core_g) != (v, e, g):
            raise ValueError(
                f"core output sizes (node {core_v}, edge {core_e}, global {core_g}) must equal the encoder's "
                f"({v}, {e}, {g}) so that each step's output can be fed back"
            )
        self.node_decoder = MLP(core_v, config.decoder_node, config.layer_norm)
        self.head = nn.Linear(self.node_decoder.out_features, node_out)

    def check_edges(self, receivers: Tensor) -> None:
        """Nothing to check: the dense graph has every edge."""

    def forward(
        self,
        nodes: Tensor,
        edges: Tensor,
        globals_: Tensor,
        node_mask: Tensor,
        receivers: Tensor,
        senders: Tensor,
        last_only: bool = False,
    ) -> list[Tensor]:
        """Node outputs (B, N, node_out) after each processing step, or with
        ``last_only`` after the last one alone (inference: the loss is what
        takes every step's). ``receivers`` and ``senders`` are the sparse
        net's; the dense graph has every edge."""
        self.check_edges(receivers)
        mask = node_mask.to(nodes.dtype)
        v0 = self.node_encoder(nodes)
        e0 = self.edge_encoder(edges)
        g0 = self.global_encoder(globals_)
        static = self.core.edge_model.static(e0)
        v, e, g = v0, e0, g0
        outputs: list[Tensor] = []
        for step in range(self.steps):
            nodes_in, globals_in = torch.cat([v0, v], dim=-1), torch.cat([g0, g], dim=-1)
            v, e, g = self.core(static, e, nodes_in, globals_in, mask, receivers, senders, step == 0)
            if not last_only or step == self.steps - 1:
                outputs.append(self.head(self.node_decoder(v)))
        return outputs


class SparseEncodeProcessDecode(EncodeProcessDecode):
    """:class:`EncodeProcessDecode` over an edge list ordered by receiver; the same parameters."""

    def __init__(self, node_in: int, edge_in: int, global_in: int, node_out: int, config: ModelConfig) -> None:
        super().__init__(node_in, edge_in, global_in, node_out, config, block=SparseGraphNetBlock)

    def check_edges(self, receivers: Tensor) -> None:
        """Raise ValueError for edges not ordered by receiver (their sums in inference need it)."""
        check_receiver_order(receivers)
