# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Task files in the published HDF5 layout: read with checks, write atomically.

One file holds S trajectories of one task and split (keys and shapes below, F
frames, V mesh vertices). The published files are in Unity's frame and carry
no ``frame`` attribute; files this project writes say ``frame = "rep103"``.
:class:`TaskFile` reads either and hands out trajectories in REP 103.

=====================  ================  ==========================================
key                    shape             meaning
=====================  ================  ==========================================
randomname             (S,)              a name per trajectory
clothid                (S,)              bag id, always 20
clothmaterial_bend     (S,)              bending parameter (Obi: 0.1 soft, 0.01 stiff)
clothmaterial_dist     (S,)              distance parameter
posCloth               (S, F, V, 3)      mesh vertex positions
veloCloth              (S, F, V, 3)      mesh vertex velocities
numRigid               (S,)              free spheres (effector not counted)
posRigid               (S, F, 10, 4)     spheres: xyz, radius; first numRigid valid
veloRigid              (S, F, 10, 3)     sphere velocities
ballinside             (S,)              spheres inside the bag
posEffector            (S, F, 1, 4)      pushing effector xyz, radius
graspnum_l/_r          (S, F)            grasped vertices of the left / right handle
graspind_l/_r          (S, F, 20)        their indices; first graspnum valid
circletype             (S,)              circle plane: 0 x-z, 1 x-y, 2 z-y
initSpeedEffector      (S,)              effector speed
initPosEffector        (S, 1, 4)         effector start xyz, radius
sampleflag             (S,)              effector created near 0 a sphere, 1 the bag
towardsflag            (S,)              effector pushed towards 0 a sphere, 1 the bag
seed, trajectory_index (S,)              generated files only: what made each one
=====================  ================  ==========================================
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType

import h5py
import numpy as np

from bag_dynamics_training.atomic import staged
from bag_dynamics_training.errors import DatasetError
from bag_dynamics_training.frames import FRAMES, REP103, UNITY, from_rep103, to_rep103

MAX_RIGID = 10
MAX_GRASP = 20
CLOTH_ID = 20

# name -> (shape with S, F, V as symbols, dtype kind: f float, i integer, S text)
LAYOUT: dict[str, tuple[tuple[str | int, ...], str]] = {
    "randomname": (("S",), "S"),
    "clothid": (("S",), "i"),
    "clothmaterial_bend": (("S",), "f"),
    "clothmaterial_dist": (("S",), "f"),
    "posCloth": (("S", "F", "V", 3), "f"),
    "veloCloth": (("S", "F", "V", 3), "f"),
    "numRigid": (("S",), "i"),
    "posRigid": (("S", "F", MAX_RIGID, 4), "f"),
    "veloRigid": (("S", "F", MAX_RIGID, 3), "f"),
    "ballinside": (("S",), "i"),
    "posEffector": (("S", "F", 1, 4), "f"),
    "graspnum_l": (("S", "F"), "i"),
    "graspnum_r": (("S", "F"), "i"),
    "graspind_l": (("S", "F", MAX_GRASP), "i"),
    "graspind_r": (("S", "F", MAX_GRASP), "i"),
    "circletype": (("S",), "i"),
    "initSpeedEffector": (("S",), "f"),
    "initPosEffector": (("S", 1, 4), "f"),
    "sampleflag": (("S",), "i"),
    "towardsflag": (("S",), "i"),
}
GENERATED_ONLY: dict[str, tuple[tuple[str | int, ...], str]] = {
    "seed": (("S",), "i"),
    "trajectory_index": (("S",), "i"),
}
_KINDS = {"f": ("f",), "i": ("i", "u"), "S": ("S", "O", "U")}


