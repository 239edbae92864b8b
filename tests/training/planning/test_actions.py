"""The planned action families on real MuJoCo (coarse mesh): what the simulator executes is the
path the model is given, parameters map back to the same action, and CEM's samples stay feasible."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from bag_dynamics_training.bags.convert import episode_frames
from bag_dynamics_training.planning.actions import Openings, Pushes, family_of
from bag_dynamics_training.planning.planner import PlanningError
from bag_dynamics_training.sim.episode import Simulator
from bag_dynamics_training.sim.openings import DEFLECTION_RANGE, DISTANCE_RANGE
from bag_dynamics_training.tasks import TASKS
from support import FAST_SIM

STEPS = 4


@pytest.fixture(scope="module")
def sim():
    return Simulator(dataclasses.replace(FAST_SIM, frames=STEPS + 1))


@pytest.mark.parametrize(("task", "family"), [(1, Pushes), (7, Openings)])
def test_the_simulator_moves_the_controlled_object_along_the_planned_path(sim, task, family):
    actions = family_of(TASKS[task], sim, sim.mesh.spec)
    assert isinstance(actions, family)
    scene = actions.scene(seed=3)
    action = actions.sample(scene, np.random.default_rng(0), 1)[0]
    executed = episode_frames(TASKS[task], actions.execute(scene, action), sim.mesh.spec)
    np.testing.assert_array_equal(executed.keypoints[0], scene.frame.keypoints[0])  # the same start at rest
    planned = action.positions(STEPS)
    np.testing.assert_allclose(executed.controlled[0], planned[0], atol=1e-6)
    # The effector is kinematic; a handle's vertices follow the hand through the grasp's weld, a little
    # behind it (here 6% of a step: 0.8 mm of a 14 mm step at this short horizon's speed).
    step = np.linalg.norm(np.diff(planned, axis=0), axis=1).max()
    assert np.abs(executed.controlled - planned).max() <= 0.1 * step + 1e-5
    assert np.linalg.norm(executed.keypoints[-1] - executed.keypoints[0], axis=-1).max() > 1e-3  # it moved the bag


@pytest.mark.parametrize("task", [1, 7])
def test_parameters_give_back_the_action_and_projection_keeps_them_feasible(sim, task):
    actions = family_of(TASKS[task], sim, sim.mesh.spec)
    scene = actions.scene(seed=3)
    for action in actions.sample(scene, np.random.default_rng(1), 4):
        again = actions.of(scene, actions.parameters(action))
        np.testing.assert_allclose(again.positions(STEPS), action.positions(STEPS), atol=1e-6)
    wild = np.random.default_rng(2).normal(0, 5, (64, len(actions.min_std)))
    projected = actions.project(scene)(wild)
    if task == 7:
        assert projected[:, 0].min() >= DEFLECTION_RANGE[0] and projected[:, 0].max() <= DEFLECTION_RANGE[1]
        assert projected[:, 1].min() >= DISTANCE_RANGE[0] and projected[:, 1].max() <= DISTANCE_RANGE[1]
    else:
        assert projected[:, 3].min() >= 0.02 and projected[:, 3].max() <= 0.2  # speeds


def test_an_opening_is_drawn_as_the_dataset_draws_it(sim):
    """Same draws, same ranges: 0.04-0.1 m at up to 0.3 rad from the right-to-left handle line."""
    actions = Openings(sim, TASKS[7], sim.mesh.spec)
    scene = actions.scene(seed=5)
    openings = actions.sample(scene, np.random.default_rng(7), 200)
    assert all(DISTANCE_RANGE[0] <= o.distance <= DISTANCE_RANGE[1] for o in openings)
    angles = [np.arccos(np.clip(o.direction @ scene.start.base, -1, 1)) for o in openings]
    assert max(angles) <= 0.3 + 1e-9 and max(angles) > 0.25
    np.testing.assert_allclose(openings[0].positions(STEPS)[0], scene.frame.controlled[0], atol=1e-6)


@pytest.mark.parametrize("task", [1, 7])
def test_a_replans_candidates_continue_from_where_the_action_has_brought_the_object(sim, task):
    actions = family_of(TASKS[task], sim, sim.mesh.spec)
    scene = actions.scene(seed=3)
    action = actions.sample(scene, np.random.default_rng(0), 1)[0]
    done, left = 2, STEPS - 2
    path = action.positions(STEPS)
    options = actions.continuations(action, done * 0.1, path[done], np.random.default_rng(1), 12, left)
    assert len(options) == 12
    np.testing.assert_allclose(options[0].positions(left), path[done:], atol=1e-6)  # first: the action continued
    starts = np.stack([o.positions(left)[0] for o in options])
    np.testing.assert_allclose(starts, np.repeat(path[done][None], 12, axis=0), atol=1e-6)
    others = [actions.parameters(o) for o in options[1:]]
    assert len({tuple(p) for p in others}) == 11  # the others differ
    if task == 7:  # inside the dataset's ranges: a deflection, and a speed over the whole episode
        duration = STEPS * 0.1
        for o in options:
            assert DEFLECTION_RANGE[0] <= o.deflection <= DEFLECTION_RANGE[1]
            speed = o.distance / o.duration
            assert DISTANCE_RANGE[0] / duration - 1e-9 <= speed <= DISTANCE_RANGE[1] / duration + 1e-9
            assert o.duration == pytest.approx(left * 0.1)


def test_a_task_of_another_action_is_refused(sim):
    with pytest.raises(PlanningError, match="task 9 \\(lifting\\): the example plans pushes and openings"):
        family_of(TASKS[9], sim, sim.mesh.spec)
