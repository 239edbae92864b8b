# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""
A receding-horizon push planner over ROS 2: the predictor node's ``predict_rollouts`` in a loop.

It watches the keypoint and sphere clouds (``bag_world``'s, or a robot's
perception), and every ``replan_every`` frames asks the predictor node for
``candidates`` rollouts of ``horizon`` steps, chooses the candidate whose
predicted final keypoints lie nearest the goal shape (mean distance, the
planning example's cost) and publishes it as the ``action`` the world or the
robot executes. The first decision samples pushes aimed as the dataset's are
from the spheres it sees; later ones continue the chosen push from where it
has brought the effector, the push itself among them, so a replan never
predicts worse than going on. With ``cem_iterations`` > 1 each decision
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
from bag_dynamics_training.planning.cem import (
    CemConfig,
    CemSearch,
    feasible_pushes,
    push_of,
    push_parameters,
    pushes_from,
)
from bag_dynamics_training.sim.pushes import Push, aim_push, bag_footprint, continue_push
from bag_dynamics_training.tasks import TIME_STEP
from geometry_msgs.msg import PoseArray
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.task import Future
from sensor_msgs.msg import PointCloud2

from bag_dynamics_predictor.node_main import run
from bag_dynamics_predictor.point_cloud import cloud_to_keypoints, cloud_to_spheres
from bag_dynamics_predictor.requests import action_message
from bag_dynamics_predictor.rollout_adapter import pose_array, pose_array_points


class PlannerNode(Node):
    """Choose and publish pushes towards a goal shape, replanning from what it sees."""

    def __init__(self) -> None:
        super().__init__("push_planner")
        goal_path = self.declare_parameter("goal_path", "").value  # .npy (K, 3): the goal keypoint shape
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
        self.push: Push | None = None  # the push being executed
        self.since = 0  # frames since it started
        self.pending: Future | None = None
        self.asked = 0.0  # time.monotonic() of the pending call
        self.unanswered = 0
        self.decisions = 0
        self.create_subscription(PointCloud2, "keypoints", self.on_keypoints, 10)
        self.create_subscription(PointCloud2, "spheres", self.on_spheres, 10)
        self.actions = self.create_publisher(Action, "action", 10)
        self.planned_pub = self.create_publisher(PoseArray, "planned_keypoints", 10)
        self.goal_pub = self.create_publisher(PoseArray, "goal_keypoints", 10)
        self.best_seen: tuple[float, PoseArray | None] = (np.inf, None)  # this decision's cheapest prediction
        self.client = self.create_client(PredictRollouts, "predict_rollouts")
        self.get_logger().info(f"planning {self.candidates} pushes x {self.horizon} steps every "
                               f"{self.replan_every} frames towards {goal_path}")  # fmt: skip

    @staticmethod
    def _keep(history: list[PointCloud2], cloud: PointCloud2) -> None:
        history.append(cloud)
        del history[:-2]

    def on_keypoints(self, cloud: PointCloud2) -> None:
        """Count the frame; plan if its spheres are in (:meth:`maybe_plan`)."""
        self._keep(self.keypoints, cloud)
        self.since += 1
        self.maybe_plan()

    def on_spheres(self, cloud: PointCloud2) -> None:
        self._keep(self.spheres, cloud)
        self.maybe_plan()

    def maybe_plan(self) -> None:
        """Plan when a frame's two clouds are in, none is pending and the push is due for a replan."""
        if not (self.keypoints and self.spheres) or self.keypoints[-1].header.stamp != self.spheres[-1].header.stamp:
            return
        due = self.push is None or self.since >= self.replan_every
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
        if self.push is None:
            bag = cloud_to_keypoints(keypoints).positions
            outside = self.outside_spheres(bag, spheres)
            duration = self.horizon * TIME_STEP
            pushes = [aim_push(self.rng, outside, self.radius, duration) for _ in range(self.candidates)]
            project = feasible_pushes(bag, self.radius)
        else:
            pushes = continue_push(self.rng, self.push, self.since * TIME_STEP, self.candidates)
            project = pushes_from(pushes[0].origin[:2])
        self.height = float(pushes[0].origin[2])
        config = CemConfig(population=len(pushes), elites=max(1, min(len(pushes) - 1, len(pushes) // 5)),
                           iterations=self.cem_iterations, seed=int(self.rng.integers(2**31)))  # fmt: skip
        first = np.stack([push_parameters(p) for p in pushes])
        self.search = CemSearch(first, config, project) if len(pushes) > 1 else None
        # The previous frame, or this one again for a scene at rest.
        previous = (self.keypoints[-2] if len(self.keypoints) > 1 else keypoints,
                    self.spheres[-2] if len(self.spheres) > 1 else spheres)  # fmt: skip
        self.clouds = (keypoints, spheres, *previous)
        self.best_seen = (np.inf, None)
        self.ask(pushes)

    def ask(self, pushes: list[Push]) -> None:
        """Ask the predictor for every candidate's rollout; :meth:`on_rollouts` scores them."""
        keypoints, spheres, previous_keypoints, previous_spheres = self.clouds
        request = PredictRollouts.Request(steps=self.horizon, mode=PredictRollouts.Request.MODE_NODE_DEFAULT)
        request.keypoints, request.spheres = keypoints, spheres
        request.previous_keypoints, request.previous_spheres = previous_keypoints, previous_spheres
        request.actions = [self.action(p, keypoints) for p in pushes]
        self.pending, self.asked = self.client.call_async(request), time.monotonic()
        self.pending.add_done_callback(lambda future: self.on_rollouts(future, pushes))

    def action(self, push: Push, cloud: PointCloud2) -> Action:
        return action_message(push.positions(self.horizon), Action.CONTROLLED_SPHERE_EFFECTOR, self.radius, TIME_STEP,
                              cloud.header)  # fmt: skip

    def outside_spheres(self, keypoints: np.ndarray, spheres: PointCloud2) -> list[tuple[np.ndarray, float]]:
        """Return the spheres outside the bag's footprint (the one inside it cannot be pushed at)."""
        centre, reach = bag_footprint(keypoints)
        seen = cloud_to_spheres(spheres)
        return [(p[:2], float(r)) for p, r in zip(seen.positions, seen.radii, strict=True)
                if np.linalg.norm(p[:2] - centre) > reach]  # fmt: skip

    def on_rollouts(self, future: Future, pushes: list[Push]) -> None:
        """Score the candidates; ask for the next CEM population, or publish the best push seen."""
        self.pending = None
        response = future.result()
        if response is None or not response.success:
            self.get_logger().warning(f"no plan: {getattr(response, 'message', 'no answer')}")
            return
        finals = [pose_array_points(rollout.keypoints[-1]) for rollout in response.rollouts]
        if any(final.shape != self.goal.shape for final in finals):
            self.get_logger().error(f"the goal has {len(self.goal)} keypoints, the predictions {len(finals[0])}")
            return
        costs = np.array([float(np.linalg.norm(final - self.goal, axis=1).mean()) for final in finals])
        cheapest = int(np.argmin(costs))  # the first of equals, as CEM keeps it
        if costs[cheapest] < self.best_seen[0]:
            self.best_seen = (float(costs[cheapest]), response.rollouts[cheapest].keypoints[-1])
        if self.search is None:  # one candidate: nothing to search
            best, cost, calls = pushes[0], float(costs[0]), 1
        else:
            self.search.tell(costs)
            if not self.search.done:
                self.ask([push_of(p, self.height) for p in self.search.population])
                return
            result = self.search.result
            best, cost, calls = push_of(result.best, self.height), result.cost, result.calls
        self.push, self.since = best, 0
        header = self.clouds[0].header
        self.actions.publish(self.action(best, self.clouds[0]))
        if self.best_seen[1] is not None:
            self.planned_pub.publish(PoseArray(header=header, poses=self.best_seen[1].poses))
        self.goal_pub.publish(pose_array(self.goal, header))
        self.decisions += 1
        at = f"{header.stamp.sec}.{header.stamp.nanosec:09d}"
        self.get_logger().info(f"decision {self.decisions} (clouds of {at} s): the best of {calls} candidates "
                               f"({self.cem_iterations} iteration(s)), predicted cost {cost * 1000:.1f} mm (median "
                               f"of the last {len(costs)} {np.median(costs) * 1000:.1f} mm)")  # fmt: skip


def main(args: list[str] | None = None) -> None:
    """Run the planner until SIGINT or shutdown."""
    run(PlannerNode, "push_planner", args)


if __name__ == "__main__":
    main()
