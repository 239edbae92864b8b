# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Dataset bags -> per-episode arrays.

:func:`read_bag` decodes a bag written by :mod:`bag_dynamics_training.bags.convert`
into a :class:`BagContents`: its metadata, keypoint spec and one
:class:`EpisodeArrays` per episode. Frames are matched to episodes by their
header stamps, so the order in which the storage returns equal-time messages
does not matter. A bag with unknown topics, missing frames or a bad cloud is
refused with a :class:`DatasetError` naming the bag and the problem.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from rosbags.rosbag2 import Reader

from bag_dynamics_training.bags import schema
from bag_dynamics_training.clouds import unpack_keypoints, unpack_spheres
from bag_dynamics_training.errors import BagDynamicsError, DatasetError
from bag_dynamics_training.keypoints import KeypointSpec
from bag_dynamics_training.tasks import TIME_STEP


@dataclass
class EpisodeArrays:
    """One episode, REP 103, metres. F frames, K keypoints, M spheres.

    ``meta`` holds the Episode message's fields (task_index, split, seed, ...).
    """

    meta: dict
    keypoints: np.ndarray  # float32 (F, K, 3)
    grasped: np.ndarray  # bool (F, K)
    spheres: np.ndarray  # float32 (F, M, 3)
    sphere_radii: np.ndarray  # float32 (F, M)
    controlled: np.ndarray  # float32 (F, 3): the controlled object's position per frame
    controlled_radius: float
    controlled_object: int  # bag_dynamics_msgs/Action CONTROLLED_*

    def __post_init__(self) -> None:
        f, k = self.keypoints.shape[:2]
        m = self.spheres.shape[1]
        expected = {
            "keypoints": (self.keypoints, (f, k, 3)),
            "grasped": (self.grasped, (f, k)),
            "spheres": (self.spheres, (f, m, 3)),
            "sphere_radii": (self.sphere_radii, (f, m)),
            "controlled": (self.controlled, (f, 3)),
        }
        for name, (array, shape) in expected.items():
            if array.shape != shape:
                raise DatasetError(
                    f"episode {self.meta.get('name')!r}: {name} has shape {array.shape}, expected {shape}"
                )

    @property
    def num_frames(self) -> int:
        return self.keypoints.shape[0]

    @property
    def time_step(self) -> float:
        """Seconds between frames: the Episode message's, else the dataset's (tasks.TIME_STEP)."""
        return float(self.meta.get("time_step", TIME_STEP))


@dataclass
class BagContents:
    path: Path
    custom: dict[str, str]
    spec: KeypointSpec
    episodes: list[EpisodeArrays] = field(default_factory=list)
    content_key: str = ""  # set by dataset.cache.load_episodes: sha256 of the bag's files


EPISODE_FIELDS = (
    "task_index",
    "stiffness",
    "content",
    "left_handle",
    "right_handle",
    "action",
    "split",
    "trajectory_index",
    "source",
    "seed",
    "name",
    "num_frames",
    "time_step",
)


def read_custom_data(path: Path) -> dict[str, str]:
    """The custom_data of a rosbag2 folder's metadata.yaml."""
    try:
        info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    except (OSError, yaml.YAMLError, KeyError, TypeError) as error:
        raise DatasetError(f"{path}/metadata.yaml: not rosbag2 metadata ({error})") from error
    return {str(k): str(v) for k, v in (info.get("custom_data") or {}).items()}


def stamp_ns(message: object) -> int:
    """A message's header stamp in nanoseconds."""
    return int(message.header.stamp.sec) * 1_000_000_000 + int(message.header.stamp.nanosec)


