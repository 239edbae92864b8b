# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""
Predicted futures of a bag and spheres under a planned action, as topics and services.

``ros2 run bag_dynamics_predictor predictor_node``, or the launch file. A thin adapter: messages in, the
:class:`RolloutAdapter` (arrays, the bundle's predictor), messages out. The latest ``action`` on the latest fresh
clouds gives ``rollout``, its final step and markers; ``predict_rollout`` / ``predict_rollouts`` answer requests. A
managed node: transitions and signals cancel predictions in flight, which answer first; bad input is refused.
"""

from __future__ import annotations

import gc
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import rclpy
import torch
from bag_dynamics_msgs.msg import Action, Rollout
from bag_dynamics_msgs.srv import PredictRollout, PredictRollouts
from bag_dynamics_training.errors import BagDynamicsError
from bag_dynamics_training.memory import keep_freed_memory
from bag_dynamics_training.model.bundle import load_bundle
from bag_dynamics_training.model.predictor import MODES
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.qos import qos_profile_sensor_data
from rclpy.qos_overriding_options import QoSOverridingOptions
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import MarkerArray

from bag_dynamics_predictor.cloud_history import CloudHistory
from bag_dynamics_predictor.concurrency import BoundedCallbackGroup, Cancellation, Counters, LatestSlot
from bag_dynamics_predictor.diagnostics import DiagnosticsReport, Latencies
from bag_dynamics_predictor.frames import Tf2Frames
from bag_dynamics_predictor.installed import installed_bundle
from bag_dynamics_predictor.lost_messages import LostMessages
from bag_dynamics_predictor.markers import edges, rollout_markers
from bag_dynamics_predictor.node_main import starting
from bag_dynamics_predictor.parameters import AUTO, check_change, declare_parameters, limits_of
from bag_dynamics_predictor.rollout_adapter import MODE_NAMES, Clouds, RequestError, RolloutAdapter
from bag_dynamics_predictor.services import PredictionServices
from bag_dynamics_predictor.shutdown import StopSignals, spin_until_signal
from bag_dynamics_predictor.warm_up import warm_up

DRAIN_TIMEOUT = 10.0  # s a transition waits for cancelled predictions to answer (one chunk each)
DIAGNOSTICS_PERIOD = 1.0  # s
OVERRIDABLE = {"qos_overriding_options": QoSOverridingOptions.with_default_policies()}  # history, depth, reliability


class PredictorNode(PredictionServices, LifecycleNode):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("bag_dynamics_predictor", **kwargs)
        declare_parameters(self)
        self.workers = self.get_parameter("workers").value
        self.autostart = self.get_parameter("autostart").value
        self.limits = limits_of(self)
        self.adapter: RolloutAdapter | None = None
        self.active = False
        self.start_error = ""
        self.counters = Counters()
        self.cancellation = Cancellation()
        self.clouds = CloudHistory()
        self.latest_action: LatestSlot[Action] = LatestSlot()
        self.latencies = Latencies()
        self.lost = LostMessages()
        self.frames = Tf2Frames(self) if self.get_parameter("use_tf2").value else None  # raises without tf2_ros
        self._last_report = self.get_clock().now().nanoseconds
        self.report = DiagnosticsReport(f"{self.get_fully_qualified_name()}: rollouts",
                                        self.get_parameter("device").value)  # fmt: skip
        self._busy_groups: list[BoundedCallbackGroup] = []
        self._entities: list[tuple[Callable[[Any], Any], Any]] = []
        self.add_on_set_parameters_callback(check_change)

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
        self._release("the node is cleaning up (lifecycle)")
        self.get_logger().info("cleaned up: bundle released")
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release("the node is shutting down (lifecycle)")
        return super().on_shutdown(state)

    def _release(self, reason: str) -> None:
        """Cancel what is in flight, wait for its answers (responses sent), then destroy the entities."""
        self.active = False
        self.cancellation.cancel(reason)
        if not all(group.drain(DRAIN_TIMEOUT) for group in self._busy_groups):
            self.get_logger().error(f"{reason}: predictions still running after {DRAIN_TIMEOUT:.0f} s")
        self.cancellation.reset()
        for destroy, entity in self._entities:
            destroy(entity)
        self._entities, self._busy_groups = [], []
        self.adapter = None
        self.clouds.clear()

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
        qos = qos_profile_sensor_data if self.get_parameter("sensor_qos").value == "sensor_data" else 10  # a depth
        pub = self.create_lifecycle_publisher
        self.rollout_pub = pub(Rollout, "rollout", 10)
        self.final_keypoints_pub = pub(PoseArray, "predicted_keypoints", 10)
        self.final_spheres_pub = pub(PoseArray, "predicted_spheres", 10)
        self.markers_pub = pub(MarkerArray, "rollout_markers", 10)
        # Not a lifecycle publisher: diagnostics say what an inactive node refused, too.
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._action_ready = self.create_guard_condition(self._run_latest_action, callback_group=topic)

        def keep(name: str) -> Callable[[PointCloud2], None]:
            return lambda msg: self.clouds.keep(name, msg, self.get_clock().now().nanoseconds)

        def sub(kind: Any, name: str, lost: str, callback: Callable[[Any], None], depth: Any) -> Any:
            # Queue depths and reliability from qos_overrides.* parameters; losses from sequence numbers.
            counted = self.lost.counting(lost, callback, lambda: self.count_publishers(self.resolve_topic_name(name)))
            return self.create_subscription(kind, name, counted, depth, callback_group=intake, **OVERRIDABLE)

        self._entities = [
            (self.destroy_subscription, sub(PointCloud2, "keypoints", "lost_keypoints_clouds", keep("keypoints"), qos)),
            (self.destroy_subscription, sub(PointCloud2, "spheres", "lost_spheres_clouds", keep("spheres"), qos)),
            (self.destroy_subscription, sub(Action, "action", "lost_actions", self._on_action, 10)),
            (self.destroy_service,
             self.create_service(PredictRollout, "predict_rollout", self._on_request, callback_group=service)),
            (self.destroy_service,
             self.create_service(PredictRollouts, "predict_rollouts", self._on_batch_request, callback_group=service)),
            (self.destroy_timer, self.create_timer(DIAGNOSTICS_PERIOD, self._publish_diagnostics, intake)),
            (self.destroy_guard_condition, self._action_ready),
            (self.destroy_publisher, self.diagnostics_pub),
        ]  # fmt: skip
        managed = (self.rollout_pub, self.final_keypoints_pub, self.final_spheres_pub, self.markers_pub)
        self._entities += [(self.destroy_lifecycle_publisher, p) for p in managed]

    # --- topics ----------------------------------------------------------------------------------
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
            self.get_logger().warn(f"dropped an action: a newer one arrived before it was predicted ({dropped} "
                                   "dropped so far)", throttle_duration_sec=5.0)  # fmt: skip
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
            rollouts, kp, sp, radii = self._predict(self._fresh_clouds(action.time_step), [action], steps,
                                                    self._default_mode())  # fmt: skip
        except BagDynamicsError as error:
            self._bad("action", error)
            return
        except Exception as error:  # never down: an unforeseen failure is reported, not raised
            self._internal_error("action", error)
            return
        rollout = rollouts[0]
        self.counters.add("topic_rollouts")
        self.rollout_pub.publish(rollout)
        # Stamped with the input's stamp, like every header we publish: a stamp in the future makes RViz
        # extrapolate tf. The step times are in the Rollout's own PoseArrays.
        self.final_keypoints_pub.publish(PoseArray(header=rollout.header, poses=rollout.keypoints[-1].poses))
        self.final_spheres_pub.publish(PoseArray(header=rollout.header, poses=rollout.spheres[-1].poses))
        self.markers_pub.publish(rollout_markers(rollout.header, kp[0], sp[0], radii, self.pairs))

    def _fresh_clouds(self, time_step: float) -> Clouds:
        """Pick the latest clouds and, for a history bundle, those one time step before."""
        assert self.adapter is not None
        max_age, now = self.get_parameter("max_input_age").value, self.get_clock().now().nanoseconds
        kp, sp = (self.clouds.latest(n, now, max_age, self.resolve_topic_name(n)) for n in ("keypoints", "spheres"))
        if not self.adapter.needs_history:
            return kp, sp, None, None
        self.limits.time_step(time_step)  # before the stamp arithmetic (the adapter checks it again for every path)
        self.adapter.check_time_step(time_step)
        return kp, sp, self.clouds.previous("keypoints", kp, time_step), self.clouds.previous("spheres", sp, time_step)

    def _default_mode(self) -> int:
        value = self.get_parameter("mode").value
        return self.adapter.default_mode if value == AUTO else MODES[value]

    def _predict(
        self, clouds: Clouds, actions: list[Action], steps: int, mode: int, batch: bool = False,
        poses: bool = True,
    ) -> tuple[list[Rollout], np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
        adapter = self.adapter
        if adapter is None:
            raise RequestError("the node is not configured (lifecycle): no bundle loaded")
        started = time.perf_counter()
        out = adapter.predict_actions(clouds, actions, steps, mode, frame_id=self.get_parameter("frame_id").value,
                                      stamp_tolerance=self.get_parameter("stamp_tolerance").value, batch=batch,
                                      check=self.cancellation.check, into=self.frames and self.frames.into,
                                      poses=poses)  # fmt: skip
        self.latencies.add(time.perf_counter() - started)
        return out

    def _publish_diagnostics(self) -> None:
        now = self.get_clock().now()
        elapsed, self._last_report = 1e-9 * (now.nanoseconds - self._last_report), now.nanoseconds
        ages = {f"{name}_age_s": self.clouds.age(name, now.nanoseconds) for name in ("keypoints", "spheres")}
        counts = self.counters.snapshot() | self.clouds.received() | {"dropped_actions": self.latest_action.dropped}
        counts |= self.lost.counts()
        array = self.report.array(counts, elapsed, ages | self.latencies.report())
        array.header.stamp = now.to_msg()
        self.diagnostics_pub.publish(array)


def main(args: list[str] | None = None) -> None:
    # Our own SIGINT / SIGTERM handling: a signal first cancels the predictions in flight, which then
    # answer their callers ("cancelled: ...") while the executor still spins; rclpy's default handler
    # would shut the context down under them (a 64 x 120 call used to run on for 24 s, unanswered).
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    signals = StopSignals()  # from here a signal is recorded, so that one landing while the node starts is kept
    with starting("bag_dynamics_predictor"):  # a bad parameter or bundle: one line, status 1
        node = PredictorNode()
        signals.cancellation = node.cancellation
        threads = node.get_parameter("torch_threads").value
        if threads:  # process-wide, so here and not in the node
            torch.set_num_threads(threads)
        # Process-wide too: a batch's edge tensors reuse freed pages instead of faulting in new ones.
        keep_freed_memory()
        if node.autostart and not signals.stopping.is_set():
            node.start()
        # Process-wide as well: what start-up made (torch, rclpy, the model) stays out of the collector's full
        # passes, which otherwise scan it all again every few responses of thousands of Poses.
        gc.freeze()

    executor = MultiThreadedExecutor(num_threads=node.workers + 3)  # services, intake, topic, transitions
    executor.add_node(node)
    try:
        spin_until_signal(executor, signals, lambda: node.in_flight)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown(timeout_sec=0)
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
