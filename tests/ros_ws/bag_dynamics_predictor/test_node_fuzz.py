"""Fuzzing a running predictor_node over real DDS (hypothesis): more than a
thousand random and mutated service requests and topic messages. The node
must stay up, answer every request with a rollout or a reason, refuse every
request that breaks a documented bound, and publish nothing for bad input."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from .conftest import K
from .test_predictor_node import action, clouds, request

REQUESTS = 800  # service examples
TOPIC_MESSAGES = 300  # bad clouds and actions published
MAX_STEPS = 20  # the node fixture's max_steps
SETTINGS = dict(deadline=None, derandomize=True, database=None, print_blob=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])  # fmt: skip

UINT32 = st.integers(0, 2**32 - 1)
ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from([1e30, 1e300, -1e300, 5e-324, -0.0])
BAD_TIME_STEP = st.sampled_from([0.0, -0.1, 1e30, 1e300, math.inf, -math.inf, math.nan, 1e-4, 11.0])
BAD_RADIUS = st.sampled_from([-1e-9, -0.01, 1.5, 1e30, 1e300, math.inf, math.nan])
BAD_COORDINATE = st.sampled_from([math.nan, math.inf, -math.inf, 10.5, -1e30, 1e300])


def _time_step_ok(value: float) -> bool:
    return math.isfinite(value) and 1e-3 <= value <= 10.0


def mutate_cloud(data: st.DataObject, cloud: object) -> bool:
    """One random change to a cloud; True when it surely makes the cloud bad."""
    kind = data.draw(st.sampled_from(["width", "height", "point_step", "row_step", "data", "field", "bigendian",
                                      "value"]))  # fmt: skip
    if kind in ("width", "height", "point_step", "row_step"):
        old = getattr(cloud, kind)
        setattr(cloud, kind, data.draw(UINT32))
        return getattr(cloud, kind) != old  # row_step = width * point_step and len(data) = row_step * height
    if kind == "data":
        raw = bytes(cloud.data)
        how = data.draw(st.sampled_from(["truncate", "extend", "random"]))
        if how == "truncate" and raw:
            cloud.data = raw[: data.draw(st.integers(0, len(raw) - 1))]
            return True
        if how == "extend":
            cloud.data = raw + data.draw(st.binary(min_size=1, max_size=64))
            return True
        cloud.data = data.draw(st.binary(min_size=len(raw), max_size=len(raw)))
        return False  # random values may be a valid scene
    if kind == "field" and cloud.fields:
        field = cloud.fields[data.draw(st.integers(0, len(cloud.fields) - 1))]
        what = data.draw(st.sampled_from(["name", "datatype", "offset", "count", "drop"]))
        if what == "drop":
            cloud.fields = [f for f in cloud.fields if f is not field]
            return True
        if what == "name":
            old, field.name = field.name, data.draw(st.text(max_size=8))
            return field.name != old  # a field goes missing, or appears twice
        if what == "datatype":
            old, field.datatype = field.datatype, data.draw(st.integers(0, 255))
            return field.datatype != old
        if what == "count":
            field.count = data.draw(UINT32)
            return field.count != 1
        field.offset = data.draw(UINT32)
        return False  # another offset inside the point may still read valid values
    if kind == "bigendian":
        cloud.is_bigendian = True
        return False
    if kind == "value" and cloud.width:
        # A float32 coordinate that no scene can have.
        raw = bytearray(bytes(cloud.data))
        point = data.draw(st.integers(0, cloud.width - 1))
        axis = data.draw(st.integers(0, 2))
        bad = data.draw(BAD_COORDINATE.filter(lambda v: not (math.isfinite(v) and abs(v) > 3.4e38)))
        offset = point * cloud.point_step + 4 * axis
        if offset + 4 <= len(raw):
            raw[offset : offset + 4] = struct.pack("<f", bad)
            cloud.data = bytes(raw)
            return True
    return False


def mutate_request(data: st.DataObject, r: object) -> bool:
    """Several random changes to a valid request; True when its clouds are surely bad."""
    bad_cloud = False
    mutated: set[str] = set()
    for kind in data.draw(st.lists(st.sampled_from(
            ["steps", "mode", "time_step", "radius", "controlled", "position", "positions", "frame", "cloud",
             "spheres", "previous", "stamp"]), min_size=1, max_size=4)):  # fmt: skip
        if kind == "steps":
            r.steps = data.draw(UINT32 | st.integers(0, 25))
        elif kind == "mode":
            r.mode = data.draw(st.integers(0, 255))
        elif kind == "time_step":
            r.action.time_step = data.draw(ANY_FLOAT | BAD_TIME_STEP)
        elif kind == "radius":
            r.action.radius = data.draw(ANY_FLOAT | BAD_RADIUS)
        elif kind == "controlled":
            r.action.controlled_object = data.draw(st.integers(0, 255))
        elif kind == "position" and r.action.positions:
            index = data.draw(st.integers(0, len(r.action.positions) - 1))
            setattr(r.action.positions[index], data.draw(st.sampled_from("xyz")), data.draw(ANY_FLOAT | BAD_COORDINATE))
        elif kind == "positions":
            r.action.positions = r.action.positions[: data.draw(st.integers(0, len(r.action.positions)))]
        elif kind == "frame":
            which = data.draw(st.sampled_from(["action", "keypoints", "spheres"]))
            (r.action if which == "action" else getattr(r, which)).header.frame_id = data.draw(st.text(max_size=12))
        elif kind in ("cloud", "spheres") and kind not in mutated:
            # One change per cloud: a second one could undo the first (width 6 -> 0 -> 6).
            mutated.add(kind)
            bad_cloud |= mutate_cloud(data, r.keypoints if kind == "cloud" else r.spheres)
        elif kind == "previous":
            r.previous_keypoints, r.previous_spheres = clouds(shift=data.draw(st.floats(-0.01, 0.01)))
        elif kind == "stamp":
            r.action.header.stamp.sec = data.draw(st.integers(-(2**31), 2**31 - 1))
            r.action.header.stamp.nanosec = data.draw(st.integers(0, 999_999_999))
    return bad_cloud


def surely_bad(r: object) -> str:
    """The documented bound the request breaks, or "" (which does not make it good)."""
    a = r.action
    used = a.positions[: r.steps + 1]
    stamp = a.header.stamp
    frame = r.keypoints.header.frame_id
    checks = {
        "steps": not 1 <= r.steps <= MAX_STEPS,
        "mode": r.mode > 3,
        "time_step": not _time_step_ok(a.time_step),
        "radius": not (math.isfinite(a.radius) and 0 <= a.radius <= 1.0),
        "controlled_object": a.controlled_object != 0,
        "positions": len(a.positions) < r.steps + 1,
        "position values": any(not (math.isfinite(v) and abs(v) <= 10.0) for p in used for v in (p.x, p.y, p.z)),
        "frames": frame != "world" or a.header.frame_id != frame  # the bundle's frame (parameter frame_id empty)
        or (r.spheres.width * r.spheres.height > 0 and r.spheres.header.frame_id != frame),
        "stamp": bool(stamp.sec or stamp.nanosec) and abs(stamp.sec + 1e-9 * stamp.nanosec - 100.0) > 0.5,
    }  # fmt: skip
    return ", ".join(name for name, broken in checks.items() if broken)


def describe(r: object) -> str:
    """The request's fields that the mutations change, for a failure message."""

    def cloud(c: object) -> str:
        fields = [(f.name, f.offset, f.datatype, f.count) for f in c.fields]
        return (f"frame {c.header.frame_id!r} {c.height}x{c.width} point_step {c.point_step} row_step {c.row_step} "
                f"{len(bytes(c.data))} bytes bigendian {c.is_bigendian} fields {fields}")  # fmt: skip

    a = r.action
    return (f"steps {r.steps} mode {r.mode} time_step {a.time_step} radius {a.radius} controlled "
            f"{a.controlled_object} frame {a.header.frame_id!r} stamp {a.header.stamp.sec}.{a.header.stamp.nanosec} "
            f"positions {[(p.x, p.y, p.z) for p in a.positions]}\nkeypoints {cloud(r.keypoints)}\n"
            f"spheres {cloud(r.spheres)}\nprevious {cloud(r.previous_keypoints)}")  # fmt: skip


