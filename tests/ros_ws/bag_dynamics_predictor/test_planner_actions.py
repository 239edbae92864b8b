"""The planner node's choices without a node: pushes and openings from what a frame shows."""

from __future__ import annotations

import numpy as np
import pytest
from bag_dynamics_predictor.planner_actions import EPISODE_S, OpeningChoices, PushChoices, Seen, choices_for
from bag_dynamics_training.clouds import Spheres
from bag_dynamics_training.sim.openings import DEFLECTION_RANGE, DISTANCE_RANGE

# Two handles of three grasped keypoints each, the left one around (0, 0.1), the right one around (0, -0.1).
KEYPOINTS = np.array([[0.0, 0.1, 0.2], [0.01, 0.1, 0.2], [-0.01, 0.1, 0.2], [0.0, -0.1, 0.2], [0.01, -0.1, 0.2],
                      [-0.01, -0.1, 0.2], [0.05, 0.0, 0.05], [-0.05, 0.0, 0.05]])  # fmt: skip
GRASPED = np.array([1, 1, 1, 1, 1, 1, 0, 0], bool)
HANDLE = np.array([0.0, 0.1, 0.2])


def seen(controlled=HANDLE):
    return Seen(KEYPOINTS, GRASPED, Spheres(np.array([[0.25, 0.0, 0.03]]), np.array([0.03])), controlled)


def test_the_handle_line_runs_from_the_right_handle_to_the_left_one():
    np.testing.assert_allclose(OpeningChoices.handle_line(seen()), [0.0, 1.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(OpeningChoices.handle_line(seen(np.array([0.0, -0.1, 0.2]))), [0.0, -1.0, 0.0],
                               atol=1e-9)  # fmt: skip
    one = Seen(KEYPOINTS, np.eye(8, dtype=bool)[0], seen().spheres, HANDLE)
    with pytest.raises(ValueError, match="needs both handles' grasped keypoints; the frame shows 1"):
        OpeningChoices.handle_line(one)


def test_openings_start_at_the_handle_and_keep_the_datasets_ranges_and_speeds():
    choices = OpeningChoices()
    openings, project = choices.first(np.random.default_rng(0), seen(), 50, 10)
    assert all(np.allclose(o.origin, HANDLE) and o.duration == EPISODE_S for o in openings)
    deflections = np.array([o.deflection for o in openings])
    distances = np.array([o.distance for o in openings])
    assert DEFLECTION_RANGE[0] <= deflections.min() and deflections.max() <= DEFLECTION_RANGE[1]
    assert DISTANCE_RANGE[0] <= distances.min() and distances.max() <= DISTANCE_RANGE[1]
    # CEM's parameters round-trip, and its samples are clipped into the ranges.
    again = choices.of(choices.parameters(openings[3]), openings[0])
    np.testing.assert_allclose(again.positions(10), openings[3].positions(10))
    np.testing.assert_allclose(project(np.array([[1.0, 1.0], [-1.0, 0.0]])), [[0.3, 0.1], [-0.3, 0.04]])
    # A replan continues the opening from where the handle is seen, at its own direction and speed first.
    here = openings[0].position(0.5) + np.array([0.0, 0.0, 0.001])
    options, _ = choices.continued(np.random.default_rng(1), openings[0], 5, seen(here), 6, 10)
    np.testing.assert_allclose(options[0].origin, here)
    np.testing.assert_allclose(options[0].direction, openings[0].direction)
    speed = openings[0].distance / openings[0].duration
    assert options[0].distance / options[0].duration == pytest.approx(speed)


def test_pushes_aim_from_the_spheres_outside_the_bag():
    choices = PushChoices(0.03)
    pushes, project = choices.first(np.random.default_rng(0), seen(None), 20, 30)
    assert all(p.origin[2] == pytest.approx(0.032) for p in pushes)
    again = choices.of(choices.parameters(pushes[2]), pushes[0])
    np.testing.assert_allclose(again.positions(5), pushes[2].positions(5), atol=1e-6)
    assert project(np.stack([choices.parameters(p) for p in pushes])).shape == (20, 4)


def test_only_pushing_and_opening_tasks_are_planned():
    assert isinstance(choices_for(1, 0.03), PushChoices) and isinstance(choices_for(7, 0.03), OpeningChoices)
    with pytest.raises(ValueError, match=r"task 3 \(circle\): the planner plans pushes and openings"):
        choices_for(3, 0.03)
