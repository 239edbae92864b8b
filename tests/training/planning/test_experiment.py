"""The model-predictive example end to end on a tiny case: real MuJoCo on the
coarse mesh, a small untrained bundle of that mesh's keypoints."""

from __future__ import annotations

import json
import os
import time

import numpy as np
import pytest
from bag_dynamics_training.errors import ConfigError
from bag_dynamics_training.planning.closed_loop import run_closed_loop
from bag_dynamics_training.planning.experiment import Experiment, PlanningConfig, beats, share_beaten, spearman
from bag_dynamics_training.planning.planner import PlanningError, shape_cost
from bag_dynamics_training.sim.episode import PhysicsError, Simulator
from bag_dynamics_training.sim.live import LiveWorld
from bag_dynamics_training.tasks import TASKS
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
    # The chance of beating a random other candidate: the share of the other two the chosen one beats.
    others = np.delete(costs, row["chosen"])
    assert results["oracle"]["mean_share_beaten"] == pytest.approx(float((costs[row["chosen"]] < others).mean()))
    assert "beats a random other candidate (the share" in report
    assert "3 candidate pushes x 3 steps per start" in report
    assert (out / "starts" / "000.png").stat().st_size > 10_000  # a figure per start
    assert (out / "starts" / "000_bag" / "000_bag.mcap").stat().st_size > 1_000  # and a bag (planning/bag.py)
    # Success: the simulated final shape within the push's default 20 mm of the goal, per planner.
    assert results["success_m"] == 0.02 and "within 20 mm of the goal" in report
    assert results["success"] == {
        "chosen": int(sim["chosen"] <= 0.02),
        "random": int(sim["random"] <= 0.02),
        "no push": int(sim["no push"] <= 0.02),
        "best candidate": int(costs.min() <= 0.02),
    }
    # Resumed: a finished start is read back, not planned again; other settings in the folder are refused.
    stamp = (out / "starts" / "000.json").stat().st_mtime_ns
    again = Experiment(bundle, config, out, FAST).run(progress=False)
    assert (out / "starts" / "000.json").stat().st_mtime_ns == stamp and again["rows"] == results["rows"]
    # Another success distance changes the report, not the run.
    tight = Experiment(bundle, config, out, FAST).run(progress=False, success_m=1e-9)
    assert tight["rows"] == results["rows"] and sum(tight["success"].values()) == 0
    assert "within 1e-06 mm of the goal" in (out / "report.md").read_text()
    with pytest.raises(ConfigError, match="the success distance must be > 0 m, got -1"):
        Experiment(bundle, config, out, FAST).run(progress=False, success_m=-1.0)
    with pytest.raises(ConfigError, match="this folder holds a run with other settings"):
        Experiment(bundle, PlanningConfig(starts=1, candidates=4, steps=3, seed=4), out, FAST).run(progress=False)
    # The model is known by its content: the same path holding another predictor is refused.
    digest = json.loads((out / "config.json").read_text())["predictor_sha256"]
    assert results["predictor_sha256"] == digest and f"(predictor sha256 {digest[:12]}...)" in report
    saved = json.loads((out / "config.json").read_text())
    (out / "config.json").write_text(json.dumps({**saved, "predictor_sha256": "0" * 64}))  # made by another model
    with pytest.raises(ConfigError, match="planned with another model \\(predictor sha256 000000000000"):
        Experiment(bundle, config, out, FAST).run(progress=False)
    (out / "config.json").write_text(json.dumps(saved))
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
    beaten = float((cem["simulated_cost_m"] < np.array(row["simulated_costs_m"])).mean())  # all 3 candidates
    summary = results["cem"]
    assert summary["shooting_beats_random"] == int(shooting["simulated_cost_m"] < row["simulated_cost_m"]["random"])
    assert summary["mean_regret_m"]["cem"] == pytest.approx(cem["regret_m"])
    assert summary["mean_regret_m"]["shooting_equal_calls"] == pytest.approx(
        shooting["simulated_cost_m"] - row["oracle_cost_m"]
    )
    assert "Regret against the best of the 3 candidates" in (tmp_path / "plan" / "report.md").read_text()
    assert results["oracle"]["cem_mean_share_beaten"] == pytest.approx(beaten)
    assert (
        "The cross-entropy method (2 iterations of 3: 6 predicted rollouts)"
        in (tmp_path / "plan" / "report.md").read_text()
    )


