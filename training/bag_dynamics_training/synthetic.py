# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Synthetic trajectories in the published layout, for tests and benchmarks.

Random walks, not physics: they exercise every key, shape and conversion of
the data path (grasped handle vertices that include handle keypoints, a
varying number of spheres, the effector of pushing tasks) without needing the
simulator or the published files.
"""

from __future__ import annotations

import numpy as np

from bag_dynamics_training.hdf5_layout import MAX_GRASP, Trajectory
from bag_dynamics_training.keypoints import KeypointSpec
from bag_dynamics_training.tasks import FRAMES_PER_TRAJECTORY, Action, Task


def random_trajectory(
    rng: np.random.Generator,
    task: Task,
    spec: KeypointSpec,
    *,
    index: int = 0,
    frames: int = FRAMES_PER_TRAJECTORY,
    num_spheres: int = 2,
    step: float = 0.002,
) -> Trajectory:
    """A trajectory of ``task`` on the mesh ``spec`` describes (REP 103)."""
    v = spec.mesh_vertices
    start = rng.uniform(-0.2, 0.2, (1, v, 3))
    cloth = (start + np.cumsum(rng.normal(0, step, (frames, v, 3)), axis=0)).astype(np.float32)
    velocity = np.gradient(cloth, 0.1, axis=0).astype(np.float32)
    centres = rng.uniform(-0.3, 0.3, (1, num_spheres, 3)) + np.cumsum(
        rng.normal(0, step, (frames, num_spheres, 3)), axis=0
    )
    radii = np.broadcast_to(rng.uniform(0.02, 0.06, (1, num_spheres, 1)), (frames, num_spheres, 1))
    rigid = np.concatenate([centres, radii], axis=-1).astype(np.float32)

    handles = np.asarray(spec.handle_keypoint_indices or spec.keypoint_indices[:2])
    half = max(1, len(handles) // 2)
    grasp = []
    for side in (handles[:half], handles[half:] if len(handles) > half else handles[:half]):
        others = rng.choice(np.setdiff1d(np.arange(v), side), MAX_GRASP - len(side), replace=False)
        indices = np.concatenate([side, others])[:MAX_GRASP]
        count = int(rng.integers(len(side), MAX_GRASP + 1))
        grasp.append((np.broadcast_to(indices, (frames, MAX_GRASP)).copy(), np.full(frames, count)))

    effector = np.zeros((frames, 4), np.float32)
    if task.action == Action.PUSHING:
        direction = rng.normal(size=3) * [1, 1, 0]
        direction /= np.linalg.norm(direction)
        speed = rng.uniform(0.05, 0.2)
        effector[:, :3] = rng.uniform(-0.3, 0.3, 3) + direction * speed * 0.1 * np.arange(frames)[:, None]
        effector[:, 3] = rng.uniform(0.02, 0.05)
    return Trajectory(
        name=f"synthetic-{task.index}-{index}",
        cloth=cloth,
        cloth_velocity=velocity,
        rigid=rigid,
        rigid_velocity=np.gradient(rigid[..., :3], 0.1, axis=0).astype(np.float32),
        effector=effector,
        grasp_left=grasp[0][0],
        grasp_left_count=grasp[0][1],
        grasp_right=grasp[1][0],
        grasp_right_count=grasp[1][1],
        bend=0.01 if task.stiff else 0.1,
        dist=1.0,
        ball_inside=int(task.sphere_inside),
        circle_type=int(rng.integers(3)),
        effector_speed=float(rng.uniform(0.05, 0.2)),
        effector_start=effector[0].copy(),
        sample_flag=int(rng.integers(2)),
        towards_flag=int(rng.integers(2)),
        seed=int(rng.integers(2**31)),
        index=index,
    )
