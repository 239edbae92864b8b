# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""
The simulated bag world as a ROS 2 node: a planner's loop without a robot.

It runs one task's MuJoCo scene (``bag_dynamics_training.sim.live``) and
publishes what the predictor node subscribes to, every frame of the dataset's
time step (0.1 s of simulated time): the keypoint and sphere clouds, stamped
with the simulated time, and where the controlled object is (``controlled``,
PointStamped: the effector, or the left handle as the dataset takes it, what a
robot reports of its gripper), with the same stamp; that time it also
publishes on ``/clock`` (start the
other nodes with ``use_sim_time``). It takes the same ``Action`` messages the
predictor does and executes them on their own timeline: ``positions[k]`` is
where the controlled object is in the frame ``k`` time steps after the
action's stamp. An action stamped before the current frame, as a planner's is
by the time it arrives (stamped with the clouds it was planned from), is
followed from where its timeline is now, as a ROS trajectory controller drops
the points already past; an unstamped one starts at the current frame; one
whose last position is already past, or stamped after the next frame (another
clock's time), is refused. A new action replaces the
rest of the previous one (receding horizon); without one the object stays.
For a pushing task an action whose position now is away from the effector
places it there first (where the push starts). ``reset_world`` (ResetWorld)
sets up a seed's scene at rest.

Frames are computed as fast as the physics allows, but never faster than
real time: on the dataset's mesh one frame costs about 0.3 s of one core here,
so simulated time runs at about a third of real time.
"""

from __future__ import annotations

import numpy as np
from bag_dynamics_msgs.msg import Action
from bag_dynamics_msgs.srv import ResetWorld
from bag_dynamics_training.bags.read import stamp_ns
from bag_dynamics_training.errors import BagDynamicsError
from bag_dynamics_training.sim.bag_mesh import BagShape
from bag_dynamics_training.sim.episode import PhysicsError, SimSettings
from bag_dynamics_training.sim.live import LiveWorld
from bag_dynamics_training.tasks import TASKS, TIME_STEP, TIME_STEP_NS, Controlled
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, PointStamped
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Header

from bag_dynamics_predictor.node_main import run
from bag_dynamics_predictor.point_cloud import keypoints_to_cloud, spheres_to_cloud

CONTROLLED = {Controlled.SPHERE_EFFECTOR: Action.CONTROLLED_SPHERE_EFFECTOR,
              Controlled.LEFT_HANDLE: Action.CONTROLLED_LEFT_HANDLE}  # fmt: skip
# m: an action whose position now is further from the effector places it there first; a replan that continues
# the push is, on its timeline, where the effector is.
PLACE_DISTANCE = 0.02


def stamp(ticks: int) -> Time:
    """Return the simulated time of frame ``ticks`` since the node started."""
    nanoseconds = ticks * TIME_STEP_NS
    return Time(sec=nanoseconds // 1_000_000_000, nanosec=nanoseconds % 1_000_000_000)


def seconds(ticks: int) -> str:
    """Return frame ``ticks``'s time on the world's clock, for messages."""
    return f"{ticks * TIME_STEP_NS / 1e9:.1f} s"


class BagWorldNode(Node):
    """One task's simulated scene, published every frame, driven by Action messages."""

    def __init__(self) -> None:
        super().__init__("bag_world")
        task_index = self.declare_parameter("task", 1).value
        seed = self.declare_parameter("seed", 0).value
        spacing = self.declare_parameter("spacing", 0.0).value  # mesh resolution in m; 0: the dataset's
        self.frame_id = self.declare_parameter("frame_id", "world").value
        self.real_time = self.declare_parameter("real_time", True).value  # never faster than real time
        if task_index not in TASKS:
            raise ParameterException(f"task must be one of 1..{len(TASKS)}, got {task_index}", ["task"])
        if seed < 0 or spacing < 0:
            raise ParameterException(f"seed and spacing must be >= 0, got {seed} and {spacing}", ["seed", "spacing"])
        self.task = TASKS[task_index]
        self.get_logger().info(f"bag world of task {task_index}: settling the start scene of seed {seed}")
        settings = SimSettings(shape=BagShape(spacing=spacing)) if spacing else SimSettings()
        self.world = LiveWorld(self.task, settings, seed)
        self.ticks = 1  # frames published since the start: the clock (it never runs back)
        # The action being executed: the frame its positions[0] belongs to, and its positions (N, 3).
        self.plan: tuple[int, np.ndarray] | None = None
        self.failures = 0
        self.keypoints_pub = self.create_publisher(PointCloud2, "keypoints", 10)
        self.spheres_pub = self.create_publisher(PointCloud2, "spheres", 10)
        self.controlled_pub = self.create_publisher(PointStamped, "controlled", 10)
        self.clock_pub = self.create_publisher(Clock, "/clock", 10)
        self.create_subscription(Action, "action", self.on_action, 10)
        self.create_service(ResetWorld, "reset_world", self.on_reset)
        self.create_timer(TIME_STEP if self.real_time else 1e-3, self.on_tick)
        self.get_logger().info(f"bag world of task {task_index} ({self.task.stem()}), seed {seed}: publishing")
        self.publish()

    def publish(self) -> None:
        """Publish the clock and the current frame's clouds, stamped with the simulated time."""
        if not self.context.ok():  # a signal shut rclpy down while a frame was being computed
            return
        now = stamp(self.ticks)
        self.clock_pub.publish(Clock(clock=now))
        header = Header(stamp=now, frame_id=self.frame_id)
        frame = self.world.frame
        self.keypoints_pub.publish(keypoints_to_cloud(frame.keypoints, frame.grasped, header))
        self.spheres_pub.publish(spheres_to_cloud(frame.spheres, frame.sphere_radii, header))
        x, y, z = (float(v) for v in frame.controlled)  # float32 into float64 fields: convert first
        self.controlled_pub.publish(PointStamped(header=header, point=Point(x=x, y=y, z=z)))

    def on_tick(self) -> None:
        """Advance one frame towards the next commanded position and publish it."""
        target = self.target(self.ticks + 1)
        try:
            self.world.step(target)
        except PhysicsError as error:
            self.failures += 1
            self.get_logger().error(f"the simulation failed ({error}): reset to seed {self.world.seed}")
            self.world.reset(self.world.seed)
            self.plan = None
        self.ticks += 1
        self.publish()

    def target(self, ticks: int) -> np.ndarray | None:
        """
        Return where the action puts the controlled object in frame ``ticks``.

        None: where it is (no action, or the action has not started or has ended).
        """
        if self.plan is None:
            return None
        start, positions = self.plan
        k = ticks - start
        return positions[k] if 0 <= k < len(positions) else None

    def on_action(self, action: Action) -> None:
        """Check an action against the task and the time step; follow it from where its timeline is now."""
        positions = np.array([[p.x, p.y, p.z] for p in action.positions], np.float64).reshape(-1, 3)
        at = stamp_ns(action)
        start = round(at / TIME_STEP_NS) if at else self.ticks  # the frame of positions[0]; unstamped: this one
        problem = self.check(action, positions, start)
        if problem:
            self.get_logger().warning(f"action refused: {problem}")
            return
        positions = positions.astype(np.float32)
        now = positions[min(max(self.ticks - start, 0), len(positions) - 1)]
        if self.world.pushing and (
            not self.world.placed or np.linalg.norm(now - self.world.frame.controlled) > PLACE_DISTANCE
        ):
            self.world.place(now)
        self.plan = (start, positions)
        self.get_logger().debug(f"action accepted: {len(positions) - 1} steps from frame {start} ({self.ticks - start} "
                                f"past), {positions[0].tolist()} to {positions[-1].tolist()}")  # fmt: skip

    def check(self, action: Action, positions: np.ndarray, start: int) -> str:
        """
        Say what is wrong with an action, its positions parsed (N, 3), for this world ('' when nothing is).

        ``start``: the frame of its positions[0].
        """
        expected = CONTROLLED[self.task.controlled]
        if action.controlled_object != expected:
            return f"controlled_object is {action.controlled_object}, task {self.task.index} moves {expected}"
        if abs(action.time_step - TIME_STEP) > 1e-3 * TIME_STEP:
            return f"time_step is {action.time_step} s, the world steps {TIME_STEP} s"
        if action.header.frame_id not in ("", self.frame_id):
            return f"header.frame_id is {action.header.frame_id!r}, the world's is {self.frame_id!r}"
        if len(positions) < 2:
            return f"positions has {len(positions)} point(s): an action needs where it is and a next one"
        if not np.isfinite(positions).all() or np.abs(positions).max() > 3.0:
            return "positions must be finite and within 3 m of the world's origin"
        if start > self.ticks + 1:
            return (
                f"header.stamp is {seconds(start)}, after the world's next frame (it is at {seconds(self.ticks)}): "
                "stamp an action on the world's clock (sim time) with the clouds it was planned from, or leave it "
                "0 to start now"
            )
        if start + len(positions) - 1 <= self.ticks:
            return (
                f"its last position is for {seconds(start + len(positions) - 1)} (header.stamp plus "
                f"{len(positions) - 1} time steps), the world is at {seconds(self.ticks)}: nothing of it is left "
                "to execute"
            )
        return ""

    def on_reset(self, request: ResetWorld.Request, response: ResetWorld.Response) -> ResetWorld.Response:
        """Reset the world to the seed's scene at rest; answer with the first frame's stamp."""
        if request.seed < 0:
            response.success, response.message = False, f"seed must be >= 0, got {request.seed}"
            return response
        try:
            self.world.reset(int(request.seed))
        except BagDynamicsError as error:
            response.success, response.message = False, f"cannot set up seed {request.seed}: {error}"
            return response
        self.plan = None
        self.ticks += 1
        self.publish()
        response.success, response.message, response.stamp = True, f"seed {request.seed}", stamp(self.ticks)
        return response


def main(args: list[str] | None = None) -> None:
    """Run the bag world until SIGINT or shutdown."""
    run(BagWorldNode, "bag_world", args)


if __name__ == "__main__":
    main()
