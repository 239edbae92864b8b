"""The cross-entropy method: it beats random shooting at equal calls on a known cost, never forgets
its best, and searches pushes through a real bundle's batched rollouts."""

from __future__ import annotations

import math

import numpy as np
import pytest
from bag_dynamics_training.errors import ConfigError
from bag_dynamics_training.model.bundle import load_bundle
from bag_dynamics_training.planning.cem import (
    SPEED_RANGE,
    CemConfig,
    cem_minimize,
    feasible_pushes,
    plan_push_cem,
    push_of,
    push_parameters,
    pushes_from,
)
from bag_dynamics_training.planning.planner import Planner, shape_cost
from bag_dynamics_training.scene import SceneState
from bag_dynamics_training.sim.pushes import Push
from support import SMALL_SPEC, make_bundle

TARGET = np.array([1.5, -1.0, 0.5, 2.0])


def _quadratic(population: np.ndarray) -> np.ndarray:
    return np.square(population - TARGET).sum(axis=1)


def test_cem_beats_random_shooting_at_equal_calls_and_keeps_its_best():
    rng = np.random.default_rng(0)
    first = rng.standard_normal((32, 4))
    config = CemConfig(population=32, elites=6, iterations=5, min_std=(0.0,) * 4, seed=1)
    result = cem_minimize(_quadratic, first, config)
    # Random shooting: the same number of candidates from the first population's distribution.
    shooting = _quadratic(rng.standard_normal((result.calls, 4))).min()
    assert result.calls == 32 * 5
    assert result.cost < 0.25 * shooting, (result.cost, shooting)  # here 0.19 against 1.60
    assert result.best_per_iteration == sorted(result.best_per_iteration, reverse=True)
    assert result.cost == pytest.approx(float(_quadratic(result.best[None])[0]))
    one = cem_minimize(_quadratic, first, CemConfig(population=32, elites=6, iterations=1, seed=1))
    assert one.cost == _quadratic(first).min() and one.calls == 32  # one iteration: the first population only


def test_cem_settings_are_checked():
    with pytest.raises(ConfigError, match=r"elites must be 1 .. population - 1 \(7\), got 8"):
        CemConfig(population=8, elites=8)
    with pytest.raises(ConfigError, match="iterations must be >= 1, got 0"):
        CemConfig(iterations=0)
    with pytest.raises(ConfigError, match=r"min_std has 4 entries, the parameters 2"):
        cem_minimize(lambda p: p.sum(1), np.zeros((4, 2)), CemConfig(population=4, elites=2))


def test_a_push_and_its_parameters_are_one():
    push = Push(np.array([0.3, -0.1, 0.032]), np.array([math.cos(2.0), math.sin(2.0), 0.0]), 0.07)
    back = push_of(push_parameters(push), 0.032)
    np.testing.assert_allclose(back.positions(5), push.positions(5), atol=1e-6)


def test_cem_plans_pushes_through_the_bundle(tmp_path):
    bundle = load_bundle(make_bundle(tmp_path / "b", history=True))
    planner = Planner(bundle, "one-stage")
    k = SMALL_SPEC.num_keypoints
    rng = np.random.default_rng(3)
    kp = rng.uniform(-0.1, 0.1, (k, 3))
    state = SceneState.at_rest(kp, np.zeros(k, bool), np.array([[0.25, 0.0, 0.03]]), np.array([0.03]))
    first = [push_of(np.array([0.3, 0.05 * i, math.pi + 0.1 * i, 0.05]), 0.032) for i in range(-4, 4)]
    goal = kp + np.array([-0.02, 0.01, 0.0])
    config = CemConfig(population=8, elites=3, iterations=3, seed=0)
    push, result = plan_push_cem(planner, state, first, 0.03, 6, goal, config)
    assert result.calls == 8 * 3 and len(result.best_per_iteration) == 3
    # The answer's cost is what the model predicts for it, and no worse than the best first push.
    predicted = planner.plan(state, push.positions(6)[None], 0.03, 6, goal).costs[0]
    assert predicted == pytest.approx(result.cost, rel=1e-5, abs=1e-7)
    first_costs = planner.plan(state, np.stack([p.positions(6) for p in first]), 0.03, 6, goal).costs
    assert result.cost <= first_costs.min() + 1e-9
    assert SPEED_RANGE[0] <= push.speed <= SPEED_RANGE[1] and push.origin[2] == pytest.approx(0.032)
    assert shape_cost(kp[None], goal)[0] > 0


def test_pushes_are_kept_feasible_outside_the_bag():
    k = SMALL_SPEC.num_keypoints
    angles = np.linspace(0, 2 * math.pi, k, endpoint=False)
    kp = np.stack([0.1 * np.cos(angles), 0.1 * np.sin(angles), np.full(k, 0.05)], axis=1)  # reach 0.1 m
    project = feasible_pushes(kp, radius=0.03)
    out = project(np.array([[0.05, 0.0, 1.0, 0.5], [0.0, 0.3, 2.0, 0.001], [0.0, 0.0, 0.0, 0.05]]))
    np.testing.assert_allclose(out[0, :2], [0.14, 0.0], atol=1e-9)  # moved out along its own bearing
    np.testing.assert_allclose(out[1, :2], [0.0, 0.3])  # outside already: kept
    assert np.linalg.norm(out[2, :2]) == pytest.approx(0.14)  # at the centre: moved out all the same
    np.testing.assert_allclose(out[:, 3], [SPEED_RANGE[1], SPEED_RANGE[0], 0.05])
    np.testing.assert_allclose(out[:, 2], [1.0, 2.0, 0.0])  # headings untouched
    pinned = pushes_from(np.array([0.3, -0.1]))(np.array([[0.0, 0.0, 1.0, 0.5]]))
    np.testing.assert_allclose(pinned, [[0.3, -0.1, 1.0, SPEED_RANGE[1]]])  # a replan starts at the effector
