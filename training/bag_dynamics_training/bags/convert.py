# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Task files (HDF5, published layout) -> rosbag2 bags with MCAP storage.

Per frame, at 10 Hz of bag time with episodes one after another: the bag
keypoints (PointCloud2 with ``grasped``), the free spheres (PointCloud2 with
``radius``), the controlled object's action (``Action`` with its planned
positions from now to the end of the episode, so that playing a bag into
predictor_node gives full-length rollouts), an ``Episode`` message at each episode's
first frame, and optionally the full mesh. ``/tf_static`` places the data
frame in the tree. The bag folder appears under its name only when complete.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from tqdm import tqdm

from bag_dynamics_training.atomic import clear_stale, staged
from bag_dynamics_training.bags import schema
from bag_dynamics_training.clouds import PackedCloud, pack_keypoints, pack_mesh, pack_spheres
from bag_dynamics_training.errors import DatasetError
from bag_dynamics_training.frames import REP103
from bag_dynamics_training.hdf5_layout import TaskFile, Trajectory
from bag_dynamics_training.keypoints import KeypointSpec, published_spec
from bag_dynamics_training.tasks import SPLITS, TIME_STEP, Controlled, Handle, Task, parse_file_name

KEYPOINT_SPEC_FILE = "keypoint_spec.json"  # written by the simulator beside its task files
BAG_START_NS = 1_000_000_000  # bag time of the first frame (rosbag2 dislikes time 0)
EPISODE_GAP = 1.0  # seconds of bag time between two episodes


@dataclass(frozen=True)
class EpisodeFrames:
    """The per-frame content of one episode, in REP 103, ready to write."""

    keypoints: np.ndarray  # float32 (F, K, 3)
    grasped: np.ndarray  # bool (F, K)
    spheres: np.ndarray  # float32 (F, M, 3)
    sphere_radii: np.ndarray  # float32 (F, M)
    controlled: np.ndarray  # float32 (F, 3)
    controlled_radius: float


def episode_frames(task: Task, trajectory: Trajectory, spec: KeypointSpec) -> EpisodeFrames:
    """What the bag shows of a trajectory: keypoints, grasp flags, spheres and
    the controlled object's positions (the effector, or the left hand taken as
    the reference does)."""
    indices = np.asarray(spec.keypoint_indices)
    frames = trajectory.num_frames
    left_held, right_held = task.left != Handle.RELEASED, task.right != Handle.RELEASED
    grasped = np.stack([np.isin(indices, trajectory.grasped_vertices(k, left_held, right_held)) for k in range(frames)])
    if task.controlled == Controlled.SPHERE_EFFECTOR:
        controlled = trajectory.effector[:, :3]
        radius = float(trajectory.effector[0, 3])
        if not radius > 0:
            raise DatasetError(f"trajectory {trajectory.name!r}: the pushing effector has radius {radius}")
    else:
        controlled = np.stack([trajectory.hand_position(k, left=True) for k in range(frames)])
        radius = schema.HANDLE_RADIUS
    return EpisodeFrames(
        keypoints=trajectory.cloth[:, indices].astype(np.float32),
        grasped=grasped,
        spheres=trajectory.rigid[..., :3].astype(np.float32),
        sphere_radii=trajectory.rigid[..., 3].astype(np.float32),
        controlled=controlled.astype(np.float32),
        controlled_radius=radius,
    )


def spec_for(path: Path, task_file: TaskFile, spec: KeypointSpec | None) -> KeypointSpec:
    """The keypoint spec of a task file: given, the one written beside a
    generated file, or the published mesh's."""
    if spec is None:
        if task_file.generated:
            beside = path.parent / KEYPOINT_SPEC_FILE
            if not beside.is_file():
                raise DatasetError(f"{path}: generated file without {KEYPOINT_SPEC_FILE} beside it")
            spec = KeypointSpec.load(beside)
        else:
            spec = published_spec()
    if spec.mesh_vertices != task_file.num_vertices:
        raise DatasetError(
            f"{path}: the mesh has {task_file.num_vertices} vertices, the keypoint spec {spec.mesh_vertices}"
        )
    return spec


def bag_name(h5_path: Path) -> str:
    return h5_path.name.removesuffix(".h5")


