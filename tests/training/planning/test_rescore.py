"""Rescoring a finished oracle run with another model or mode: real MuJoCo on the coarse mesh, tiny bundles."""

from __future__ import annotations

import json

import numpy as np
import pytest
from bag_dynamics_training.errors import ConfigError
from bag_dynamics_training.planning.experiment import Experiment, PlanningConfig
from bag_dynamics_training.planning.planner import PlanningError
from bag_dynamics_training.planning.rescore import GOALS, Rescoring
from bag_dynamics_training.sim.episode import Simulator
from support import FAST_SIM as FAST
from support import mesh_bundle


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("rescore")
    bundle = mesh_bundle(root / "bundle", Simulator(FAST).mesh.spec, 1)
    out = root / "plan"
    results = Experiment(bundle, PlanningConfig(starts=2, candidates=3, steps=3, seed=4), out, FAST).run(progress=False)
    return bundle, out, results


@pytest.mark.slow
def test_the_runs_own_model_and_mode_choose_what_the_run_chose(run, tmp_path):
    bundle, out, results = run
    again = Rescoring(out, bundle, "mixed-horizon", FAST).run(tmp_path / "same", progress=False)
    assert again["same_choice_as_run"] == again["starts"] == 2
    assert again["chosen_beats_random"] == results["chosen_beats_random"]
    assert again["mean_regret_m"] == pytest.approx(results["oracle"]["mean_regret_m"])
    for mine, theirs in zip(again["rows"], results["rows"], strict=True):
        assert mine["spearman"] == pytest.approx(theirs["spearman"])
        assert mine["chosen_rank"] == theirs["chosen_rank"]
        np.testing.assert_allclose(mine["predicted_costs_m"], theirs["predicted_costs_m"], rtol=1e-6)
    # The goals, simulated once, are the run's own.
    goals = np.load(out / GOALS)
    for index in range(2):
        np.testing.assert_allclose(goals[str(index)], np.load(out / "starts" / f"{index:03d}.npz")["goal"], atol=1e-6)
    assert "**The chosen action beats the run's random candidate on" in (tmp_path / "same" / "rescore.md").read_text()


@pytest.mark.slow
def test_another_mode_is_scored_by_the_runs_simulations(run, tmp_path):
    bundle, out, results = run
    stamp = (out / GOALS).stat().st_mtime_ns if (out / GOALS).is_file() else None
    other = Rescoring(out, bundle, "one-stage", FAST).run(tmp_path / "one", progress=False)
    if stamp is not None:
        assert (out / GOALS).stat().st_mtime_ns == stamp  # kept goals are not simulated again
    for mine, theirs in zip(other["rows"], results["rows"], strict=True):
        costs = theirs["simulated_costs_m"]
        assert mine["simulated_cost_m"]["chosen"] == costs[mine["chosen"]]
        assert mine["simulated_cost_m"]["random"] == costs[theirs["random"]]
        assert mine["chosen_beats_random"] == (costs[mine["chosen"]] < costs[theirs["random"]])
        assert mine["chosen"] == int(np.argmin(mine["predicted_costs_m"]))
    assert json.loads((tmp_path / "one" / "rescore.json").read_text())["mode"] == "one-stage"


@pytest.mark.slow
def test_a_run_it_cannot_rescore_is_refused(run, tmp_path):
    bundle, out, _ = run
    changed = tmp_path / "changed"
    (changed / "starts").mkdir(parents=True)
    for path in [out / "config.json", *(out / "starts").glob("*.json")]:
        (changed / path.relative_to(out)).write_text(path.read_text())
    row = json.loads((changed / "starts" / "001.json").read_text())
    row["chosen_push"]["speed"] += 0.01  # as if the sampling code had changed since the run
    (changed / "starts" / "001.json").write_text(json.dumps(row))
    with pytest.raises(PlanningError, match="start 1: the redrawn candidate .* is not the run's"):
        Rescoring(changed, bundle, "mixed-horizon", FAST).run(tmp_path / "x", progress=False)
    row = json.loads((out / "starts" / "001.json").read_text())
    row["goal_push"]["speed"] += 0.01  # a goal simulated again (no goals.npz) has its draw checked too
    (changed / "starts" / "001.json").write_text(json.dumps(row))
    (changed / GOALS).unlink()
    with pytest.raises(PlanningError, match="start 1: the redrawn goal action is not the run's"):
        Rescoring(changed, bundle, "mixed-horizon", FAST).run(tmp_path / "x", progress=False)
    (changed / "starts" / "001.json").unlink()
    with pytest.raises(ConfigError, match="start 1 of the run is not done"):
        Rescoring(changed, bundle, "mixed-horizon", FAST).run(tmp_path / "x", progress=False)
    saved = json.loads((out / "config.json").read_text())
    saved["config"]["oracle"] = False
    (changed / "config.json").write_text(json.dumps(saved))
    with pytest.raises(ConfigError, match="run without the oracle"):
        Rescoring(changed, bundle, "mixed-horizon", FAST)
    with pytest.raises(ConfigError, match="not a planning run's settings"):
        Rescoring(tmp_path / "nowhere", bundle, "mixed-horizon", FAST)
