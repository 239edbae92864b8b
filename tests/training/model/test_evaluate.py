"""Evaluation against a hand-made case whose errors are known."""

import json

import numpy as np
import pytest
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
    assert zero["keypoints"]["mean"] == pytest.approx(0.001, abs=1e-7) and zero["keypoints"]["count"] == 7
    assert zero["spheres"]["mean"] == pytest.approx(0.0, abs=1e-9)
    long = results["long_horizon"]["circle"]
    np.testing.assert_allclose(long["zero-motion"]["keypoints_mean"], 0.001 * np.arange(1, 7), atol=1e-7)
    assert set(long) == {"zero-motion", "one-stage", "two-stage", "mixed-horizon"}
    assert len(long["mixed-horizon"]["keypoints_mean"]) == 6
    assert results["single_step_by_stiffness"]["soft"]["zero-motion"]["count"] == 3 * 7
    for name in ("results.json", "single_step.csv", "long_horizon.csv", "single_step_per_split.png",
                 "single_step_per_stiffness.png", "long_horizon_circle.png"):  # fmt: skip
        assert (tmp_path / "report" / name).stat().st_size > 0
    assert json.loads((tmp_path / "report" / "results.json").read_text())["single_step"]["train"]
    rows = (tmp_path / "report" / "single_step.csv").read_text().splitlines()
    assert rows[0] == "split,model,part,mean_m,std_m,frames" and len(rows) == 1 + 2 * 3 * 2