@pytest.mark.slow
def test_an_opening_task_is_planned_by_shooting_and_cem_and_executed(tmp_path):
    """A handle task (7, opening): candidates pull the left handle as the dataset's openings do."""
    bundle = tiny_bundle(tmp_path / "bundle", task_index=7)
    config = PlanningConfig(starts=1, candidates=3, steps=3, seed=2, cem_iterations=2)
    out = tmp_path / "plan"
    results = Experiment(bundle, config, out, FAST).run(progress=False)
    assert not results["failed"] and results["action"] == "opening"
    row = results["rows"][0]
    data = np.load(out / "starts" / "000.npz")
    np.testing.assert_array_equal(data["simulated_chosen"][0], data["start"])
    costs = np.array(row["simulated_costs_m"])
    assert costs[row["chosen"]] == pytest.approx(row["simulated_cost_m"]["chosen"])
    # The path starts at the handle, and the handle moves as far as the chosen opening says.
    pulled = np.linalg.norm(data["chosen_path"][-1] - data["chosen_path"][0])
    assert pulled == pytest.approx(row["chosen_push"]["distance"], rel=1e-5)
    assert -0.3 <= row["chosen_push"]["deflection"] <= 0.3 and 0.04 <= row["chosen_push"]["distance"] <= 0.1
    assert row["cem"]["calls"] == 6 and -0.3 <= row["cem"]["push"]["deflection"] <= 0.3
    report = (out / "report.md").read_text()
    assert report.startswith("# Planning an opening with the model") and "candidate openings" in report


