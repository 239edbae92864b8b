# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""A plain recording of predictor_node's input topics -> a dataset bag.

A robot's rosbag2 recording (``ros2 bag record`` of the keypoint cloud, the
sphere cloud and the action topics, any storage rosbags reads) becomes a
dataset bag that ``bagdyn train`` takes:

* frames at the dataset's 10 Hz, taken from the keypoint clouds' header
  stamps (the nearest cloud to each 0.1 s tick, within half a step);
* for each frame, the sphere cloud and the action nearest to it (within half
  a step); the controlled object's position is the action's ``positions[0]``;
* episodes split where the keypoint stream pauses for more than ``gap_s``, or
  where a frame has no cloud or action near it;
* the keypoint spec from a file (the user's keypoint layout and edges) and the
  task from its index (which object the action controls, handles, bag).

Positions must be in one z-up frame (REP 103), as the node takes them; other
topics in the recording are ignored.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader

from bag_dynamics_training.atomic import staged
from bag_dynamics_training.bags import schema
from bag_dynamics_training.bags.convert import EpisodeFrames, EpisodeRecord, write_dataset_bag
from bag_dynamics_training.bags.read import stamp_ns
from bag_dynamics_training.clouds import unpack_keypoints, unpack_spheres
from bag_dynamics_training.errors import BagDynamicsError, DatasetError
from bag_dynamics_training.keypoints import KeypointSpec
from bag_dynamics_training.tasks import TIME_STEP, Task

SOURCE_RECORDED = 2  # bag_dynamics_msgs/Episode SOURCE_RECORDED
STEP_NS = round(TIME_STEP * 1e9)


@dataclass(frozen=True)
class RecordingTopics:
    keypoints: str = schema.KEYPOINTS_TOPIC
    spheres: str = schema.SPHERES_TOPIC
    action: str = schema.ACTION_TOPIC


def _nearest(stamps: np.ndarray, t: int) -> int:
    """Index of the stamp nearest to ``t`` in sorted ``stamps``."""
    j = int(np.searchsorted(stamps, t))
    if j == len(stamps) or (j > 0 and t - stamps[j - 1] <= stamps[j] - t):
        return j - 1
    return j


def read_topics(recording: Path, topics: RecordingTopics) -> dict[str, list]:
    """The recording's messages on the three topics, each list sorted by header stamp."""
    if not (recording / "metadata.yaml").is_file():
        raise DatasetError(f"{recording}: not a rosbag2 folder (no metadata.yaml)")
    wanted = {topics.keypoints: schema.POINT_CLOUD, topics.spheres: schema.POINT_CLOUD, topics.action: schema.ACTION}
    out: dict[str, list] = {name: [] for name in wanted}
    try:
        with AnyReader([recording], default_typestore=schema.typestore()) as reader:
            found = {c.topic: c.msgtype for c in reader.connections}
            for name, msgtype in wanted.items():
                if name not in found:
                    raise DatasetError(f"{recording}: no topic {name} (topics: {', '.join(sorted(found))})")
                if found[name] != msgtype:
                    raise DatasetError(f"{recording}: topic {name} has type {found[name]}, expected {msgtype}")
            connections = [c for c in reader.connections if c.topic in wanted]
            for connection, _, raw in reader.messages(connections=connections):
                out[connection.topic].append(reader.deserialize(raw, connection.msgtype))
    except BagDynamicsError:
        raise
    except Exception as error:  # rosbags raises many kinds on corrupt files
        raise DatasetError(f"{recording}: cannot read the recording: {type(error).__name__}: {error}") from error
    for name, messages in out.items():
        if not messages:
            raise DatasetError(f"{recording}: topic {name} holds no messages")
        messages.sort(key=stamp_ns)
    return out


def segment(stamps: np.ndarray, gap_s: float) -> list[list[int]]:
    """Keypoint cloud indices per episode: one per 0.1 s tick, split at pauses over ``gap_s``."""
    episodes: list[list[int]] = []
    breaks = np.flatnonzero(np.diff(stamps) > gap_s * 1e9) + 1
    for part in np.split(np.arange(len(stamps)), breaks):
        first, part_stamps = int(part[0]), stamps[part]  # one slice per part: ticks search within it
        frames: list[int] = []
        t = int(part_stamps[0])
        while True:
            j = _nearest(part_stamps, t)
            if abs(int(part_stamps[j]) - t) > STEP_NS // 2:
                break
            frames.append(first + j)
            t += STEP_NS
        episodes.append(frames)
    return episodes


def import_recording(
    recording: Path | str,
    out: Path | str,
    spec: KeypointSpec,
    task: Task,
    split: str = "train",
    *,
    topics: RecordingTopics | None = None,
    gap_s: float = 1.0,
    min_frames: int = 6,
) -> Path:
    """Write the dataset bag ``out`` from ``recording``; episodes shorter than
    ``min_frames`` are left out. Returns ``out``."""
    recording, out = Path(recording), Path(out)
    if out.exists():
        raise DatasetError(f"{out}: already exists; remove it to import {recording.name} again")
    topics = topics or RecordingTopics()
    messages = read_topics(recording, topics)
    kp_msgs, sp_msgs, action_msgs = messages[topics.keypoints], messages[topics.spheres], messages[topics.action]
    kp_stamps = np.array([stamp_ns(m) for m in kp_msgs], dtype=np.int64)
    sp_stamps = np.array([stamp_ns(m) for m in sp_msgs], dtype=np.int64)
    action_stamps = np.array([stamp_ns(m) for m in action_msgs], dtype=np.int64)
    frames = {m.header.frame_id for m in kp_msgs}
    if len(frames) != 1:
        raise DatasetError(f"{recording}: keypoint clouds in several frames {sorted(frames)}; record one z-up frame")

    episodes: list[tuple[EpisodeRecord, EpisodeFrames, None]] = []
    for ticks in segment(kp_stamps, gap_s):
        rows = []
        for j in ticks:
            s, a = _nearest(sp_stamps, int(kp_stamps[j])), _nearest(action_stamps, int(kp_stamps[j]))
            if max(abs(sp_stamps[s] - kp_stamps[j]), abs(action_stamps[a] - kp_stamps[j])) > STEP_NS // 2:
                break  # no sphere cloud or action near this frame: the episode ends here
            rows.append((j, s, a))
        if len(rows) < min_frames:
            continue
        try:
            episodes.append((EpisodeRecord(f"{recording.name}#{len(episodes)}", len(episodes), 0, SOURCE_RECORDED),
                             _frames(rows, kp_msgs, sp_msgs, action_msgs, spec, task), None))  # fmt: skip
        except BagDynamicsError as error:
            raise DatasetError(f"{recording}: episode {len(episodes)}: {error}") from error
    if not episodes:
        raise DatasetError(f"{recording}: no episode of at least {min_frames} frames at {1 / TIME_STEP:.0f} Hz")

    custom = {
        schema.META_SOURCE: "recorded",
        schema.META_FRAME: f"recorded in frame {frames.pop()!r} (must be z up, metres)",
        schema.META_SOURCE_FILE: recording.name,
    }
    with staged(out, nest=True, replace=False) as bag:
        write_dataset_bag(bag, task, split, spec, custom, episodes)
    return out


def _frames(
    rows: list[tuple[int, int, int]], kp_msgs: list, sp_msgs: list, action_msgs: list, spec: KeypointSpec, task: Task
) -> EpisodeFrames:
    keypoints = [unpack_keypoints(kp_msgs[j]) for j, _, _ in rows]
    spheres = [unpack_spheres(sp_msgs[s]) for _, s, _ in rows]
    actions = [action_msgs[a] for _, _, a in rows]
    counts = {k.positions.shape[0] for k in keypoints}
    if counts != {spec.num_keypoints}:
        raise DatasetError(f"keypoint clouds hold {sorted(counts)} points, the keypoint spec {spec.num_keypoints}")
    if len({s.positions.shape[0] for s in spheres}) != 1:
        raise DatasetError("the number of spheres changes within the episode")
    controlled = {int(a.controlled_object) for a in actions}
    if controlled != {int(task.controlled)}:
        raise DatasetError(f"actions control objects {sorted(controlled)}, task {task.index} controls "
                           f"{int(task.controlled)}")  # fmt: skip
    if any(not a.positions for a in actions):
        raise DatasetError("an action has no positions")
    return EpisodeFrames(
        keypoints=np.stack([k.positions for k in keypoints]),
        grasped=np.stack([k.grasped for k in keypoints]),
        spheres=np.stack([s.positions for s in spheres]),
        sphere_radii=np.stack([s.radii for s in spheres]),
        controlled=np.array([[a.positions[0].x, a.positions[0].y, a.positions[0].z] for a in actions], np.float32),
        controlled_radius=float(actions[0].radius),
    )
