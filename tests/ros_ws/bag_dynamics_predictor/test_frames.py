"""Inputs into the model's frame (the tf2 hook) without tf2: the transform's arithmetic, which
inputs are moved and at which stamps, and a prediction on moved inputs equal to one made in the
model frame."""

from __future__ import annotations

import math

import numpy as np
import pytest
from bag_dynamics_msgs.msg import Action
from bag_dynamics_predictor.frames import RigidTransform, into_frame
from bag_dynamics_predictor.limits import RequestError
from bag_dynamics_predictor.point_cloud import cloud_to_keypoints, cloud_to_spheres
from bag_dynamics_predictor.requests import action_message, state_clouds
from bag_dynamics_predictor.rollout_adapter import RolloutAdapter
from bag_dynamics_training.model.bundle import load_bundle
from bag_dynamics_training.scene import SceneState
from geometry_msgs.msg import Transform
from std_msgs.msg import Header
from support import SMALL_SPEC, make_bundle

K = SMALL_SPEC.num_keypoints
STEPS = 5
# The camera's pose in the world: 0.5 m up and 0.2 m along x, turned 90 degrees about z.
YAW = math.pi / 2


def camera_in_world(scale: float = 1.0) -> Transform:
    transform = Transform()
    transform.translation.x, transform.translation.z = 0.2, 0.5
    transform.rotation.w, transform.rotation.z = scale * math.cos(YAW / 2), scale * math.sin(YAW / 2)
    return transform


def world_to_camera(points: np.ndarray) -> np.ndarray:
    """The inverse of camera_in_world, written out: what a camera sees of world points."""
    p = np.asarray(points, np.float64) - [0.2, 0.0, 0.5]
    return np.stack([p[:, 1], -p[:, 0], p[:, 2]], axis=1)  # rotated by -90 degrees about z


def test_a_transform_message_maps_points_as_tf2_does():
    transform = RigidTransform.from_msg(camera_in_world())
    np.testing.assert_allclose(transform.apply(np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.1]])),
                               [[0.2, 1.0, 0.5], [-1.8, 0.0, 0.6]], atol=1e-6)  # fmt: skip
    np.testing.assert_allclose(transform.rotation @ transform.rotation.T, np.eye(3), atol=1e-12)
    # A quaternion off unit length (a float32 detour) is the same rotation; a zero one is none.
    np.testing.assert_allclose(RigidTransform.from_msg(camera_in_world(1.01)).rotation, transform.rotation, atol=1e-12)
    with pytest.raises(RequestError, match="is not a rotation quaternion"):
        RigidTransform.from_msg(camera_in_world(0.0))


def _state() -> SceneState:
    rng = np.random.default_rng(3)
    kp = rng.uniform(-0.1, 0.1, (K, 3)) + np.array([0.0, 0.0, 0.05])
    grasped = np.zeros(K, bool)
    grasped[2] = True
    sp = np.array([[0.25, 0.02, 0.03], [-0.2, 0.1, 0.04]])
    return SceneState(kp, grasped, sp, [0.03, 0.04], kp - 0.002, sp + 0.001)


def _in_camera(state: SceneState) -> SceneState:
    return SceneState(world_to_camera(state.keypoints), state.grasped, world_to_camera(state.spheres),
                      state.sphere_radii, world_to_camera(state.previous_keypoints),
                      world_to_camera(state.previous_spheres))  # fmt: skip