def convert_task_file(
    h5_path: Path | str,
    out_dir: Path | str,
    *,
    spec: KeypointSpec | None = None,
    include_mesh: bool = False,
    progress: bool = True,
) -> Path:
    """Convert one task file into ``out_dir/<file stem>/`` and return that path.

    The bag is written to a staging folder and renamed when complete, so an
    interrupted conversion leaves no folder under the bag's name.
    """
    h5_path = Path(h5_path)
    task, split = parse_file_name(h5_path.name)
    out = Path(out_dir) / bag_name(h5_path)
    if out.exists():
        raise DatasetError(f"{out}: already exists; remove it to convert {h5_path.name} again")
    clear_stale(out)
    with staged(out, nest=True, replace=False) as bag, TaskFile(h5_path) as task_file:
        spec = spec_for(h5_path, task_file, spec)
        _write_bag(bag, h5_path, task_file, task, split, spec, include_mesh, progress)
    return out


def convert_folder(
    folder: Path | str, out_dir: Path | str, *, include_mesh: bool = False, progress: bool = True
) -> list[Path]:
    """Convert every task file in ``folder``; bags already converted are skipped."""
    files = sorted(Path(folder).glob("s*_*.h5"))
    if not files:
        raise DatasetError(f"{folder}: no task files (s<index>_..._<split>.h5)")
    done = []
    for h5_path in tqdm(files, desc="task files", unit="file", disable=not progress):
        out = Path(out_dir) / bag_name(h5_path)
        if out.exists():
            tqdm.write(f"skip {out.name}: already converted")
        else:
            convert_task_file(h5_path, out_dir, include_mesh=include_mesh, progress=progress)
        done.append(out)
    return done


def latched_qos() -> Qos:
    never = QosTime(sec=0, nsec=0)
    return Qos(
        history=QosHistory.KEEP_LAST,
        depth=1,
        reliability=QosReliability.RELIABLE,
        durability=QosDurability.TRANSIENT_LOCAL,
        deadline=never,
        lifespan=never,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=never,
        avoid_ros_namespace_conventions=False,
    )


