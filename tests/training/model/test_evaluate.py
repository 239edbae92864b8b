"""Evaluation against a hand-made case whose errors are known."""

import json

import numpy as np
import pytest
import torch
from bag_dynamics_training.bags.read import EpisodeArrays
from bag_dynamics_training.model.bundle import load_bundle
from bag_dynamics_training.model.evaluate import evaluate, frame_errors
from support import SMALL_SPEC

from .test_bundle import _export


def test_frame_errors_by_hand():
    predicted = np.zeros((2, 3, 3))
    truth = np.zeros((2, 3, 3))
    truth[0, :, 0] = [3.0, 4.0, 5.0]
    truth[1, 0] = [0.0, 3.0, 4.0]
    np.testing.assert_allclose(frame_errors(predicted, truth), [4.0, 5.0 / 3])
    mask = np.array([[True, True, False], [False, False, False]])
    result = frame_errors(predicted, truth, mask)
    assert result[0] == pytest.approx(3.5) and np.isnan(result[1])


def _episode(frames: int, name: str, stiff: int) -> EpisodeArrays:
    k = SMALL_SPEC.num_keypoints
    keypoints = np.zeros((frames, k, 3), np.float32)
    keypoints[..., 0] = 0.001 * np.arange(frames)[:, None]  # every keypoint moves 1 mm per frame along x
    return EpisodeArrays(
        meta={"name": name, "stiffness": stiff, "action": 1},
        keypoints=keypoints,
        grasped=np.zeros((frames, k), bool),
        spheres=np.full((frames, 1, 3), 0.2, np.float32),
        sphere_radii=np.full((frames, 1), 0.03, np.float32),
        controlled=np.cumsum(np.full((frames, 3), 0.002, np.float32), axis=0),
        controlled_radius=1e-5,
        controlled_object=1,
    )


def test_known_errors_and_outputs(tmp_path):
    bundle = load_bundle(_export(tmp_path / "bundle")[0])
    splits = {"train": [_episode(8, "a", 0), _episode(8, "b", 0)], "test": [_episode(8, "c", 0)]}
    results = evaluate(bundle.predictor, bundle.spec, splits, tmp_path / "report", steps=6)
    zero = results["single_step"]["test"]["zero-motion"]
    assert zero["keypoints"]["mean"] == pytest.approx(0.001, abs=1e-7) and zero["keypoints"]["count"] == 6
    assert zero["spheres"]["mean"] == pytest.approx(0.0, abs=1e-9)
    long = results["long_horizon"]["circle"]
    np.testing.assert_allclose(long["zero-motion"]["keypoints_mean"], 0.001 * np.arange(1, 7), atol=1e-7)
    assert set(long) == {"zero-motion", "constant-velocity", "damped-velocity", "linear-dynamics", "linear-follow",
                         "one-stage", "two-stage", "mixed-horizon"}  # fmt: skip
    # Constant motion: both velocity baselines are exact single-step, damping fitted as 1 per step.
    cv = results["single_step"]["test"]["constant-velocity"]["keypoints"]["mean"]
    assert cv == pytest.approx(0.0, abs=1e-7)
    assert results["damping"]["factors"][1] == pytest.approx(1.0, abs=1e-4)
    assert results["damping"]["factors"][3] == pytest.approx(3.0, abs=1e-3)
    assert len(long["mixed-horizon"]["keypoints_mean"]) == 6
    assert results["single_step_by_stiffness"]["soft"]["zero-motion"]["count"] == 3 * 6
    for name in ("results.json", "single_step.csv", "long_horizon.csv", "single_step_per_split.png",
                 "single_step_per_stiffness.png", "long_horizon_circle.png"):  # fmt: skip
        assert (tmp_path / "report" / name).stat().st_size > 0
    assert json.loads((tmp_path / "report" / "results.json").read_text())["single_step"]["train"]
    rows = (tmp_path / "report" / "single_step.csv").read_text().splitlines()
    assert rows[0] == "split,model,part,mean_m,std_m,frames" and len(rows) == 1 + 2 * 6 * 2


class ShiftPredictor(torch.nn.Module):
    """A predictor with a known answer: every keypoint moves 0.4 mm along x
    per step (0.3 mm two-stage), the spheres stay."""

    def step(self, mode, horizon, keypoints, grasped, connectivity, spheres, *rest):
        return keypoints + torch.tensor([(0.0004 if mode == 1 else 0.0003) * horizon, 0.0, 0.0]), spheres

    def rollout(self, mode, steps, keypoints, grasped, connectivity, spheres, radii, mask, trajectory, radius, *prev):
        t = torch.arange(1, steps + 1, dtype=torch.float32)[None, :, None, None]
        kp = keypoints[:, None] + torch.tensor([0.0004, 0.0, 0.0]) * t * (0.5 if mode == 3 else 1.0)
        return kp, spheres[:, None].expand(-1, steps, -1, -1)


def test_model_errors_and_paired_counts_are_computed_from_the_predictions(tmp_path):
    splits = {"train": [_episode(8, "a", 0)], "test": [_episode(8, "c", 0), _episode(8, "d", 0)]}
    results = evaluate(ShiftPredictor(), SMALL_SPEC, splits, tmp_path / "report", steps=6)
    single = results["single_step"]["test"]
    # Truth moves 1 mm per step, the model 0.4 mm (0.3 two-stage): 0.6 (0.7) mm off every frame, zero-motion 1 mm.
    assert single["two-stage"]["keypoints"]["mean"] == pytest.approx(0.0007, abs=1e-7)
    assert single["one-stage"]["keypoints"]["mean"] == pytest.approx(0.0006, abs=1e-7)
    assert results["single_step_paired"]["test"]["two-stage"]["zero-motion"] == {"wins": 2, "episodes": 2}
    assert results["single_step_paired"]["test"]["two-stage"]["damped-velocity"] == {"wins": 0, "episodes": 2}
    assert results["single_step_paired"]["test"]["two-stage"]["one-stage"] == {"wins": 0, "episodes": 2}
    long = results["long_horizon"]["circle"]
    np.testing.assert_allclose(long["one-stage"]["keypoints_mean"], 0.0006 * np.arange(1, 7), atol=1e-7)
    np.testing.assert_allclose(long["mixed-horizon"]["keypoints_mean"], 0.0008 * np.arange(1, 7), atol=1e-7)
    assert long["mixed-horizon"]["mean_over_steps"] == pytest.approx(0.0008 * 3.5, abs=1e-7)
    paired = results["long_horizon_paired"]["circle"]
    assert paired["mixed-horizon"]["two-stage"] == {"wins": 0, "episodes": 2}
    assert paired["two-stage"]["zero-motion"] == {"wins": 2, "episodes": 2}
    for name in ("single_step_episodes_test.png", "long_horizon_episodes_circle.png", "single_step_episodes.csv"):
        assert (tmp_path / "report" / name).stat().st_size > 0