def test_inputs_in_other_frames_are_moved_at_their_own_stamps():
    state = _state()
    header = Header(frame_id="camera")
    header.stamp.sec = 12
    clouds = state_clouds(_in_camera(state), header, 0.1)
    path = np.linspace([0.3, 0.0, 0.03], [0.15, 0.0, 0.03], STEPS + 1)
    unstamped = action_message(world_to_camera(path), Action.CONTROLLED_SPHERE_EFFECTOR, 0.03, 0.1,
                               Header(frame_id="camera"))  # fmt: skip
    in_world = action_message(path, Action.CONTROLLED_SPHERE_EFFECTOR, 0.03, 0.1, Header(frame_id="world"))
    asked = []

    def lookup(source, stamp):
        asked.append((source, stamp.sec, stamp.nanosec))
        if source != "camera":
            raise RequestError(f"no transform from frame '{source}'")
        return RigidTransform.from_msg(camera_in_world())

    (kp, sp, pkp, psp), actions = into_frame(clouds, [unstamped, in_world], "world", lookup)
    assert {c.header.frame_id for c in (kp, sp, pkp, psp)} == {"world"}
    assert (kp.header.stamp.sec, pkp.header.stamp.sec, pkp.header.stamp.nanosec) == (12, 11, 900_000_000)
    keypoints, previous = cloud_to_keypoints(kp), cloud_to_keypoints(pkp)
    np.testing.assert_allclose(keypoints.positions, state.keypoints, atol=1e-6)
    np.testing.assert_array_equal(keypoints.grasped, state.grasped)  # flags and radii kept
    np.testing.assert_allclose(previous.positions, state.previous_keypoints, atol=1e-6)
    spheres = cloud_to_spheres(sp)
    np.testing.assert_allclose(spheres.positions, state.spheres, atol=1e-6)
    np.testing.assert_allclose(spheres.radii, state.sphere_radii)
    np.testing.assert_allclose(cloud_to_spheres(psp).positions, state.previous_spheres, atol=1e-6)
    # Each cloud at its stamp; the unstamped action at its clouds'; the action already in the world untouched.
    assert asked == [("camera", 12, 0), ("camera", 12, 0), ("camera", 11, 900_000_000), ("camera", 11, 900_000_000),
                     ("camera", 12, 0)]  # fmt: skip
    assert actions[1] is in_world and actions[0].header.frame_id == "world"
    moved = np.array([[p.x, p.y, p.z] for p in actions[0].positions])
    np.testing.assert_allclose(moved, path, atol=1e-6)
    assert (actions[0].radius, actions[0].time_step) == (0.03, 0.1)
    assert actions[0].controlled_object == Action.CONTROLLED_SPHERE_EFFECTOR
    # A frame tf2 cannot reach is refused with the lookup's reason.
    odom = action_message(path, Action.CONTROLLED_SPHERE_EFFECTOR, 0.03, 0.1, Header(frame_id="odom"))
    with pytest.raises(RequestError, match="no transform from frame 'odom'"):
        into_frame(clouds, [odom], "world", lookup)


def test_a_prediction_on_moved_inputs_is_the_model_frames(tmp_path):
    adapter = RolloutAdapter(load_bundle(make_bundle(tmp_path / "b", history=True)))
    state, time_step = _state(), adapter.bundle.time_step
    world, camera = Header(frame_id="world"), Header(frame_id="camera")
    world.stamp.sec = camera.stamp.sec = 4
    path = np.linspace([0.3, 0.0, 0.03], [0.15, 0.0, 0.03], STEPS + 1)
    action = action_message(path, Action.CONTROLLED_SPHERE_EFFECTOR, 0.03, time_step, world)
    _, kp, sp, _ = adapter.predict_actions(state_clouds(state, world, time_step), [action], STEPS, 3)
    seen = action_message(world_to_camera(path), Action.CONTROLLED_SPHERE_EFFECTOR, 0.03, time_step, camera)
    transform = RigidTransform.from_msg(camera_in_world())

    def into(clouds, actions, target):
        assert target == "world"  # the bundle's frame: no frame_id given
        return into_frame(clouds, actions, target, lambda source, stamp: transform)

    clouds = state_clouds(_in_camera(state), camera, time_step)
    with pytest.raises(RequestError, match="clouds are in frame 'camera'"):  # without the hook: refused
        adapter.predict_actions(clouds, [seen], STEPS, 3)
    rollouts, kp2, sp2, _ = adapter.predict_actions(clouds, [seen], STEPS, 3, into=into)
    assert rollouts[0].header.frame_id == "world"  # outputs in the model frame
    np.testing.assert_allclose(kp2, kp, atol=2e-5)
    np.testing.assert_allclose(sp2, sp, atol=2e-5)
    assert np.abs(kp[0, -1] - state.keypoints).max() > 1e-4  # the rollout moved something: the check means something
