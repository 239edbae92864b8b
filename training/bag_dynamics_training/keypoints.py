# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Which mesh vertices of the bag are its keypoints, and how they connect.

A :class:`KeypointSpec` names, by mesh vertex index, the keypoints (in graph
node order), their groups (front, back, left, right, bottom), the
physical-connection edges between neighbouring keypoints and the keypoints on
the grasped handle tops. The published mesh's spec ships with the package;
the simulator writes the spec of each mesh it generates beside its data.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from bag_dynamics_training.errors import DatasetError

GROUPS = ("front", "back", "left", "right", "bottom")


@dataclass(frozen=True)
class KeypointSpec:
    """Keypoints of one bag mesh, all given as mesh vertex indices.

    ``keypoint_indices`` (K,) fixes the node order; ``edges`` are undirected
    pairs of keypoint vertices; ``groups`` partition the keypoints;
    ``handle_keypoint_indices`` are keypoints on the grasp regions.
    """

    mesh_vertices: int
    keypoint_indices: tuple[int, ...]
    edges: tuple[tuple[int, int], ...]
    groups: dict[str, tuple[int, ...]] = field(default_factory=dict)
    handle_keypoint_indices: tuple[int, ...] = ()
    description: str = ""

    def __post_init__(self) -> None:
        where = "keypoint spec"
        indices = self.keypoint_indices
        if not indices:
            raise DatasetError(f"{where}: keypoint_indices is empty")
        if len(set(indices)) != len(indices):
            raise DatasetError(f"{where}: keypoint_indices repeats a vertex")
        bad = [i for i in indices if not 0 <= i < self.mesh_vertices]
        if bad:
            raise DatasetError(f"{where}: vertices {bad} are outside the mesh's {self.mesh_vertices}")
        members = set(indices)
        for a, b in self.edges:
            if a == b or a not in members or b not in members:
                raise DatasetError(f"{where}: edge ({a}, {b}) does not join two different keypoints")
        if self.groups:
            grouped = [i for group in self.groups.values() for i in group]
            if sorted(grouped) != sorted(indices):
                raise DatasetError(f"{where}: groups do not partition the keypoints")
        outside = set(self.handle_keypoint_indices) - members
        if outside:
            raise DatasetError(f"{where}: handle keypoints {sorted(outside)} are not keypoints")

    @property
    def num_keypoints(self) -> int:
        return len(self.keypoint_indices)

    def edge_array(self) -> np.ndarray:
        """int64 (E, 2): the undirected edges as pairs of keypoint (node) indices."""
        node = {v: i for i, v in enumerate(self.keypoint_indices)}
        return np.array([(node[a], node[b]) for a, b in self.edges], dtype=np.int64).reshape(-1, 2)

    def connectivity(self) -> np.ndarray:
        """bool (K, K): symmetric physical-connection flags between keypoints."""
        matrix = np.zeros((self.num_keypoints, self.num_keypoints), dtype=bool)
        edges = self.edge_array()
        matrix[edges[:, 0], edges[:, 1]] = True
        matrix[edges[:, 1], edges[:, 0]] = True
        return matrix

    def difference(self, other: KeypointSpec) -> str | None:
        """None when equal; else the first difference, in words (the first
        keypoint whose mesh vertex differs, or the edges, groups, ...)."""
        if self.mesh_vertices != other.mesh_vertices:
            return f"mesh has {self.mesh_vertices} vertices, the other {other.mesh_vertices}"
        if self.num_keypoints != other.num_keypoints:
            return f"{self.num_keypoints} keypoints, the other {other.num_keypoints}"
        for i, (a, b) in enumerate(zip(self.keypoint_indices, other.keypoint_indices, strict=True)):
            if a != b:
                return f"keypoint {i} is mesh vertex {a}, the other's vertex {b}"
        for name in ("edges", "groups", "handle_keypoint_indices"):
            if getattr(self, name) != getattr(other, name):
                return f"{name} differ ({getattr(self, name)} vs {getattr(other, name)})"
        return None

    def to_json(self, indent: int | None = 1) -> str:
        data = asdict(self)
        data["edges"] = [list(e) for e in self.edges]
        return json.dumps(data, indent=indent, separators=None if indent else (",", ":"))

    @classmethod
    def from_dict(cls, data: dict, source: str = "keypoint spec") -> KeypointSpec:
        try:
            return cls(
                mesh_vertices=int(data["mesh_vertices"]),
                keypoint_indices=tuple(int(i) for i in data["keypoint_indices"]),
                edges=tuple((int(a), int(b)) for a, b in data["edges"]),
                groups={k: tuple(int(i) for i in v) for k, v in data.get("groups", {}).items()},
                handle_keypoint_indices=tuple(int(i) for i in data.get("handle_keypoint_indices", ())),
                description=str(data.get("description", "")),
            )
        except (KeyError, TypeError, ValueError) as error:
            raise DatasetError(f"{source}: not a keypoint spec ({error!r})") from error

    @classmethod
    def from_json(cls, text: str, source: str = "keypoint spec") -> KeypointSpec:
        try:
            data = json.loads(text)
        except json.JSONDecodeError as error:
            raise DatasetError(f"{source}: not JSON ({error})") from error
        return cls.from_dict(data, source)

    @classmethod
    def load(cls, path: Path) -> KeypointSpec:
        try:
            text = Path(path).read_text()
        except OSError as error:
            raise DatasetError(f"{path}: cannot read keypoint spec ({error.strerror})") from error
        return cls.from_json(text, str(path))


def published_spec() -> KeypointSpec:
    """The 31 keypoints of the published 1277-vertex mesh (cloth id 20)."""
    text = resources.files("bag_dynamics_training.resources").joinpath("published_keypoints.json").read_text()
    return KeypointSpec.from_json(text, "published_keypoints.json")
