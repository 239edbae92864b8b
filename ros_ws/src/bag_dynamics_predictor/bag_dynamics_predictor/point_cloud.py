"""numpy <-> ``sensor_msgs/PointCloud2`` for the two clouds bag_dynamics reads.

Conventions (positions in metres, REP 103, in the cloud's ``header.frame_id``):

* keypoint cloud: one point per bag keypoint, in keypoint order, with fields
  ``x, y, z`` (FLOAT32) and ``grasped`` (UINT8, 1 when the keypoint is held in
  place by a gripper, else 0);
* sphere cloud: one point per free rigid sphere, with fields ``x, y, z`` and
  ``radius`` (FLOAT32, radius > 0).

Clouds this module writes are dense, unorganised (height 1), little-endian,
with a 16-byte point step. Clouds it reads may put the fields at any offset,
carry extra fields, be organised or big-endian; anything else that is wrong
(missing or mistyped fields, a point step or data size that does not add up,
NaN or infinite values) raises :class:`PointCloudError` saying what is wrong.

Reading only touches the attributes of the message, so it accepts any object
shaped like a PointCloud2 (``rosbags`` messages included).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

from bag_dynamics_predictor.errors import PointCloudError

# PointField datatype -> numpy scalar type (sensor_msgs/PointField constants).
_DATATYPES: dict[int, np.dtype] = {
    PointField.INT8: np.dtype(np.int8),
    PointField.UINT8: np.dtype(np.uint8),
    PointField.INT16: np.dtype(np.int16),
    PointField.UINT16: np.dtype(np.uint16),
    PointField.INT32: np.dtype(np.int32),
    PointField.UINT32: np.dtype(np.uint32),
    PointField.FLOAT32: np.dtype(np.float32),
    PointField.FLOAT64: np.dtype(np.float64),
}
_DATATYPE_NAMES = {
    PointField.INT8: "INT8",
    PointField.UINT8: "UINT8",
    PointField.INT16: "INT16",
    PointField.UINT16: "UINT16",
    PointField.INT32: "INT32",
    PointField.UINT32: "UINT32",
    PointField.FLOAT32: "FLOAT32",
    PointField.FLOAT64: "FLOAT64",
}


@dataclass(frozen=True)
class CloudLayout:
    """The fields one kind of cloud must carry, as written by this module."""

    kind: str
    fields: tuple[tuple[str, int, int], ...]  # (name, PointField datatype, offset)
    point_step: int

    def point_fields(self) -> list[PointField]:
        return [PointField(name=n, offset=o, datatype=t, count=1) for n, t, o in self.fields]

    def write_dtype(self) -> np.dtype:
        return np.dtype(
            {
                "names": [n for n, _, _ in self.fields],
                "formats": [_DATATYPES[t].newbyteorder("<") for _, t, _ in self.fields],
                "offsets": [o for _, _, o in self.fields],
                "itemsize": self.point_step,
            }
        )


KEYPOINT_LAYOUT = CloudLayout(
    kind="keypoint",
    fields=(
        ("x", PointField.FLOAT32, 0),
        ("y", PointField.FLOAT32, 4),
        ("z", PointField.FLOAT32, 8),
        ("grasped", PointField.UINT8, 12),
    ),
    point_step=16,
)
SPHERE_LAYOUT = CloudLayout(
    kind="sphere",
    fields=(
        ("x", PointField.FLOAT32, 0),
        ("y", PointField.FLOAT32, 4),
        ("z", PointField.FLOAT32, 8),
        ("radius", PointField.FLOAT32, 12),
    ),
    point_step=16,
)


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


def keypoints_to_cloud(positions: np.ndarray, grasped: np.ndarray, header: Header) -> PointCloud2:
    """Keypoint positions (N, 3) and grasped flags (N,) -> a keypoint cloud."""
    positions = _checked_positions(positions, "keypoint")
    grasped = np.asarray(grasped)
    if grasped.shape != (positions.shape[0],):
        raise PointCloudError(
            f"keypoint grasped flags have shape {grasped.shape}, expected ({positions.shape[0]},)"
        )
    if grasped.dtype != np.bool_ and not np.isin(grasped, (0, 1)).all():
        raise PointCloudError("keypoint grasped flags must be 0 or 1")
    return _write(KEYPOINT_LAYOUT, header, positions, {"grasped": grasped.astype(np.uint8)})


def spheres_to_cloud(positions: np.ndarray, radii: np.ndarray, header: Header) -> PointCloud2:
    """Sphere centres (M, 3) and radii (M,) -> a sphere cloud (M may be 0)."""
    positions = _checked_positions(positions, "sphere")
    radii = np.asarray(radii, dtype=np.float64)
    if radii.shape != (positions.shape[0],):
        raise PointCloudError(f"sphere radii have shape {radii.shape}, expected ({positions.shape[0]},)")
    _check_radii(radii)
    return _write(SPHERE_LAYOUT, header, positions, {"radius": radii.astype(np.float32)})


def cloud_to_keypoints(cloud: Any) -> Keypoints:
    """A keypoint cloud -> :class:`Keypoints`; raises :class:`PointCloudError`."""
    points = _read(KEYPOINT_LAYOUT, cloud)
    grasped = points["grasped"]
    bad = ~np.isin(grasped, (0, 1))
    if bad.any():
        index = int(np.flatnonzero(bad)[0])
        raise PointCloudError(
            f"keypoint cloud: field 'grasped' must be 0 or 1, point {index} has {grasped[index]}"
        )
    return Keypoints(positions=_positions(points, "keypoint"), grasped=grasped.astype(bool))


def cloud_to_spheres(cloud: Any) -> Spheres:
    """A sphere cloud -> :class:`Spheres`; raises :class:`PointCloudError`."""
    points = _read(SPHERE_LAYOUT, cloud)
    radii = points["radius"].astype(np.float32)
    _check_radii(radii)
    return Spheres(positions=_positions(points, "sphere"), radii=radii)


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
        raise PointCloudError(
            f"sphere cloud: field 'radius' must be finite and > 0, point {index} has {radii[index]}"
        )


def _write(layout: CloudLayout, header: Header, positions: np.ndarray, extra: dict) -> PointCloud2:
    points = np.zeros(positions.shape[0], dtype=layout.write_dtype())
    for axis, name in enumerate("xyz"):
        points[name] = positions[:, axis]
    for name, values in extra.items():
        points[name] = values
    return PointCloud2(
        header=header,
        height=1,
        width=positions.shape[0],
        fields=layout.point_fields(),
        is_bigendian=False,
        point_step=layout.point_step,
        row_step=layout.point_step * positions.shape[0],
        data=points.tobytes(),
        is_dense=True,
    )


def _read(layout: CloudLayout, cloud: Any) -> np.ndarray:
    """Validate ``cloud`` against ``layout`` and return its points as a record array."""
    kind = f"{layout.kind} cloud"
    height, width = int(cloud.height), int(cloud.width)
    count = height * width
    point_step, row_step = int(cloud.point_step), int(cloud.row_step)
    data = bytes(cloud.data) if not isinstance(cloud.data, (bytes, bytearray)) else cloud.data
    if count and point_step <= 0:
        raise PointCloudError(f"{kind}: point_step is {point_step} for {count} points")
    if row_step != width * point_step:
        raise PointCloudError(
            f"{kind}: row_step is {row_step}, expected width * point_step = {width} * {point_step}"
        )
    if len(data) != row_step * height:
        raise PointCloudError(
            f"{kind}: data holds {len(data)} bytes, expected row_step * height = {row_step} * {height}"
        )

    by_name: dict[str, Any] = {}
    for field in cloud.fields:
        if field.name in by_name:
            raise PointCloudError(f"{kind}: field '{field.name}' appears twice")
        by_name[field.name] = field
    order = ">" if cloud.is_bigendian else "<"
    names, formats, offsets = [], [], []
    for name, datatype, _ in layout.fields:
        field = by_name.get(name)
        if field is None:
            expected = ", ".join(n for n, _, _ in layout.fields)
            got = ", ".join(by_name) or "none"
            raise PointCloudError(f"{kind}: field '{name}' is missing (expected {expected}; got {got})")
        if int(field.datatype) != datatype:
            got = _DATATYPE_NAMES.get(int(field.datatype), f"unknown datatype {field.datatype}")
            raise PointCloudError(
                f"{kind}: field '{name}' has datatype {got}, expected {_DATATYPE_NAMES[datatype]}"
            )
        if int(field.count) != 1:
            raise PointCloudError(f"{kind}: field '{name}' has count {field.count}, expected 1")
        size = _DATATYPES[datatype].itemsize
        if field.offset < 0 or field.offset + size > point_step:
            raise PointCloudError(
                f"{kind}: field '{name}' at offset {field.offset} does not fit in point_step {point_step}"
            )
        names.append(name)
        formats.append(_DATATYPES[datatype].newbyteorder(order))
        offsets.append(int(field.offset))
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step})
    return np.frombuffer(data, dtype=dtype, count=count) if count else np.zeros(0, dtype=dtype)


def _positions(points: np.ndarray, kind: str) -> np.ndarray:
    positions = np.stack([points["x"], points["y"], points["z"]], axis=-1).astype(np.float32)
    positions = positions.reshape(-1, 3)
    finite = np.isfinite(positions).all(axis=1)
    if not finite.all():
        index = int(np.flatnonzero(~finite)[0])
        raise PointCloudError(
            f"{kind} cloud: point {index} has a NaN or infinite coordinate {positions[index]}"
        )
    return positions
