# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""
Predicted futures of a bag and spheres under a planned action, as topics and a service.

``ros2 run bag_dynamics_predictor predictor_node``, or the launch file.

Subscribes to the keypoint and sphere clouds (``keypoints``, ``spheres``) and
to actions (``action``); for the latest action, if the latest clouds are fresh
enough, predicts the rollout over the action's planned positions and publishes
it (``rollout``, the final step as plain ``PoseArray`` on
``predicted_keypoints`` / ``predicted_spheres``, and the whole rollout as a
``MarkerArray`` on ``rollout_markers``). The ``predict_rollout`` service does
the same for the clouds in the request, or the latest received when the
request's keypoint cloud is empty; ``predict_rollouts`` predicts one scene
under N candidate actions as one batch (for a planner). All names are
relative: the launch file
puts them under ``/bag_dynamics``, ``-r __ns:=/robot1`` elsewhere.

A bundle with motion history also reads the state one action time step
earlier: the request's previous clouds, or of the clouds the node keeps (the
last ``HISTORY`` per topic), those whose header stamps are nearest to one
time step before the latest.

Concurrency: up to ``workers`` service requests are predicted in parallel,
beside one topic rollout; actions arriving while one is predicted replace each
other (the latest wins), and the drops are counted, logged and published on
``/diagnostics``. Lifecycle: a managed node (configure loads the bundle and
warms it up, activate starts predicting, deactivate stops, cleanup frees the
model); with ``autostart`` (the default) it configures and activates itself.
Bad input is refused with a reason, never predicted on, and never brings the
node down.
"""

from __future__ import annotations

import signal
import sys
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
import torch
from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
from bag_dynamics_msgs.msg import Action, Rollout
from bag_dynamics_msgs.srv import PredictRollout, PredictRollouts
from bag_dynamics_training.errors import BagDynamicsError
from bag_dynamics_training.model.bundle import load_bundle
from bag_dynamics_training.model.predictor import MODES
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, PoseArray
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Header
from visualization_msgs.msg import MarkerArray

from bag_dynamics_predictor.concurrency import BoundedCallbackGroup, Cancellation, Counters, LatestSlot
from bag_dynamics_predictor.limits import Limits
from bag_dynamics_predictor.markers import edges, rollout_markers
from bag_dynamics_predictor.point_cloud import keypoints_to_cloud, spheres_to_cloud
from bag_dynamics_predictor.rollout_adapter import MODE_NAMES, RequestError, RolloutAdapter

PACKAGE = "bag_dynamics_predictor"
BUNDLES = "bundles"  # in the package's share/: the committed bundles, bundles/task<N>
DEFAULT_TASK = 1
QOS_CHOICES = ("sensor_data", "reliable")
SPIN_PERIOD = 0.1  # s between looks at the stop flag
STOP_TIMEOUT = 1.5  # s a signal waits for cancelled predictions to answer (the bar: the node ends within 2 s)
DRAIN_TIMEOUT = 10.0  # s a transition waits for cancelled predictions to answer (one chunk each)
AUTO = "auto"  # the mode parameter's default: the bundle's served mode (chosen on its validation split)
MODE_CHOICES = (AUTO, *MODES)
HISTORY = 64  # clouds kept per topic: a few seconds of a fast sensor
# The previous state must lie within this share of a time step of where it should.
HISTORY_TOLERANCE = 0.5
WARM_UP_STEPS = 6  # one mixed-horizon anchor and the h=1 chain: every module runs
DIAGNOSTICS_PERIOD = 1.0  # s
# What /diagnostics reports, always all of them.
COUNTERS = ("actions", "topic_rollouts", "dropped_actions", "bad_messages", "requests", "refused_requests",
            "candidate_rollouts", "internal_errors")  # fmt: skip


def stamp_seconds(msg: PointCloud2 | Action) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def installed_bundles() -> dict[int, Path]:
    """Map each task index to its bundle folder installed with the package."""
    try:
        share = Path(get_package_share_directory(PACKAGE)) / BUNDLES
    except PackageNotFoundError:
        return {}
    found = {}
    for folder in share.glob("task*"):
        suffix = folder.name.removeprefix("task")
        if suffix.isdigit() and (folder / "manifest.json").is_file():
            found[int(suffix)] = folder
    return dict(sorted(found.items()))


def installed_bundle(task: int) -> Path:
    """Find the installed bundle of ``task``; refuse a task none is installed for, naming those that are."""
    bundles = installed_bundles()
    if task not in bundles:
        installed = ", ".join(map(str, bundles)) or "none"
        raise BagDynamicsError(
            f"parameter task is {task}: no bundle is installed for it (installed tasks: {installed}); "
            "set bundle_path to a bundle folder, or make one with bagdyn zoo"
        )
    return bundles[task]


class PredictorNode(LifecycleNode):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("bag_dynamics_predictor", **kwargs)
        self._declare_parameters()
        self.workers = self.get_parameter("workers").value
        self.autostart = self.get_parameter("autostart").value
        self.limits = Limits(**{name: self.get_parameter(name).value for name in LIMIT_NAMES})
        self.adapter: RolloutAdapter | None = None
        self.active = False
        self.start_error = ""
        self.counters = Counters()
        self.cancellation = Cancellation()
        self._busy_groups: list[BoundedCallbackGroup] = []
        self.latest_action: LatestSlot[Action] = LatestSlot()
        self._reported = {"dropped_actions": 0, "bad_messages": 0}
        self._received: dict[str, deque[tuple[PointCloud2, int]]] = {
            "keypoints": deque(maxlen=HISTORY),
            "spheres": deque(maxlen=HISTORY),
        }
        self._entities: list[tuple[Callable[[Any], Any], Any]] = []
        self.add_on_set_parameters_callback(self._check_parameters)

    # --- parameters ------------------------------------------------------------------------------
    def _declare_parameters(self) -> None:
        def declare(name: str, value: object, description: str, **limits: object) -> None:
            self.declare_parameter(name, value, ParameterDescriptor(description=description, **limits))

        def positive(name: str, value: float, description: str, top: float) -> None:
            declare(name, value, description, read_only=True,
                    floating_point_range=[FloatingPointRange(from_value=1e-6, to_value=top)])  # fmt: skip

        declare("task", DEFAULT_TASK, "task 1..20 whose installed bundle is loaded (when bundle_path is empty)",
                read_only=True, integer_range=[IntegerRange(from_value=1, to_value=20, step=1)])  # fmt: skip
        declare("bundle_path", "", "model bundle folder; empty: the installed bundle of parameter task", read_only=True)
        declare("mode", AUTO, f"default rollout mode: {', '.join(MODE_CHOICES)} (auto: the bundle's choice on "
                "its validation split)")  # fmt: skip
        declare("max_steps", 120, "largest rollout (steps) a request or action may ask for",
                integer_range=[IntegerRange(from_value=1, to_value=1000, step=1)])  # fmt: skip
        declare("max_candidates", 256, "most candidate actions a predict_rollouts request may carry",
                integer_range=[IntegerRange(from_value=1, to_value=4096, step=1)])  # fmt: skip
        declare("max_input_age", 1.0, "seconds (node clock) a received cloud stays usable for an action",
                floating_point_range=[FloatingPointRange(from_value=0.0, to_value=3600.0)])  # fmt: skip
        declare("stamp_tolerance", 0.5, "seconds an action's stamp may differ from its clouds' (stamp 0: now)",
                floating_point_range=[FloatingPointRange(from_value=0.0, to_value=3600.0)])  # fmt: skip
        declare("frame_id", "", "frame the clouds and actions must be in; empty: any, outputs in the input frame")
        declare("sensor_qos", "sensor_data", f"QoS of the cloud subscriptions: {', '.join(QOS_CHOICES)}",
                read_only=True)  # fmt: skip
        # One thread: torch's pool stalls when another process holds a core (a 10-step rollout took 18 s
        # with 2 threads and 0.2-0.6 s with 1 on a busy 2-core machine); 0 leaves torch's default.
        declare("torch_threads", 1, "torch intra-op threads per worker; 0: torch's default (all cores)",
                read_only=True, integer_range=[IntegerRange(from_value=0, to_value=256, step=1)])  # fmt: skip
        declare("workers", 2, "service requests predicted in parallel (beside one topic rollout)", read_only=True,
                integer_range=[IntegerRange(from_value=1, to_value=64, step=1)])  # fmt: skip
        declare("device", "cpu", "torch device: cpu or cuda", read_only=True)
        declare("autostart", True, "configure and activate at start; false: wait for a lifecycle manager",
                read_only=True)  # fmt: skip
        declare("service_markers", False, "also publish rollout_markers for service rollouts")
        defaults = Limits()
        positive("workspace_limit", defaults.workspace_limit, "largest |coordinate| (m) of any position", 1e6)
        positive("max_radius", defaults.max_radius, "largest sphere or action radius (m)", 1e3)
        declare("max_spheres", defaults.max_spheres, "most free spheres in a scene", read_only=True,
                integer_range=[IntegerRange(from_value=0, to_value=4096, step=1)])  # fmt: skip
        declare("max_action_positions", defaults.max_action_positions, "most positions one action may carry",
                read_only=True, integer_range=[IntegerRange(from_value=2, to_value=1_000_000, step=1)])  # fmt: skip
        declare("max_request_positions", defaults.max_request_positions,
                "most action positions of one request in all (candidates x positions)", read_only=True,
                integer_range=[IntegerRange(from_value=2, to_value=100_000_000, step=1)])  # fmt: skip
        positive("min_time_step", defaults.min_time_step, "smallest action time_step (s)", 3600.0)
        positive("max_time_step", defaults.max_time_step, "largest action time_step (s)", 3600.0)
        for name, allowed in (("mode", MODE_CHOICES), ("sensor_qos", QOS_CHOICES), ("device", ("cpu", "cuda"))):
            value = self.get_parameter(name).value
            if value not in allowed:
                raise BagDynamicsError(f"parameter {name} is {value!r}; allowed: {', '.join(allowed)}")

    def _check_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        for p in parameters:
            if p.name == "mode" and p.value not in MODE_CHOICES:
                return SetParametersResult(successful=False, reason=f"mode must be one of {', '.join(MODE_CHOICES)}")
        return SetParametersResult(successful=True)

    # --- lifecycle -------------------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        device = self.get_parameter("device").value
        try:
            bundle_path = self.get_parameter("bundle_path").value or installed_bundle(self.get_parameter("task").value)
            if device == "cuda" and not torch.cuda.is_available():
                raise BagDynamicsError("parameter device is 'cuda' but torch sees no CUDA device")
            adapter = RolloutAdapter(load_bundle(bundle_path, device), device, self.limits)
            took = warm_up(adapter)
        except BagDynamicsError as error:
            self.start_error = str(error)
            self.get_logger().error(f"configure failed: {error}")
            return TransitionCallbackReturn.FAILURE
        self.adapter = adapter
        self.pairs = edges(adapter.bundle.connectivity.cpu().numpy())
        self._create_entities()
        bundle = adapter.bundle
        self.get_logger().info(
            f"loaded bundle {bundle_path}: task {bundle.task_index} ({bundle.manifest['task']['stem']}), "
            f"{bundle.spec.num_keypoints} keypoints, mode {self.get_parameter('mode').value} "
            f"({MODE_NAMES[self._default_mode()]}), steps of {bundle.time_step:g} s, "
            f"{self.workers} workers, warmed up in {took:.2f} s"
        )
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = True
        self.get_logger().info("active: predicting")
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        self.get_logger().info("inactive: requests are refused, actions ignored")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        self._drain("the node is cleaning up (lifecycle)")
        self._destroy_entities()
        self.adapter = None
        for kept in self._received.values():
            kept.clear()
        self.get_logger().info("cleaned up: bundle released")
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        self._drain("the node is shutting down (lifecycle)")
        self._destroy_entities()
        self.adapter = None
        return super().on_shutdown(state)

    def _drain(self, reason: str, timeout: float = DRAIN_TIMEOUT) -> bool:
        """Stop the predictions in flight at their next chunk and wait until each
        was answered (its response sent): the services are destroyed only after."""
        self.cancellation.cancel(reason)
        drained = all(group.drain(timeout) for group in self._busy_groups)
        if not drained:
            self.get_logger().error(f"{reason}: predictions still running after {timeout:.0f} s")
        self.cancellation.reset()
        return drained

    def cancel_in_flight(self, reason: str) -> None:
        """Make every prediction in flight stop at its next chunk with ``cancelled: reason``."""
        self.cancellation.cancel(reason)

    @property
    def in_flight(self) -> int:
        return sum(group.active for group in self._busy_groups)

    def start(self) -> None:
        """Configure and activate (autostart); raises BagDynamicsError with the reason."""
        if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
            raise BagDynamicsError(self.start_error or "configure failed")
        if self.trigger_activate() != TransitionCallbackReturn.SUCCESS:
            raise BagDynamicsError("activate failed")

    def _create_entities(self) -> None:
        intake = MutuallyExclusiveCallbackGroup()  # clouds, actions, diagnostics: quick callbacks
        topic = BoundedCallbackGroup(1)  # one topic rollout at a time
        service = BoundedCallbackGroup(self.workers)
        self._busy_groups = [service, topic]  # what a lifecycle transition waits for
        qos = (
            qos_profile_sensor_data if self.get_parameter("sensor_qos").value == "sensor_data" else QoSProfile(depth=10)
        )
        sub = self.create_subscription
        pub = self.create_lifecycle_publisher
        self.rollout_pub = pub(Rollout, "rollout", 10)
        self.final_keypoints_pub = pub(PoseArray, "predicted_keypoints", 10)
        self.final_spheres_pub = pub(PoseArray, "predicted_spheres", 10)
        self.markers_pub = pub(MarkerArray, "rollout_markers", 10)
        # Not a lifecycle publisher: diagnostics say what an inactive node refused, too.
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._action_ready = self.create_guard_condition(self._run_latest_action, callback_group=topic)
        self._entities = [
            (self.destroy_subscription,
             sub(PointCloud2, "keypoints", lambda m: self._keep("keypoints", m), qos, callback_group=intake)),
            (self.destroy_subscription,
             sub(PointCloud2, "spheres", lambda m: self._keep("spheres", m), qos, callback_group=intake)),
            (self.destroy_subscription, sub(Action, "action", self._on_action, 10, callback_group=intake)),
            (self.destroy_service,
             self.create_service(PredictRollout, "predict_rollout", self._on_request, callback_group=service)),
            (self.destroy_service,
             self.create_service(PredictRollouts, "predict_rollouts", self._on_batch_request,
                                 callback_group=service)),
            (self.destroy_timer, self.create_timer(DIAGNOSTICS_PERIOD, self._publish_diagnostics, intake)),
            (self.destroy_guard_condition, self._action_ready),
            (self.destroy_publisher, self.diagnostics_pub),
        ]  # fmt: skip
        managed = (self.rollout_pub, self.final_keypoints_pub, self.final_spheres_pub, self.markers_pub)
        self._entities += [(self.destroy_lifecycle_publisher, p) for p in managed]

    def _destroy_entities(self) -> None:
        for destroy, entity in self._entities:
            destroy(entity)
        self._entities = []

    # --- topics ----------------------------------------------------------------------------------
    def _keep(self, name: str, msg: PointCloud2) -> None:
        self._received[name].append((msg, self.get_clock().now().nanoseconds))

    def _bad(self, what: str, error: Exception) -> None:
        count = self.counters.add("bad_messages")
        self.get_logger().warn(f"ignored {what}: {error} ({count} bad so far)", throttle_duration_sec=5.0)

    def _on_action(self, action: Action) -> None:
        self.counters.add("actions")
        if not self.active:
            self._bad("action", RequestError("the node is not active"))
            return
        if self.latest_action.put(action):
            dropped = self.latest_action.dropped
            self.get_logger().warn(
                f"dropped an action: a newer one arrived before it was predicted ({dropped} dropped so far)",
                throttle_duration_sec=5.0,
            )
        self._action_ready.trigger()

    def _run_latest_action(self) -> None:
        action = self.latest_action.take()
        if action is None or self.adapter is None:
            return
        try:
            self.limits.action_sizes([len(action.positions)])
            steps = min(len(action.positions) - 1, self.get_parameter("max_steps").value)
            if steps < 1:
                raise RequestError("an action needs at least 2 positions (now and one step later)")
            clouds = self._fresh_clouds(action.time_step)
            rollout, kp, sp, radii = self._predict_one(*clouds, action, steps, self._default_mode())
        except BagDynamicsError as error:
            self._bad("action", error)
            return
        except Exception as error:  # never down: an unforeseen failure is reported, not raised
            self._internal_error("action", error)
            return
        self.counters.add("topic_rollouts")
        self.rollout_pub.publish(rollout)
        # Stamped with the input's stamp, like every header we publish: a stamp in the future makes RViz
        # extrapolate tf. The step times are in the Rollout's own PoseArrays.
        self.final_keypoints_pub.publish(PoseArray(header=rollout.header, poses=rollout.keypoints[-1].poses))
        self.final_spheres_pub.publish(PoseArray(header=rollout.header, poses=rollout.spheres[-1].poses))
        self.markers_pub.publish(rollout_markers(rollout.header, kp, sp, radii, self.pairs))

    def _internal_error(self, what: str, error: Exception) -> str:
        count = self.counters.add("internal_errors")
        self.get_logger().error(f"internal error on {what} ({count} so far): {error!r}\n{traceback.format_exc()}")
        return f"internal error: {error!r}"

    def _fresh_clouds(
        self, time_step: float
    ) -> tuple[PointCloud2, PointCloud2, PointCloud2 | None, PointCloud2 | None]:
        """
        Pick the clouds an action is predicted on.

        (keypoints, spheres, previous keypoints, previous spheres): the latest
        clouds and, for a history bundle, those one time step before.
        """
        assert self.adapter is not None
        max_age = self.get_parameter("max_input_age").value
        now = self.get_clock().now().nanoseconds
        clouds: list[PointCloud2 | None] = []
        for name in ("keypoints", "spheres"):
            if not self._received[name]:
                raise RequestError(f"no {name} cloud received yet on {self.resolve_topic_name(name)}")
            msg, received = self._received[name][-1]
            age = 1e-9 * (now - received)
            if age > max_age:
                raise RequestError(f"the latest {name} cloud is {age:.2f} s old (max_input_age {max_age})")
            clouds.append(msg)
        for name, latest in (("keypoints", clouds[0]), ("spheres", clouds[1])):
            clouds.append(self._previous(name, latest, time_step) if self.adapter.needs_history else None)
        return clouds[0], clouds[1], clouds[2], clouds[3]

    def _default_mode(self) -> int:
        value = self.get_parameter("mode").value
        return self.adapter.default_mode if value == AUTO else MODES[value]

    def _previous(self, name: str, latest: PointCloud2, time_step: float) -> PointCloud2:
        self.limits.time_step(time_step)  # before the stamp arithmetic (the adapter checks it again for every path)
        self.adapter.check_time_step(time_step)
        wanted = stamp_seconds(latest) - time_step
        candidates = [msg for msg, _ in list(self._received[name])[:-1]]
        if not candidates:
            raise RequestError(f"this bundle uses motion history: only one {name} cloud received yet")
        best = min(candidates, key=lambda msg: abs(stamp_seconds(msg) - wanted))
        off = abs(stamp_seconds(best) - wanted)
        if off > HISTORY_TOLERANCE * time_step:
            raise RequestError(
                f"this bundle uses motion history: no {name} cloud stamped {time_step:.3f} s before the latest "
                f"(the nearest is {stamp_seconds(latest) - stamp_seconds(best):.3f} s before it)"
            )
        return best

    # --- service ---------------------------------------------------------------------------------
    def _on_request(
        self, request: PredictRollout.Request, response: PredictRollout.Response
    ) -> PredictRollout.Response:
        def predict() -> str:
            self.limits.action_sizes([len(request.action.positions)])
            mode, clouds = self._request_state(request, request.action.time_step)
            response.rollout, kp, sp, radii = self._predict_one(*clouds, request.action, request.steps, mode)
            if self.get_parameter("service_markers").value:
                self.markers_pub.publish(rollout_markers(response.rollout.header, kp, sp, radii, self.pairs))
            return f"predicted {request.steps} steps ({MODE_NAMES.get(mode, mode)})"

        return self._answer("request", response, predict)

    def _on_batch_request(
        self, request: PredictRollouts.Request, response: PredictRollouts.Response
    ) -> PredictRollouts.Response:
        def predict() -> str:
            most = self.get_parameter("max_candidates").value
            if not 1 <= len(request.actions) <= most:
                raise RequestError(f"a request needs 1 .. {most} actions (max_candidates), got {len(request.actions)}")
            self.limits.action_sizes([len(a.positions) for a in request.actions], "request")
            time_steps = {a.time_step for a in request.actions}
            if len(time_steps) > 1:
                raise RequestError(f"candidate actions must share one time_step, got {sorted(time_steps)}")
            mode, clouds = self._request_state(request, request.actions[0].time_step)
            response.rollouts, _, _, _ = self._predict(*clouds, request.actions, request.steps, mode, batch=True)
            self.counters.add("candidate_rollouts", len(response.rollouts))
            return (
                f"predicted {len(response.rollouts)} candidates x {request.steps} steps ({MODE_NAMES.get(mode, mode)})"
            )

        return self._answer("batch request", response, predict)

    def _answer(self, what: str, response: Any, predict: Callable[[], str]) -> Any:
        """
        Fill ``response`` by ``predict``, which returns the success message.

        A refusal or an unforeseen failure is an answer with ``success``
        false and the reason, never a crash.
        """
        self.counters.add("requests")
        try:
            message = predict()
        except BagDynamicsError as error:
            self.counters.add("refused_requests")
            response.success, response.message = False, str(error)
            return response
        except Exception as error:  # never down
            response.success, response.message = False, self._internal_error(what, error)
            return response
        response.success, response.message = True, message
        return response

    def _request_state(
        self, request: PredictRollout.Request | PredictRollouts.Request, time_step: float
    ) -> tuple[int, tuple[PointCloud2, PointCloud2, PointCloud2 | None, PointCloud2 | None]]:
        """(mode, clouds) of a service request: its own clouds, or the latest received."""
        if not self.active:
            raise RequestError("the node is not active (lifecycle): activate it first")
        mode = request.mode or self._default_mode()
        max_steps = self.get_parameter("max_steps").value
        if not 1 <= request.steps <= max_steps:
            raise RequestError(f"steps must be 1 .. {max_steps} (max_steps), got {request.steps}")
        if request.keypoints.width * request.keypoints.height == 0:
            if request.previous_keypoints.width * request.previous_keypoints.height:
                raise RequestError("previous clouds were given without the current ones")
            return mode, self._fresh_clouds(time_step)
        return mode, (request.keypoints, request.spheres, request.previous_keypoints, request.previous_spheres)

    # --- shared ----------------------------------------------------------------------------------
    def _predict_one(
        self,
        keypoints: PointCloud2,
        spheres: PointCloud2,
        previous_keypoints: PointCloud2 | None,
        previous_spheres: PointCloud2 | None,
        action: Action,
        steps: int,
        mode: int,
    ) -> tuple[Rollout, np.ndarray, np.ndarray, np.ndarray]:
        rollouts, kp, sp, radii = self._predict(keypoints, spheres, previous_keypoints, previous_spheres, [action],
                                                steps, mode, batch=False)  # fmt: skip
        return rollouts[0], kp[0], sp[0], radii

    def _predict(
        self,
        keypoints: PointCloud2,
        spheres: PointCloud2,
        previous_keypoints: PointCloud2 | None,
        previous_spheres: PointCloud2 | None,
        actions: list[Action],
        steps: int,
        mode: int,
        batch: bool,
    ) -> tuple[list[Rollout], np.ndarray, np.ndarray, np.ndarray]:
        """
        Predict one scene under N actions.

        Returns (rollouts, keypoints (N, T, K, 3), spheres (N, T, M, 3),
        radii (M,)); with ``batch``, refusals name the candidate
        (``actions[i]: ...``).
        """
        adapter = self.adapter
        if adapter is None:
            raise RequestError("the node is not configured (lifecycle): no bundle loaded")
        scene = adapter.scene(keypoints, spheres, previous_keypoints, previous_spheres)
        wanted = self.get_parameter("frame_id").value
        if wanted and scene.header.frame_id != wanted:
            raise RequestError(f"clouds are in frame '{scene.header.frame_id}', parameter frame_id is '{wanted}'")
        tolerance = self.get_parameter("stamp_tolerance").value
        trajectories = []
        for i, action in enumerate(actions):
            try:
                if (action.header.stamp.sec or action.header.stamp.nanosec) and abs(
                    stamp_seconds(action) - stamp_seconds(keypoints)
                ) > tolerance:
                    raise RequestError(
                        f"action is stamped {stamp_seconds(action):.3f} s, its clouds "
                        f"{stamp_seconds(keypoints):.3f} s: more than stamp_tolerance {tolerance} s apart"
                    )
                trajectories.append(adapter.trajectory(action, steps, scene.header.frame_id))
            except RequestError as error:
                if batch:
                    raise RequestError(f"actions[{i}]: {error}") from error
                raise
        radii = np.array([a.radius for a in actions], dtype=np.float32)
        kp, sp = adapter.predict(scene, np.stack(trajectories), radii, steps, mode, check=self.cancellation.check)
        rollouts = [adapter.rollout_message(scene, kp[i], sp[i], mode, a.time_step) for i, a in enumerate(actions)]
        return rollouts, kp, sp, scene.radii

    def _publish_diagnostics(self) -> None:
        counts = {name: 0 for name in COUNTERS} | self.counters.snapshot()
        counts["dropped_actions"] = self.latest_action.dropped
        new = {k: counts.get(k, 0) - v for k, v in self._reported.items()}
        self._reported = {k: counts.get(k, 0) for k in self._reported}
        level, message = DiagnosticStatus.OK, "predicting"
        if any(new.values()):
            level = DiagnosticStatus.WARN
            message = ", ".join(f"{n} new {k.replace('_', ' ')}" for k, n in new.items() if n)
        status = DiagnosticStatus(level=level, name=f"{self.get_fully_qualified_name()}: rollouts", message=message,
                                  hardware_id=self.get_parameter("device").value)  # fmt: skip
        status.values = [KeyValue(key=k, value=str(v)) for k, v in sorted(counts.items())]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self.diagnostics_pub.publish(array)


LIMIT_NAMES = ("workspace_limit", "max_radius", "max_spheres", "min_time_step", "max_time_step",
               "max_action_positions", "max_request_positions")  # fmt: skip


def warm_up(adapter: RolloutAdapter) -> float:
    """
    Run every mode twice on a small synthetic scene; return the seconds it took.

    TorchScript's profiling executor optimises on the second call.
    """
    k = adapter.num_keypoints
    header = Header(frame_id="warm_up")
    kp = np.stack([np.linspace(-0.1, 0.1, k), np.zeros(k), np.full(k, 0.05)], axis=1).astype(np.float32)
    keypoints = keypoints_to_cloud(kp, np.zeros(k, dtype=bool), header)
    spheres = spheres_to_cloud(np.array([[0.0, 0.1, 0.03]], dtype=np.float32), np.array([0.03], np.float32), header)
    scene = adapter.scene(keypoints, spheres, keypoints, spheres)
    action = Action(header=header, controlled_object=adapter.controlled, radius=0.03, time_step=0.1)
    action.positions = [Point(x=0.2 - 0.01 * t, y=0.0, z=0.03) for t in range(WARM_UP_STEPS + 1)]
    trajectory = adapter.trajectory(action, WARM_UP_STEPS, "warm_up")[None]
    radius = np.array([action.radius], np.float32)
    start = time.perf_counter()
    for _ in range(2):
        for mode in MODES.values():
            adapter.predict(scene, trajectory, radius, WARM_UP_STEPS, mode)
    return time.perf_counter() - start


def main(args: list[str] | None = None) -> None:
    # Our own SIGINT / SIGTERM handling: a signal first cancels the predictions in flight, which then
    # answer their callers ("cancelled: ...") while the executor still spins; rclpy's default handler
    # would shut the context down under them (a 64 x 120 call used to run on for 24 s, unanswered).
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stopping = threading.Event()
    try:
        node = PredictorNode()
        threads = node.get_parameter("torch_threads").value
        if threads:  # process-wide, so here and not in the node
            torch.set_num_threads(threads)
        if node.autostart:
            node.start()
    except (BagDynamicsError, ParameterException) as error:
        # A parameter out of its range or of the wrong type is refused like a bad bundle, in one line.
        rclpy.logging.get_logger("bag_dynamics_predictor").fatal(f"cannot start: {error}")
        rclpy.try_shutdown()
        sys.exit(1)

    def on_signal(signum: int, frame: object) -> None:
        node.cancel_in_flight(f"the node is stopping ({signal.Signals(signum).name})")
        stopping.set()

    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, on_signal)
    # Workers for the service, one thread for the quick callbacks, one for the topic rollout, one for
    # lifecycle transitions (which wait for the others' answers).
    executor = MultiThreadedExecutor(num_threads=node.workers + 3)
    executor.add_node(node)
    try:
        while rclpy.ok() and not stopping.is_set():
            executor.spin_once(timeout_sec=SPIN_PERIOD)
        # Let the cancelled predictions answer (each stops at its next chunk), then go.
        deadline = time.monotonic() + STOP_TIMEOUT
        while rclpy.ok() and node.in_flight and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=SPIN_PERIOD)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown(timeout_sec=0)
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
