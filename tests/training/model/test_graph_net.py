"""The sparse graph net against the dense one on the same graph."""

import dataclasses

import torch
from bag_dynamics_training.model.graph_net import EncodeProcessDecode, SparseEncodeProcessDecode

from .conftest import SMALL


def test_sparse_net_over_every_edge_equals_the_dense_net():
    torch.manual_seed(0)
    config = dataclasses.replace(SMALL, processing_steps=3)
    dense = EncodeProcessDecode(6, 5, 4, 3, config).eval()
    sparse = SparseEncodeProcessDecode(6, 5, 4, 3, config).eval()
    sparse.load_state_dict(dense.state_dict())  # the same parameters, key for key
    b, n = 3, 5
    nodes, edges, globals_ = torch.randn(b, n, 6), torch.randn(b, n, n, 5), torch.randn(b, 4)
    mask = torch.ones(b, n, dtype=torch.bool)
    mask[0, 3:] = False  # padded nodes: no edge of the list touches them
    mask[2, 4] = False
    index = (mask.unsqueeze(2) & mask.unsqueeze(1)).nonzero()  # every valid pair, self edges included
    receivers, senders = index[:, 0] * n + index[:, 1], index[:, 0] * n + index[:, 2]
    none = torch.zeros(0, dtype=torch.long)
    with torch.no_grad():
        expected = dense(nodes, edges, globals_, mask, none, none)
        got = sparse(nodes, edges[index[:, 0], index[:, 1], index[:, 2]], globals_, mask, receivers, senders)
    assert len(got) == len(expected) == 3
    for a, e in zip(got, expected, strict=True):
        torch.testing.assert_close(a[mask], e[mask], atol=1e-5, rtol=1e-5)


def test_sparse_net_scripts_and_matches_eager():
    torch.manual_seed(1)
    net = SparseEncodeProcessDecode(6, 5, 4, 3, SMALL).eval()
    scripted = torch.jit.script(net)
    nodes, globals_ = torch.randn(2, 4, 6), torch.randn(2, 4)
    receivers, senders = torch.tensor([0, 1, 1, 4, 5]), torch.tensor([1, 0, 2, 5, 4])
    edges = torch.randn(5, 5)
    mask = torch.ones(2, 4, dtype=torch.bool)
    with torch.no_grad():
        for a, e in zip(scripted(nodes, edges, globals_, mask, receivers, senders),
                        net(nodes, edges, globals_, mask, receivers, senders), strict=True):  # fmt: skip
            torch.testing.assert_close(a, e)


def test_layer_norm_inference_on_many_rows_equals_the_native_kernel():
    from bag_dynamics_training.model.graph_net import GEMM_NORM_ROWS, LayerNorm

    torch.manual_seed(2)
    norm = LayerNorm(32)
    with torch.no_grad():
        norm.weight.uniform_(0.5, 2.0)
        norm.bias.uniform_(-1.0, 1.0)
    norm.eval()
    scripted = torch.jit.script(norm)
    for rows in (GEMM_NORM_ROWS - 1, GEMM_NORM_ROWS, 3 * GEMM_NORM_ROWS):
        x = 3.0 * torch.randn(rows, 32) + 5.0  # an offset mean, as after a ReLU
        with torch.inference_mode():
            expected = torch.nn.functional.layer_norm(x, (32,), norm.weight, norm.bias)
            torch.testing.assert_close(norm(x), expected, atol=1e-5, rtol=1e-5)
            torch.testing.assert_close(scripted(x), expected, atol=1e-5, rtol=1e-5)
    # Training keeps the native kernel (and its gradient).
    x = torch.randn(2 * GEMM_NORM_ROWS, 32, requires_grad=True)
    norm.train()(x).sum().backward()
    assert x.grad is not None


def test_node_model_applies_its_global_part_per_scene_as_the_concatenation_would():
    from bag_dynamics_training.model.graph_net import MLP, NodeMLP

    torch.manual_seed(3)
    split = NodeMLP(7 + 4, 4, (16, 8), True).eval()
    plain = MLP(7 + 4, (16, 8), True).eval()
    plain.load_state_dict(split.state_dict())  # the same parameters, key for key
    x, globals_ = torch.randn(3, 5, 7), torch.randn(3, 4)
    with torch.no_grad():
        expected = plain(torch.cat([x, globals_.unsqueeze(1).expand(-1, 5, -1)], dim=-1))
        torch.testing.assert_close(split(x, globals_), expected, atol=1e-6, rtol=1e-6)


def test_inference_decodes_the_last_step_alone_and_equals_training_s_last_output():
    torch.manual_seed(4)
    config = dataclasses.replace(SMALL, processing_steps=3)
    net = SparseEncodeProcessDecode(6, 5, 4, 3, config).eval()
    nodes, globals_ = torch.randn(2, 4, 6), torch.randn(2, 4)
    receivers, senders = torch.tensor([0, 1, 1, 4, 5, 7]), torch.tensor([1, 0, 2, 5, 4, 6])
    edges, mask = torch.randn(6, 5), torch.ones(2, 4, dtype=torch.bool)
    with torch.no_grad():
        every = net(nodes, edges, globals_, mask, receivers, senders)
        last = net(nodes, edges, globals_, mask, receivers, senders, True)
    assert len(every) == 3 and len(last) == 1
    torch.testing.assert_close(last[0], every[-1])


def _edge_list(b: int, n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """A random edge list ordered by receiver, as graph() makes it (some nodes receive nothing)."""
    g = torch.Generator().manual_seed(seed)
    index = (torch.rand(b, n, n, generator=g) < 0.4).nonzero()
    return index[:, 0] * n + index[:, 1], index[:, 0] * n + index[:, 2]


def test_sparse_inference_equals_the_training_computation_and_leaves_its_inputs_alone():
    # Inference sums received edges as bags and adds GEMMs into their own outputs in place; training uses
    # index_add and out-of-place GEMMs (autograd). Both are one function.
    torch.manual_seed(5)
    config = dataclasses.replace(SMALL, processing_steps=3)
    net = SparseEncodeProcessDecode(6, 5, 4, 3, config)
    b, n = 3, 6
    receivers, senders = _edge_list(b, n, 5)
    nodes, edges, globals_ = torch.randn(b, n, 6), torch.randn(receivers.shape[0], 5), torch.randn(b, 4)
    mask = torch.ones(b, n, dtype=torch.bool)
    inputs = (nodes, edges, globals_, mask, receivers, senders)
    kept = [x.clone() for x in inputs]
    trained = net(*inputs)  # parameters require grad: the training path
    assert all(out.requires_grad for out in trained)
    with torch.inference_mode():
        inferred = net(*inputs)
        scripted = torch.jit.script(net)(*inputs)
    for a, e, s in zip(inferred, trained, scripted, strict=True):
        torch.testing.assert_close(a, e.detach(), atol=1e-6, rtol=1e-6)
        torch.testing.assert_close(s, e.detach(), atol=1e-6, rtol=1e-6)
    for x, y in zip(inputs, kept, strict=True):
        assert torch.equal(x, y)


def test_sparse_net_refuses_edges_not_ordered_by_receiver():
    import pytest

    net = SparseEncodeProcessDecode(6, 5, 4, 3, SMALL).eval()
    receivers, senders = torch.tensor([0, 4, 1, 5]), torch.tensor([1, 5, 0, 4])
    args = (torch.randn(2, 4, 6), torch.randn(4, 5), torch.randn(2, 4), torch.ones(2, 4, dtype=torch.bool))
    with torch.inference_mode(), pytest.raises(ValueError, match="ordered by receiver"):
        net(*args, receivers, senders)
