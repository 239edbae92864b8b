"""The benchmark's profile split: time in matrix products against the rest."""

import torch
from bag_dynamics_training.benchmarks import _gemm_share


def test_gemm_share_tells_matrix_products_from_elementwise_work():
    a = torch.randn(256, 256)
    gemm, total = _gemm_share(lambda: a @ a)
    assert total > 0 and gemm / total > 0.8
    b = torch.randn(1_000_000)
    gemm, total = _gemm_share(lambda: (b * 2).relu_().sum())
    assert total > 0 and gemm == 0
