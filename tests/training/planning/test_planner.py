"""The planner: batched candidate rollouts equal one-by-one ones, the cheapest
candidate is chosen, and bad requests are refused."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from bag_dynamics_training.model.bundle import load_bundle
from bag_dynamics_training.planning.planner import Planner, PlanningError, shape_cost
from bag_dynamics_training.scene import SceneState
from support import SMALL_SPEC, make_bundle

K = SMALL_SPEC.num_keypoints


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    return load_bundle(make_bundle(tmp_path_factory.mktemp("bundle") / "b", history=True))


def state(seed=0):
    rng = np.random.default_rng(seed)
    kp = rng.uniform(-0.1, 0.1, (K, 3)).astype(np.float32)
    spheres = np.array([[0.2, 0.0, 0.03], [0.0, 0.25, 0.03]], np.float32)
    return SceneState(kp, np.zeros(K, bool), spheres, np.full(2, 0.03, np.float32), kp - 0.001, spheres)


def paths(n=5, steps=6):
    rng = np.random.default_rng(1)
    start = rng.uniform(-0.3, 0.3, (n, 1, 3)).astype(np.float32)
    return start + np.cumsum(rng.normal(0, 0.01, (n, steps + 1, 3)), axis=1).astype(np.float32)


def test_batched_rollouts_equal_one_by_one(bundle):
    """Mixed-horizon runs every module; the node's test compares the other modes."""
    planner = Planner(bundle, "mixed-horizon")
    trajectories = paths(5)  # more scenes than one predictor chunk (4)
    kp, sp = planner.rollouts(state(), trajectories, 0.03, 6)
    assert kp.shape == (5, 6, K, 3) and sp.shape == (5, 6, 2, 3)
    for i in range(5):
        one_kp, one_sp = planner.rollouts(state(), trajectories[i : i + 1], 0.03, 6)
        np.testing.assert_allclose(kp[i], one_kp[0], rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(sp[i], one_sp[0], rtol=1e-5, atol=1e-5)
    assert not np.allclose(kp[0], kp[1])  # the candidates differ


def test_the_state_and_the_previous_state_reach_the_predictor(bundle):
    """A history bundle reads the previous state: a moving scene's rollout differs from one at rest."""
    planner = Planner(bundle, "one-stage")
    s = state()
    rest = SceneState.at_rest(s.keypoints, s.grasped, s.spheres, s.sphere_radii)
    moving, _ = planner.rollouts(s, paths(1), 0.03, 3)
    still, _ = planner.rollouts(rest, paths(1), 0.03, 3)
    assert not np.allclose(moving, still)
    predictor = bundle.predictor
    with torch.inference_mode():
        expected, _ = predictor.rollout(
            1, 3, torch.from_numpy(s.keypoints[None]), torch.from_numpy(s.grasped[None]), bundle.connectivity,
            torch.from_numpy(s.spheres[None]), torch.from_numpy(s.sphere_radii[None]),
            torch.ones(1, 2, dtype=torch.bool), torch.from_numpy(paths(1)[:, :4]), torch.tensor([0.03]),
            torch.from_numpy(s.previous_keypoints[None]), torch.from_numpy(s.previous_spheres[None]),
        )  # fmt: skip
    np.testing.assert_allclose(moving[0], expected[0].numpy(), atol=1e-6)


def test_the_candidate_nearest_the_goal_is_chosen(bundle):
    planner = Planner(bundle, "mixed-horizon")
    trajectories = paths(5)
    kp, _ = planner.rollouts(state(), trajectories, 0.03, 6)
    goal = kp[3, -1] + 1e-4
    plan = planner.plan(state(), trajectories, 0.03, 6, goal)
    assert plan.best == 3 and plan.costs[3] == pytest.approx(np.sqrt(3) * 1e-4, rel=1e-3)
    np.testing.assert_allclose(plan.costs, shape_cost(kp[:, -1], goal), rtol=1e-6)
    assert plan.seconds > 0


def test_shape_cost_is_the_mean_keypoint_distance():
    goal = np.zeros((2, 3))
    shapes = np.array([[[3.0, 4.0, 0.0], [0.0, 0.0, 1.0]], [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]])
    np.testing.assert_allclose(shape_cost(shapes, goal), [3.0, 0.0])


def test_bad_requests_are_refused(bundle):
    with pytest.raises(PlanningError, match="unknown mode 'fast'"):
        Planner(bundle, "fast")
    planner = Planner(bundle)
    s = state()
    wrong = np.zeros((7, 3), np.float32)
    with pytest.raises(PlanningError, match="the state has 7 keypoints, the bundle's task 6"):
        planner.rollouts(SceneState.at_rest(wrong, np.zeros(7, bool), s.spheres, s.sphere_radii), paths(2), 0.03, 6)
    with pytest.raises(PlanningError, match=r"trajectories must be \(N, >= 7, 3\), got \(2, 4, 3\)"):
        planner.rollouts(s, paths(2, steps=3), 0.03, 6)
