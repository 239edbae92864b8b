# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""The point-cloud conventions of bag_dynamics, in numpy, without ROS.

Conventions (positions in metres, REP 103, in the cloud's ``header.frame_id``):

* keypoint cloud: one point per bag keypoint, in keypoint order, with fields
  ``x, y, z`` (FLOAT32) and ``grasped`` (UINT8, 1 when the keypoint is held in
  place by a gripper, else 0);
* sphere cloud: one point per free rigid sphere, with fields ``x, y, z`` and
  ``radius`` (FLOAT32, radius > 0);
* mesh cloud (dataset bags only): ``x, y, z`` (FLOAT32) per mesh vertex.

Clouds packed here are dense, unorganised (height 1), little-endian, with the
point step of their layout. Clouds read here may put the fields at any offset,
carry extra fields, be organised or big-endian; anything else that is wrong
(missing or mistyped fields, a point step or data size that does not add up,
NaN or infinite values) raises :class:`PointCloudError` saying what is wrong.

Reading only touches a message's attributes (``height, width, fields,
is_bigendian, point_step, row_step, data``), so it accepts a ROS 2
``sensor_msgs/PointCloud2`` from rclpy and one from ``rosbags`` alike; writing
returns a :class:`PackedCloud` that either side turns into its message type.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from bag_dynamics_training.errors import PointCloudError

# sensor_msgs/PointField datatype constants.
INT8, UINT8, INT16, UINT16, INT32, UINT32, FLOAT32, FLOAT64 = range(1, 9)
_DATATYPES: dict[int, tuple[str, np.dtype]] = {
    INT8: ("INT8", np.dtype(np.int8)),
    UINT8: ("UINT8", np.dtype(np.uint8)),
    INT16: ("INT16", np.dtype(np.int16)),
    UINT16: ("UINT16", np.dtype(np.uint16)),
    INT32: ("INT32", np.dtype(np.int32)),
    UINT32: ("UINT32", np.dtype(np.uint32)),
    FLOAT32: ("FLOAT32", np.dtype(np.float32)),
    FLOAT64: ("FLOAT64", np.dtype(np.float64)),
}


@dataclass(frozen=True)
class CloudField:
    """One ``sensor_msgs/PointField``: a scalar (count 1) at ``offset``."""

    name: str
    offset: int
    datatype: int
    count: int = 1


@dataclass(frozen=True)
class CloudLayout:
    """The fields one kind of cloud carries, as packed by this module."""

    kind: str
    fields: tuple[CloudField, ...]
    point_step: int

    @property
    def dtype(self) -> np.dtype:
        return np.dtype(
            {
                "names": [f.name for f in self.fields],
                "formats": [_DATATYPES[f.datatype][1].newbyteorder("<") for f in self.fields],
                "offsets": [f.offset for f in self.fields],
                "itemsize": self.point_step,
            }
        )


def _xyz_and(extra: CloudField | None, kind: str) -> CloudLayout:
    xyz = tuple(CloudField(axis, 4 * i, FLOAT32) for i, axis in enumerate("xyz"))
    return CloudLayout(kind, (*xyz, extra) if extra else xyz, 16 if extra else 12)


KEYPOINT_LAYOUT = _xyz_and(CloudField("grasped", 12, UINT8), "keypoint")
SPHERE_LAYOUT = _xyz_and(CloudField("radius", 12, FLOAT32), "sphere")
MESH_LAYOUT = _xyz_and(None, "mesh")


@dataclass(frozen=True)
class PackedCloud:
    """The content of an unorganised little-endian PointCloud2."""

    layout: CloudLayout
    width: int
    data: bytes

    @property
    def row_step(self) -> int:
        return self.layout.point_step * self.width


@dataclass(frozen=True)
class Keypoints:
    """Bag keypoints: ``positions`` float32 (N, 3) in metres, ``grasped`` bool (N,)."""

    positions: np.ndarray
    grasped: np.ndarray


@dataclass(frozen=True)
class Spheres:
    """Free spheres: ``positions`` float32 (M, 3) and ``radii`` float32 (M,), metres."""

    positions: np.ndarray
    radii: np.ndarray


def num_points(cloud: Any) -> int:
    """Number of points a cloud declares (``height * width``)."""
    return int(cloud.height) * int(cloud.width)


def pack_keypoints(positions: np.ndarray, grasped: np.ndarray) -> PackedCloud:
    """Keypoint positions (N, 3) and grasped flags (N,) -> a keypoint cloud."""
    positions = _checked_positions(positions, "keypoint")
    grasped = np.asarray(grasped)
    if grasped.shape != (positions.shape[0],):
        raise PointCloudError(f"keypoint grasped flags have shape {grasped.shape}, expected ({positions.shape[0]},)")
    if grasped.dtype != np.bool_ and not np.isin(grasped, (0, 1)).all():
        raise PointCloudError("keypoint grasped flags must be 0 or 1")
    return _pack(KEYPOINT_LAYOUT, positions, {"grasped": grasped.astype(np.uint8)})


def pack_spheres(positions: np.ndarray, radii: np.ndarray) -> PackedCloud:
    """Sphere centres (M, 3) and radii (M,) -> a sphere cloud (M may be 0)."""
    positions = _checked_positions(positions, "sphere")
    radii = np.asarray(radii, dtype=np.float64)
    if radii.shape != (positions.shape[0],):
        raise PointCloudError(f"sphere radii have shape {radii.shape}, expected ({positions.shape[0]},)")
    _check_radii(radii)
    return _pack(SPHERE_LAYOUT, positions, {"radius": radii.astype(np.float32)})


