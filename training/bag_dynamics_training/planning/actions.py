# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""What the planning example plans, per action of a task: pushes of the sphere effector, or openings
of the bag by its left handle.

An :class:`ActionFamily` draws a seeded start scene at rest, samples candidates the way the dataset
draws its actions, simulates one, and maps candidates to and from the parameter vectors the
cross-entropy method searches (with the projection that keeps them feasible).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from bag_dynamics_training.bags.convert import EpisodeFrames, episode_frames
from bag_dynamics_training.hdf5_layout import Trajectory
from bag_dynamics_training.keypoints import KeypointSpec
from bag_dynamics_training.planning.cem import PUSH_MIN_STD, feasible_pushes, push_of, push_parameters
from bag_dynamics_training.planning.planner import PlanningError
from bag_dynamics_training.scene import SceneState
from bag_dynamics_training.sim.episode import Simulator
from bag_dynamics_training.sim.openings import OPENING_MIN_STD, Opening, clip_openings, continue_opening
from bag_dynamics_training.sim.pushes import continue_push
from bag_dynamics_training.tasks import TIME_STEP, Action, Task


@dataclass(frozen=True)
class StartScene:
    """A seeded start at rest: the simulator's start, what the bag shows of frame 0, the action's radius."""

    start: Any  # PushingStart or OpeningStart
    frame: EpisodeFrames  # frame 0 only
    radius: float  # the controlled object's (the effector's, or the grasp's)

    @property
    def state(self) -> SceneState:
        """The scene at rest as the model takes it (the previous frame is the current one)."""
        f = self.frame
        return SceneState.at_rest(f.keypoints[0], f.grasped[0], f.spheres[0], f.sphere_radii[0])


class ActionFamily(Protocol):
    noun: str  # "push", "opening": what the reports call one candidate
    min_std: tuple[float, ...]  # CEM's floor of the spread per parameter
    success_m: float  # the reports' default success: the final shape within this distance of the goal

    def scene(self, seed: int) -> StartScene: ...
    def sample(self, scene: StartScene, rng: np.random.Generator, n: int) -> list[Any]: ...
    def execute(self, scene: StartScene, action: Any) -> Trajectory: ...
    def parameters(self, action: Any) -> np.ndarray: ...
    def of(self, scene: StartScene, parameters: np.ndarray) -> Any: ...
    def project(self, scene: StartScene) -> Callable[[np.ndarray], np.ndarray]: ...
    def record(self, action: Any) -> dict[str, Any]: ...
    def continuations(
        self, action: Any, elapsed: float, here: np.ndarray, rng: np.random.Generator, n: int, remaining: int
    ) -> list[Any]: ...


class Pushes:
    """Pushes of the sphere effector (x, y, heading, speed), aimed as the dataset's."""

    noun = "push"
    min_std = PUSH_MIN_STD
    success_m = 0.02  # pushed shapes: a push's goal lies 25-40 mm from the start (task 1)

    def __init__(self, sim: Simulator, task: Task, spec: KeypointSpec) -> None:
        self.sim, self.task, self.spec = sim, task, spec

    def scene(self, seed: int) -> StartScene:
        start = self.sim.pushing_start(self.task, seed)
        return StartScene(start, episode_frames(self.task, start.frame, self.spec), start.radius)

    def sample(self, scene: StartScene, rng: np.random.Generator, n: int) -> list[Any]:
        return self.sim.sample_pushes(scene.start, rng, n)

    def execute(self, scene: StartScene, action: Any) -> Trajectory:
        return self.sim.execute_push(scene.start, action)

    def parameters(self, action: Any) -> np.ndarray:
        return push_parameters(action)

    def of(self, scene: StartScene, parameters: np.ndarray) -> Any:
        return push_of(parameters, scene.radius + 0.002)  # the effector's height, as aim_push sets it

    def project(self, scene: StartScene) -> Callable[[np.ndarray], np.ndarray]:
        return feasible_pushes(scene.frame.keypoints[0], scene.radius)

    def record(self, action: Any) -> dict[str, Any]:
        return {"origin": action.origin.tolist(), "direction": action.direction.tolist(), "speed": action.speed}

    def continuations(
        self, action: Any, elapsed: float, here: np.ndarray, rng: np.random.Generator, n: int, remaining: int
    ) -> list[Any]:
        """``n`` pushes from where ``action`` has brought the effector after ``elapsed`` s, itself first
        (the effector is placed exactly where it is commanded: ``here`` is not needed)."""
        return continue_push(rng, action, elapsed, n)


class Openings:
    """Openings by the left handle (deflection from the handle line, distance), drawn as the dataset's."""

    noun = "opening"
    min_std = OPENING_MIN_STD
    success_m = 0.005  # an opening's goal lies 10-30 mm from the start (task 7)

    def __init__(self, sim: Simulator, task: Task, spec: KeypointSpec) -> None:
        self.sim, self.task, self.spec = sim, task, spec
        self.duration = (sim.settings.frames - 1) * TIME_STEP

    def scene(self, seed: int) -> StartScene:
        start = self.sim.opening_start(self.task, seed)
        frame = episode_frames(self.task, start.frame, self.spec)
        return StartScene(start, frame, frame.controlled_radius)

    def sample(self, scene: StartScene, rng: np.random.Generator, n: int) -> list[Any]:
        return self.sim.sample_openings(scene.start, scene.frame.controlled[0], rng, n)

    def execute(self, scene: StartScene, action: Any) -> Trajectory:
        return self.sim.execute_opening(scene.start, action)

    def parameters(self, action: Any) -> np.ndarray:
        return np.array([action.deflection, action.distance])

    def of(self, scene: StartScene, parameters: np.ndarray) -> Any:
        deflection, distance = (float(v) for v in parameters)
        origin = np.asarray(scene.frame.controlled[0], np.float64)
        return Opening(origin, scene.start.base, deflection, distance, self.duration)

    def project(self, scene: StartScene) -> Callable[[np.ndarray], np.ndarray]:
        return clip_openings

    def record(self, action: Any) -> dict[str, Any]:
        return {**action.record(), "deflection_deg": math.degrees(action.deflection)}

    def continuations(
        self, action: Any, elapsed: float, here: np.ndarray, rng: np.random.Generator, n: int, remaining: int
    ) -> list[Any]:
        """``n`` openings from the handle seen at ``here`` over the ``remaining`` steps (sim/openings.py)."""
        return continue_opening(rng, action, here, n, remaining, self.duration)


@dataclass(frozen=True)
class StartDraws:
    """What a planning start draws from its seed: the scene, the hidden action that makes its goal, the
    candidates, and the seed's stream after them (the random candidate's pick, CEM's seed)."""

    scene: StartScene
    goal_action: Any
    candidates: list[Any]
    rng: np.random.Generator


def draw_start(family: ActionFamily, seed: int, candidates: int) -> StartDraws:
    """Draw start ``seed``: the planning example, its closed loop, rescoring and ``bagdyn goal`` all draw
    here, so the same seed gives them the same scene, goal action and candidates."""
    scene = family.scene(seed)
    rng = np.random.default_rng([seed, 1])
    goal_action = family.sample(scene, rng, 1)[0]
    return StartDraws(scene, goal_action, family.sample(scene, rng, candidates), rng)


def family_of(task: Task, sim: Simulator, spec: KeypointSpec) -> ActionFamily:
    if task.action == Action.PUSHING:
        return Pushes(sim, task, spec)
    if task.action == Action.OPENING:
        return Openings(sim, task, spec)
    raise PlanningError(f"task {task.index} ({task.action.name.lower()}): the example plans pushes and openings")
