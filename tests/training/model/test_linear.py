"""The linear baselines recover linear laws exactly, per keypoint, and roll out
with their own predictions fed back."""

import numpy as np
import pytest
from bag_dynamics_training.bags.read import EpisodeArrays
from bag_dynamics_training.errors import DatasetError
from bag_dynamics_training.model.linear import LinearBaselines, LinearDynamics, LinearFollow, dynamics_features

K = 5


def _law(rng: np.random.Generator) -> np.ndarray:
    """A per-keypoint map (K, 10, 3) with small gains (stable when fed back)."""
    maps = 0.2 * rng.standard_normal((K, 10, 3))
    maps[:, 9] *= 0.001  # constant drift, metres
    return maps


def _episode(rng: np.random.Generator, maps: np.ndarray, sphere_map: np.ndarray, frames: int = 12) -> EpisodeArrays:
    """An episode that obeys the linear law exactly, from a random start and controlled path."""
    controlled = np.cumsum(0.01 * rng.standard_normal((frames, 3)), axis=0)
    kp = np.zeros((frames, K, 3))
    sp = np.zeros((frames, 1, 3))
    kp[0] = kp[1] = 0.1 * rng.standard_normal((K, 3))
    sp[0] = sp[1] = 0.1 * rng.standard_normal((1, 3))
    for t in range(1, frames - 1):
        f = dynamics_features(kp[t], kp[t - 1], controlled[t], controlled[t + 1])
        kp[t + 1] = kp[t] + np.einsum("ki,kij->kj", f, maps)
        fs = dynamics_features(sp[t], sp[t - 1], controlled[t], controlled[t + 1])
        sp[t + 1] = sp[t] + fs @ sphere_map
    return EpisodeArrays(
        meta={"name": "law"},
        keypoints=kp.astype(np.float32),
        grasped=np.zeros((frames, K), bool),
        spheres=sp.astype(np.float32),
        sphere_radii=np.full((frames, 1), 0.03, np.float32),
        controlled=controlled.astype(np.float32),
        controlled_radius=1e-5,
        controlled_object=1,
    )


def test_linear_dynamics_recovers_a_per_keypoint_law_and_rolls_it_out():
    rng = np.random.default_rng(0)
    maps, sphere_map = _law(rng), _law(rng)[0]
    train = [_episode(rng, maps, sphere_map) for _ in range(6)]
    model = LinearDynamics.fit(train)
    # float32 episodes: the fit is as exact as their rounding allows.
    np.testing.assert_allclose(model.keypoint_maps[:, :9], maps[:, :9], atol=2e-3)
    np.testing.assert_allclose(model.sphere_map[:9], sphere_map[:9], atol=2e-3)
    test = _episode(rng, maps, sphere_map)
    kp, sp = model.rollout(test.keypoints[None, 1], test.spheres[None, 1], test.controlled[None, 1:], 10,
                           test.keypoints[None, 0], test.spheres[None, 0])  # fmt: skip
    np.testing.assert_allclose(kp[0], test.keypoints[2:], atol=1e-5)
    np.testing.assert_allclose(sp[0], test.spheres[2:], atol=1e-5)
    # The maps differ per keypoint: one shared map could not fit them.
    assert np.abs(model.keypoint_maps[0] - model.keypoint_maps[1]).max() > 0.05


def test_a_rollout_feeds_back_its_own_predictions():
    rng = np.random.default_rng(1)
    model = LinearDynamics(_law(rng), _law(rng)[0])
    kp0, sp0 = rng.standard_normal((2, K, 3)), rng.standard_normal((2, 1, 3))
    path = rng.standard_normal((2, 4, 3))
    kp, sp = model.rollout(kp0, sp0, path, 3)
    one, one_s = model.step(kp0, kp0, sp0, sp0, path[:, 0], path[:, 1])
    two, two_s = model.step(one, kp0, one_s, sp0, path[:, 1], path[:, 2])
    np.testing.assert_allclose(kp[:, 1], two, atol=1e-5)
    np.testing.assert_allclose(sp[:, 1], two_s, atol=1e-5)
    with pytest.raises(DatasetError, match="needs 5 trajectory points, got 4"):
        model.rollout(kp0, sp0, path, 4)


def test_linear_follow_recovers_each_keypoints_gain():
    rng = np.random.default_rng(2)
    gains = rng.standard_normal((K, 3, 3))
    episodes = []
    for _ in range(4):
        controlled = np.cumsum(0.01 * rng.standard_normal((10, 3)), axis=0).astype(np.float32)
        start = 0.1 * rng.standard_normal((K, 3))
        kp = start + np.einsum("ti,kij->tkj", controlled - controlled[0], gains)
        episodes.append(EpisodeArrays(meta={"name": "f"}, keypoints=kp.astype(np.float32),
                                      grasped=np.zeros((10, K), bool), spheres=np.zeros((10, 0, 3), np.float32),
                                      sphere_radii=np.zeros((10, 0), np.float32), controlled=controlled,
                                      controlled_radius=1e-5, controlled_object=1))  # fmt: skip
    model = LinearFollow.fit(episodes)
    np.testing.assert_allclose(model.keypoint_maps, gains, atol=1e-3)
    e = episodes[0]
    kp, sp = model.rollout(e.keypoints[None, 0], e.spheres[None, 0], e.controlled[None], 9)
    np.testing.assert_allclose(kp[0], e.keypoints[1:], atol=1e-5)
    assert sp.shape == (1, 9, 0, 3)


def test_round_trip_through_the_manifest_record_and_bad_records():
    rng = np.random.default_rng(3)
    maps, sphere_map = _law(rng), _law(rng)[0]
    fitted = LinearBaselines.fit([_episode(rng, maps, sphere_map) for _ in range(3)])
    back = LinearBaselines.from_dict(fitted.to_dict())
    np.testing.assert_array_equal(back.dynamics.keypoint_maps, fitted.dynamics.keypoint_maps)
    np.testing.assert_array_equal(back.follow.sphere_map, fitted.follow.sphere_map)
    with pytest.raises(DatasetError, match="needs 'linear-dynamics' and 'linear-follow'"):
        LinearBaselines.from_dict({"linear-dynamics": {}})
    record = fitted.to_dict()
    record["linear-dynamics"]["keypoint_maps"] = [[1.0, 2.0]]
    with pytest.raises(DatasetError, match=r"keypoint_maps has shape \(1, 2\), expected \(K, 10, 3\)"):
        LinearBaselines.from_dict(record)
    with pytest.raises(DatasetError, match="no training episodes"):
        LinearDynamics.fit([])