@dataclass
class Trajectory:
    """One trajectory in REP 103 (metres, z up). M is its number of spheres."""

    name: str
    cloth: np.ndarray  # float32 (F, V, 3)
    cloth_velocity: np.ndarray  # float32 (F, V, 3)
    rigid: np.ndarray  # float32 (F, M, 4): xyz, radius
    rigid_velocity: np.ndarray  # float32 (F, M, 3)
    effector: np.ndarray  # float32 (F, 4): xyz, radius (zeros outside pushing tasks)
    grasp_left: np.ndarray  # int64 (F, 20)
    grasp_left_count: np.ndarray  # int64 (F,)
    grasp_right: np.ndarray  # int64 (F, 20)
    grasp_right_count: np.ndarray  # int64 (F,)
    bend: float = 0.0
    dist: float = 0.0
    ball_inside: int = 0
    circle_type: int = 0
    effector_speed: float = 0.0
    effector_start: np.ndarray = field(default_factory=lambda: np.zeros(4, np.float32))
    sample_flag: int = 0
    towards_flag: int = 0
    seed: int = 0
    index: int = 0

    @property
    def num_frames(self) -> int:
        return self.cloth.shape[0]

    def grasped_vertices(self, frame: int, left: bool, right: bool) -> np.ndarray:
        """Mesh vertices held at ``frame`` by the handles that are grasped."""
        parts = []
        if left:
            parts.append(self.grasp_left[frame, : self.grasp_left_count[frame]])
        if right:
            parts.append(self.grasp_right[frame, : self.grasp_right_count[frame]])
        return np.concatenate(parts) if parts else np.zeros(0, np.int64)

    def hand_position(self, frame: int, left: bool = True) -> np.ndarray:
        """Position of a grasped handle's hand, as the reference takes it: the
        6th grasped vertex (``graspind[5]``), or the last when fewer are held."""
        indices, count = (
            (self.grasp_left, self.grasp_left_count) if left else (self.grasp_right, self.grasp_right_count)
        )
        n = int(count[frame])
        if n == 0:
            side = "left" if left else "right"
            raise DatasetError(f"trajectory {self.name!r}: the {side} handle holds no vertex at frame {frame}")
        return self.cloth[frame, indices[frame, min(5, n - 1)]]