@pytest.mark.slow
def test_a_closed_loop_is_added_to_an_open_loop_run_and_replans_from_the_simulated_state(tmp_path):
    bundle = tiny_bundle(tmp_path / "bundle")
    out = tmp_path / "plan"
    Experiment(bundle, PlanningConfig(starts=1, candidates=3, steps=4, seed=4), out, FAST).run(progress=False)
    opened = (out / "starts" / "000.npz").stat().st_mtime_ns
    config = PlanningConfig(starts=1, candidates=3, steps=4, seed=4, replan_every=2)
    results = Experiment(bundle, config, out, FAST).run(progress=False)
    assert (out / "starts" / "000.npz").stat().st_mtime_ns == opened  # the open loop is read back, not replanned
    row = results["rows"][0]
    closed = row["closed_loop"]
    assert closed["replan_every"] == 2 and [d["frame"] for d in closed["decisions"]] == [2]  # frame 0: the open loop's
    assert closed["decisions"][0]["candidates"] == 3 and closed["model_calls"] == 3
    data, start = np.load(out / "starts" / "000.closed.npz"), np.load(out / "starts" / "000.npz")
    np.testing.assert_array_equal(data["keypoints"][0], start["start"])  # the open loop's start scene
    np.testing.assert_allclose(data["path"][:3], start["chosen_path"][:3], atol=1e-6)  # its choice until the replan
    assert closed["simulated_cost_m"] == pytest.approx(float(shape_cost(data["keypoints"][-1][None], start["goal"])[0]))
    summary = results["closed_loop"]
    assert summary["starts"] == 1 and summary["closed_beats_open"] == int(
        closed["simulated_cost_m"] < row["simulated_cost_m"]["chosen"]
    )
    assert summary["mean_regret_m"]["closed loop"] == pytest.approx(closed["simulated_cost_m"] - row["oracle_cost_m"])
    report = (out / "report.md").read_text()
    assert "Closed loop (replanning every 2 frames from the simulated state" in report
    assert f"| {closed['simulated_cost_m'] * 1000:.1f} |" in report.splitlines()[-4]  # the start's row
    # The start's bag for Foxglove is rewritten with the closed loop beside the open loop's plans.
    from rosbags.highlevel import AnyReader

    with AnyReader([out / "starts" / "000_bag"]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts["/planning/closed_loop/simulated"] == counts["/planning/chosen/simulated"] == 5
    # Deterministic per seed; without --replan-every the folder still opens, the closed loop kept.
    again = Experiment(bundle, config, tmp_path / "again", FAST).run(progress=False)
    assert again["rows"][0]["closed_loop"]["simulated_cost_m"] == closed["simulated_cost_m"]
    kept = Experiment(bundle, PlanningConfig(starts=1, candidates=3, steps=4, seed=4), out, FAST).run(progress=False)
    assert kept["rows"][0]["closed_loop"] == closed


@pytest.mark.slow
def test_a_closed_loop_that_keeps_its_first_push_is_the_open_loop(tmp_path):
    """One candidate per replan (the push continued): the frame-by-frame world must end where the open
    loop's simulation ended, so the replans' bookkeeping (paths, frames since a decision) is right."""
    bundle = tiny_bundle(tmp_path / "bundle")
    steps = 5
    experiment = Experiment(bundle, PlanningConfig(starts=1, candidates=2, steps=steps, seed=1), tmp_path / "p", FAST)
    family = experiment.family
    scene = family.scene(7)
    push = family.sample(scene, np.random.default_rng(0), 1)[0]
    simulated = experiment.keypoints_of(family.execute(scene, push))
    world = LiveWorld(TASKS[1], experiment.sim.settings, 7)
    row, keypoints, path = run_closed_loop(world, family, experiment.planner, scene, push, simulated[-1], steps, 2, 1,
                                           np.random.default_rng(0))  # fmt: skip
    assert [d["frame"] for d in row["decisions"]] == [2, 4] and all(d["kept"] for d in row["decisions"])
    np.testing.assert_allclose(path, push.positions(steps), atol=1e-6)
    np.testing.assert_allclose(keypoints, simulated, atol=1e-4)
    assert row["simulated_cost_m"] < 1e-4 and np.abs(keypoints[-1] - keypoints[0]).max() > 1e-3


@pytest.mark.slow
def test_processes_share_a_folder_start_by_start(tmp_path, monkeypatch):
    """A start claimed by another live process is left to it and waited for; once that process is gone,
    its claim is taken over and the run completes."""
    import socket
    import subprocess
    import threading

    from bag_dynamics_training.planning import experiment

    monkeypatch.setattr(experiment, "POLL_S", 0.2)
    bundle = tiny_bundle(tmp_path / "bundle")
    out = tmp_path / "plan"
    (out / "starts").mkdir(parents=True)
    holder = subprocess.Popen(["sleep", "120"])  # another process, working on start 1
    claim = out / "starts" / "001.claim"
    claim.write_text(f"{socket.gethostname()} {holder.pid}")
    config = PlanningConfig(starts=3, candidates=2, steps=2, seed=4, oracle=False)
    results = {}
    run = threading.Thread(target=lambda: results.update(Experiment(bundle, config, out, FAST).run(progress=False)))
    run.start()
    try:
        deadline = time.monotonic() + 240
        while not all((out / "starts" / f"{i:03d}.json").is_file() for i in (0, 2)) and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(1.0)  # several looks at the claimed start
        assert run.is_alive() and not (out / "starts" / "001.json").exists(), "a claimed start was planned"
    finally:
        holder.kill()
        holder.wait()
    run.join(timeout=240)
    assert not run.is_alive() and results["starts"] == 3 and not claim.exists()
    rows = results["rows"]
    assert [r["index"] for r in rows] == [0, 1, 2] and {r["planned_by"] for r in rows} == {
        f"{socket.gethostname()} {os.getpid()}"
    }


@pytest.mark.slow
def test_a_candidate_the_simulator_cannot_run_fails_alone_not_its_start(tmp_path):
    bundle = tiny_bundle(tmp_path / "bundle")
    config = PlanningConfig(starts=1, candidates=3, steps=3, seed=4)
    experiment = Experiment(bundle, config, tmp_path / "plan", FAST)
    execute, calls = experiment.family.execute, []

    def fails_on_the_first_candidate(scene, action):
        calls.append(action)
        if len(calls) == 2:  # the goal first, then candidate 0: a sphere thrown out, as on task 1's start 12
            raise PhysicsError("a sphere left the scene")
        return execute(scene, action)

    experiment.family.execute = fails_on_the_first_candidate
    results = experiment.run(progress=False)
    assert not results["failed"] and results["failed_candidates"] == 1
    row = results["rows"][0]
    assert row["failed_candidates"] == {"0": "a sphere left the scene"}
    costs = np.array(row["simulated_costs_m"])
    assert np.isnan(costs[0]) and np.isfinite(costs[1:]).all()
    # The oracle and the ranks over the candidates that ran; the failed one ranks last.
    assert row["oracle_cost_m"] == costs[1:].min() and row["oracle_index"] in (1, 2)
    assert row["median_candidate_cost_m"] == pytest.approx(float(np.median(costs[1:])))
    assert row["chosen_rank"] == (3 if row["chosen"] == 0 else 1 + int((costs[1:] < costs[row["chosen"]]).sum()))
    sim = row["simulated_cost_m"]
    assert row["chosen_beats_random"] == beats(sim["chosen"], sim["random"])
    assert results["simulation_failed"] == {"chosen": int(row["chosen"] == 0), "random": int(row["random"] == 0)}
    report = (tmp_path / "plan" / "report.md").read_text()
    assert "The simulator could not run 1 of the candidates" in report
    if row["chosen"] == 0:
        assert "| 0 | failed |" in report


def test_the_share_beaten_counts_failed_simulations_as_beats():
    assert share_beaten(0.01, [0.02, 0.005, float("nan"), 0.01]) == pytest.approx(0.5)  # a tie is no win
    assert share_beaten(float("nan"), [0.02, 0.03]) == 0.0


def test_a_failed_simulation_beats_nothing_and_loses_to_any_that_ran():
    nan = float("nan")
    assert beats(0.01, 0.02) and not beats(0.02, 0.01) and not beats(0.01, 0.01)
    assert beats(0.05, nan) and not beats(nan, 0.05) and not beats(nan, nan)


def test_refuses_a_task_it_cannot_plan_and_a_foreign_mesh(tmp_path):
    with pytest.raises(PlanningError, match="task 3 \\(circle\\): the example plans pushes and openings"):
        Experiment(tiny_bundle(tmp_path / "circle", task_index=3), PlanningConfig(steps=3), tmp_path / "a", FAST)
    with pytest.raises(PlanningError, match="its keypoint spec is not the simulator's"):
        Experiment(tiny_bundle(tmp_path / "b"), PlanningConfig(steps=3), tmp_path / "b_out")  # default mesh


@pytest.mark.parametrize(("field", "value", "message"), [
    ("starts", 0, "starts must be >= 1, got 0"),
    ("candidates", 1, "candidates must be >= 2"),
    ("steps", 61, "steps must be 1 .. 60, got 61"),
    ("mode", "fast", "mode must be one of one-stage, two-stage, mixed-horizon, got 'fast'"),
    ("cem_iterations", 1, "cem_iterations must be 0 \\(none\\) or >= 2, got 1"),
    ("replan_every", 60, "replan_every must be 0 \\(open loop only\\) or 1 .. 59 frames, got 60"),
    ("replan_every", -1, "replan_every must be 0 \\(open loop only\\) or 1 .. 59 frames, got -1"),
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
