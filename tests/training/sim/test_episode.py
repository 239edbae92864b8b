"""Trajectories: deterministic per (task, split, index, seed); failures are
detected from the simulation and re-sampled."""

import numpy as np
import pytest
from bag_dynamics_training.sim import episode as episode_module
from bag_dynamics_training.sim.episode import PhysicsError, Simulator
from bag_dynamics_training.sim.world import BagWorld, SceneSpec
from bag_dynamics_training.tasks import Action, task

from .conftest import FAST


def test_same_job_same_trajectory_and_others_differ(simulator):
    a, _ = simulator.trajectory(task(3), "train", 4, 7)
    b, _ = Simulator(FAST).trajectory(task(3), "train", 4, 7)
    np.testing.assert_array_equal(a.cloth, b.cloth)
    np.testing.assert_array_equal(a.rigid, b.rigid)
    assert a.name == "s3_soft_ballin_circle_f_ballnomove_noeffector_train_00004" and (a.seed, a.index) == (7, 4)
    c, _ = simulator.trajectory(task(3), "train", 5, 7)
    d, _ = simulator.trajectory(task(3), "valid", 4, 7)
    assert not np.array_equal(a.cloth, c.cloth) and not np.array_equal(a.cloth, d.cloth)


@pytest.mark.parametrize("index", [1, 3, 7, 9])
def test_every_action_moves_the_bag(simulator, index):
    t = task(index)
    trajectory, _ = simulator.trajectory(t, "test", 0, 0)
    spec = simulator.mesh.spec
    keypoints = trajectory.cloth[:, list(spec.keypoint_indices)]
    assert trajectory.cloth.shape == (FAST.frames, simulator.mesh.num_vertices, 3)
    assert np.linalg.norm(keypoints[-1] - keypoints[0], axis=1).max() > 0.005
    assert trajectory.rigid.shape[1] >= 1  # the sphere inside
    if t.action == Action.PUSHING:
        assert (
            trajectory.effector[0, 3] > 0
            and np.linalg.norm(trajectory.effector[-1, :3] - trajectory.effector[0, :3]) > 0.01
        )
        assert (trajectory.grasp_left_count == 8).all() and (trajectory.grasp_right_count == 8).all()
    else:
        assert (trajectory.effector == 0).all()
        hand = trajectory.cloth[:, trajectory.grasp_left[0, 5]]
        assert np.linalg.norm(hand[-1] - hand[0]) > 0.005  # the left handle is moved
    if t.action == Action.LIFTING:
        assert (trajectory.grasp_right_count == 0).all()
        assert hand[-1, 2] > hand[0, 2] + 0.02


def test_failures_are_detected(simulator):
    world = BagWorld(SceneSpec(simulator.mesh, episode_module.MATERIALS["soft"]))
    qpos, qvel = world.bag_state()
    qvel[:] = 50.0
    world.set_bag_state(qpos, qvel)
    with pytest.raises(PhysicsError, match="exploded"):
        simulator._check(world)
    world = BagWorld(SceneSpec(simulator.mesh, episode_module.MATERIALS["soft"]))
    qpos, qvel = world.bag_state()
    qpos[2::3] = -0.1  # slide joints are x, y, z per vertex: push every vertex under the table
    world.set_bag_state(qpos, np.zeros_like(qvel))
    with pytest.raises(PhysicsError, match="through the table"):
        simulator._check(world)


def test_failed_attempts_are_resampled(simulator, monkeypatch):
    real = Simulator._run
    attempts = []

    def flaky(self, t, rng):
        attempts.append(rng.bit_generator.state["state"]["state"])
        if len(attempts) < 3:
            raise PhysicsError("injected")
        return real(self, t, rng)

    monkeypatch.setattr(Simulator, "_run", flaky)
    _, failures = simulator.trajectory(task(2), "train", 0, 0)
    assert failures == 2 and len(set(attempts)) == 3  # each attempt draws from its own stream
    monkeypatch.setattr(Simulator, "_run", lambda self, t, rng: (_ for _ in ()).throw(PhysicsError("always")))
    with pytest.raises(PhysicsError, match="5 attempts all failed"):
        simulator.trajectory(task(2), "train", 1, 0)


@pytest.mark.parametrize("index", [1, 9])
def test_recording_starts_at_rest(simulator, index):
    trajectory, _ = simulator.trajectory(task(index), "train", 1, 0)
    speeds = np.linalg.norm(trajectory.cloth_velocity[0], axis=1)
    if trajectory.rigid_velocity.shape[1]:
        speeds = np.concatenate([speeds, np.linalg.norm(trajectory.rigid_velocity[0], axis=1)])
    assert speeds.mean() < FAST.rest_speed and speeds.max() < FAST.rest_peak_speed