class TaskFile:
    """Read a task file in the published layout (a context manager).

    Opening checks every key's presence, shape and dtype kind, so that a bad
    file fails at once with its name and the key at fault.
    """

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        self._file: h5py.File | None = None

    def __enter__(self) -> TaskFile:
        try:
            self._file = h5py.File(self.path, "r")
        except FileNotFoundError as error:
            raise DatasetError(f"{self.path}: no such file") from error
        except OSError as error:
            raise DatasetError(f"{self.path}: not a readable HDF5 file (truncated or corrupt?): {error}") from error
        try:
            self._validate()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None, tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    @property
    def file(self) -> h5py.File:
        if self._file is None:
            raise DatasetError(f"{self.path}: the task file is not open (use it as a context manager)")
        return self._file

    def _validate(self) -> None:
        f = self.file
        frame = f.attrs.get("frame", UNITY)
        self.frame = frame.decode() if isinstance(frame, bytes) else str(frame)
        if self.frame not in FRAMES:
            raise DatasetError(f"{self.path}: attribute 'frame' is {self.frame!r}, expected one of {FRAMES}")
        if "posCloth" not in f:
            raise DatasetError(f"{self.path}: key 'posCloth' is missing")
        s, frames, vertices = _dims(self.path, f["posCloth"], 4)
        self.dims = {"S": s, "F": frames, "V": vertices}
        layout = dict(LAYOUT)
        if "seed" in f or "trajectory_index" in f:
            layout.update(GENERATED_ONLY)
        for key, (shape, kind) in layout.items():
            if key not in f:
                raise DatasetError(f"{self.path}: key '{key}' is missing")
            dataset = f[key]
            expected = tuple(self.dims.get(d, d) if isinstance(d, str) else d for d in shape)
            if dataset.shape != expected:
                raise DatasetError(f"{self.path}: key '{key}' has shape {dataset.shape}, expected {expected}")
            if dataset.dtype.kind not in _KINDS[kind]:
                raise DatasetError(f"{self.path}: key '{key}' has dtype {dataset.dtype}, expected kind {kind!r}")
        num_rigid = f["numRigid"][()]
        if (num_rigid < 0).any() or (num_rigid > MAX_RIGID).any():
            raise DatasetError(f"{self.path}: key 'numRigid' has values outside 0..{MAX_RIGID}")
        for side in "lr":
            counts = f[f"graspnum_{side}"][()]
            if (counts < 0).any() or (counts > MAX_GRASP).any():
                raise DatasetError(f"{self.path}: key 'graspnum_{side}' has values outside 0..{MAX_GRASP}")

    def __len__(self) -> int:
        return self.dims["S"]

    @property
    def num_frames(self) -> int:
        return self.dims["F"]

    @property
    def num_vertices(self) -> int:
        return self.dims["V"]

    @property
    def generated(self) -> bool:
        return "seed" in self.file

    def trajectory(self, i: int) -> Trajectory:
        """Trajectory ``i``, converted to REP 103; indices are checked against V."""
        if not 0 <= i < len(self):
            raise DatasetError(f"{self.path}: trajectory {i} does not exist (the file holds {len(self)})")
        f = self.file

        def get(key: str) -> np.ndarray:
            try:
                return f[key][i]
            except OSError as error:  # a truncated dataset fails when read, not when opened
                raise DatasetError(f"{self.path}: key '{key}' cannot be read (truncated?): {error}") from error

        m = int(get("numRigid"))
        name = get("randomname")
        name = name.decode() if isinstance(name, bytes) else str(name)
        rigid = get("posRigid")[:, :m].astype(np.float32)
        effector = get("posEffector")[:, 0].astype(np.float32)
        trajectory = Trajectory(
            name=name,
            cloth=to_rep103(get("posCloth").astype(np.float32), self.frame),
            cloth_velocity=to_rep103(get("veloCloth").astype(np.float32), self.frame),
            rigid=np.concatenate([to_rep103(rigid[..., :3], self.frame), rigid[..., 3:]], axis=-1),
            rigid_velocity=to_rep103(get("veloRigid")[:, :m].astype(np.float32), self.frame),
            effector=np.concatenate([to_rep103(effector[:, :3], self.frame), effector[:, 3:]], axis=-1),
            grasp_left=get("graspind_l").astype(np.int64),
            grasp_left_count=get("graspnum_l").astype(np.int64),
            grasp_right=get("graspind_r").astype(np.int64),
            grasp_right_count=get("graspnum_r").astype(np.int64),
            bend=float(get("clothmaterial_bend")),
            dist=float(get("clothmaterial_dist")),
            ball_inside=int(get("ballinside")),
            circle_type=int(get("circletype")),
            effector_speed=float(get("initSpeedEffector")),
            effector_start=_point_to_rep103(get("initPosEffector")[0].astype(np.float32), self.frame),
            sample_flag=int(get("sampleflag")),
            towards_flag=int(get("towardsflag")),
            seed=int(get("seed")) if self.generated else 0,
            index=int(get("trajectory_index")) if self.generated else i,
        )
        for side, counts, indices in (
            ("l", trajectory.grasp_left_count, trajectory.grasp_left),
            ("r", trajectory.grasp_right_count, trajectory.grasp_right),
        ):
            valid = np.arange(MAX_GRASP)[None, :] < counts[:, None]
            if ((indices < 0) | (indices >= self.num_vertices))[valid].any():
                raise DatasetError(f"{self.path}: trajectory {i}: 'graspind_{side}' names a vertex outside the mesh")
        return trajectory


def _dims(path: Path, dataset: h5py.Dataset, ndim: int) -> tuple[int, ...]:
    if dataset.ndim != ndim or dataset.shape[-1] != 3:
        raise DatasetError(f"{path}: key 'posCloth' has shape {dataset.shape}, expected (S, F, V, 3)")
    return dataset.shape[:3]


def _point_to_rep103(point: np.ndarray, frame: str) -> np.ndarray:
    """xyz + radius (4,) from ``frame`` to REP 103 (the radius stays)."""
    return np.concatenate([to_rep103(point[None, :3], frame)[0], point[3:]]).astype(np.float32)