class BagMessages:
    """Builds rosbags message objects from this project's data."""

    def __init__(self) -> None:
        self.store = schema.typestore()
        self.types = self.store.types

    def header(self, stamp_ns: int) -> object:
        t = self.types
        stamp = t["builtin_interfaces/msg/Time"](sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
        return t["std_msgs/msg/Header"](stamp=stamp, frame_id=schema.DATA_FRAME)

    def cloud(self, packed: PackedCloud, stamp_ns: int) -> object:
        t = self.types
        fields = [
            t["sensor_msgs/msg/PointField"](name=f.name, offset=f.offset, datatype=f.datatype, count=f.count)
            for f in packed.layout.fields
        ]
        return t[schema.POINT_CLOUD](
            header=self.header(stamp_ns),
            height=1,
            width=packed.width,
            fields=fields,
            is_bigendian=False,
            point_step=packed.layout.point_step,
            row_step=packed.row_step,
            data=np.frombuffer(packed.data, dtype=np.uint8),
            is_dense=True,
        )

    def action(self, task: Task, positions: np.ndarray, radius: float, stamp_ns: int) -> object:
        point = self.types["geometry_msgs/msg/Point"]
        return self.types[schema.ACTION](
            header=self.header(stamp_ns),
            controlled_object=int(task.controlled),
            radius=float(radius),
            time_step=TIME_STEP,
            positions=[point(x=float(x), y=float(y), z=float(z)) for x, y, z in positions],
        )

    def episode(self, task: Task, split: str, record: EpisodeRecord, frames: int, stamp_ns: int) -> object:
        return self.types[schema.EPISODE](
            header=self.header(stamp_ns),
            task_index=task.index,
            stiffness=int(task.stiff),
            content=int(task.sphere_inside),
            left_handle=int(task.left),
            right_handle=int(task.right),
            action=int(task.action),
            split=SPLITS.index(split),
            trajectory_index=record.trajectory_index,
            source=record.source,
            seed=record.seed,
            name=record.name,
            num_frames=frames,
            time_step=TIME_STEP,
        )

    def tf_static(self, stamp_ns: int) -> object:
        t = self.types
        header = t["std_msgs/msg/Header"](stamp=self.header(stamp_ns).stamp, frame_id=schema.ROOT_FRAME)
        transform = t["geometry_msgs/msg/Transform"](
            translation=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
            rotation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        )
        stamped = t["geometry_msgs/msg/TransformStamped"](
            header=header, child_frame_id=schema.DATA_FRAME, transform=transform
        )
        return t[schema.TF_MESSAGE](transforms=[stamped])


def _frame_times(episode: int, frames: int) -> Iterator[int]:
    span = frames * TIME_STEP + EPISODE_GAP
    start = BAG_START_NS + round(episode * span * 1e9)
    return (start + round(k * TIME_STEP * 1e9) for k in range(frames))


@dataclass(frozen=True)
class EpisodeRecord:
    """What an Episode message says of one episode beside its task."""

    name: str
    trajectory_index: int
    seed: int
    source: int  # bag_dynamics_msgs/Episode SOURCE_*


def _write_bag(
    path: Path,
    h5_path: Path,
    task_file: TaskFile,
    task: Task,
    split: str,
    spec: KeypointSpec,
    include_mesh: bool,
    progress: bool,
) -> None:
    generated = task_file.generated
    custom = {
        schema.META_SOURCE: "generated" if generated else "published",
        schema.META_FRAME: f"{REP103} (z up, right-handed, metres); source file frame: {task_file.frame}",
        schema.META_SOURCE_FILE: h5_path.name,
    }

    def episodes() -> Iterator[tuple[EpisodeRecord, EpisodeFrames, np.ndarray | None]]:
        for i in tqdm(range(len(task_file)), desc=h5_path.name, unit="episode", disable=not progress, leave=False):
            trajectory = task_file.trajectory(i)
            record = EpisodeRecord(trajectory.name, int(trajectory.index), int(trajectory.seed), 0 if generated else 1)
            yield record, episode_frames(task, trajectory, spec), trajectory.cloth if include_mesh else None

    write_dataset_bag(path, task, split, spec, custom, episodes(), include_mesh)


def write_dataset_bag(
    path: Path,
    task: Task,
    split: str,
    spec: KeypointSpec,
    custom: dict[str, str],
    episodes: Iterable[tuple[EpisodeRecord, EpisodeFrames, np.ndarray | None]],
    include_mesh: bool = False,
) -> None:
    """A dataset bag at ``path`` from episodes (record, frames, mesh (F, V, 3) or None)."""
    messages = BagMessages()
    store = messages.store
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        custom = {
            schema.META_FORMAT: schema.FORMAT_VERSION,
            schema.META_TASK: task.stem(),
            schema.META_SPLIT: split,
            schema.META_KEYPOINT_SPEC: spec.to_json(indent=None),
            **custom,
        }
        for key, value in custom.items():
            writer.set_custom_data(key, value)
        topics = {
            topic: msgtype
            for topic, msgtype in schema.DATASET_TOPICS.items()
            if include_mesh or topic != schema.MESH_TOPIC
        }
        connections = {
            topic: writer.add_connection(
                topic,
                msgtype,
                typestore=store,
                offered_qos_profiles=[latched_qos()] if topic == schema.TF_STATIC_TOPIC else [],
            )
            for topic, msgtype in topics.items()
        }

        def write(topic: str, stamp_ns: int, message: object) -> None:
            writer.write(connections[topic], stamp_ns, store.serialize_cdr(message, topics[topic]))

        write(schema.TF_STATIC_TOPIC, BAG_START_NS, messages.tf_static(BAG_START_NS))
        for i, (record, frames, mesh) in enumerate(episodes):
            count = frames.keypoints.shape[0]
            for k, stamp in enumerate(_frame_times(i, count)):
                if k == 0:
                    write(schema.EPISODE_TOPIC, stamp, messages.episode(task, split, record, count, stamp))
                write(
                    schema.KEYPOINTS_TOPIC,
                    stamp,
                    messages.cloud(pack_keypoints(frames.keypoints[k], frames.grasped[k]), stamp),
                )
                write(
                    schema.SPHERES_TOPIC,
                    stamp,
                    messages.cloud(pack_spheres(frames.spheres[k], frames.sphere_radii[k]), stamp),
                )
                planned = frames.controlled[k:]  # the rest of the plan, as a robot would send it
                write(
                    schema.ACTION_TOPIC,
                    stamp,
                    messages.action(task, planned, frames.controlled_radius, stamp),
                )
                if mesh is not None:
                    write(schema.MESH_TOPIC, stamp, messages.cloud(pack_mesh(mesh[k]), stamp))
