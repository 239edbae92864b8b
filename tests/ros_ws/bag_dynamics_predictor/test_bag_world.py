"""The bag world node over real DDS with real MuJoCo (coarse mesh): clouds
every frame on the simulated clock, actions executed, seeded resets."""

from __future__ import annotations

import copy
import os
import signal
import time

import numpy as np
import pytest
from bag_dynamics_training.sim.bag_mesh import BagShape
from bag_dynamics_training.sim.episode import SimSettings, Simulator
from bag_dynamics_training.sim.live import LiveWorld
from bag_dynamics_training.tasks import task
from support import ROOT, wait_for_line

EXECUTABLE = ROOT / "ros_ws" / "install" / "bag_dynamics_predictor" / "lib" / "bag_dynamics_predictor" / "bag_world"
NAMESPACE = "/bag_world_test"
SPACING, SEED = 0.03, 3
PUSH_STEPS = 50


@pytest.fixture
def world(processes, ros_domain):
    process = processes.start([str(EXECUTABLE), "--ros-args", "-r", f"__ns:={NAMESPACE}", "-p", "task:=1",
                               "-p", f"spacing:={SPACING}", "-p", f"seed:={SEED}"])  # fmt: skip
    wait_for_line(process, "publishing", timeout=90)
    return process


class WorldClient:
    def __init__(self, context):
        import rclpy
        from bag_dynamics_msgs.msg import Action
        from bag_dynamics_msgs.srv import ResetWorld
        from geometry_msgs.msg import PointStamped
        from rclpy.executors import SingleThreadedExecutor
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import PointCloud2

        self.node = rclpy.create_node("bag_world_test_client", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.keypoints, self.spheres, self.clock, self.controlled = [], [], [], []
        subs = [self.node.create_subscription(PointCloud2, f"{NAMESPACE}/keypoints", self.keypoints.append, 50),
                self.node.create_subscription(PointCloud2, f"{NAMESPACE}/spheres", self.spheres.append, 50),
                self.node.create_subscription(Clock, "/clock", self.clock.append, 50),
                self.node.create_subscription(PointStamped, f"{NAMESPACE}/controlled", self.controlled.append,
                                              50)]  # fmt: skip
        self.actions = self.node.create_publisher(Action, f"{NAMESPACE}/action", 10)
        self.reset = self.node.create_client(ResetWorld, f"{NAMESPACE}/reset_world")
        assert self.reset.wait_for_service(timeout_sec=30), "reset_world is not offered"
        matched = self.spin_until(lambda: all(s.get_publisher_count() for s in subs)
                                  and self.actions.get_subscription_count())  # fmt: skip
        assert matched, "the world's topics did not match"

    def spin_until(self, done, timeout=30.0):
        deadline = time.monotonic() + timeout
        while not done() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)
        return done()

    def frames(self, count: int) -> list:
        """The next ``count`` keypoint clouds."""
        first = len(self.keypoints)
        assert self.spin_until(lambda: len(self.keypoints) >= first + count, timeout=60), "clouds stopped"
        return self.keypoints[first : first + count]

    def call_reset(self, seed: int):
        from bag_dynamics_msgs.srv import ResetWorld

        future = self.reset.call_async(ResetWorld.Request(seed=seed))
        assert self.spin_until(future.done, timeout=60), "no answer from reset_world"
        return future.result()

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()


@pytest.fixture
def client(world, rclpy_context):
    c = WorldClient(rclpy_context)
    yield c
    c.close()


def _seconds(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def _keypoints(cloud) -> np.ndarray:
    from bag_dynamics_predictor.point_cloud import cloud_to_keypoints

    return cloud_to_keypoints(cloud).positions


def _push_action():
    """A push aimed the way the dataset's are, from the world's own start scene."""
    from bag_dynamics_msgs.msg import Action
    from geometry_msgs.msg import Point

    sim = Simulator(SimSettings(shape=BagShape(spacing=SPACING)))
    start = sim.pushing_start(task(1), SEED)
    pushes = sim.sample_pushes(start, np.random.default_rng(0), 16)
    push = next(p for p in pushes if p.near_bag and p.towards_bag)  # straight at the bag
    action = Action(controlled_object=Action.CONTROLLED_SPHERE_EFFECTOR, radius=start.radius, time_step=0.1)
    action.positions = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in push.positions(PUSH_STEPS)]
    return action


def test_clouds_arrive_every_frame_on_the_simulated_clock(client):
    from bag_dynamics_predictor.point_cloud import cloud_to_spheres

    frames = client.frames(12)
    stamps = np.array([_seconds(f.header.stamp) for f in frames])
    np.testing.assert_allclose(np.diff(stamps), 0.1, atol=1e-9)  # one frame, one dataset step
    assert all(f.header.frame_id == "world" for f in frames)
    assert _keypoints(frames[-1]).shape == (31, 3)
    assert len(cloud_to_spheres(client.spheres[-1]).radii) >= 1
    assert client.spin_until(lambda: client.clock and _seconds(client.clock[-1].clock) >= stamps[-1])
    # Nothing commands the bag: it stays at rest.
    assert np.abs(_keypoints(frames[-1]) - _keypoints(frames[0])).max() < 2e-3


