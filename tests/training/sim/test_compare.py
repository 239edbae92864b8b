"""Simulator settings compared on the same seeds: the same settings give the
same trajectories, another time step gives other ones, and the costs are counted."""

import dataclasses

from bag_dynamics_training.sim.compare import compare, simulate

from .conftest import FAST


def test_the_same_settings_reproduce_and_another_time_step_deviates():
    coarser = dataclasses.replace(FAST, physics=dataclasses.replace(FAST.physics, timestep=0.0125))
    same = compare(FAST, FAST, tasks=(1,), per_task=1)
    (row,) = same["per_trajectory"]
    assert row["mean"] == 0.0 and row["last"] == 0.0 and row["motion"] > 0
    assert row["base_frame0_mm_s"] == row["candidate_frame0_mm_s"] < FAST.rest_speed * 1000
    (other,) = compare(FAST, coarser, tasks=(1,), per_task=1)["per_trajectory"]
    assert other["mean"] > 0 and other["candidate_cpu_s"] > 0


def test_runs_count_every_physics_step_and_the_recorded_time():
    (run,) = simulate(FAST, tasks=(3,), per_task=1)
    assert run.keypoints.shape == (FAST.frames, 31, 3)
    assert run.recorded_s == (FAST.frames - 1) * 0.1
    # Settling to rest and the pre-roll are physics steps too.
    assert run.simulated_s > run.recorded_s + FAST.preroll_s - 1e-9
    assert run.cpu_s > 0 and run.real_time_factor > 0


def test_candidates_are_physics_fields_and_the_table_names_resampled_trajectories():
    import pytest
    from bag_dynamics_training.errors import ConfigError
    from bag_dynamics_training.sim.compare import physics_candidate, table

    changed = physics_candidate(FAST, ["timestep=0.0125", "iterations=50"])
    assert (changed.physics.timestep, changed.physics.iterations) == (0.0125, 50) and changed.frames == FAST.frames
    for bad in (["bogus=1"], ["timestep"], ["iterations=many"]):
        with pytest.raises(ConfigError, match="--candidate"):
            physics_candidate(FAST, bad)
    row = {"task": 9, "index": 0, "mean": 0.001, "last": 0.002, "motion": 0.05, "same_attempt": False,
           "base_frame0_mm_s": 0.5, "candidate_frame0_mm_s": 0.6}  # fmt: skip
    text = table({"base_rtf": 0.5, "candidate_rtf": 1.0, "speedup": 2.0, "per_trajectory": [row]})
    assert "2.00x faster" in text and "re-sampled differently" in text and "1.00 /   2.00" in text