def read_bag(path: Path | str) -> BagContents:
    """Decode every episode of a dataset bag (a rosbag2 folder)."""
    path = Path(path)
    if not (path / "metadata.yaml").is_file():
        raise DatasetError(f"{path}: not a rosbag2 folder (no metadata.yaml)")
    store = schema.typestore()
    try:
        with Reader(path) as reader:
            custom = read_custom_data(path)
            topics = {c.topic: c.msgtype for c in reader.connections}
            unknown = sorted(set(topics) - set(schema.DATASET_TOPICS))
            if unknown:
                raise DatasetError(
                    f"{path}: unknown topics {unknown}; a dataset bag holds {sorted(schema.DATASET_TOPICS)}"
                )
            for topic, msgtype in topics.items():
                if msgtype != schema.DATASET_TOPICS[topic]:
                    raise DatasetError(
                        f"{path}: topic {topic} has type {msgtype}, expected {schema.DATASET_TOPICS[topic]}"
                    )
            wanted = [
                c
                for c in reader.connections
                if c.topic in schema.DATASET_TOPICS and c.topic not in (schema.MESH_TOPIC, schema.TF_STATIC_TOPIC)
            ]
            by_topic: dict[str, list] = {
                schema.KEYPOINTS_TOPIC: [],
                schema.SPHERES_TOPIC: [],
                schema.ACTION_TOPIC: [],
                schema.EPISODE_TOPIC: [],
            }
            for connection, _, raw in reader.messages(connections=wanted):
                by_topic[connection.topic].append(store.deserialize_cdr(raw, connection.msgtype))
    except BagDynamicsError:
        raise
    except Exception as error:  # rosbags and the mcap parser raise many kinds on corrupt files
        raise DatasetError(
            f"{path}: cannot read the bag (truncated or corrupt?): {type(error).__name__}: {error}"
        ) from error

    if schema.META_KEYPOINT_SPEC not in custom:
        raise DatasetError(f"{path}: metadata has no {schema.META_KEYPOINT_SPEC}; not a bag_dynamics dataset bag")
    spec = KeypointSpec.from_json(custom[schema.META_KEYPOINT_SPEC], f"{path}: {schema.META_KEYPOINT_SPEC}")
    contents = BagContents(path=path, custom=custom, spec=spec)

    frames = {
        topic: {stamp_ns(m): m for m in messages}
        for topic, messages in by_topic.items()
        if topic != schema.EPISODE_TOPIC
    }
    for episode in sorted(by_topic[schema.EPISODE_TOPIC], key=stamp_ns):
        meta = {name: getattr(episode, name) for name in EPISODE_FIELDS}
        start, count = stamp_ns(episode), int(episode.num_frames)
        stamps = [start + round(k * float(episode.time_step) * 1e9) for k in range(count)]
        per_topic = {}
        for topic, messages in frames.items():
            missing = [k for k, s in enumerate(stamps) if s not in messages]
            if missing:
                raise DatasetError(
                    f"{path}: episode {meta['name']!r} lacks {topic} at frames {missing[:5]}"
                    f"{' ...' if len(missing) > 5 else ''} of {count}"
                )
            per_topic[topic] = [messages[s] for s in stamps]
        contents.episodes.append(_episode_arrays(path, meta, per_topic, spec))
    if not contents.episodes:
        raise DatasetError(f"{path}: no episodes (no {schema.EPISODE_TOPIC} messages)")
    return contents


def _episode_arrays(path: Path, meta: dict, per_topic: dict[str, list], spec: KeypointSpec) -> EpisodeArrays:
    where = f"{path}: episode {meta['name']!r}"
    try:
        keypoints = [unpack_keypoints(m) for m in per_topic[schema.KEYPOINTS_TOPIC]]
        spheres = [unpack_spheres(m) for m in per_topic[schema.SPHERES_TOPIC]]
    except BagDynamicsError as error:
        raise DatasetError(f"{where}: {error}") from error
    counts = {k.positions.shape[0] for k in keypoints}
    if counts != {spec.num_keypoints}:
        raise DatasetError(f"{where}: keypoint clouds hold {sorted(counts)} points, the spec {spec.num_keypoints}")
    if len({s.positions.shape[0] for s in spheres}) != 1:
        raise DatasetError(f"{where}: the number of spheres changes within the episode")
    actions = per_topic[schema.ACTION_TOPIC]
    if any(not a.positions for a in actions):
        raise DatasetError(f"{where}: an action has no positions")
    controlled = np.array([[a.positions[0].x, a.positions[0].y, a.positions[0].z] for a in actions], np.float32)
    return EpisodeArrays(
        meta=meta,
        keypoints=np.stack([k.positions for k in keypoints]),
        grasped=np.stack([k.grasped for k in keypoints]),
        spheres=np.stack([s.positions for s in spheres]),
        sphere_radii=np.stack([s.radii for s in spheres]),
        controlled=controlled,
        controlled_radius=float(actions[0].radius),
        controlled_object=int(actions[0].controlled_object),
    )
