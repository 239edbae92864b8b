"""The evaluation report's account of the models: their inputs and training, in words, from the manifest."""

from __future__ import annotations

import json

from bag_dynamics_training.model.report import model_inputs
from support import ROOT

BUNDLES = ROOT / "ros_ws" / "src" / "bag_dynamics_predictor" / "bundles"


def _manifest(index: int) -> dict:
    return json.loads((BUNDLES / f"task{index}" / "manifest.json").read_text())


def test_the_default_recipe_in_words():
    said = model_inputs(_manifest(3))
    assert said == ("motion history (the previous frame), mesh space (rest template), linear prior, "
                    "PPM trained on 8-step rollouts"), said  # fmt: skip


def test_a_weighed_first_step_is_named_and_a_one_step_loss_is_not_a_rollout():
    manifest = _manifest(3)
    for run in manifest["modules"].values():
        if run["config"].get("rollout_steps", 1) > 1:
            run["config"]["first_step_weight"] = 32.0
    assert model_inputs(manifest).endswith("PPM trained on 8-step rollouts (the first step weighing 32)")
    for run in manifest["modules"].values():
        run["config"]["rollout_steps"] = 1
    assert "rollouts" not in model_inputs(manifest)