def test_a_scene_that_does_not_come_to_rest_is_a_failure():
    import dataclasses

    restless = Simulator(dataclasses.replace(FAST, rest_speed=1e-9, rest_peak_speed=1e-9, max_rest_s=0.2))
    # The cached rest state before the action is what fails first; its cap is a multiple of max_rest_s.
    cap = episode_module.REST_STATE_CAP_FACTOR * 0.2
    with pytest.raises(PhysicsError, match=rf"did not come to rest within {cap} s \(mean speed"):
        restless._run(task(2), np.random.default_rng(0))


def test_a_released_soft_bag_with_a_sphere_reaches_its_rest_state():
    # At the default mesh this scene (task 5, the smallest inside sphere) stick-slips
    # for about 6.4 s: with a trajectory's max_rest_s as its cap every trajectory
    # that drew this radius failed, and task 5 could not be generated.
    simulator = Simulator()
    t = task(5)
    rest = simulator.rest_state(t, simulator.settings.inside_radii[0])
    world = BagWorld(SceneSpec(simulator.mesh, episode_module.MATERIALS[t.stiffness],
                               [simulator._inside_sphere(simulator.settings.inside_radii[0])],
                               physics=simulator.settings.physics))  # fmt: skip
    world.set_bag_state(rest.bag_qpos, rest.bag_qvel)
    world.set_sphere_state(0, rest.sphere_qpos, rest.sphere_qvel)
    world.release("right")
    mean, peak = world.speeds()
    assert mean < simulator.settings.rest_speed and peak < simulator.settings.rest_peak_speed


def test_pushes_are_aimed_at_the_bag_or_through_a_sphere_at_it(simulator):
    duration = 6.0
    shape = simulator.settings.shape
    for seed in range(60):
        rng = np.random.default_rng(seed)
        outside = simulator._spheres(task(2), rng)
        radius = 0.03
        origin, direction, speed, near_bag, towards_bag = simulator._aim_push(rng, outside, radius, duration)
        assert abs(np.linalg.norm(direction) - 1) < 1e-9 and direction[2] == 0
        assert near_bag <= towards_bag  # an effector near the bag always pushes towards it
        start = origin[:2]
        target = np.zeros(2)
        if not towards_bag:  # towards the sphere it starts beside: the one on its line, nearest ahead
            ahead = [np.array(sp.position[:2]) for sp in outside
                     if np.dot(np.array(sp.position[:2]) - start, direction[:2]) > 0]  # fmt: skip
            target = min(ahead, key=lambda p: np.linalg.norm(p - start))
            # ... and that sphere lies between the effector and the bag.
            assert np.linalg.norm(target) < np.linalg.norm(start)
        along = float(np.dot(target - start, direction[:2]))
        miss = np.linalg.norm(start + along * direction[:2] - target)
        assert along > 0 and miss < (0.05 if not towards_bag else shape.depth / 2)
        # Fast enough to reach the bag's far side of the footprint within the recording.
        assert speed * duration >= np.linalg.norm(start) - max(shape.depth, shape.width) / 2


def test_positions_synced_once_per_frame_record_what_syncing_every_substep_records(simulator, monkeypatch):
    """The recording syncs positions once per frame, not after every substep: the same trajectory, bit for bit."""
    once, _ = simulator.trajectory(task(1), "test", 2, 0)
    step = BagWorld.step
    monkeypatch.setattr(BagWorld, "step", lambda self, n=1, *, sync=True: step(self, n, sync=True))
    every, _ = simulator.trajectory(task(1), "test", 2, 0)
    np.testing.assert_array_equal(once.cloth, every.cloth)
    np.testing.assert_array_equal(once.rigid, every.rigid)
    np.testing.assert_array_equal(once.cloth_velocity, every.cloth_velocity)


def test_simulators_of_equal_settings_share_their_rest_states_and_nobody_can_change_them():
    import dataclasses

    first = Simulator(FAST).rest_state(task(1), FAST.inside_radii[0])
    assert Simulator(FAST).rest_state(task(1), FAST.inside_radii[0]) is first  # not settled again
    with pytest.raises(ValueError, match="read-only"):
        first.bag_qpos[0] = 1.0
    other = Simulator(dataclasses.replace(FAST, settle_s=FAST.settle_s + 0.1))
    assert other.rest_state(task(1), FAST.inside_radii[0]) is not first  # other settings, other states
