# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""
What the planner node plans, from what a frame shows: pushes of the sphere effector or openings by the left handle.

Each kind draws a decision's first candidates the way the dataset draws its actions, continues the
action being executed at a replan (the action itself first), and maps candidates to and from the
parameter vectors the cross-entropy method searches, with the projection that keeps them feasible.
Numpy only: the same functions the planning example and the simulator use
(``bag_dynamics_training.sim.pushes`` and ``.openings``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from bag_dynamics_msgs.msg import Action
from bag_dynamics_training.bags.schema import HANDLE_RADIUS
from bag_dynamics_training.clouds import Spheres
from bag_dynamics_training.planning.cem import PUSH_MIN_STD, feasible_pushes, push_of, push_parameters, pushes_from
from bag_dynamics_training.sim.openings import (
    OPENING_MIN_STD,
    Opening,
    clip_openings,
    continue_opening,
    draw_opening,
    handle_line,
)
from bag_dynamics_training.sim.pushes import aim_push, bag_footprint, continue_push
from bag_dynamics_training.tasks import FRAMES_PER_TRAJECTORY, TASKS, TIME_STEP
from bag_dynamics_training.tasks import Action as TaskAction

Projection = Callable[[np.ndarray], np.ndarray]
EPISODE_S = (FRAMES_PER_TRAJECTORY - 1) * TIME_STEP  # s: a dataset episode, over which an opening's distance runs


@dataclass(frozen=True)
class Seen:
    """
    One frame as the planner sees it.

    Keypoints (K, 3), grasp flags (K,), spheres, and the controlled object's position (3,) where the
    robot reports it (None: not reported).
    """

    keypoints: np.ndarray
    grasped: np.ndarray
    spheres: Spheres
    controlled: np.ndarray | None


class Choices(Protocol):
    plural: str  # what the log calls the candidates
    min_std: tuple[float, ...]  # CEM's floor of the spread per parameter
    controlled_object: int  # bag_dynamics_msgs/Action CONTROLLED_*
    radius: float
    needs_controlled: bool  # plans from the reported position of the controlled object

    def first(self, rng: np.random.Generator, seen: Seen, n: int, horizon: int) -> tuple[list[Any], Projection]:
        """Return a decision's first candidates and the projection that keeps CEM's samples feasible."""

    def continued(
        self, rng: np.random.Generator, action: Any, since: int, seen: Seen, n: int, horizon: int
    ) -> tuple[list[Any], Projection]:
        """Return a replan's candidates, ``action`` continued first, and their projection."""

    def parameters(self, action: Any) -> np.ndarray:
        """Return CEM's parameter vector of an action."""

    def of(self, parameters: np.ndarray, like: Any) -> Any:
        """Return the action of CEM's parameters, otherwise like ``like``."""


class PushChoices:
    """Pushes aimed as the dataset's at the bag or through a sphere outside it (x, y, heading, speed)."""

    plural = "pushes"
    min_std = PUSH_MIN_STD
    controlled_object = Action.CONTROLLED_SPHERE_EFFECTOR
    needs_controlled = False  # the effector is where the planner commanded it

    def __init__(self, radius: float) -> None:
        self.radius = radius

    def first(self, rng: np.random.Generator, seen: Seen, n: int, horizon: int) -> tuple[list[Any], Projection]:
        centre, reach = bag_footprint(seen.keypoints)
        # The spheres outside the bag's footprint: the one inside cannot be pushed at.
        outside = [(p[:2], float(r)) for p, r in zip(seen.spheres.positions, seen.spheres.radii, strict=True)
                   if np.linalg.norm(p[:2] - centre) > reach]  # fmt: skip
        pushes = [aim_push(rng, outside, self.radius, horizon * TIME_STEP) for _ in range(n)]
        return pushes, feasible_pushes(seen.keypoints, self.radius)

    def continued(
        self, rng: np.random.Generator, action: Any, since: int, seen: Seen, n: int, horizon: int
    ) -> tuple[list[Any], Projection]:
        pushes = continue_push(rng, action, since * TIME_STEP, n)
        return pushes, pushes_from(pushes[0].origin[:2])

    def parameters(self, action: Any) -> np.ndarray:
        return push_parameters(action)

    def of(self, parameters: np.ndarray, like: Any) -> Any:
        return push_of(parameters, float(like.origin[2]))


class OpeningChoices:
    """
    Openings by the left handle along the handle line turned by a deflection (deflection, distance).

    At the dataset's speeds: a distance is covered over an episode (6 s), of which a decision's
    horizon executes the start.
    """

    plural = "openings"
    min_std = OPENING_MIN_STD
    controlled_object = Action.CONTROLLED_LEFT_HANDLE
    radius = HANDLE_RADIUS
    needs_controlled = True  # the handle moves with the bag: where it is comes from the robot

    def first(self, rng: np.random.Generator, seen: Seen, n: int, horizon: int) -> tuple[list[Any], Projection]:
        assert seen.controlled is not None
        base = self.handle_line(seen)
        return [draw_opening(rng, seen.controlled, base, EPISODE_S) for _ in range(n)], clip_openings

    def continued(
        self, rng: np.random.Generator, action: Any, since: int, seen: Seen, n: int, horizon: int
    ) -> tuple[list[Any], Projection]:
        assert seen.controlled is not None
        return continue_opening(rng, action, seen.controlled, n, horizon, EPISODE_S), clip_openings

    @staticmethod
    def handle_line(seen: Seen) -> np.ndarray:
        """
        Return the right-to-left handle line from the grasped keypoints.

        Those nearer the controlled (left) handle than half the grasp's span are the left handle's, the
        others the right one's.
        """
        held = seen.keypoints[seen.grasped.astype(bool)]
        if len(held) < 2:
            raise ValueError(f"an opening needs both handles' grasped keypoints; the frame shows {len(held)}")
        distance = np.linalg.norm(held[:, :2] - np.asarray(seen.controlled)[:2], axis=1)
        left = distance < distance.max() / 2
        return handle_line(held[left].mean(axis=0), held[~left].mean(axis=0))

    def parameters(self, action: Any) -> np.ndarray:
        return np.array([action.deflection, action.distance])

    def of(self, parameters: np.ndarray, like: Any) -> Any:
        deflection, distance = (float(v) for v in parameters)
        return Opening(like.origin, like.base, deflection, distance, like.duration)


def choices_for(task_index: int, effector_radius: float) -> Choices:
    """Return the planner's choices for a task: pushes (pushing tasks) or openings (opening tasks)."""
    action = TASKS[task_index].action
    if action == TaskAction.PUSHING:
        return PushChoices(effector_radius)
    if action == TaskAction.OPENING:
        return OpeningChoices()
    raise ValueError(f"task {task_index} ({action.name.lower()}): the planner plans pushes and openings")
