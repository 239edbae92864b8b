# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""
Inputs into the model's frame through tf2: the node's hook for a robot's frames.

The models know gravity along z of the frame they were trained in (the
bundle's ``frame``, or the z-up frame the ``frame_id`` parameter names).
Without ``use_tf2`` the node refuses clouds and actions in any other frame;
with it, each input in another frame is moved into the model frame by the
transform tf2 holds at the input's own stamp (previous clouds at theirs, an
unstamped action at its clouds'), and the outputs are in the model frame.

``tf2_ros`` comes with a ROS install (apt ``ros-jazzy-tf2-ros``) but has no
PyPI wheel: where it cannot be imported, ``use_tf2`` stops the node at
start-up with that message instead of predicting in a wrong frame.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from bag_dynamics_msgs.msg import Action
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Transform
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Header

from bag_dynamics_predictor.limits import RequestError
from bag_dynamics_predictor.point_cloud import (
    cloud_to_keypoints,
    cloud_to_spheres,
    keypoints_to_cloud,
    spheres_to_cloud,
)
from bag_dynamics_predictor.rollout_adapter import Clouds


@dataclass(frozen=True)
class RigidTransform:
    """Points of a source frame into a target frame: ``rotation @ p + translation``."""

    rotation: np.ndarray  # float64 (3, 3), orthonormal
    translation: np.ndarray  # float64 (3,)

    @classmethod
    def from_msg(cls, transform: Transform) -> RigidTransform:
        """From a ``geometry_msgs/Transform`` (tf2's convention: the source frame's pose in the target)."""
        q = np.array([transform.rotation.w, transform.rotation.x, transform.rotation.y, transform.rotation.z])
        norm = float(np.linalg.norm(q))
        if not np.isfinite(norm) or norm < 1e-6:
            raise RequestError(f"transform rotation (w, x, y, z) = {q.tolist()} is not a rotation quaternion")
        w, x, y, z = q / norm
        rotation = np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ])  # fmt: skip
        t = transform.translation
        return cls(rotation, np.array([t.x, t.y, t.z], np.float64))

    def apply(self, points: np.ndarray) -> np.ndarray:
        """float32 (N, 3) in the target frame."""
        return (np.asarray(points, np.float64) @ self.rotation.T + self.translation).astype(np.float32)


# (source frame, stamp) -> the transform from it into the model frame; raises RequestError when tf2 has none.
Lookup = Callable[[str, Time], RigidTransform]


def cloud_into(cloud: PointCloud2, transform: RigidTransform, frame_id: str, spheres: bool) -> PointCloud2:
    """Return the cloud with its points moved into ``frame_id`` (stamp, grasp flags and radii kept)."""
    header = Header(stamp=cloud.header.stamp, frame_id=frame_id)
    if spheres:
        seen = cloud_to_spheres(cloud)
        return spheres_to_cloud(transform.apply(seen.positions), seen.radii, header)
    seen = cloud_to_keypoints(cloud)
    return keypoints_to_cloud(transform.apply(seen.positions), seen.grasped, header)


def action_into(action: Action, transform: RigidTransform, frame_id: str) -> Action:
    """Return the action with its positions moved into ``frame_id``; everything else kept."""
    points = np.array([[p.x, p.y, p.z] for p in action.positions], np.float64).reshape(-1, 3)
    header = Header(stamp=action.header.stamp, frame_id=frame_id)
    moved = Action(header=header, controlled_object=action.controlled_object, radius=action.radius,
                   time_step=action.time_step)  # fmt: skip
    moved.positions = [Point(x=x, y=y, z=z) for x, y, z in transform.apply(points).tolist()]  # plain floats
    return moved


def into_frame(clouds: Clouds, actions: list[Action], target: str, lookup: Lookup) -> tuple[Clouds, list[Action]]:
    """
    Return the clouds and actions in ``target``.

    Clouds: (keypoints, spheres, previous keypoints, previous spheres); each input in another frame is
    transformed at its own stamp (an unstamped action at its clouds').
    """

    def moved(cloud: PointCloud2 | None, spheres: bool) -> PointCloud2 | None:
        if cloud is None or cloud.header.frame_id in ("", target):  # empty: the adapter names the problem
            return cloud
        return cloud_into(cloud, lookup(cloud.header.frame_id, cloud.header.stamp), target, spheres)

    keypoints, spheres, previous_keypoints, previous_spheres = clouds
    out: Clouds = (moved(keypoints, False), moved(spheres, True), moved(previous_keypoints, False),
                   moved(previous_spheres, True))  # fmt: skip
    stamp = keypoints.header.stamp
    moved_actions = []
    for action in actions:
        if action.header.frame_id in ("", target):
            moved_actions.append(action)
            continue
        at = action.header.stamp if action.header.stamp.sec or action.header.stamp.nanosec else stamp
        moved_actions.append(action_into(action, lookup(action.header.frame_id, at), target))
    return out, moved_actions


class Tf2Frames:
    """tf2's buffer, filled from /tf and /tf_static by a listener on ``node``."""

    def __init__(self, node: Node) -> None:
        try:
            import tf2_ros
        except ImportError as error:
            raise ParameterException(
                f"use_tf2 is true but tf2_ros cannot be imported ({error}): install ros-jazzy-tf2-ros, or "
                "transform the inputs upstream and leave use_tf2 false",
                ["use_tf2"],
            ) from error
        self._tf2 = tf2_ros
        self.buffer = tf2_ros.Buffer()
        self.listener = tf2_ros.TransformListener(self.buffer, node)

    def into(self, clouds: Clouds, actions: list[Action], target: str) -> tuple[Clouds, list[Action]]:
        """Move the inputs into ``target`` with tf2's transforms (:meth:`RolloutAdapter.predict_actions`)."""
        return into_frame(clouds, actions, target, self.lookup(target))

    def lookup(self, target: str) -> Lookup:
        """Return the lookup into ``target`` that :func:`into_frame` takes."""
        from rclpy.time import Time as RclpyTime

        def find(source: str, stamp: Time) -> RigidTransform:
            tf2 = self._tf2
            try:
                found = self.buffer.lookup_transform(target, source, RclpyTime.from_msg(stamp))
            except (tf2.LookupException, tf2.ConnectivityException, tf2.ExtrapolationException) as error:
                raise RequestError(f"no transform from frame '{source}' into '{target}' at "
                                   f"{stamp.sec}.{stamp.nanosec:09d} s: {error}") from error  # fmt: skip
            return RigidTransform.from_msg(found.transform)

        return find
