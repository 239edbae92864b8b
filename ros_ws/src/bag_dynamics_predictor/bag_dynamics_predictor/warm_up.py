# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""A bundle's first predictions, before the node serves: TorchScript optimises on the second call."""

from __future__ import annotations

import time

import numpy as np
from bag_dynamics_msgs.msg import Action
from bag_dynamics_training.model.predictor import MODES
from geometry_msgs.msg import Point
from std_msgs.msg import Header

from bag_dynamics_predictor.point_cloud import keypoints_to_cloud, spheres_to_cloud
from bag_dynamics_predictor.rollout_adapter import RolloutAdapter

WARM_UP_STEPS = 6  # one mixed-horizon anchor and the h=1 chain: every module runs


def warm_up(adapter: RolloutAdapter) -> float:
    """Run every mode twice on a small synthetic scene at rest; return the seconds it took."""
    k = adapter.num_keypoints
    header = Header(frame_id="warm_up")
    kp = np.stack([np.linspace(-0.1, 0.1, k), np.zeros(k), np.full(k, 0.05)], axis=1).astype(np.float32)
    keypoints = keypoints_to_cloud(kp, np.zeros(k, dtype=bool), header)
    spheres = spheres_to_cloud(np.array([[0.0, 0.1, 0.03]], dtype=np.float32), np.array([0.03], np.float32), header)
    scene = adapter.scene(keypoints, spheres, keypoints, spheres)
    action = Action(header=header, controlled_object=adapter.controlled, radius=0.03,
                    time_step=adapter.bundle.time_step)  # fmt: skip
    action.positions = [Point(x=0.2 - 0.01 * t, y=0.0, z=0.03) for t in range(WARM_UP_STEPS + 1)]
    trajectory = adapter.trajectory(action, WARM_UP_STEPS, "warm_up")[None]
    radius = np.array([action.radius], np.float32)
    start = time.perf_counter()
    for _ in range(2):
        for mode in MODES.values():
            adapter.predict(scene, trajectory, radius, WARM_UP_STEPS, mode)
    return time.perf_counter() - start
