# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""A goal shape for a closed loop: where a hidden action takes the bag from a seed's start scene.

The planning example draws each start's goal this way, and ``bag_world`` resets to the same scene for
the same seed, so ``bagdyn goal --task T --seed S`` gives the planner node a goal the world can reach
(``goal_path``), without a robot or a recording.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from bag_dynamics_training.atomic import staged
from bag_dynamics_training.bags.convert import episode_frames
from bag_dynamics_training.errors import ConfigError
from bag_dynamics_training.planning.actions import draw_start, family_of
from bag_dynamics_training.sim.episode import SimSettings, Simulator
from bag_dynamics_training.tasks import FRAMES_PER_TRAJECTORY, TASKS


def make_goal(task_index: int, seed: int, steps: int = FRAMES_PER_TRAJECTORY - 1,
              settings: SimSettings | None = None) -> tuple[np.ndarray, dict[str, Any]]:  # fmt: skip
    """The bag's keypoints (K, 3) after the hidden action of ``seed`` over ``steps`` frames, and that action."""
    if task_index not in TASKS:
        raise ConfigError(f"task must be one of 1..{len(TASKS)}, got {task_index}")
    if not 1 <= steps <= FRAMES_PER_TRAJECTORY - 1:
        raise ConfigError(f"steps must be 1 .. {FRAMES_PER_TRAJECTORY - 1}, got {steps}")
    task = TASKS[task_index]
    sim = Simulator(dataclasses.replace(settings or SimSettings(), frames=steps + 1))
    family = family_of(task, sim, sim.mesh.spec)
    drawn = draw_start(family, seed, 0)  # the planning example's goal draw, without its candidates
    keypoints = episode_frames(task, family.execute(drawn.scene, drawn.goal_action), sim.mesh.spec).keypoints[-1]
    return keypoints, family.record(drawn.goal_action)


def write_goal(path: Path | str, keypoints: np.ndarray) -> Path:
    """Save the goal as the planner node's ``goal_path`` reads it (.npy, float32 (K, 3)), staged then renamed."""
    path = Path(path)
    if path.suffix != ".npy":
        raise ConfigError(f"{path}: a goal is a .npy file")
    with staged(path) as tmp, tmp.open("wb") as f:
        np.save(f, np.asarray(keypoints, np.float32))
    return path
