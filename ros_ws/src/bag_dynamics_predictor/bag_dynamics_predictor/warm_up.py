# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""A bundle's first predictions, before the node serves: TorchScript optimises on the second call."""

from __future__ import annotations

import time

import numpy as np
from bag_dynamics_training.model.predictor import MODES
from bag_dynamics_training.scene import SceneState
from std_msgs.msg import Header

from bag_dynamics_predictor.requests import action_message, state_clouds
from bag_dynamics_predictor.rollout_adapter import RolloutAdapter

WARM_UP_STEPS = 6  # one mixed-horizon anchor and the h=1 chain: every module runs


def warm_up(adapter: RolloutAdapter) -> float:
    """Run every mode twice on a small synthetic scene at rest; return the seconds it took."""
    k = adapter.num_keypoints
    header = Header(frame_id="warm_up")
    kp = np.stack([np.linspace(-0.1, 0.1, k), np.zeros(k), np.full(k, 0.05)], axis=1)
    state = SceneState.at_rest(kp, np.zeros(k, dtype=bool), np.array([[0.0, 0.1, 0.03]]), np.array([0.03]))
    scene = adapter.scene(*state_clouds(state, header, adapter.bundle.time_step))
    path = np.stack([0.2 - 0.01 * np.arange(WARM_UP_STEPS + 1), np.zeros(WARM_UP_STEPS + 1),
                     np.full(WARM_UP_STEPS + 1, 0.03)], axis=1)  # fmt: skip
    action = action_message(path, adapter.controlled, 0.03, adapter.bundle.time_step, header)
    trajectory = adapter.trajectory(action, WARM_UP_STEPS, "warm_up")[None]
    radius = np.array([action.radius], np.float32)
    start = time.perf_counter()
    for _ in range(2):
        for mode in MODES.values():
            adapter.predict(scene, trajectory, radius, WARM_UP_STEPS, mode)
    return time.perf_counter() - start
