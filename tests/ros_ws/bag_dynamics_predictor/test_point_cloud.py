"""Keypoint and sphere clouds: round trips, other valid layouts, and every
kind of bad cloud refused with a message that says what is wrong."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from bag_dynamics_predictor.errors import PointCloudError
from bag_dynamics_predictor.point_cloud import (
    KEYPOINT_LAYOUT,
    SPHERE_LAYOUT,
    cloud_to_keypoints,
    cloud_to_spheres,
    keypoints_to_cloud,
    num_points,
    spheres_to_cloud,
)
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

RNG = np.random.default_rng(7)
KEYPOINTS = RNG.uniform(-0.3, 0.3, (31, 3)).astype(np.float32)
GRASPED = np.zeros(31, dtype=bool)
GRASPED[[4, 9, 10]] = True
SPHERES = RNG.uniform(-0.3, 0.3, (3, 3)).astype(np.float32)
RADII = np.array([0.02, 0.035, 0.05], dtype=np.float32)


def header() -> Header:
    h = Header(frame_id="table")
    h.stamp.sec, h.stamp.nanosec = 5, 100
    return h


def test_keypoints_round_trip():
    cloud = keypoints_to_cloud(KEYPOINTS, GRASPED, header())
    assert (cloud.height, cloud.width, cloud.point_step) == (1, 31, KEYPOINT_LAYOUT.point_step)
    assert [f.name for f in cloud.fields] == ["x", "y", "z", "grasped"]
    assert cloud.fields[3].datatype == PointField.UINT8
    assert cloud.header.frame_id == "table" and cloud.is_dense and not cloud.is_bigendian
    back = cloud_to_keypoints(cloud)
    np.testing.assert_array_equal(back.positions, KEYPOINTS)
    np.testing.assert_array_equal(back.grasped, GRASPED)
    assert back.positions.dtype == np.float32 and back.grasped.dtype == bool


def test_spheres_round_trip_including_none():
    cloud = spheres_to_cloud(SPHERES, RADII, header())
    assert [f.name for f in cloud.fields] == ["x", "y", "z", "radius"]
    assert cloud.point_step == SPHERE_LAYOUT.point_step
    back = cloud_to_spheres(cloud)
    np.testing.assert_array_equal(back.positions, SPHERES)
    np.testing.assert_array_equal(back.radii, RADII)

    empty = spheres_to_cloud(np.zeros((0, 3)), np.zeros(0), header())
    assert num_points(empty) == 0
    back = cloud_to_spheres(empty)
    assert back.positions.shape == (0, 3) and back.radii.shape == (0,)
    # A default-constructed message (no fields at all) means no spheres too, as the .srv says.
    default = cloud_to_spheres(PointCloud2())
    assert default.positions.shape == (0, 3) and default.radii.shape == (0,)
    with pytest.raises(PointCloudError, match="field 'x' is missing"):
        cloud_to_spheres(PointCloud2(width=0, height=1, point_step=16))  # a layout is given, and it is wrong


def test_round_trip_survives_serialization():
    from rclpy.serialization import deserialize_message, serialize_message

    cloud = keypoints_to_cloud(KEYPOINTS, GRASPED, header())
    again = deserialize_message(serialize_message(cloud), PointCloud2)
    np.testing.assert_array_equal(cloud_to_keypoints(again).positions, KEYPOINTS)


def _custom_cloud(fields, dtype, values, *, bigendian=False, height=1):
    points = np.zeros(len(values["x"]), dtype=dtype)
    for name, column in values.items():
        points[name] = column
    width = len(points) // height
    return PointCloud2(
        height=height,
        width=width,
        fields=fields,
        is_bigendian=bigendian,
        point_step=dtype.itemsize,
        row_step=dtype.itemsize * width,
        data=points.tobytes(),
    )


def test_reads_other_valid_layouts():
    # Fields in another order and offset, an extra field, a 32-byte point, big-endian, organised 3 x 2.
    order = ">"
    dtype = np.dtype(
        {
            "names": ["intensity", "grasped", "z", "y", "x"],
            "formats": [order + "f4", "u1", order + "f4", order + "f4", order + "f4"],
            "offsets": [0, 4, 8, 16, 24],
            "itemsize": 32,
        }
    )
    fields = [
        PointField(name="intensity", offset=0, datatype=PointField.FLOAT32, count=1),
        PointField(name="grasped", offset=4, datatype=PointField.UINT8, count=1),
        PointField(name="z", offset=8, datatype=PointField.FLOAT32, count=1),
        PointField(name="y", offset=16, datatype=PointField.FLOAT32, count=1),
        PointField(name="x", offset=24, datatype=PointField.FLOAT32, count=1),
    ]
    six = KEYPOINTS[:6]
    cloud = _custom_cloud(
        fields,
        dtype,
        {"x": six[:, 0], "y": six[:, 1], "z": six[:, 2], "grasped": GRASPED[:6], "intensity": np.ones(6)},
        bigendian=True,
        height=3,
    )
    back = cloud_to_keypoints(cloud)
    np.testing.assert_array_equal(back.positions, six)
    np.testing.assert_array_equal(back.grasped, GRASPED[:6])


def _keypoint_cloud():
    return keypoints_to_cloud(KEYPOINTS, GRASPED, header())


def _with(cloud, **changes):
    cloud = copy.deepcopy(cloud)
    for name, value in changes.items():
        setattr(cloud, name, value)
    return cloud


def _field(cloud, name, **changes):
    cloud = copy.deepcopy(cloud)
    fields = list(cloud.fields)
    for i, field in enumerate(fields):
        if field.name == name:
            fields[i] = PointField(
                name=changes.get("name", field.name),
                offset=changes.get("offset", field.offset),
                datatype=changes.get("datatype", field.datatype),
                count=changes.get("count", field.count),
            )
    cloud.fields = fields
    return cloud


def _set_value(cloud, index: int, offset: int, value: bytes):
    cloud = copy.deepcopy(cloud)
    data = bytearray(bytes(cloud.data))
    start = index * cloud.point_step + offset
    data[start : start + len(value)] = value
    cloud.data = bytes(data)
    return cloud


BAD_KEYPOINT_CLOUDS = {
    "missing field": (lambda c: _with(c, fields=list(c.fields)[:3]), "field 'grasped' is missing"),
    "wrong datatype": (
        lambda c: _field(c, "z", datatype=PointField.FLOAT64),
        "field 'z' has datatype FLOAT64",
    ),
    "unknown datatype": (lambda c: _field(c, "x", datatype=42), "unknown datatype 42"),
    "count": (lambda c: _field(c, "y", count=3), "field 'y' has count 3"),
    "duplicate field": (lambda c: _with(c, fields=[*c.fields, c.fields[0]]), "field 'x' appears twice"),
    "offset past point": (lambda c: _field(c, "grasped", offset=16), "does not fit in point_step 16"),
    "row step": (lambda c: _with(c, row_step=c.row_step - 16), "row_step is 480"),
    "truncated data": (lambda c: _with(c, data=bytes(c.data)[:-1]), "data holds 495 bytes"),
    "zero point step": (lambda c: _with(c, point_step=0, row_step=0), "point_step is 0"),
    "nan": (lambda c: _set_value(c, 5, 4, np.float32(np.nan).tobytes()), "point 5 has a NaN or infinite"),
    "inf": (lambda c: _set_value(c, 30, 8, np.float32(np.inf).tobytes()), "point 30 has a NaN or infinite"),
    "grasped flag": (lambda c: _set_value(c, 2, 12, b"\x07"), "'grasped' must be 0 or 1, point 2 has 7"),
}


@pytest.mark.parametrize("case", sorted(BAD_KEYPOINT_CLOUDS))
def test_bad_keypoint_clouds_are_refused(case):
    corrupt, message = BAD_KEYPOINT_CLOUDS[case]
    with pytest.raises(PointCloudError, match="keypoint cloud") as error:
        cloud_to_keypoints(corrupt(_keypoint_cloud()))
    assert message in str(error.value)


@pytest.mark.parametrize(
    ("radius", "message"),
    [(0.0, "point 1 has 0.0"), (-0.5, "point 1 has -0.5"), (np.nan, "point 1 has nan")],
)
def test_bad_sphere_radius_is_refused(radius, message):
    cloud = spheres_to_cloud(SPHERES, RADII, header())
    cloud = _set_value(cloud, 1, 12, np.float32(radius).tobytes())
    with pytest.raises(PointCloudError, match="field 'radius' must be finite and > 0") as error:
        cloud_to_spheres(cloud)
    assert message in str(error.value)


def test_keypoint_cloud_is_not_a_sphere_cloud():
    with pytest.raises(PointCloudError, match="sphere cloud: field 'radius' is missing"):
        cloud_to_spheres(_keypoint_cloud())


@pytest.mark.parametrize(
    ("positions", "flags", "message"),
    [
        (np.zeros((4, 2)), np.zeros(4), r"shape \(4, 2\), expected \(N, 3\)"),
        (np.zeros((4, 3)), np.zeros(3), r"grasped flags have shape \(3,\), expected \(4,\)"),
        (np.full((2, 3), np.nan), np.zeros(2), "NaN or infinite"),
        (np.zeros((2, 3)), np.array([0, 2]), "must be 0 or 1"),
    ],
)
def test_writer_refuses_bad_keypoints(positions, flags, message):
    with pytest.raises(PointCloudError, match=message):
        keypoints_to_cloud(positions, flags, header())


def test_writer_refuses_bad_spheres():
    with pytest.raises(PointCloudError, match=r"radii have shape \(2,\), expected \(3,\)"):
        spheres_to_cloud(SPHERES, RADII[:2], header())
    with pytest.raises(PointCloudError, match="must be finite and > 0"):
        spheres_to_cloud(SPHERES, np.array([0.1, 0.0, 0.1]), header())
