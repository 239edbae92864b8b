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
