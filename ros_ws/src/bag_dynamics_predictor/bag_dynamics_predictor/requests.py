# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""
Scene states and planned motions as the node's messages: what its clients send.

One way to build the clouds, the ``Action`` and the ``PredictRollout``
request from a :class:`~bag_dynamics_training.scene.SceneState`, shared by
replay, the example client, the planner and the node's warm-up, so that they
cannot disagree on stamps or on the previous state of a scene at rest.
"""

from __future__ import annotations

import numpy as np
from bag_dynamics_msgs.msg import Action
from bag_dynamics_msgs.srv import PredictRollout
from bag_dynamics_training.scene import SceneState
from geometry_msgs.msg import Point
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Header

from bag_dynamics_predictor.point_cloud import keypoints_to_cloud, spheres_to_cloud

__all__ = ["action_message", "previous_header", "rollout_request", "state_clouds"]


def previous_header(header: Header, time_step: float) -> Header:
    """Return ``header``'s frame, stamped ``time_step`` seconds earlier (not before 0)."""
    stamp = max(0, header.stamp.sec * 1_000_000_000 + header.stamp.nanosec - round(time_step * 1e9))
    earlier = Header(frame_id=header.frame_id)
    earlier.stamp.sec, earlier.stamp.nanosec = divmod(stamp, 1_000_000_000)
    return earlier


def state_clouds(
    state: SceneState, header: Header, time_step: float
) -> tuple[PointCloud2, PointCloud2, PointCloud2, PointCloud2]:
    """
    Return (keypoints, spheres, previous keypoints, previous spheres) clouds of ``state``.

    The current clouds carry ``header``; the previous ones are stamped one
    ``time_step`` earlier, or are the current clouds again, same stamp, for a
    scene at rest (what the node accepts as "no motion history").
    """
    keypoints = keypoints_to_cloud(state.keypoints, state.grasped, header)
    spheres = spheres_to_cloud(state.spheres, state.sphere_radii, header)
    if state.is_at_rest:
        return keypoints, spheres, keypoints, spheres
    before = previous_header(header, time_step)
    return (keypoints, spheres, keypoints_to_cloud(state.previous_keypoints, state.grasped, before),
            spheres_to_cloud(state.previous_spheres, state.sphere_radii, before))  # fmt: skip


def action_message(
    positions: np.ndarray, controlled_object: int, radius: float, time_step: float, header: Header | None = None
) -> Action:
    """Return an ``Action`` of the controlled object's planned positions (T + 1, 3), now first."""
    action = Action(controlled_object=int(controlled_object), radius=float(radius), time_step=float(time_step))
    if header is not None:
        action.header = header
    # tolist(): plain floats (rclpy serialises numpy float32 as garbage).
    action.positions = [Point(x=x, y=y, z=z) for x, y, z in np.asarray(positions, np.float64).tolist()]
    return action


def rollout_request(
    state: SceneState,
    positions: np.ndarray,
    *,
    controlled_object: int,
    radius: float,
    time_step: float,
    header: Header,
    steps: int,
    mode: int = PredictRollout.Request.MODE_NODE_DEFAULT,
) -> PredictRollout.Request:
    """Return a ``predict_rollout`` request: ``state``'s clouds at ``header``, the first ``steps + 1`` positions."""
    request = PredictRollout.Request(steps=int(steps), mode=int(mode))
    request.keypoints, request.spheres, request.previous_keypoints, request.previous_spheres = state_clouds(
        state, header, time_step
    )
    request.action = action_message(positions[: steps + 1], controlled_object, radius, time_step, header)
    return request
