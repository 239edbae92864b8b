# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""
The predictor node's two services, as a mixin of the node.

``predict_rollout`` (one action) and ``predict_rollouts`` (N candidate
actions of one scene): each request is checked (lifecycle state, steps,
sizes, time steps), predicted through the node's ``_predict`` and always
answered, ``success`` false with the reason when it is refused or fails.
"""

from __future__ import annotations

import traceback
from collections.abc import Callable
from typing import Any

from bag_dynamics_msgs.srv import PredictRollout, PredictRollouts
from bag_dynamics_training.errors import BagDynamicsError

from bag_dynamics_predictor.limits import RequestError
from bag_dynamics_predictor.markers import rollout_markers
from bag_dynamics_predictor.rollout_adapter import MODE_NAMES, Clouds


class PredictionServices:
    """
    The service callbacks, and the report of an unforeseen failure.

    The node provides ``_predict``, ``_fresh_clouds``, ``_default_mode``,
    ``limits``, ``counters``, ``active``, ``markers_pub`` and ``pairs``.
    """

    # --- services --------------------------------------------------------------------------------
    def _on_request(self, request: PredictRollout.Request, response: PredictRollout.Response) -> Any:
        def predict() -> str:
            self.limits.action_sizes([len(request.action.positions)])
            mode, clouds = self._request_state(request, request.action.time_step)
            rollouts, kp, sp, radii = self._predict(
                clouds, [request.action], request.steps, mode, poses=request.include_poses
            )
            response.rollout = rollouts[0]
            if self.get_parameter("service_markers").value:
                self.markers_pub.publish(rollout_markers(response.rollout.header, kp[0], sp[0], radii, self.pairs))
            return f"predicted {request.steps} steps ({MODE_NAMES.get(mode, mode)})"

        return self._answer("request", response, predict)

    def _on_batch_request(self, request: PredictRollouts.Request, response: PredictRollouts.Response) -> Any:
        def predict() -> str:
            most = self.get_parameter("max_candidates").value
            if not 1 <= len(request.actions) <= most:
                raise RequestError(f"a request needs 1 .. {most} actions (max_candidates), got {len(request.actions)}")
            self.limits.action_sizes([len(a.positions) for a in request.actions], "request")
            time_steps = {a.time_step for a in request.actions}
            if len(time_steps) > 1:
                raise RequestError(f"candidate actions must share one time_step, got {sorted(time_steps)}")
            mode, clouds = self._request_state(request, request.actions[0].time_step)
            response.rollouts, _, _, _ = self._predict(
                clouds, request.actions, request.steps, mode, batch=True, poses=request.include_poses
            )
            self.counters.add("candidate_rollouts", len(response.rollouts))
            return (
                f"predicted {len(response.rollouts)} candidates x {request.steps} steps ({MODE_NAMES.get(mode, mode)})"
            )

        return self._answer("batch request", response, predict)

    def _internal_error(self, what: str, error: Exception) -> str:
        count = self.counters.add("internal_errors")
        self.get_logger().error(f"internal error on {what} ({count} so far): {error!r}\n{traceback.format_exc()}")
        return f"internal error: {error!r}"

    def _answer(self, what: str, response: Any, predict: Callable[[], str]) -> Any:
        """Fill ``response`` by ``predict``; a refusal or a failure is ``success`` false with the reason."""
        self.counters.add("requests")
        try:
            response.success, response.message = True, predict()
        except BagDynamicsError as error:
            self.counters.add("refused_requests")
            response.success, response.message = False, str(error)
        except Exception as error:  # never down
            response.success, response.message = False, self._internal_error(what, error)
        return response

    def _request_state(self, request: Any, time_step: float) -> tuple[int, Clouds]:
        """(mode, clouds) of a service request: its own clouds, or the latest received."""
        if not self.active:
            raise RequestError("the node is not active (lifecycle): activate it first")
        max_steps = self.get_parameter("max_steps").value
        if not 1 <= request.steps <= max_steps:
            raise RequestError(f"steps must be 1 .. {max_steps} (max_steps), got {request.steps}")
        mode = request.mode or self._default_mode()
        if request.keypoints.width * request.keypoints.height == 0:
            if request.previous_keypoints.width * request.previous_keypoints.height:
                raise RequestError("previous clouds were given without the current ones")
            return mode, self._fresh_clouds(time_step)
        return mode, (request.keypoints, request.spheres, request.previous_keypoints, request.previous_spheres)
