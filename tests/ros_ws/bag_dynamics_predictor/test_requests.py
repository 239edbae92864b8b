"""Client requests from scene states: the previous clouds a time step earlier (or the current
ones again at rest), actions of plain floats, and a request the node's adapter accepts."""

from __future__ import annotations

import numpy as np
import pytest
from bag_dynamics_msgs.msg import Action
from bag_dynamics_msgs.srv import PredictRollout
from bag_dynamics_predictor.point_cloud import cloud_to_keypoints, cloud_to_spheres
from bag_dynamics_predictor.requests import action_message, previous_header, rollout_request, state_clouds
from bag_dynamics_predictor.rollout_adapter import RolloutAdapter
from bag_dynamics_training.model.bundle import load_bundle
from bag_dynamics_training.scene import SceneState
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Header
from support import SMALL_SPEC, make_bundle

K = SMALL_SPEC.num_keypoints


def _state(moving: bool) -> SceneState:
    rng = np.random.default_rng(3)
    kp = rng.uniform(-0.1, 0.1, (K, 3))
    sp = np.array([[0.2, 0.0, 0.03]])
    return SceneState(kp, np.zeros(K, bool), sp, [0.03], kp - (0.002 if moving else 0.0), sp - (0.001 if moving else 0))


def _header(sec: int = 5, nanosec: int = 50_000_000) -> Header:
    header = Header(frame_id="world")
    header.stamp.sec, header.stamp.nanosec = sec, nanosec
    return header


def test_previous_header_is_one_time_step_earlier_and_never_negative():
    earlier = previous_header(_header(5, 50_000_000), 0.1)
    assert (earlier.stamp.sec, earlier.stamp.nanosec, earlier.frame_id) == (4, 950_000_000, "world")
    assert (previous_header(_header(0, 0), 0.1).stamp.sec, previous_header(_header(0, 0), 0.1).stamp.nanosec) == (0, 0)


def test_a_moving_state_sends_its_previous_clouds_a_time_step_earlier():
    state = _state(moving=True)
    keypoints, spheres, previous_keypoints, previous_spheres = state_clouds(state, _header(), 0.1)
    np.testing.assert_array_equal(cloud_to_keypoints(keypoints).positions, state.keypoints)
    np.testing.assert_array_equal(cloud_to_keypoints(previous_keypoints).positions, state.previous_keypoints)
    np.testing.assert_array_equal(cloud_to_spheres(previous_spheres).positions, state.previous_spheres)
    np.testing.assert_array_equal(cloud_to_spheres(spheres).radii, state.sphere_radii)
    assert (previous_keypoints.header.stamp.sec, previous_keypoints.header.stamp.nanosec) == (4, 950_000_000)
    assert previous_spheres.header.stamp == previous_keypoints.header.stamp


def test_a_state_at_rest_sends_its_current_clouds_again():
    keypoints, spheres, previous_keypoints, previous_spheres = state_clouds(_state(moving=False), _header(), 0.1)
    assert previous_keypoints is keypoints and previous_spheres is spheres


def test_actions_carry_plain_floats_that_survive_serialisation():
    positions = np.array([[0.1, 0.2, 0.3], [0.1, 0.2, 0.25]], np.float32)
    action = action_message(positions, Action.CONTROLLED_LEFT_HANDLE, np.float32(0.0), np.float32(0.1), _header())
    back = deserialize_message(serialize_message(action), Action)
    got = np.array([[p.x, p.y, p.z] for p in back.positions])
    np.testing.assert_allclose(got, positions, atol=1e-7)
    assert back.time_step == pytest.approx(0.1) and back.controlled_object == Action.CONTROLLED_LEFT_HANDLE
    assert back.header.frame_id == "world"


@pytest.fixture(scope="module")
def adapter(tmp_path_factory):
    return RolloutAdapter(load_bundle(make_bundle(tmp_path_factory.mktemp("requests") / "b", history=True)))


@pytest.mark.parametrize("moving", [True, False])
def test_the_adapter_reads_back_the_state_of_a_request(adapter, moving):
    state = _state(moving)
    path = np.linspace([0.3, 0.0, 0.03], [0.2, 0.0, 0.03], 12)
    request = rollout_request(state, path, controlled_object=Action.CONTROLLED_SPHERE_EFFECTOR, radius=0.03,
                              time_step=adapter.bundle.time_step, header=_header(), steps=5, mode=3)  # fmt: skip
    assert (request.steps, request.mode, len(request.action.positions)) == (5, 3, 6)
    assert PredictRollout.Request.MODE_NODE_DEFAULT == 0
    scene = adapter.scene(request.keypoints, request.spheres, request.previous_keypoints, request.previous_spheres)
    for name in ("keypoints", "grasped", "spheres", "sphere_radii", "previous_keypoints", "previous_spheres"):
        np.testing.assert_array_equal(getattr(scene.state, name), getattr(state, name), err_msg=name)
    np.testing.assert_allclose(adapter.trajectory(request.action, 5, "world"), path[:6], atol=1e-7)