def _point_from_rep103(point: np.ndarray, frame: str) -> np.ndarray:
    return np.concatenate([from_rep103(point[None, :3], frame)[0], point[3:]]).astype(np.float32)


def write_task_file(
    path: Path | str,
    trajectories: Sequence[Trajectory],
    *,
    frame: str = REP103,
    mark_frame: bool = True,
    generated: bool = True,
    attrs: dict[str, str | int | float] | None = None,
) -> Path:
    """Write trajectories (given in REP 103) in the published layout.

    Positions are stored in ``frame``; ``mark_frame`` writes the ``frame``
    attribute (the published files have none); ``generated`` adds the seed and
    trajectory index keys; ``attrs`` are stored as file attributes. The file
    appears under its name only once complete.
    """
    path = Path(path)
    if not trajectories:
        raise DatasetError(f"{path}: no trajectories to write")
    frames = {t.num_frames for t in trajectories}
    vertices = {t.cloth.shape[1] for t in trajectories}
    if len(frames) != 1 or len(vertices) != 1:
        raise DatasetError(f"{path}: trajectories differ in frame or vertex count ({frames}, {vertices})")
    s, f = len(trajectories), frames.pop()

    def stack(fn: object, dtype: type) -> np.ndarray:
        return np.stack([fn(t) for t in trajectories]).astype(dtype)

    def padded_rigid(t: Trajectory, width: int) -> np.ndarray:
        out = np.zeros((f, MAX_RIGID, width), np.float32)
        xyz = from_rep103(t.rigid[..., :3] if width == 4 else t.rigid_velocity, frame)
        out[:, : t.rigid.shape[1], :3] = xyz
        if width == 4:
            out[:, : t.rigid.shape[1], 3] = t.rigid[..., 3]
        return out

    def effector(t: Trajectory) -> np.ndarray:
        return np.concatenate([from_rep103(t.effector[:, :3], frame), t.effector[:, 3:]], axis=-1)[:, None]

    data = {
        "randomname": np.array([t.name.encode() for t in trajectories]),
        "clothid": np.full(s, CLOTH_ID, np.int64),
        "clothmaterial_bend": stack(lambda t: t.bend, np.float64),
        "clothmaterial_dist": stack(lambda t: t.dist, np.float64),
        "posCloth": stack(lambda t: from_rep103(t.cloth, frame), np.float32),
        "veloCloth": stack(lambda t: from_rep103(t.cloth_velocity, frame), np.float32),
        "numRigid": stack(lambda t: t.rigid.shape[1], np.int64),
        "posRigid": stack(lambda t: padded_rigid(t, 4), np.float32),
        "veloRigid": stack(lambda t: padded_rigid(t, 3)[..., :3], np.float32),
        "ballinside": stack(lambda t: t.ball_inside, np.int64),
        "posEffector": stack(effector, np.float32),
        "graspnum_l": stack(lambda t: t.grasp_left_count, np.int64),
        "graspnum_r": stack(lambda t: t.grasp_right_count, np.int64),
        "graspind_l": stack(lambda t: t.grasp_left, np.int64),
        "graspind_r": stack(lambda t: t.grasp_right, np.int64),
        "circletype": stack(lambda t: t.circle_type, np.int64),
        "initSpeedEffector": stack(lambda t: t.effector_speed, np.float64),
        "initPosEffector": stack(lambda t: _point_from_rep103(t.effector_start, frame)[None], np.float32),
        "sampleflag": stack(lambda t: t.sample_flag, np.int64),
        "towardsflag": stack(lambda t: t.towards_flag, np.int64),
    }
    if generated:
        data["seed"] = stack(lambda t: t.seed, np.int64)
        data["trajectory_index"] = stack(lambda t: t.index, np.int64)
    path.parent.mkdir(parents=True, exist_ok=True)
    with staged(path) as tmp, h5py.File(tmp, "w") as out:
        if mark_frame:
            out.attrs["frame"] = frame
        for key, value in (attrs or {}).items():
            out.attrs[key] = value
        for key, value in data.items():
            out.create_dataset(key, data=value)
    return path
