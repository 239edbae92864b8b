"""The adapter without a node: clouds -> a checked SceneState, the previous state's stamp and
shape rules of a history bundle, and predictions equal to the scripted predictor's."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from bag_dynamics_msgs.msg import Action
from bag_dynamics_predictor.limits import RequestError
from bag_dynamics_predictor.point_cloud import spheres_to_cloud
from bag_dynamics_predictor.requests import action_message, state_clouds
from bag_dynamics_predictor.rollout_adapter import RolloutAdapter, pose_array_points, rollout_arrays
from bag_dynamics_training.model.bundle import load_bundle
from bag_dynamics_training.scene import SceneState
from std_msgs.msg import Header
from support import SMALL_SPEC, make_bundle

K = SMALL_SPEC.num_keypoints
STEPS = 6


@pytest.fixture(scope="module")
def adapters(tmp_path_factory):
    folder = tmp_path_factory.mktemp("adapter")
    return {history: RolloutAdapter(load_bundle(make_bundle(folder / f"b{history}", history=history)))
            for history in (False, True)}  # fmt: skip


def _state() -> SceneState:
    rng = np.random.default_rng(11)
    kp = rng.uniform(-0.1, 0.1, (K, 3))
    sp = np.array([[0.2, 0.05, 0.03], [-0.2, 0.1, 0.04]])
    return SceneState(kp, np.zeros(K, bool), sp, [0.03, 0.04], kp - 0.003, sp + 0.001)


def _header() -> Header:
    header = Header(frame_id="world")
    header.stamp.sec = 7
    return header


def _path() -> np.ndarray:
    return np.linspace([0.3, 0.0, 0.03], [0.15, 0.0, 0.03], STEPS + 1)


def test_a_single_frame_bundle_ignores_the_previous_clouds(adapters):
    adapter = adapters[False]
    keypoints, spheres, _, _ = state_clouds(_state(), _header(), adapter.bundle.time_step)
    scene = adapter.scene(keypoints, spheres)
    assert scene.state.is_at_rest and scene.header.frame_id == "world"


def test_a_history_bundle_refuses_a_missing_or_mistimed_previous_state(adapters):
    adapter = adapters[True]
    step = adapter.bundle.time_step
    keypoints, spheres, previous_keypoints, previous_spheres = state_clouds(_state(), _header(), step)
    with pytest.raises(RequestError, match="this bundle uses motion history"):
        adapter.scene(keypoints, spheres)
    same_stamp = state_clouds(_state(), _header(), 0.0)  # moving, but the previous clouds carry the current stamp
    with pytest.raises(RequestError, match=r"stamped 0.000 s before the current one; it must be one time step"):
        adapter.scene(*same_stamp)
    later = state_clouds(_state(), _header(), -step)
    with pytest.raises(RequestError, match=r"stamped -0.100 s before the current one"):
        adapter.scene(*later)
    one_sphere = spheres_to_cloud(_state().previous_spheres[:1], _state().sphere_radii[:1], previous_keypoints.header)
    with pytest.raises(RequestError, match="previous sphere cloud has 1 spheres, the current one 2"):
        adapter.scene(keypoints, spheres, previous_keypoints, one_sphere)
    assert adapter.scene(keypoints, spheres, previous_keypoints, previous_spheres).state.num_spheres == 2


def test_predictions_equal_the_scripted_predictors(adapters):
    adapter = adapters[True]
    state = _state()
    scene = adapter.scene(*state_clouds(state, _header(), adapter.bundle.time_step))
    action = action_message(_path(), Action.CONTROLLED_SPHERE_EFFECTOR, 0.03, adapter.bundle.time_step, _header())
    trajectory = adapter.trajectory(action, STEPS, "world")[None]
    kp, sp = adapter.predict(scene, trajectory, np.array([0.03], np.float32), STEPS, 3)
    t = state.repeated(1)
    with torch.inference_mode():
        expected_kp, expected_sp = adapter.predictor.rollout(
            3, STEPS, t["keypoints"], t["grasped"], adapter.connectivity, t["spheres"], t["sphere_radii"],
            t["sphere_mask"], torch.from_numpy(trajectory), torch.tensor([0.03]), t["previous_keypoints"],
            t["previous_spheres"],
        )  # fmt: skip
    np.testing.assert_allclose(kp, expected_kp.numpy(), atol=1e-6)
    np.testing.assert_allclose(sp, expected_sp.numpy(), atol=1e-6)
    # The motion history reaches the models: the same scene at rest predicts otherwise.
    at_rest = SceneState.at_rest(state.keypoints, state.grasped, state.spheres, state.sphere_radii)
    rest = adapter.scene(*state_clouds(at_rest, _header(), adapter.bundle.time_step))
    rest_kp, _ = adapter.predict(rest, trajectory, np.array([0.03], np.float32), STEPS, 3)
    assert not np.allclose(rest_kp, kp, atol=1e-5)


def test_a_rollouts_flat_arrays_hold_its_poses_and_without_poses_it_holds_them_alone(adapters):
    adapter = adapters[True]
    state = _state()
    clouds = state_clouds(state, _header(), adapter.bundle.time_step)
    action = action_message(_path(), Action.CONTROLLED_SPHERE_EFFECTOR, 0.03, adapter.bundle.time_step, _header())
    (full,), kp, sp, _ = adapter.predict_actions(clouds, [action], STEPS, 3)
    (light,), light_kp, _, _ = adapter.predict_actions(clouds, [action], STEPS, 3, poses=False)
    assert (full.steps, full.num_keypoints, full.num_spheres) == (STEPS, K, 2)
    for rollout in (full, light):
        got_kp, got_sp = rollout_arrays(rollout)
        np.testing.assert_array_equal(got_kp, kp[0])  # float32 both ways: exact
        np.testing.assert_array_equal(got_sp, sp[0])
    np.testing.assert_array_equal(np.array([pose_array_points(a) for a in full.keypoints]), kp[0])
    assert len(full.keypoints) == len(full.spheres) == STEPS
    assert light.keypoints == [] and light.spheres == [] and light.header == full.header
    np.testing.assert_array_equal(light_kp, kp)


def test_rollout_arrays_refuses_arrays_of_another_size(adapters):
    adapter = adapters[True]
    clouds = state_clouds(_state(), _header(), adapter.bundle.time_step)
    action = action_message(_path(), Action.CONTROLLED_SPHERE_EFFECTOR, 0.03, adapter.bundle.time_step, _header())
    (rollout,), _, _, _ = adapter.predict_actions(clouds, [action], STEPS, 3, poses=False)
    rollout.sphere_positions = rollout.sphere_positions[:-1]
    with pytest.raises(RequestError, match=rf"Rollout.sphere_positions holds {STEPS * 2 * 3 - 1} values, steps x "
                                           rf"num_spheres x 3 = {STEPS} x 2 x 3 needs {STEPS * 6}"):  # fmt: skip
        rollout_arrays(rollout)
    rollout.sphere_positions, rollout.steps = [], STEPS + 1
    with pytest.raises(RequestError, match="Rollout.keypoint_positions holds"):
        rollout_arrays(rollout)


def test_an_action_of_another_time_step_or_object_is_refused(adapters):
    adapter = adapters[False]
    wrong_step = action_message(_path(), Action.CONTROLLED_SPHERE_EFFECTOR, 0.03, 0.2, _header())
    with pytest.raises(RequestError, match=r"action time_step is 0.2 s, the bundle's models predict steps of 0.1 s"):
        adapter.trajectory(wrong_step, STEPS, "world")
    handle = action_message(_path(), Action.CONTROLLED_LEFT_HANDLE, 0.0, 0.1, _header())
    with pytest.raises(RequestError, match="action controls object"):
        adapter.trajectory(handle, STEPS, "world")
    with pytest.raises(RequestError, match="a 6-step rollout needs 7 action positions, got 3"):
        adapter.trajectory(action_message(_path()[:3], Action.CONTROLLED_SPHERE_EFFECTOR, 0.03, 0.1), STEPS, "")


def test_clouds_are_predicted_in_the_bundles_frame_or_the_one_the_node_is_given(adapters):
    adapter = adapters[False]
    assert adapter.bundle.frame == "world"
    base = Header(frame_id="base_link")
    clouds = state_clouds(_state(), base, adapter.bundle.time_step)
    action = action_message(_path(), Action.CONTROLLED_SPHERE_EFFECTOR, 0.03, adapter.bundle.time_step, base)
    with pytest.raises(
        RequestError,
        match="clouds are in frame 'base_link': the bundle's models predict in its z-up "
        "frame 'world' \\(parameter frame_id names another z-up frame of yours\\)",
    ):
        adapter.predict_actions(clouds, [action], STEPS, 3)
    rollouts, kp, _, _ = adapter.predict_actions(clouds, [action], STEPS, 3, frame_id="base_link")
    assert rollouts[0].header.frame_id == "base_link" and kp.shape == (1, STEPS, K, 3)
    with pytest.raises(RequestError, match="clouds are in frame 'base_link': parameter frame_id is 'odom'"):
        adapter.predict_actions(clouds, [action], STEPS, 3, frame_id="odom")
