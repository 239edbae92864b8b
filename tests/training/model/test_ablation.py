"""The recipe ablation on tiny runs: every row is scored single step and over a
rollout beside the linear baselines of the same training bags, scores are kept
with the runs, and the summary across tasks is written from them."""

import dataclasses
import json

import numpy as np
import pytest
from bag_dynamics_training.dataset.cache import load_episodes
from bag_dynamics_training.model.ablation import CHOSEN_FILE, ablate, choose, summarize
from bag_dynamics_training.model.config import RUN_FIELDS, ModelConfig, TrainConfig, from_dict
from bag_dynamics_training.model.evaluate import frame_errors
from bag_dynamics_training.model.linear import LinearBaselines
from support import synthetic_bags

TINY = ModelConfig(encoder_node=(8,), encoder_edge=(8,), encoder_global=(8,), core_node=(8,), core_edge=(8,),
                   core_global=(8,), processing_steps=1, motion_history=True, predict_displacement=True)  # fmt: skip


@pytest.fixture(scope="module")
def ablation(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ablation")
    train, valid, test = synthetic_bags(tmp, {"train": 3, "valid": 1, "test": 2}, frames=10, seed=4)
    base = TrainConfig(batch_size=8, max_epochs=1, learning_rate=1e-3, model=TINY)
    result = ablate(base, [train], [valid], [test], tmp / "out", variants=("base", "linear-prior", "rollout-8"),
                    metric="rollout_error_m")  # fmt: skip
    return result, (train, valid, test), tmp / "out"


def test_rows_carry_single_step_and_rollout_errors_beside_the_linear_baselines(ablation):
    result, (train, _, test), out = ablation
    assert [r["variant"] for r in result["rows"]] == ["base", "linear-prior", "rollout-8"]
    # The linear dynamics rollout of the rows is the one fitted on the training bag, fed back from frame 0.
    linear = LinearBaselines.fit(load_episodes(train).episodes)
    episodes = load_episodes(test).episodes
    steps = min(result["rollout_steps"], min(e.num_frames for e in episodes) - 1)
    expected = []
    for e in episodes:
        kp, _ = linear.dynamics.rollout(e.keypoints[None, 0], e.spheres[None, 0], e.controlled[None], steps)
        expected.append(frame_errors(kp[0], e.keypoints[1 : steps + 1]).mean())
    for row in result["rows"]:
        np.testing.assert_allclose(row["rollout_episodes"]["linear-dynamics"], expected, rtol=1e-5)
        assert row["rollout_linear_dynamics_m"] == pytest.approx(np.mean(expected), rel=1e-5)
        assert row["episodes"] == 2 and 0 <= row["rollout_beats_linear"] <= 2
        assert row["rollout_error_m"] == pytest.approx(np.mean(row["rollout_episodes"]["ppm"]))
        assert row["test_error_m"] > 0 and row["linear_dynamics_m"] > 0
    assert result["chosen"] == choose(result["rows"], result["tolerance"], "rollout_error_m")
    assert (out / "ablation.md").read_text().count("| linear-prior |") == 1
    assert (out / "ablation.png").stat().st_size > 0


def test_the_chosen_recipe_is_what_the_variant_learns_without_its_run_settings(ablation):
    result, _, out = ablation
    chosen = json.loads((out / CHOSEN_FILE).read_text())
    assert not set(chosen) & set(RUN_FIELDS), chosen
    # What is left trains again as the chosen variant: `bagdyn train --config` reads it with its own budget.
    row = next(r for r in result["rows"] if r["variant"] == result["chosen"])
    learned = {k: v for k, v in row["config"].items() if k not in RUN_FIELDS}
    assert chosen == json.loads(json.dumps(learned))  # the row holds tuples where the file has lists
    assert from_dict(TrainConfig, chosen).rollout_steps == row["config"]["rollout_steps"]


def test_a_scored_variant_is_not_scored_again(ablation, tmp_path):
    _, (train, valid, test), out = ablation
    score = out / "base" / "score.json"
    saved = json.loads(score.read_text())
    saved["test_error_m"] = 123.0  # what a second scoring would overwrite
    score.write_text(json.dumps(saved))
    base = TrainConfig(batch_size=8, max_epochs=1, learning_rate=1e-3, model=TINY)
    again = ablate(base, [train], [valid], [test], out, variants=("base",))
    assert again["rows"][0]["test_error_m"] == 123.0


def test_summary_across_tasks(ablation, tmp_path):
    result, *_ = ablation
    other = json.loads(json.dumps(result))
    other["rows"] = other["rows"][:2]  # a task where one variant was not run
    path = summarize({"task3": result, "task7": other}, tmp_path / "summary")
    text = path.read_text()
    assert "| rollout-8 |" in text and text.count("| - | - | - | - |") == 1
    assert text.count("chosen there:") == 2 and "- task7: single step zero-motion" in text
    assert (tmp_path / "summary" / "ablation.png").stat().st_size > 0
    assert text.startswith("# The recipe ablation") and "(the base is the recipe the zoo used before:" in text
    sizes = summarize({"task1": result}, tmp_path / "sizes", title="Sizes", base="the default recipe").read_text()
    assert sizes.startswith("# Sizes\n") and "(the base is the default recipe)" in sizes


def test_the_loss_variants_are_the_default_recipe_with_another_loss():
    from bag_dynamics_training.model.ablation import variant_config
    from bag_dynamics_training.zoo.config import ZooConfig

    base = ZooConfig().ppm
    assert variant_config(base, "mesh-space-linear-prior-rollout-8-radius") == base
    for weight in (8, 32):
        weighted = variant_config(base, f"mesh-space-linear-prior-rollout-8-radius-first-step-{weight}")
        assert weighted == dataclasses.replace(base, first_step_weight=float(weight)), weight
    one_step = variant_config(base, "mesh-space-linear-prior-radius")
    assert one_step == dataclasses.replace(base, rollout_steps=1, batch_size=32)


def test_the_radius_variants_are_the_default_recipe_with_another_radius():
    from bag_dynamics_training.model.ablation import variant_config
    from bag_dynamics_training.zoo.config import ZooConfig

    base = ZooConfig().ppm
    for radius in (0.12, 0.125, 0.15):
        changed = variant_config(base, f"mesh-space-linear-prior-rollout-8-radius-{radius}")
        assert changed == dataclasses.replace(base, model=dataclasses.replace(base.model, edge_radius=radius)), radius