@pytest.fixture(scope="module")
def push_action():
    # Made before the client subscribes: seconds without spinning would leave it reading stale frames.
    return _push_action()


def test_a_push_moves_the_bag_and_a_reset_brings_the_seed_back(push_action, client, world):
    from bag_dynamics_msgs.msg import Action

    initial = _keypoints(client.frames(1)[0])
    wrong = copy.deepcopy(push_action)
    wrong.controlled_object = Action.CONTROLLED_LEFT_HANDLE
    client.actions.publish(wrong)
    wait_for_line(world, "action refused: controlled_object is 1, task 1 moves 0", timeout=30)
    client.actions.publish(push_action)
    client.spin_until(lambda: False, timeout=1.0)  # take what was queued before the push
    pushed = _keypoints(client.frames(PUSH_STEPS)[-1])
    assert np.abs(pushed - initial).max() > 0.02, "the push did not reach the bag"

    refused = client.call_reset(-1)
    assert not refused.success and "seed must be >= 0, got -1" in refused.message
    answer = client.call_reset(SEED)
    assert answer.success, answer.message
    assert client.spin_until(lambda: any(f.header.stamp == answer.stamp for f in client.keypoints), timeout=60)
    first = next(f for f in client.keypoints if f.header.stamp == answer.stamp)
    # The seed's scene at rest again, exactly as the simulator sets it up.
    expected = LiveWorld(task(1), SimSettings(shape=BagShape(spacing=SPACING)), SEED).frame.keypoints
    np.testing.assert_allclose(_keypoints(first), expected, atol=1e-6)
    assert _seconds(answer.stamp) > _seconds(client.keypoints[0].header.stamp)  # the clock never runs back


def _frame(stamp) -> int:
    return round(_seconds(stamp) / 0.1)


def test_an_action_runs_on_its_own_timeline_and_a_past_or_future_one_is_refused(push_action, client, world):
    from builtin_interfaces.msg import Time

    def stamped(action, frame: int):
        out = copy.deepcopy(action)
        out.header.stamp = Time(sec=frame // 10, nanosec=(frame % 10) * 100_000_000)
        return out

    latest = _frame(client.frames(8)[-1].header.stamp)  # the world is at this frame or later
    # Its last position (two steps after its stamp) is for a frame before the latest: nothing left to do.
    past = stamped(push_action, latest - 5)
    past.positions = past.positions[:3]
    client.actions.publish(past)
    wait_for_line(world, "nothing of it is left to execute", timeout=30)
    client.actions.publish(stamped(push_action, 10 * 1_700_000_000))  # wall-clock time: another clock's
    wait_for_line(world, "after the world's next frame", timeout=30)
    # Stamped three frames before the latest, as a planner's action is by the time it arrives: frame t shows
    # the effector at positions[t - start], not at positions[1] in the frame after the action came.
    client.spin_until(lambda: False, timeout=0.5)  # the frames queued while the world was logging
    latest = _frame(client.controlled[-1].header.stamp)
    start = latest - 3
    client.actions.publish(stamped(push_action, start))
    assert client.spin_until(lambda: _frame(client.controlled[-1].header.stamp) >= latest + 10, timeout=60)
    along = np.array([[p.x, p.y, p.z] for p in push_action.positions])
    # Half a second after it was sent the world has it (DDS takes milliseconds here, a frame 0.1 s or more).
    after = [(_frame(m.header.stamp), np.array([m.point.x, m.point.y, m.point.z])) for m in client.controlled]
    after = [(frame, position) for frame, position in after if frame >= latest + 5]
    assert len(after) >= 5, after
    for frame, position in after:
        assert frame - start < len(along), (frame, start)
        np.testing.assert_allclose(position, along[frame - start], atol=1e-6, err_msg=f"frame {frame}")


@pytest.mark.dds
@pytest.mark.parametrize("signum", ["SIGINT", "SIGTERM"])
def test_a_signal_while_the_scene_settles_ends_the_world_quietly(processes, ros_domain, signum):
    # With rclpy's own handler the signal shut the context down under the settling scene and the first
    # publisher made after it raised RCLError: a traceback and status 1.
    process = processes.start([str(EXECUTABLE), "--ros-args", "-r", f"__ns:={NAMESPACE}", "-p", "task:=1",
                               "-p", f"spacing:={SPACING}", "-p", f"seed:={SEED}"])  # fmt: skip
    wait_for_line(process, "settling the start scene", timeout=90)
    os.killpg(process.pid, getattr(signal, signum))
    output, _ = process.communicate(timeout=60)
    assert process.returncode == 0 and "Traceback" not in output, output