@pytest.fixture(scope="module")
def counts():
    return {"requests": 0, "answered": 0, "succeeded": 0, "refused": 0, "topic": 0}


@pytest.mark.dds
@pytest.mark.slow
@pytest.mark.timeout(900)
def test_fuzzed_requests_are_answered_and_bad_ones_refused(client, node, counts):
    from bag_dynamics_predictor.rollout_adapter import rollout_arrays

    @settings(max_examples=REQUESTS, **SETTINGS)
    @given(st.data())
    def one_request(data: st.DataObject) -> None:
        r = request(steps=data.draw(st.integers(1, 12)), mode=data.draw(st.integers(0, 3)), points=13,
                    include_poses=data.draw(st.booleans()))  # fmt: skip
        bad = "cloud" if mutate_request(data, r) else surely_bad(r)
        counts["requests"] += 1
        future = client.client.call_async(r)
        assert client.spin_until(future.done, timeout=60), "no answer within 60 s"
        response = future.result()
        counts["answered"] += 1
        if response.success:
            counts["succeeded"] += 1
            assert not bad, f"a request that breaks {bad} was predicted: {response.message}\n{describe(r)}"
            kp, _ = rollout_arrays(response.rollout)
            assert kp.shape == (r.steps, K, 3) and np.isfinite(kp).all()
            poses = r.steps if r.include_poses else 0
            assert len(response.rollout.keypoints) == poses == len(response.rollout.spheres)
            assert all(len(p.poses) == K for p in response.rollout.keypoints)
            assert all(math.isfinite(q.position.x + q.position.y + q.position.z)
                       for p in response.rollout.keypoints for q in p.poses)  # fmt: skip
        else:
            counts["refused"] += 1
            assert response.message, "a refusal without a reason"
        assert node.poll() is None, "the node died"

    one_request()
    assert client.call(request()).success  # still serving
    print(f"\nfuzz: {counts['requests']} requests, {counts['answered']} answered, {counts['succeeded']} predicted, "
          f"{counts['refused']} refused with a reason")  # fmt: skip
    assert counts["answered"] == counts["requests"] >= REQUESTS
    assert counts["succeeded"] > 20 and counts["refused"] > 200  # both kinds were exercised


