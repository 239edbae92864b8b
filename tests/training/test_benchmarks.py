"""The benchmark's profile split: time in matrix products against the rest."""

import pytest
import torch
from bag_dynamics_training.benchmarks import _gemm_share


def test_gemm_share_tells_matrix_products_from_elementwise_work():
    a = torch.randn(256, 256)
    gemm, total = _gemm_share(lambda: a @ a)
    assert total > 0 and gemm / total > 0.8
    b = torch.randn(1_000_000)
    gemm, total = _gemm_share(lambda: (b * 2).relu_().sum())
    assert total > 0 and gemm == 0


def test_a_bundle_of_other_keypoints_than_the_benchmarks_scenes_is_refused_before_any_timing(tmp_path, capsys):
    import argparse

    from bag_dynamics_training.benchmarks import model
    from bag_dynamics_training.model.bundle import BundleError, export_bundle
    from bag_dynamics_training.model.config import TrainConfig
    from bag_dynamics_training.model.modules import ActivityModel, PositionModel
    from bag_dynamics_training.tasks import task
    from support import ROOT, SMALL_SPEC

    from .model.conftest import SMALL

    modules = {(m, h): (ActivityModel if m == "apm" else PositionModel)(SMALL).eval() for m in ("apm", "ppm")
               for h in (1, 5)}  # fmt: skip
    configs = {k: TrainConfig(module=k[0], horizon=k[1], model=SMALL) for k in modules}
    bundle = export_bundle(tmp_path / "small", task(1), SMALL_SPEC, modules, configs)
    bag = ROOT / "models" / "task1" / "test_bag"
    args = argparse.Namespace(bag=bag, bundle=[bundle], threads=[1], repeats=1, candidates=[2])
    with pytest.raises(BundleError, match=r"small: its keypoint spec is not that of the scenes in .*test_bag \(.*\): "
                                          r"pass its task's bag with --bag"):  # fmt: skip
        model(args)
    assert "== paper-size model" not in capsys.readouterr().out
