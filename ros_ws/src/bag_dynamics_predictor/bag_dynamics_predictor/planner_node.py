# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""
A receding-horizon planner over ROS 2: the predictor node's ``predict_rollouts`` in a loop.

It watches the keypoint and sphere clouds (``bag_world``'s, or a robot's
perception), and ``replan_every`` frames after the one it last planned from
(counted by the clouds' stamps: the world or a robot follows an action's
timeline from its stamp, so frames that came while it planned count) asks the predictor node for
``candidates`` rollouts of ``horizon`` steps, chooses the candidate whose
predicted final keypoints lie nearest the goal shape (mean distance, the
planning example's cost) and publishes it as the ``action`` the world or the
robot executes. What it plans follows the ``task`` (planner_actions.py): for
a pushing task, pushes of the sphere effector; for an opening task, openings
by the left handle, whose position it takes from ``controlled``
(PointStamped, stamped as the clouds: ``bag_world`` publishes it, a robot its
gripper's). The first decision samples actions as the dataset draws them
(pushes aimed from the spheres it sees); later ones continue the chosen action
from where it has brought the controlled object, the action itself among
them, so a replan never predicts worse than going on. With ``cem_iterations`` > 1 each decision
refines those candidates by the cross-entropy method
(:class:`~bag_dynamics_training.planning.cem.CemSearch`: one
``predict_rollouts`` call per iteration, the elites' Gaussian refitted in
between; a replan's start stays where the effector is). Each decision is
logged with its predicted cost, and published beside the goal for a viewer:
``planned_keypoints`` (the chosen rollout's predicted final keypoints) and
``goal_keypoints`` (PoseArrays stamped with the decision's clouds), to see
against the keypoints the world shows.
"""

from __future__ import annotations

import time

import numpy as np
from bag_dynamics_msgs.msg import Action
from bag_dynamics_msgs.srv import PredictRollouts
from bag_dynamics_training.bags.read import stamp_ns
from bag_dynamics_training.planning.cem import CemConfig, CemSearch
from bag_dynamics_training.tasks import TASKS, TIME_STEP, TIME_STEP_NS
from geometry_msgs.msg import PointStamped, PoseArray
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.task import Future
from sensor_msgs.msg import PointCloud2

from bag_dynamics_predictor.node_main import run
from bag_dynamics_predictor.planner_actions import Seen, choices_for
from bag_dynamics_predictor.point_cloud import cloud_to_keypoints, cloud_to_spheres
from bag_dynamics_predictor.requests import action_message
from bag_dynamics_predictor.rollout_adapter import RequestError, pose_array, rollout_arrays


class PlannerNode(Node):
    """Choose and publish actions towards a goal shape, replanning from what it sees."""

    def __init__(self) -> None:
        super().__init__("planner")
        goal_path = self.declare_parameter("goal_path", "").value  # .npy (K, 3): the goal keypoint shape
        task = self.declare_parameter("task", 1).value  # what to plan: a pushing task's pushes, an opening's openings
        self.candidates = self.declare_parameter("candidates", 16).value
        self.horizon = self.declare_parameter("horizon", 30).value  # steps of 0.1 s each candidate is predicted
        self.replan_every = self.declare_parameter("replan_every", 10).value  # frames between decisions
        self.radius = self.declare_parameter("effector_radius", 0.03).value
        self.rng = np.random.default_rng(self.declare_parameter("seed", 0).value)
        # Predicted rollouts per decision: candidates x cem_iterations (1: the candidates only).
        self.cem_iterations = self.declare_parameter("cem_iterations", 1).value
        # s of wall time: a call DDS lost (several in flight, or a fresh client's first) is asked again.
        self.call_timeout = self.declare_parameter("call_timeout", 30.0).value
        if self.candidates < 1 or self.horizon < 1 or self.replan_every < 1 or not self.radius > 0:
            raise ParameterException("candidates, horizon, replan_every and effector_radius must be > 0",
                                     ["candidates", "horizon", "replan_every", "effector_radius"])  # fmt: skip
        if task not in TASKS:
            raise ParameterException(f"task must be one of 1..{len(TASKS)}, got {task}", ["task"])
        try:
            self.choices = choices_for(task, self.radius)
        except ValueError as error:
            raise ParameterException(str(error), ["task"]) from error
        if not self.call_timeout > 0:
            raise ParameterException(f"call_timeout must be > 0 s, got {self.call_timeout}", ["call_timeout"])
        if self.cem_iterations < 1 or (self.cem_iterations > 1 and self.candidates < 3):
            raise ParameterException("cem_iterations must be >= 1, and CEM (> 1) needs candidates >= 3",
                                     ["cem_iterations", "candidates"])  # fmt: skip
        try:
            self.goal = np.load(goal_path).astype(np.float32)
        except (OSError, ValueError) as error:
            raise ParameterException(f"goal_path {goal_path!r} is not a readable .npy file ({error})",
                                     ["goal_path"]) from error  # fmt: skip
        if self.goal.ndim != 2 or self.goal.shape[1] != 3:
            raise ParameterException(f"goal_path {goal_path!r} holds shape {self.goal.shape}, expected (K, 3)",
                                     ["goal_path"])  # fmt: skip
        self.keypoints: list[PointCloud2] = []  # the last two, for the motion history
        self.spheres: list[PointCloud2] = []
        self.controlled: PointStamped | None = None  # the latest reported position of the controlled object
        self.current: object | None = None  # the action being executed (a Push or an Opening)
        self.like: object | None = None  # the decision's first candidate, which CEM's samples are made like
        self.started = 0  # ns: the stamp of the clouds the current action was planned from (its positions[0])
        self.pending: Future | None = None
        self.asked = 0.0  # time.monotonic() of the pending call
        self.unanswered = 0
        self.decisions = 0
        self.create_subscription(PointCloud2, "keypoints", self.on_keypoints, 10)
        self.create_subscription(PointCloud2, "spheres", self.on_spheres, 10)
        if self.choices.needs_controlled:
            self.create_subscription(PointStamped, "controlled", self.on_controlled, 10)
        self.actions = self.create_publisher(Action, "action", 10)
        self.planned_pub = self.create_publisher(PoseArray, "planned_keypoints", 10)
        self.goal_pub = self.create_publisher(PoseArray, "goal_keypoints", 10)
        # This decision's cheapest cost and its predicted final keypoints (K, 3).
        self.best_seen: tuple[float, np.ndarray | None] = (np.inf, None)
        self.client = self.create_client(PredictRollouts, "predict_rollouts")
        self.get_logger().info(f"planning {self.candidates} {self.choices.plural} x {self.horizon} steps every "
                               f"{self.replan_every} frames towards {goal_path}")  # fmt: skip

    @staticmethod
    def _keep(history: list[PointCloud2], cloud: PointCloud2) -> None:
        history.append(cloud)
        del history[:-2]

    def on_keypoints(self, cloud: PointCloud2) -> None:
        """Keep the frame; plan if its spheres are in (:meth:`maybe_plan`)."""
        self._keep(self.keypoints, cloud)
        self.maybe_plan()

    def _since(self) -> int:
        """Return the current action's time steps from its start to the latest frame, by the stamps."""
        return round((stamp_ns(self.keypoints[-1]) - self.started) / TIME_STEP_NS)

    def on_spheres(self, cloud: PointCloud2) -> None:
        self._keep(self.spheres, cloud)
        self.maybe_plan()

    def on_controlled(self, point: PointStamped) -> None:
        self.controlled = point
        self.maybe_plan()

    def maybe_plan(self) -> None:
        """Plan when a frame is in (clouds, and where needed the controlled object) and a replan is due."""
        if not (self.keypoints and self.spheres) or self.keypoints[-1].header.stamp != self.spheres[-1].header.stamp:
            return
        if self.choices.needs_controlled and (
            self.controlled is None or self.controlled.header.stamp != self.keypoints[-1].header.stamp
        ):
            return
        due = self.current is None or self._since() >= self.replan_every
        if self.pending is not None and time.monotonic() - self.asked > self.call_timeout:
            self.client.remove_pending_request(self.pending)
            self.pending, self.unanswered = None, self.unanswered + 1
            self.get_logger().warning(f"predict_rollouts did not answer in {self.call_timeout:g} s ({self.unanswered} "
                                      "unanswered so far): planning again from the latest clouds")  # fmt: skip
        if due and self.pending is None and self.client.service_is_ready():
            self.plan()

    def plan(self) -> None:
        """Start a decision from the current clouds: its candidates, then :meth:`ask`."""
        keypoints, spheres = self.keypoints[-1], self.spheres[-1]
        bag = cloud_to_keypoints(keypoints)
        at = self.controlled
        seen = Seen(bag.positions, bag.grasped, cloud_to_spheres(spheres),
                    None if at is None else np.array([at.point.x, at.point.y, at.point.z]))  # fmt: skip
        try:
            if self.current is None:
                actions, project = self.choices.first(self.rng, seen, self.candidates, self.horizon)
            else:
                # Past its last position the action holds it: the world (or robot) stops there.
                done = min(self._since(), self.horizon)
                actions, project = self.choices.continued(self.rng, self.current, done, seen, self.candidates,
                                                          self.horizon)  # fmt: skip
        except ValueError as error:  # a frame it cannot plan from (an opening without both handles seen)
            self.get_logger().warning(f"no plan from the clouds of {keypoints.header.stamp.sec} s: {error}",
                                      throttle_duration_sec=5.0)  # fmt: skip
            return
        self.like = actions[0]
        config = CemConfig(population=len(actions), elites=max(1, min(len(actions) - 1, len(actions) // 5)),
                           iterations=self.cem_iterations, min_std=self.choices.min_std,
                           seed=int(self.rng.integers(2**31)))  # fmt: skip
        first = np.stack([self.choices.parameters(a) for a in actions])
        self.search = CemSearch(first, config, project) if len(actions) > 1 else None
        # The previous frame, or this one again for a scene at rest.
        previous = (self.keypoints[-2] if len(self.keypoints) > 1 else keypoints,
                    self.spheres[-2] if len(self.spheres) > 1 else spheres)  # fmt: skip
        self.clouds = (keypoints, spheres, *previous)
        self.best_seen = (np.inf, None)
        self.ask(actions)

    def ask(self, actions: list) -> None:
        """Ask the predictor for every candidate's rollout; :meth:`on_rollouts` scores them."""
        keypoints, spheres, previous_keypoints, previous_spheres = self.clouds
        # No include_poses: the planner reads the flat arrays (16 x 30 steps of PoseArrays: some 15,000 Poses).
        request = PredictRollouts.Request(steps=self.horizon, mode=PredictRollouts.Request.MODE_NODE_DEFAULT)
        request.keypoints, request.spheres = keypoints, spheres
        request.previous_keypoints, request.previous_spheres = previous_keypoints, previous_spheres
        request.actions = [self.action(a, keypoints) for a in actions]
        self.pending, self.asked = self.client.call_async(request), time.monotonic()
        self.pending.add_done_callback(lambda future: self.on_rollouts(future, actions))

    def action(self, action: object, cloud: PointCloud2) -> Action:
        return action_message(action.positions(self.horizon), self.choices.controlled_object, self.choices.radius,
                              TIME_STEP, cloud.header)  # fmt: skip

    def on_rollouts(self, future: Future, actions: list) -> None:
        """Score the candidates; ask for the next CEM population, or publish the best push seen."""
        self.pending = None
        response = future.result()
        if response is None or not response.success:
            self.get_logger().warning(f"no plan: {getattr(response, 'message', 'no answer')}")
            return
        try:
            finals = [rollout_arrays(rollout)[0][-1] for rollout in response.rollouts]
        except RequestError as error:
            self.get_logger().error(f"no plan: {error}")
            return
        if any(final.shape != self.goal.shape for final in finals):
            self.get_logger().error(f"the goal has {len(self.goal)} keypoints, the predictions {len(finals[0])}")
            return
        costs = np.array([float(np.linalg.norm(final - self.goal, axis=1).mean()) for final in finals])
        cheapest = int(np.argmin(costs))  # the first of equals, as CEM keeps it
        if costs[cheapest] < self.best_seen[0]:
            self.best_seen = (float(costs[cheapest]), finals[cheapest])
        if self.search is None:  # one candidate: nothing to search
            best, cost, calls = actions[0], float(costs[0]), 1
        else:
            self.search.tell(costs)
            if not self.search.done:
                self.ask([self.choices.of(p, self.like) for p in self.search.population])
                return
            result = self.search.result
            best, cost, calls = self.choices.of(result.best, self.like), result.cost, result.calls
        header = self.clouds[0].header
        self.current, self.started = best, stamp_ns(self.clouds[0])
        self.actions.publish(self.action(best, self.clouds[0]))
        if self.best_seen[1] is not None:
            self.planned_pub.publish(pose_array(self.best_seen[1], header))
        self.goal_pub.publish(pose_array(self.goal, header))
        self.decisions += 1
        at = f"{header.stamp.sec}.{header.stamp.nanosec:09d}"
        self.get_logger().info(f"decision {self.decisions} (clouds of {at} s): the best of {calls} candidates "
                               f"({self.cem_iterations} iteration(s)), predicted cost {cost * 1000:.1f} mm (median "
                               f"of the last {len(costs)} {np.median(costs) * 1000:.1f} mm)")  # fmt: skip


def main(args: list[str] | None = None) -> None:
    """Run the planner until SIGINT or shutdown."""
    run(PlannerNode, "planner", args)


if __name__ == "__main__":
    main()
