"""A goal shape for the planner node, as the planning example draws its goals: real MuJoCo, coarse mesh."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from bag_dynamics_training.errors import ConfigError
from bag_dynamics_training.planning.experiment import Experiment, PlanningConfig
from bag_dynamics_training.planning.goal import make_goal, write_goal
from bag_dynamics_training.sim.bag_mesh import BagShape
from bag_dynamics_training.sim.episode import SimSettings, Simulator
from bag_dynamics_training.sim.live import LiveWorld
from bag_dynamics_training.tasks import task
from support import FAST_SIM as FAST
from support import mesh_bundle


@pytest.mark.slow
def test_the_goal_is_the_planning_examples_goal_of_the_same_seed(tmp_path):
    bundle = mesh_bundle(tmp_path / "bundle", Simulator(FAST).mesh.spec, 1)
    Experiment(bundle, PlanningConfig(starts=1, candidates=2, steps=3, oracle=False), tmp_path / "plan",
               FAST).run(progress=False)  # fmt: skip
    goal, action = make_goal(1, 0, steps=3, settings=FAST)  # start 0 of seed 0 is scene seed 0
    np.testing.assert_allclose(goal, np.load(tmp_path / "plan" / "starts" / "000.npz")["goal"], atol=1e-6)
    assert set(action) >= {"origin", "direction", "speed"}
    path = write_goal(tmp_path / "goal.npy", goal)
    assert np.load(path).dtype == np.float32 and np.load(path).shape == goal.shape


@pytest.mark.slow
def test_the_command_writes_a_goal_from_bag_worlds_scene(tmp_path):
    out = tmp_path / "goal.npy"
    done = subprocess.run([sys.executable, "-m", "bag_dynamics_training.cli", "goal", "--task", "7", "--seed", "3",
                           "--steps", "5", "--spacing", "0.03", "--out", str(out)],
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    assert f"{out}: the bag's" in done.stdout and "from seed 3's scene" in done.stdout
    goal = np.load(out)
    start = LiveWorld(task(7), SimSettings(shape=BagShape(spacing=0.03)), 3).frame.keypoints  # bag_world's seed 3
    assert goal.shape == start.shape and 1e-4 < np.abs(goal - start).max() < 0.1  # the handle moved the bag


def test_what_cannot_be_a_goal_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="task must be one of 1..20, got 0"):
        make_goal(0, 1)
    with pytest.raises(ConfigError, match="steps must be 1 .. 60, got 61"):
        make_goal(1, 1, steps=61)
    with pytest.raises(ConfigError, match="goal.txt: a goal is a .npy file"):
        write_goal(tmp_path / "goal.txt", np.zeros((3, 3)))
    assert not list(tmp_path.iterdir())
