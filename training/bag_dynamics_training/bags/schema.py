# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""What a dataset bag holds: topics, frames, message types, metadata keys.

Message types come from a rosbags typestore (ROS 2 Jazzy) plus this project's
messages, registered from the ``.msg`` files of ``bag_dynamics_msgs`` itself so
that the bags and the ROS package cannot drift apart.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from bag_dynamics_training.errors import DatasetError

KEYPOINTS_TOPIC = "/bag_dynamics/keypoints"
SPHERES_TOPIC = "/bag_dynamics/spheres"
ACTION_TOPIC = "/bag_dynamics/action"
EPISODE_TOPIC = "/bag_dynamics/episode"
MESH_TOPIC = "/bag_dynamics/mesh"
TF_STATIC_TOPIC = "/tf_static"

POINT_CLOUD = "sensor_msgs/msg/PointCloud2"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
ACTION = "bag_dynamics_msgs/msg/Action"
EPISODE = "bag_dynamics_msgs/msg/Episode"
ROLLOUT = "bag_dynamics_msgs/msg/Rollout"

DATASET_TOPICS = {
    KEYPOINTS_TOPIC: POINT_CLOUD,
    SPHERES_TOPIC: POINT_CLOUD,
    ACTION_TOPIC: ACTION,
    EPISODE_TOPIC: EPISODE,
    MESH_TOPIC: POINT_CLOUD,
    TF_STATIC_TOPIC: TF_MESSAGE,
}

# Clouds and actions are in DATA_FRAME; /tf_static places it under ROOT_FRAME
# (identity) so Foxglove and RViz have a fixed frame to show them in.
DATA_FRAME = "world"
ROOT_FRAME = "map"

# Keys of the rosbag2 metadata's custom_data.
META_PREFIX = "bag_dynamics."
META_FORMAT = META_PREFIX + "format"  # FORMAT_VERSION
META_SOURCE = META_PREFIX + "source"  # generated | published
META_TASK = META_PREFIX + "task"  # the task file's stem, e.g. s1_soft_ballin_f_f_ballmove
META_SPLIT = META_PREFIX + "split"
META_FRAME = META_PREFIX + "frame"  # frame convention of the bag and of its source
META_KEYPOINT_SPEC = META_PREFIX + "keypoint_spec"  # KeypointSpec JSON
META_SOURCE_FILE = META_PREFIX + "source_file"
FORMAT_VERSION = "1"

HANDLE_RADIUS = 1e-5  # radius given to a controlled handle, as to keypoints


def msgs_dir() -> Path:
    """The ``bag_dynamics_msgs`` package: $BAG_DYNAMICS_MSGS_DIR, this
    repository's source, or an installed share/ directory on $AMENT_PREFIX_PATH."""
    candidates = []
    if os.environ.get("BAG_DYNAMICS_MSGS_DIR"):
        candidates.append(Path(os.environ["BAG_DYNAMICS_MSGS_DIR"]))
    candidates.append(Path(__file__).resolve().parents[3] / "ros_ws" / "src" / "bag_dynamics_msgs")
    for prefix in filter(None, os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)):
        candidates.append(Path(prefix) / "share" / "bag_dynamics_msgs")
    for candidate in candidates:
        if (candidate / "msg" / "Action.msg").is_file():
            return candidate
    raise DatasetError(
        "cannot find the bag_dynamics_msgs message definitions (looked in "
        + ", ".join(str(c) for c in candidates)
        + "); set BAG_DYNAMICS_MSGS_DIR"
    )


@functools.cache
def typestore() -> Typestore:
    """ROS 2 Jazzy types plus bag_dynamics_msgs/msg/*."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for path in sorted((msgs_dir() / "msg").glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"bag_dynamics_msgs/msg/{path.stem}"))
    store.register(types)
    return store
