"""The frame-by-frame world against the simulator's own trajectories (real MuJoCo, coarse mesh)."""

import numpy as np
import pytest
from bag_dynamics_training.bags.convert import episode_frames
from bag_dynamics_training.errors import ConfigError
from bag_dynamics_training.sim.live import LiveWorld
from bag_dynamics_training.tasks import task

from .conftest import FAST


def test_stepping_a_push_frame_by_frame_reproduces_the_simulated_push():
    live = LiveWorld(task(1), FAST, seed=3)
    start = live.sim.pushing_start(task(1), 3)
    push = live.sim.sample_pushes(start, np.random.default_rng(0), 1)[0]
    simulated = episode_frames(task(1), live.sim.execute_push(start, push), live.spec)
    path = push.positions(FAST.frames - 1)
    live.place(path[0])
    frames = [live.frame] + [live.step(p) for p in path[1:]]
    keypoints = np.stack([f.keypoints for f in frames])
    np.testing.assert_allclose(keypoints, simulated.keypoints, atol=1e-4)
    np.testing.assert_allclose(np.stack([f.controlled for f in frames]), simulated.controlled, atol=1e-6)
    assert np.abs(keypoints[-1] - keypoints[0]).max() > 1e-3  # the push moved the bag: the comparison means something
    assert [f.index for f in frames] == list(range(FAST.frames))
    assert frames[-1].time == pytest.approx((FAST.frames - 1) * 0.1)


def test_a_handle_follows_commanded_displacements_and_the_bag_comes_along():
    live = LiveWorld(task(9), FAST, seed=1)  # lifting by the left handle
    first = live.frame
    for _ in range(5):
        live.step(live.frame.controlled + np.array([0.0, 0.0, 0.01], np.float32))
    np.testing.assert_allclose(live.frame.controlled - first.controlled, [0.0, 0.0, 0.05], atol=1e-3)
    assert (live.frame.keypoints - first.keypoints)[:, 2].mean() > 0.01
    held = live.frame.controlled.copy()
    live.step(None)  # no command: the hand stays (the handle it holds settles by under a millimetre)
    np.testing.assert_allclose(live.frame.controlled, held, atol=1e-3)


def test_a_seed_is_one_scene():
    a, b = LiveWorld(task(3), FAST, seed=5), LiveWorld(task(3), FAST, seed=5)
    np.testing.assert_array_equal(a.frame.keypoints, b.frame.keypoints)
    a.step(a.frame.controlled + 0.01)
    assert a.reset(5).index == 0
    np.testing.assert_array_equal(a.frame.keypoints, b.frame.keypoints)
    assert not np.array_equal(a.reset(6).spheres, b.frame.spheres) or not np.array_equal(
        a.frame.keypoints, b.frame.keypoints
    )


def test_worlds_of_equal_settings_share_the_settled_scene_and_step_alike():
    own = LiveWorld(task(3), FAST, seed=5)
    other = LiveWorld(task(3), FAST, seed=5)
    assert other.sim._rest is own.sim._rest  # the rest state was reused, not computed again
    for world in (own, other):
        for _ in range(3):
            world.step(world.frame.controlled + np.float32(0.005))
    np.testing.assert_array_equal(other.frame.keypoints, own.frame.keypoints)


def test_commands_that_do_not_fit_the_task_are_refused():
    pushing = LiveWorld(task(1), FAST, seed=0)
    with pytest.raises(ConfigError, match="the effector is parked"):
        pushing.step(np.zeros(3))
    pushing.step(None)  # waiting is always allowed
    with pytest.raises(ConfigError, match="only an effector is placed"):
        LiveWorld(task(3), FAST, seed=0).place(np.zeros(3))
