"""The scene contract: SceneBatch and SceneState check their shapes at construction, SceneBatch's
tensors are the predictor's positional order, and SceneTensors passes through TorchScript."""

import dataclasses

import numpy as np
import pytest
import torch
from bag_dynamics_training.scene import SCENE_FIELDS, SceneBatch, SceneError, SceneState, SceneTensors

from .model.conftest import make_scene


def test_scene_batch_shapes_and_dtypes_are_checked():
    scene = make_scene(2, 1)
    with pytest.raises(SceneError, match=r"grasped has shape \(2, 3\), expected \(2, 4\)"):
        scene.replace(grasped=scene.grasped[:, :3])
    with pytest.raises(SceneError, match="sphere_mask has dtype torch.float32, expected torch.bool"):
        scene.replace(sphere_mask=scene.sphere_mask.float())
    with pytest.raises(SceneError, match=r"previous_spheres has shape \(2, 2, 3\), expected \(2, 1, 3\)"):
        scene.replace(previous_spheres=torch.zeros(2, 2, 3))
    with pytest.raises(SceneError, match=r"spheres has batch size 3, keypoints 2"):
        scene.replace(spheres=torch.zeros(3, 1, 3))
    asym = scene.connectivity.clone()
    asym[0, 2] = True
    with pytest.raises(SceneError, match="connectivity is not symmetric"):
        scene.replace(connectivity=asym)


def test_scene_batch_tensors_are_the_predictors_positional_order():
    assert tuple(f.name for f in dataclasses.fields(SceneBatch)) == SCENE_FIELDS == SceneTensors._fields
    scene = make_scene(3, 2)
    tensors = scene.tensors()
    assert isinstance(tensors, SceneTensors)
    for name in SCENE_FIELDS:
        assert getattr(tensors, name) is getattr(scene, name)
    assert SceneBatch(*tensors) == scene


class _Motion(torch.nn.Module):
    def forward(self, scene: SceneTensors) -> torch.Tensor:
        return scene.keypoints - scene.previous_keypoints + scene.action_end.unsqueeze(1)


def test_scene_tensors_pass_through_torchscript_by_name(tmp_path):
    scene = make_scene(2, 1)
    scripted = torch.jit.script(_Motion())
    torch.jit.save(scripted, str(tmp_path / "m.pt"))
    loaded = torch.jit.load(str(tmp_path / "m.pt"))
    expected = scene.keypoints - scene.previous_keypoints + scene.action_end.unsqueeze(1)
    torch.testing.assert_close(loaded(scene.tensors()), expected)


def _state(k=4, m=2, seed=0):
    rng = np.random.default_rng(seed)
    kp, sp = rng.normal(size=(k, 3)), rng.normal(size=(m, 3))
    return SceneState(kp, np.zeros(k, int), sp, np.full(m, 0.03), kp - 0.01, sp)


def test_scene_state_takes_float32_and_bool_arrays():
    state = _state()
    assert state.keypoints.dtype == np.float32 and state.previous_spheres.dtype == np.float32
    assert state.grasped.dtype == np.bool_ and state.sphere_radii.dtype == np.float32
    assert state.keypoints.flags.c_contiguous
    assert (state.num_keypoints, state.num_spheres) == (4, 2)


def test_scene_state_shapes_are_checked_and_named():
    s = _state()
    with pytest.raises(SceneError, match=r"SceneState.grasped has shape \(3,\), expected \(4,\) \(K=4, M=2\)"):
        SceneState(s.keypoints, s.grasped[:3], s.spheres, s.sphere_radii, s.previous_keypoints, s.previous_spheres)
    with pytest.raises(SceneError, match=r"SceneState.previous_spheres has shape \(1, 3\), expected \(2, 3\)"):
        SceneState(s.keypoints, s.grasped, s.spheres, s.sphere_radii, s.previous_keypoints, s.previous_spheres[:1])
    with pytest.raises(SceneError, match=r"SceneState.keypoints has shape \(4, 2\), expected \(K, 3\)"):
        SceneState(s.keypoints[:, :2], s.grasped, s.spheres, s.sphere_radii, s.previous_keypoints, s.spheres)
    with pytest.raises(SceneError, match=r"SceneState.spheres has shape \(6,\), expected \(M, 3\)"):
        SceneState(s.keypoints, s.grasped, s.spheres.ravel(), s.sphere_radii, s.previous_keypoints, s.spheres)


def test_a_scene_at_rest_is_its_own_previous_state():
    moving = _state()
    assert not moving.is_at_rest
    rest = SceneState.at_rest(moving.keypoints, moving.grasped, moving.spheres, moving.sphere_radii)
    assert rest.is_at_rest
    np.testing.assert_array_equal(rest.previous_keypoints, moving.keypoints)
    no_spheres = SceneState.at_rest(moving.keypoints, moving.grasped, np.zeros((0, 3)), np.zeros(0))
    assert no_spheres.is_at_rest and no_spheres.num_spheres == 0


def test_repeated_state_is_the_predictors_batch():
    state = _state()
    batch = state.repeated(3)
    assert set(batch) == {"keypoints", "grasped", "spheres", "sphere_radii", "sphere_mask", "previous_keypoints",
                          "previous_spheres"}  # fmt: skip
    assert batch["keypoints"].shape == (3, 4, 3) and batch["keypoints"].dtype == torch.float32
    assert batch["grasped"].dtype == torch.bool and batch["sphere_mask"].all() and batch["sphere_mask"].shape == (3, 2)
    for copy in batch["previous_keypoints"]:
        np.testing.assert_array_equal(copy.numpy(), state.previous_keypoints)
    batch["keypoints"][0, 0, 0] = 99.0  # copies, not views of the state
    assert state.keypoints[0, 0] != 99.0