def pack_mesh(positions: np.ndarray) -> PackedCloud:
    """Mesh vertex positions (V, 3) -> a mesh cloud."""
    return _pack(MESH_LAYOUT, _checked_positions(positions, "mesh"), {})


def unpack_keypoints(cloud: Any) -> Keypoints:
    """A keypoint cloud -> :class:`Keypoints`; raises :class:`PointCloudError`."""
    points = _read(KEYPOINT_LAYOUT, cloud)
    grasped = points["grasped"]
    bad = ~np.isin(grasped, (0, 1))
    if bad.any():
        index = int(np.flatnonzero(bad)[0])
        raise PointCloudError(f"keypoint cloud: field 'grasped' must be 0 or 1, point {index} has {grasped[index]}")
    return Keypoints(positions=_positions(points, "keypoint"), grasped=grasped.astype(bool))


def unpack_spheres(cloud: Any) -> Spheres:
    """A sphere cloud -> :class:`Spheres`; raises :class:`PointCloudError`."""
    points = _read(SPHERE_LAYOUT, cloud)
    radii = points["radius"].astype(np.float32)
    _check_radii(radii)
    return Spheres(positions=_positions(points, "sphere"), radii=radii)


def unpack_mesh(cloud: Any) -> np.ndarray:
    """A mesh cloud -> float32 (V, 3); raises :class:`PointCloudError`."""
    return _positions(_read(MESH_LAYOUT, cloud), "mesh")


def _checked_positions(positions: np.ndarray, kind: str) -> np.ndarray:
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 2 or positions.shape[1] != 3:
        raise PointCloudError(f"{kind} positions have shape {positions.shape}, expected (N, 3)")
    if not np.isfinite(positions).all():
        raise PointCloudError(f"{kind} positions contain NaN or infinite values")
    return positions


def _check_radii(radii: np.ndarray) -> None:
    bad = ~(np.isfinite(radii) & (radii > 0))
    if bad.any():
        index = int(np.flatnonzero(bad)[0])
        raise PointCloudError(f"sphere cloud: field 'radius' must be finite and > 0, point {index} has {radii[index]}")


def _pack(layout: CloudLayout, positions: np.ndarray, extra: dict[str, np.ndarray]) -> PackedCloud:
    points = np.zeros(positions.shape[0], dtype=layout.dtype)
    for axis, name in enumerate("xyz"):
        points[name] = positions[:, axis]
    for name, values in extra.items():
        points[name] = values
    return PackedCloud(layout=layout, width=positions.shape[0], data=points.tobytes())


def _read(layout: CloudLayout, cloud: Any) -> np.ndarray:
    """Validate ``cloud`` against ``layout`` and return its points as a record array."""
    kind = f"{layout.kind} cloud"
    height, width = int(cloud.height), int(cloud.width)
    count = height * width
    point_step, row_step = int(cloud.point_step), int(cloud.row_step)
    data = memoryview(cloud.data).cast("B")
    if not (count or point_step or row_step or data.nbytes or cloud.fields):
        return np.zeros(0, dtype=layout.dtype)  # a default-constructed PointCloud2(): no points
    if count and point_step <= 0:
        raise PointCloudError(f"{kind}: point_step is {point_step} for {count} points")
    if row_step != width * point_step:
        raise PointCloudError(f"{kind}: row_step is {row_step}, expected width * point_step = {width} * {point_step}")
    if data.nbytes != row_step * height:
        raise PointCloudError(
            f"{kind}: data holds {data.nbytes} bytes, expected row_step * height = {row_step} * {height}"
        )

    by_name: dict[str, Any] = {}
    for field in cloud.fields:
        if field.name in by_name:
            raise PointCloudError(f"{kind}: field '{field.name}' appears twice")
        by_name[field.name] = field
    order = ">" if cloud.is_bigendian else "<"
    names, formats, offsets = [], [], []
    for wanted in layout.fields:
        field = by_name.get(wanted.name)
        if field is None:
            expected = ", ".join(f.name for f in layout.fields)
            got = ", ".join(by_name) or "none"
            raise PointCloudError(f"{kind}: field '{wanted.name}' is missing (expected {expected}; got {got})")
        if int(field.datatype) != wanted.datatype:
            got = _DATATYPES.get(int(field.datatype), (f"unknown datatype {field.datatype}",))[0]
            raise PointCloudError(
                f"{kind}: field '{wanted.name}' has datatype {got}, expected {_DATATYPES[wanted.datatype][0]}"
            )
        if int(field.count) != 1:
            raise PointCloudError(f"{kind}: field '{wanted.name}' has count {field.count}, expected 1")
        scalar = _DATATYPES[wanted.datatype][1]
        if field.offset < 0 or field.offset + scalar.itemsize > point_step:
            raise PointCloudError(
                f"{kind}: field '{wanted.name}' at offset {field.offset} does not fit in point_step {point_step}"
            )
        names.append(wanted.name)
        formats.append(scalar.newbyteorder(order))
        offsets.append(int(field.offset))
    if not count:
        return np.zeros(0, dtype=layout.dtype)
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step})
    return np.frombuffer(data, dtype=dtype, count=count)


def _positions(points: np.ndarray, kind: str) -> np.ndarray:
    positions = np.stack([points["x"], points["y"], points["z"]], axis=-1).astype(np.float32)
    positions = positions.reshape(-1, 3)
    finite = np.isfinite(positions).all(axis=1)
    if not finite.all():
        index = int(np.flatnonzero(~finite)[0])
        raise PointCloudError(f"{kind} cloud: point {index} has a NaN or infinite coordinate {positions[index]}")
    return positions
