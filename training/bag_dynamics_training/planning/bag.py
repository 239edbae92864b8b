# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""One planning start as a rosbag2 (MCAP) that Foxglove or RViz plays: truth and prediction side by side.

Topics, in the dataset bags' frame (``world``, placed under ``map`` by ``/tf_static``), one message a
frame of 0.1 s from the start scene on:

* ``/planning/goal``: the goal keypoint shape, once at the start (latched);
* ``/planning/<plan>/simulated``: the keypoints as the simulator moved them, for ``chosen``, ``random``
  and, when the start ran in a closed loop, ``closed_loop``;
* ``/planning/chosen/predicted``: the chosen action's predicted keypoints (the start scene at frame 0);
* ``/planning/<plan>/controlled``: the controlled object (effector or handle) as a one-sphere cloud.

A plan the simulator could not run (nan keypoints) has no simulated messages.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer

from bag_dynamics_training.atomic import staged
from bag_dynamics_training.bags import schema
from bag_dynamics_training.bags.convert import BAG_START_NS, BagMessages, latched_qos
from bag_dynamics_training.clouds import pack_keypoints, pack_spheres
from bag_dynamics_training.errors import DatasetError
from bag_dynamics_training.tasks import TIME_STEP

GOAL_TOPIC = "/planning/goal"
PLANS = ("chosen", "random", "closed_loop")
META_START = schema.META_PREFIX + "planning_start"  # the start's index and seed


def topics() -> dict[str, str]:
    """Every topic a planning bag may hold, with its message type."""
    names = {GOAL_TOPIC: schema.POINT_CLOUD, schema.TF_STATIC_TOPIC: schema.TF_MESSAGE}
    for plan in PLANS:
        names[f"/planning/{plan}/simulated"] = schema.POINT_CLOUD
        names[f"/planning/{plan}/controlled"] = schema.POINT_CLOUD
    names["/planning/chosen/predicted"] = schema.POINT_CLOUD
    return names


def write_start_bag(
    path: Path,
    arrays: Mapping[str, np.ndarray],
    closed: Mapping[str, np.ndarray] | None,
    radius: float,
    start: str,
) -> Path:
    """Write the bag folder ``path`` (staged, then renamed) from one start's arrays, as the planning
    example saves them (``start``, ``goal``, ``predicted``, ``simulated_chosen``, ``simulated_random``,
    ``chosen_path``, ``random_path``) and the closed loop's (``keypoints``, ``path``) or None;
    ``radius``: the controlled object's; ``start``: what the bag's metadata says of the start."""
    missing = {"start", "goal", "predicted", "simulated_chosen", "simulated_random", "chosen_path",
               "random_path"} - set(arrays)  # fmt: skip
    if missing:
        raise DatasetError(f"{path}: the start's arrays lack {sorted(missing)}")
    keypoints = {"chosen": arrays["simulated_chosen"], "random": arrays["simulated_random"]}
    controlled = {"chosen": arrays["chosen_path"], "random": arrays["random_path"]}
    if closed is not None:
        keypoints["closed_loop"], controlled["closed_loop"] = closed["keypoints"], closed["path"]
    predicted = np.concatenate([arrays["start"][None], arrays["predicted"]])  # frame 0: the start scene
    messages, store, names = BagMessages(), schema.typestore(), topics()
    with staged(path, nest=True) as bag, Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        writer.set_custom_data(META_START, start)
        latched = (GOAL_TOPIC, schema.TF_STATIC_TOPIC)
        connections = {
            topic: writer.add_connection(topic, msgtype, typestore=store,
                                         offered_qos_profiles=[latched_qos()] if topic in latched else [])
            for topic, msgtype in names.items()
        }  # fmt: skip

        def write(topic: str, stamp: int, message: object) -> None:
            writer.write(connections[topic], stamp, store.serialize_cdr(message, names[topic]))

        def frame_stamp(k: int) -> int:
            return BAG_START_NS + round(k * TIME_STEP * 1e9)

        write(schema.TF_STATIC_TOPIC, BAG_START_NS, messages.tf_static(BAG_START_NS))
        goal = arrays["goal"]
        write(GOAL_TOPIC, BAG_START_NS, messages.cloud(pack_keypoints(goal, np.zeros(len(goal), bool)), BAG_START_NS))
        clouds: dict[str, np.ndarray] = {f"/planning/{plan}/simulated": kp for plan, kp in keypoints.items()}
        clouds["/planning/chosen/predicted"] = predicted
        for k in range(len(predicted)):
            stamp = frame_stamp(k)
            for topic, frames in clouds.items():
                if k < len(frames) and np.isfinite(frames[k]).all():
                    cloud = pack_keypoints(frames[k], np.zeros(len(frames[k]), bool))
                    write(topic, stamp, messages.cloud(cloud, stamp))
            for plan, positions in controlled.items():
                if k < len(positions):
                    cloud = pack_spheres(positions[k][None], np.array([radius]))
                    write(f"/planning/{plan}/controlled", stamp, messages.cloud(cloud, stamp))
    return path
