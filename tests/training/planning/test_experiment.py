"""The model-predictive example end to end on a tiny case: real MuJoCo on the
coarse mesh, a small untrained bundle of that mesh's keypoints."""

from __future__ import annotations

import json

import numpy as np
import pytest
from bag_dynamics_training.errors import ConfigError
from bag_dynamics_training.planning.experiment import Experiment, PlanningConfig, spearman
from bag_dynamics_training.planning.planner import PlanningError, shape_cost
from bag_dynamics_training.sim.episode import Simulator
from support import FAST_SIM as FAST
from support import mesh_bundle


def tiny_bundle(path, task_index=1):
    return mesh_bundle(path, Simulator(FAST).mesh.spec, task_index)


@pytest.mark.slow
def test_plans_executes_and_reports_then_resumes(tmp_path):
    bundle = tiny_bundle(tmp_path / "bundle")
    config = PlanningConfig(starts=1, candidates=3, steps=3, seed=4)
    out = tmp_path / "plan"
    results = Experiment(bundle, config, out, FAST).run(progress=False)
    assert results["starts"] == 1 and not results["failed"]
    row = results["rows"][0]
    data = np.load(out / "starts" / "000.npz")
    # The chosen push is the candidate whose predicted final shape lies nearest the goal.
    assert row["predicted_cost_chosen_m"] <= row["predicted_cost_random_m"]
    assert row["predicted_cost_chosen_m"] == pytest.approx(float(shape_cost(data["predicted"][-1][None],
                                                                            data["goal"])[0]), rel=1e-5)  # fmt: skip
    # Executed in the simulator from the planned start: frame 0 is the start, and the costs are the simulation's.
    np.testing.assert_array_equal(data["simulated_chosen"][0], data["start"])
    assert data["simulated_chosen"].shape == (4, data["start"].shape[0], 3)
    sim = row["simulated_cost_m"]
    assert sim["chosen"] == pytest.approx(float(shape_cost(data["simulated_chosen"][-1][None], data["goal"])[0]))
    assert row["chosen_beats_random"] == (sim["chosen"] < sim["random"])
    # The oracle: every candidate simulated; the best one, the chosen one's rank, the regrets.
    costs = np.array(row["simulated_costs_m"])
    assert len(costs) == 3 and costs[row["chosen"]] == pytest.approx(sim["chosen"])
    assert costs[row["random"]] == pytest.approx(sim["random"])
    assert row["oracle_cost_m"] == costs.min() and row["oracle_index"] == int(costs.argmin())
    assert row["chosen_rank"] == 1 + int((costs < costs[row["chosen"]]).sum())
    assert row["regret_m"] == pytest.approx(sim["chosen"] - costs.min()) and row["regret_m"] >= 0
    assert row["predicted_costs_m"][row["chosen"]] == pytest.approx(row["predicted_cost_chosen_m"])
    assert -1 <= row["spearman"] <= 1
    error = np.linalg.norm(data["predicted"] - data["simulated_chosen"][1:], axis=-1).mean()
    assert row["prediction_error_m"] == pytest.approx(float(error), rel=1e-5)
    report = (out / "report.md").read_text()
    assert f"on {int(row['chosen_beats_random'])}/1 starts" in report and (out / "plans.png").stat().st_size > 10_000
    assert "Spearman rank correlation of predicted and simulated costs" in report
    # Resumed: a finished start is read back, not planned again; other settings in the folder are refused.
    stamp = (out / "starts" / "000.json").stat().st_mtime_ns
    again = Experiment(bundle, config, out, FAST).run(progress=False)
    assert (out / "starts" / "000.json").stat().st_mtime_ns == stamp and again["rows"] == results["rows"]
    with pytest.raises(ConfigError, match="this folder holds a run with other settings"):
        Experiment(bundle, PlanningConfig(starts=1, candidates=4, steps=3, seed=4), out, FAST).run(progress=False)
    # Deterministic per seed: a fresh folder gives the same start, goal and choice.
    other = Experiment(bundle, config, tmp_path / "again", FAST).run(progress=False)
    assert other["rows"][0]["chosen"] == row["chosen"] and other["rows"][0]["simulated_cost_m"] == sim
    assert json.loads((out / "results.json").read_text())["chosen_beats_random"] == int(row["chosen_beats_random"])


