# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""
numpy <-> ``sensor_msgs/PointCloud2`` for the keypoint and sphere clouds.

The conventions, their checks and the packing live in
:mod:`bag_dynamics_training.clouds` (pure numpy, shared with the dataset
converter that writes bags without ROS); this module only makes rclpy messages.
"""

from __future__ import annotations

import numpy as np
from bag_dynamics_training.clouds import (
    KEYPOINT_LAYOUT,
    SPHERE_LAYOUT,
    Keypoints,
    PackedCloud,
    Spheres,
    num_points,
    pack_keypoints,
    pack_spheres,
)
from bag_dynamics_training.clouds import unpack_keypoints as cloud_to_keypoints
from bag_dynamics_training.clouds import unpack_spheres as cloud_to_spheres
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

__all__ = [
    "KEYPOINT_LAYOUT",
    "SPHERE_LAYOUT",
    "Keypoints",
    "Spheres",
    "cloud_to_keypoints",
    "cloud_to_spheres",
    "keypoints_to_cloud",
    "num_points",
    "spheres_to_cloud",
    "to_message",
]


def to_message(packed: PackedCloud, header: Header) -> PointCloud2:
    """Make a ``sensor_msgs/PointCloud2`` with ``header`` of a packed cloud."""
    return PointCloud2(
        header=header,
        height=1,
        width=packed.width,
        fields=[
            PointField(name=f.name, offset=f.offset, datatype=f.datatype, count=f.count) for f in packed.layout.fields
        ],
        is_bigendian=False,
        point_step=packed.layout.point_step,
        row_step=packed.row_step,
        data=packed.data,
        is_dense=True,
    )


def keypoints_to_cloud(positions: np.ndarray, grasped: np.ndarray, header: Header) -> PointCloud2:
    """Keypoint positions (N, 3) and grasped flags (N,) -> a keypoint cloud."""
    return to_message(pack_keypoints(positions, grasped), header)


def spheres_to_cloud(positions: np.ndarray, radii: np.ndarray, header: Header) -> PointCloud2:
    """Sphere centres (M, 3) and radii (M,) -> a sphere cloud (M may be 0)."""
    return to_message(pack_spheres(positions, radii), header)