@pytest.mark.dds
@pytest.mark.slow
@pytest.mark.timeout(900)
def test_fuzzed_bad_topic_messages_publish_nothing(client, node, counts):
    good_kp, good_sp = clouds()

    @settings(max_examples=TOPIC_MESSAGES // 2, **SETTINGS)
    @given(st.data())
    def bad_action(data: st.DataObject) -> None:  # after good clouds
        counts["topic"] += 1
        client.keypoints_pub.publish(good_kp)
        client.spheres_pub.publish(good_sp)
        a = action()
        kind = data.draw(st.sampled_from(["time_step", "radius", "position", "short", "controlled", "frame", "stamp"]))
        if kind == "time_step":
            a.time_step = data.draw(BAD_TIME_STEP)
        elif kind == "radius":
            a.radius = data.draw(BAD_RADIUS)
        elif kind == "position":
            setattr(a.positions[data.draw(st.integers(0, 10))], data.draw(st.sampled_from("xyz")),
                    data.draw(BAD_COORDINATE))  # fmt: skip
        elif kind == "short":
            a.positions = a.positions[: data.draw(st.integers(0, 1))]
        elif kind == "controlled":
            a.controlled_object = data.draw(st.integers(1, 255))
        elif kind == "frame":
            a.header.frame_id = data.draw(st.text(max_size=8).filter(lambda f: f != "world"))
        else:
            a.header.stamp.sec = data.draw(st.integers(101, 2**31 - 1) | st.integers(-(2**31), 99))
        client.action_pub.publish(a)
        client.executor.spin_once(timeout_sec=0.005)

    @settings(max_examples=TOPIC_MESSAGES // 2, **SETTINGS)
    @given(st.data())
    def bad_clouds(data: st.DataObject) -> None:  # then a good action
        # Both clouds bad, so whenever the node takes an action, the latest clouds are bad.
        counts["topic"] += 1
        kp, sp = clouds()
        for cloud in (kp, sp):
            while not mutate_cloud(data, cloud):
                pass
        client.keypoints_pub.publish(kp)
        client.spheres_pub.publish(sp)
        client.action_pub.publish(action())
        client.executor.spin_once(timeout_sec=0.005)

    def one_message() -> None:
        bad_action()
        client.spin_until(lambda: False, timeout=1.0)
        kp, _ = clouds(nan=True)  # bad clouds replace the good ones before any good action is sent
        kp.width += 1
        client.keypoints_pub.publish(kp)
        client.spheres_pub.publish(kp)
        client.spin_until(lambda: False, timeout=1.0)
        bad_clouds()

    one_message()
    client.spin_until(lambda: False, timeout=3.0)  # let the last ones be predicted, were they wrongly taken
    assert not client.rollouts and not client.finals, "a rollout was published for bad input"
    assert node.poll() is None, "the node died"

    def good_round() -> bool:
        client.keypoints_pub.publish(good_kp)
        client.spheres_pub.publish(good_sp)
        client.action_pub.publish(action())
        return client.spin_until(lambda: bool(client.rollouts), timeout=1.0)

    assert client.spin_until(good_round, timeout=30), "no rollout for a good action after the fuzzing"
    print(f"\nfuzz: {counts['topic']} bad topic rounds, no rollout published for any; the node still predicts")
    assert counts["topic"] >= TOPIC_MESSAGES