@pytest.mark.slow
def test_cem_is_planned_and_executed_beside_random_shooting_at_equal_calls(tmp_path):
    bundle = tiny_bundle(tmp_path / "bundle")
    config = PlanningConfig(starts=1, candidates=3, steps=3, seed=4, cem_iterations=2)
    results = Experiment(bundle, config, tmp_path / "plan", FAST).run(progress=False)
    row = results["rows"][0]
    cem, shooting = row["cem"], row["shooting_equal_calls"]
    assert cem["calls"] == shooting["calls"] == 6  # 2 iterations of 3 against 6 aimed pushes
    assert len(cem["best_per_iteration_m"]) == 2 and cem["best_per_iteration_m"][1] <= cem["best_per_iteration_m"][0]
    # CEM's first iteration is the candidates themselves: its best predicted cost is at most theirs.
    assert cem["predicted_cost_m"] <= min(row["predicted_costs_m"]) + 1e-9
    assert shooting["predicted_cost_m"] <= min(row["predicted_costs_m"]) + 1e-9  # the candidates come first
    assert np.isfinite(cem["simulated_cost_m"]) and np.isfinite(shooting["simulated_cost_m"])
    assert row["cem_beats_shooting"] == (cem["simulated_cost_m"] < shooting["simulated_cost_m"])
    assert row["cem_beats_random"] == (cem["simulated_cost_m"] < row["simulated_cost_m"]["random"])
    assert cem["regret_m"] == pytest.approx(cem["simulated_cost_m"] - row["oracle_cost_m"])
    assert results["cem"]["cem_beats_shooting"] == int(row["cem_beats_shooting"])
    assert (
        "The cross-entropy method (2 iterations of 3: 6 predicted rollouts)"
        in (tmp_path / "plan" / "report.md").read_text()
    )


def test_refuses_a_task_that_does_not_push_and_a_foreign_mesh(tmp_path):
    with pytest.raises(PlanningError, match="task 3 is not a pushing task"):
        Experiment(tiny_bundle(tmp_path / "circle", task_index=3), PlanningConfig(steps=3), tmp_path / "a", FAST)
    with pytest.raises(PlanningError, match="its keypoint spec is not the simulator's"):
        Experiment(tiny_bundle(tmp_path / "b"), PlanningConfig(steps=3), tmp_path / "b_out")  # default mesh


@pytest.mark.parametrize(("field", "value", "message"), [
    ("starts", 0, "starts must be >= 1, got 0"),
    ("candidates", 1, "candidates must be >= 2"),
    ("steps", 61, "steps must be 1 .. 60, got 61"),
    ("mode", "fast", "mode must be one of one-stage, two-stage, mixed-horizon, got 'fast'"),
    ("cem_iterations", 1, "cem_iterations must be 0 \\(none\\) or >= 2, got 1"),
])  # fmt: skip
def test_config_is_checked(field, value, message):
    with pytest.raises(ConfigError, match=message):
        PlanningConfig(**{field: value})


def test_spearman_rank_correlation():
    assert spearman(np.array([1.0, 2, 3, 4]), np.array([10.0, 20, 30, 45])) == pytest.approx(1.0)
    assert spearman(np.array([1.0, 2, 3, 4]), np.array([4.0, 3, 2, 1])) == pytest.approx(-1.0)
    # scipy.stats.spearmanr's documented example (a tie in the second sample): 0.8207826816681233.
    assert spearman(np.array([1.0, 2, 3, 4, 5]), np.array([5.0, 6, 7, 8, 7])) == pytest.approx(0.8207826816681233)
    assert np.isnan(spearman(np.ones(3), np.array([1.0, 2, 3])))
