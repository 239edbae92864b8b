"""bag_dynamics_msgs: every generated type imports, and two processes exchange
each message and call the service over real DDS on an isolated domain."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from support import wait_for_line

PEER = Path(__file__).with_name("interface_peer.py")


def test_every_generated_type_imports():
    from bag_dynamics_msgs import msg, srv

    assert msg.Action.CONTROLLED_SPHERE_EFFECTOR == 0
    assert msg.Action.CONTROLLED_LEFT_HANDLE == 1
    assert msg.Action.CONTROLLED_RIGHT_HANDLE == 2
    assert {msg.Rollout.MODE_ONE_STAGE, msg.Rollout.MODE_TWO_STAGE, msg.Rollout.MODE_MIXED_HORIZON} == {
        1,
        2,
        3,
    }
    assert srv.PredictRollout.Request.MODE_NODE_DEFAULT == 0
    assert srv.PredictRollout.Request.MODE_MIXED_HORIZON == msg.Rollout.MODE_MIXED_HORIZON
    assert msg.Episode.SOURCE_PUBLISHED == 1
    # Every field the dataset reader takes from an Episode exists in the message.
    from bag_dynamics_training.bags.read import EPISODE_FIELDS

    assert set(EPISODE_FIELDS) <= set(msg.Episode.get_fields_and_field_types())
    assert srv.PredictRollout.Response.get_fields_and_field_types() == {
        "success": "boolean",
        "message": "string",
        "rollout": "bag_dynamics_msgs/Rollout",
    }
    assert srv.PredictRollouts.Response.get_fields_and_field_types() == {
        "success": "boolean",
        "message": "string",
        "rollouts": "sequence<bag_dynamics_msgs/Rollout>",
    }
    assert srv.PredictRollouts.Request.get_fields_and_field_types()["actions"] == "sequence<bag_dynamics_msgs/Action>"
    for request in (srv.PredictRollout.Request, srv.PredictRollouts.Request):
        assert request.get_fields_and_field_types()["include_poses"] == "boolean" and not request().include_poses
    fields = msg.Rollout.get_fields_and_field_types()
    assert {name: fields[name] for name in ("steps", "num_keypoints", "num_spheres", "keypoint_positions",
                                            "sphere_positions")} == {
        "steps": "uint32", "num_keypoints": "uint32", "num_spheres": "uint32",
        "keypoint_positions": "sequence<float>", "sphere_positions": "sequence<float>"}  # fmt: skip


def _action():
    from bag_dynamics_msgs.msg import Action
    from geometry_msgs.msg import Point

    action = Action(controlled_object=Action.CONTROLLED_SPHERE_EFFECTOR, radius=0.03, time_step=0.1)
    action.header.frame_id = "table"
    action.header.stamp.sec = 12
    action.positions = [Point(x=0.01 * k, y=-0.02 * k, z=0.05) for k in range(6)]
    return action


def _rollout():
    from bag_dynamics_msgs.msg import Rollout
    from geometry_msgs.msg import Pose, PoseArray

    rollout = Rollout(mode=Rollout.MODE_MIXED_HORIZON, time_step=0.1)
    rollout.header.frame_id = "table"
    for step in range(3):
        poses = PoseArray()
        poses.header.frame_id = "table"
        poses.poses = [Pose() for _ in range(31)]
        poses.poses[0].position.x = 0.1 * step
        rollout.keypoints.append(poses)
        rollout.spheres.append(PoseArray())
    rollout.steps, rollout.num_keypoints = 3, 31
    rollout.keypoint_positions = [0.1 * step if i == 0 else 0.0 for step in range(3) for i in range(31 * 3)]
    return rollout


def _episode():
    from bag_dynamics_msgs.msg import Episode

    episode = Episode(
        task_index=13,
        stiffness=Episode.STIFFNESS_STIFF,
        content=Episode.CONTENT_SPHERE_INSIDE,
        left_handle=Episode.HANDLE_MOVING,
        right_handle=Episode.HANDLE_FIXED,
        action=Episode.ACTION_CIRCLE,
        split=Episode.SPLIT_TEST,
        trajectory_index=42,
        source=Episode.SOURCE_GENERATED,
        seed=2**40 + 3,
        name="s13_test_42",
        num_frames=61,
        time_step=0.1,
    )
    episode.header.frame_id = "table"
    return episode


@pytest.fixture
def peer(processes, ros_domain):
    process = processes.python(PEER)
    wait_for_line(process, "interface_peer ready")
    return process


def _spin_until(node, executor, done, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while not done() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.1)


@pytest.mark.dds
@pytest.mark.parametrize(("name", "make"), [("action", _action), ("rollout", _rollout), ("episode", _episode)])
def test_message_crosses_processes(rclpy_context, peer, name, make):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    sent = make()
    received = []
    node = rclpy.create_node(f"interface_test_{name}", context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    try:
        publisher = node.create_publisher(type(sent), f"peer_in/{name}", 10)
        node.create_subscription(type(sent), f"peer_out/{name}", received.append, 10)
        # Publish until the echo arrives: discovery takes a moment on each side.
        deadline = time.monotonic() + 30
        while not received and time.monotonic() < deadline:
            publisher.publish(sent)
            _spin_until(node, executor, lambda: bool(received), timeout=0.5)
        assert received, f"no {name} echoed back by the peer process"
        assert received[0] == sent
    finally:
        executor.shutdown()
        node.destroy_node()


@pytest.mark.dds
def test_service_call_crosses_processes(rclpy_context, peer):
    import rclpy
    from bag_dynamics_msgs.msg import Rollout
    from bag_dynamics_msgs.srv import PredictRollout
    from bag_dynamics_predictor.point_cloud import keypoints_to_cloud, spheres_to_cloud
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import Header

    rng = np.random.default_rng(0)
    keypoints = rng.uniform(-0.2, 0.2, (31, 3)).astype(np.float32)
    grasped = np.zeros(31, dtype=bool)
    grasped[[3, 7]] = True
    spheres = np.array([[0.3, 0.0, 0.05]], dtype=np.float32)
    header = Header(frame_id="table")

    request = PredictRollout.Request(steps=4, mode=PredictRollout.Request.MODE_TWO_STAGE)
    request.keypoints = keypoints_to_cloud(keypoints, grasped, header)
    request.spheres = spheres_to_cloud(spheres, np.array([0.04]), header)
    request.action = _action()

    node = rclpy.create_node("interface_test_client", context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    try:
        client = node.create_client(PredictRollout, "predict_rollout")
        assert client.wait_for_service(timeout_sec=30), "predict_rollout not offered by the peer"
        future = client.call_async(request)
        _spin_until(node, executor, future.done)
        response = future.result()
    finally:
        executor.shutdown()
        node.destroy_node()

    assert response.success, response.message
    assert response.message == "4 steps"
    rollout = response.rollout
    assert rollout.mode == Rollout.MODE_TWO_STAGE
    assert rollout.header.frame_id == "table"
    assert len(rollout.keypoints) == len(rollout.spheres) == 4
    start = np.array([0.0, 0.0, 0.05])
    for step, poses in enumerate(rollout.keypoints, start=1):
        end = np.array([0.01 * step, -0.02 * step, 0.05])
        got = np.array([[p.position.x, p.position.y, p.position.z] for p in poses.poses])
        np.testing.assert_allclose(got, keypoints + (end - start), atol=1e-6)
    got_sphere = rollout.spheres[-1].poses[0].position
    assert (got_sphere.x, got_sphere.y) == pytest.approx((0.3, 0.0))
