# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Choose the candidate action whose predicted rollout best reaches a goal.

One scene, N candidate trajectories of the controlled object: the bundle's
predictor rolls them out as one batch, a goal cost scores each final state,
the cheapest wins. The node's ``predict_rollouts`` service does the same
rollout step over ROS; this module is what a planner in Python calls.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from bag_dynamics_training.errors import BagDynamicsError
from bag_dynamics_training.model.bundle import Bundle
from bag_dynamics_training.model.candidates import rollout_candidates
from bag_dynamics_training.model.predictor import MODES
from bag_dynamics_training.scene import SceneState


class PlanningError(BagDynamicsError):
    """A planning request does not fit the bundle (shapes, counts, mode)."""


@dataclass(frozen=True)
class Plan:
    """Every candidate's predicted rollout and cost; ``best`` is the cheapest."""

    keypoints: np.ndarray  # float32 (N, T, K, 3)
    spheres: np.ndarray  # float32 (N, T, M, 3)
    costs: np.ndarray  # float64 (N,)
    best: int
    seconds: float  # wall time of the batched rollout


def shape_cost(keypoints: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Mean keypoint distance (m) of final shapes (N, K, 3) to a goal shape (K, 3)."""
    return np.linalg.norm(keypoints - goal[None], axis=-1).mean(axis=-1)


class Planner:
    def __init__(self, bundle: Bundle, mode: str = "mixed-horizon") -> None:
        if mode not in MODES:
            raise PlanningError(f"unknown mode {mode!r}: modes are {', '.join(MODES)}")
        self.bundle = bundle
        self.mode = MODES[mode]
        self.connectivity = bundle.connectivity

    def rollouts(
        self, state: SceneState, trajectories: np.ndarray, radius: float, steps: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """(keypoints (N, T, K, 3), spheres (N, T, M, 3)) under N trajectories (N, >= T + 1, 3)."""
        k = self.bundle.spec.num_keypoints
        if state.keypoints.shape[0] != k:
            raise PlanningError(f"the state has {state.keypoints.shape[0]} keypoints, the bundle's task {k}")
        if trajectories.ndim != 3 or trajectories.shape[2] != 3 or trajectories.shape[1] < steps + 1:
            raise PlanningError(f"trajectories must be (N, >= {steps + 1}, 3), got {trajectories.shape}")
        radii = np.full(trajectories.shape[0], float(radius), np.float32)
        return rollout_candidates(self.bundle.predictor, self.connectivity, self.mode, steps, state,
                                  trajectories[:, : steps + 1], radii)  # fmt: skip

    def warm_up(self, state: SceneState, trajectories: np.ndarray, radius: float) -> None:
        """Two short rollouts of the batch's shapes: TorchScript's profiling
        executor optimises a graph on its second call with given shapes, and
        a planning time should not include that."""
        steps = min(trajectories.shape[1] - 1, 6)  # 6: the h=5 anchor and the h=1 chain both run
        for _ in range(2):
            self.rollouts(state, trajectories, radius, steps)

    def plan(self, state: SceneState, trajectories: np.ndarray, radius: float, steps: int, goal: np.ndarray) -> Plan:
        """Roll every candidate out and score its final keypoints against the goal shape (K, 3)."""
        start = time.perf_counter()
        kp, sp = self.rollouts(state, trajectories, radius, steps)
        seconds = time.perf_counter() - start
        costs = shape_cost(kp[:, -1], goal).astype(np.float64)
        return Plan(kp, sp, costs, int(np.argmin(costs)), seconds)
