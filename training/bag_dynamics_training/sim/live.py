# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""One task's scene stepped a frame at a time under outside commands: the
physics behind the ``bag_world`` node, so a planner can be tried in a closed
loop without a robot.

A reset sets up the scene at rest that the simulator makes for a planning seed
(the pushing starts of the planning example are these scenes). Each
:meth:`LiveWorld.step` advances one frame (``TIME_STEP``, the dataset's 0.1 s)
while the controlled object moves in a straight line to the commanded
position, substep by substep, as the dataset's trajectories move it. What a
frame shows is what the dataset records (``bags.convert.episode_frames``):
keypoints, grasp flags, spheres and the controlled object's position (the
pushing effector, or the left handle as the reference takes it).

The pushing effector is parked below the table until :meth:`LiveWorld.place`
puts it where a push starts; a handle is where the task's grasp holds it, and
commands move it by their displacement from where it is seen.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bag_dynamics_training.bags.convert import episode_frames
from bag_dynamics_training.errors import ConfigError
from bag_dynamics_training.keypoints import KeypointSpec
from bag_dynamics_training.sim.episode import SimSettings, Simulator, _Record
from bag_dynamics_training.tasks import TIME_STEP, Action, Task


@dataclass(frozen=True)
class LiveFrame:
    """The scene now, in the dataset's terms (metres, REP 103)."""

    index: int  # frames since the reset
    keypoints: np.ndarray  # float32 (K, 3)
    grasped: np.ndarray  # bool (K,)
    spheres: np.ndarray  # float32 (M, 3)
    sphere_radii: np.ndarray  # float32 (M,)
    controlled: np.ndarray  # float32 (3,): the controlled object's position
    controlled_radius: float

    @property
    def time(self) -> float:
        """Seconds since the reset."""
        return self.index * TIME_STEP


class LiveWorld:
    """A task's scene that advances one frame per :meth:`step`."""

    def __init__(self, task: Task, settings: SimSettings | None = None, seed: int = 0) -> None:
        self.task = task
        self.sim = Simulator(settings)  # its settled and rest states are shared with equal settings' (episode.py)
        self.spec: KeypointSpec = self.sim.mesh.spec
        self.pushing = task.action == Action.PUSHING
        self.reset(seed)

    def reset(self, seed: int) -> LiveFrame:
        """The scene at rest of ``seed`` (the same seed, the same scene)."""
        self.world, self.effector_radius = self.sim.planning_scene(self.task, seed)
        self.seed = seed
        self.index = 0
        self.placed = not self.pushing
        self._frame = self._observe()
        return self._frame

    @property
    def frame(self) -> LiveFrame:
        return self._frame

    def place(self, position: np.ndarray) -> LiveFrame:
        """Put the pushing effector at ``position`` (3,) without stepping: where a push starts."""
        if not self.pushing:
            raise ConfigError(
                f"task {self.task.index} moves a handle, which stays in its grasp: only an effector is placed"
            )
        self.world.set_effector(np.asarray(position, np.float64))
        self.placed = True
        self._frame = self._observe()
        return self._frame

    def step(self, target: np.ndarray | None = None) -> LiveFrame:
        """Advance one frame, the controlled object moving in a straight line
        to ``target`` (3,), where the next frame will see it; None: it stays.
        Raises PhysicsError when the simulation fails (then reset)."""
        settings = self.sim.settings
        if target is not None and not self.placed:
            raise ConfigError("the effector is parked: place it where the push starts before moving it")
        if target is None:
            start = end = None
        elif self.pushing:
            start, end = self.world.effector(), np.asarray(target, np.float64)
        else:
            # The hand holds the handle at an offset: move it by the seen handle's displacement.
            start = self.world.hand("left")
            end = start + (np.asarray(target, np.float64) - self._frame.controlled)
        substeps = settings.substeps
        for i in range(substeps):
            if start is not None and end is not None:
                position = start + (end - start) * ((i + 1) / substeps)
                if self.pushing:
                    self.world.set_effector(position)
                else:
                    self.world.set_hand("left", position)
            self.world.step(sync=i == substeps - 1)
        self.sim.check(self.world)
        self.index += 1
        self._frame = self._observe()
        return self._frame

    def _observe(self) -> LiveFrame:
        record = _Record(1, len(self.world.spec.spheres))
        record.frame(0, self.world)
        frames = episode_frames(self.task, record.trajectory(self.task), self.spec)
        return LiveFrame(
            index=self.index,
            keypoints=frames.keypoints[0],
            grasped=frames.grasped[0],
            spheres=frames.spheres[0],
            sphere_radii=frames.sphere_radii[0],
            controlled=frames.controlled[0],
            controlled_radius=frames.controlled_radius,
        )
