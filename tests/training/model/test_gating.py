"""The two-stage gate: the threshold is the grid point with the smallest
two-stage keypoint error on the given episodes, computed as the predictor
gates (a node above the threshold takes the PPM's position)."""

import pytest
import torch
from bag_dynamics_training.bags.read import read_bag
from bag_dynamics_training.dataset.samples import HorizonSamples
from bag_dynamics_training.model.gating import GRID, tune_gate
from bag_dynamics_training.model.modules import ActivityModel, PositionModel
from bag_dynamics_training.model.predictor import TWO_STAGE, Predictor
from support import SMALL_SPEC, synthetic_bags

from .conftest import SMALL_HISTORY


@pytest.fixture(scope="module")
def episodes(tmp_path_factory):
    (bag,) = synthetic_bags(tmp_path_factory.mktemp("gating"), {"valid": 2}, frames=9, seed=3)
    return read_bag(bag).episodes


def _models(seed: int) -> tuple[ActivityModel, PositionModel]:
    torch.manual_seed(seed)
    return ActivityModel(SMALL_HISTORY).eval(), PositionModel(SMALL_HISTORY).eval()


def _two_stage_error(apm, ppm, episodes, horizon: int, threshold: float) -> float:
    """What the predictor's two-stage step gets on these episodes at ``threshold``."""
    predictor = Predictor(apm, ppm, apm, ppm, torch.from_numpy(SMALL_SPEC.connectivity()),
                          moving_threshold=threshold, moving_threshold_h5=threshold).eval()  # fmt: skip
    samples = HorizonSamples(episodes, SMALL_SPEC, horizon)
    batch, targets = samples.collate([samples[i] for i in range(len(samples))])
    with torch.no_grad():
        kp, _ = predictor.step(TWO_STAGE, horizon, *batch.tensors())
    return float((kp - targets.keypoints).norm(dim=-1).mean())


@pytest.mark.parametrize("horizon", [1, 5])
def test_the_gate_is_the_grid_point_with_the_smallest_two_stage_error(episodes, horizon):
    apm, ppm = _models(horizon)
    gate = tune_gate(apm, ppm, episodes, SMALL_SPEC, horizon, moved_threshold=0.001)
    assert gate.threshold in GRID and set(gate.errors_m) == set(GRID)
    assert gate.keypoint_error_m == min(gate.errors_m.values())
    for t in (gate.threshold, 0.05, 0.5, 0.95):
        assert gate.errors_m[t] == pytest.approx(_two_stage_error(apm, ppm, episodes, horizon, t), rel=1e-5)
    assert gate.one_stage_error_m == pytest.approx(_two_stage_error(apm, ppm, episodes, horizon, -1.0), rel=1e-5)
    for share in (gate.moved_precision, gate.moved_recall, gate.still_precision, gate.still_recall):
        assert 0.0 <= share <= 1.0


def test_ties_go_to_the_threshold_that_trusts_the_apm_more(episodes, monkeypatch):
    apm, ppm = _models(0)
    # An APM that is sure everything moves: every threshold gates the same, so the highest is kept.
    monkeypatch.setattr(apm, "forward", lambda scene: (torch.ones(scene.keypoints.shape[:2]), None))
    gate = tune_gate(apm, ppm, episodes, SMALL_SPEC, 1, moved_threshold=0.001)
    assert gate.threshold == max(GRID) and len(set(gate.errors_m.values())) == 1
    assert gate.keypoint_error_m == pytest.approx(gate.one_stage_error_m)
    assert gate.still_recall == 0.0 and gate.moved_recall == 1.0


def test_no_samples_are_refused():
    apm, ppm = _models(0)
    with pytest.raises(ValueError, match="no samples at horizon 5"):
        tune_gate(apm, ppm, [], SMALL_SPEC, 5, moved_threshold=0.001)
