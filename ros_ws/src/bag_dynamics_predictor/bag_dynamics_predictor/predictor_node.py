"""``ros2 run bag_dynamics_predictor predictor_node``: predicted futures of a bag
and spheres under a planned action, as topics and as a rollout service.

Subscribes to the keypoint and sphere clouds and to actions; on each action,
if the latest clouds are fresh enough, predicts the rollout over the action's
planned positions and publishes it (``Rollout``, and the final step as plain
``PoseArray`` for RViz and Foxglove). The ``predict_rollout`` service does the
same for the clouds in the request, or the latest received when the request's
keypoint cloud is empty. A bundle with motion history also reads the state one
action time step earlier: the request's previous clouds, or of the clouds the
node keeps (the last ``HISTORY`` per topic), those whose header stamps are
nearest to one time step before the latest. Bad input is refused with a reason, never predicted
on, and never brings the node down.
"""

from __future__ import annotations

import sys
import time
from collections import deque

import rclpy
import torch
from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
from bag_dynamics_msgs.msg import Action, Rollout
from bag_dynamics_msgs.srv import PredictRollout
from bag_dynamics_training.errors import BagDynamicsError
from bag_dynamics_training.model.bundle import load_bundle
from bag_dynamics_training.model.predictor import MODES
from geometry_msgs.msg import PoseArray
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from sensor_msgs.msg import PointCloud2

from bag_dynamics_predictor.rollout_adapter import MODE_NAMES, RequestError, RolloutAdapter

PACKAGE = "bag_dynamics_predictor"
DEFAULT_BUNDLE = "bundles/task1"  # in the package's share/: the committed bundle
QOS_CHOICES = ("sensor_data", "reliable")
HISTORY = 64  # clouds kept per topic: a few seconds of a fast sensor
# The previous state must lie within this share of a time step of where it should.
HISTORY_TOLERANCE = 0.5


def stamp_seconds(msg: PointCloud2) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def default_bundle() -> str:
    try:
        return f"{get_package_share_directory(PACKAGE)}/{DEFAULT_BUNDLE}"
    except PackageNotFoundError:
        return ""


class PredictorNode(Node):
    def __init__(self) -> None:
        super().__init__("bag_dynamics_predictor")
        self._declare_parameters()
        bundle_path = self.get_parameter("bundle_path").value or default_bundle()
        device = self.get_parameter("device").value
        if device == "cuda" and not torch.cuda.is_available():
            raise BagDynamicsError("parameter device is 'cuda' but torch sees no CUDA device")
        threads = self.get_parameter("torch_threads").value
        if threads:
            torch.set_num_threads(threads)
        self.bundle = load_bundle(bundle_path, device)
        self.adapter = RolloutAdapter(self.bundle, device)
        self.get_logger().info(
            f"loaded bundle {bundle_path}: task {self.bundle.task_index} ({self.bundle.manifest['task']['stem']}), "
            f"{self.bundle.spec.num_keypoints} keypoints, mode {self.get_parameter('mode').value}"
        )
        self.add_on_set_parameters_callback(self._check_parameters)

        qos = (
            qos_profile_sensor_data if self.get_parameter("sensor_qos").value == "sensor_data" else QoSProfile(depth=10)
        )
        self._received: dict[str, deque[tuple[PointCloud2, float]]] = {
            "keypoints": deque(maxlen=HISTORY),
            "spheres": deque(maxlen=HISTORY),
        }
        self.bad_messages = 0
        self.create_subscription(PointCloud2, "/bag_dynamics/keypoints", self._on_keypoints, qos)
        self.create_subscription(PointCloud2, "/bag_dynamics/spheres", self._on_spheres, qos)
        self.create_subscription(Action, "/bag_dynamics/action", self._on_action, 10)
        self.rollout_pub = self.create_publisher(Rollout, "/bag_dynamics/rollout", 10)
        self.final_keypoints_pub = self.create_publisher(PoseArray, "/bag_dynamics/predicted_keypoints", 10)
        self.final_spheres_pub = self.create_publisher(PoseArray, "/bag_dynamics/predicted_spheres", 10)
        self.create_service(PredictRollout, "/bag_dynamics/predict_rollout", self._on_request)

    # --- parameters ------------------------------------------------------------------------------
    def _declare_parameters(self) -> None:
        def declare(name: str, value: object, description: str, **limits: object) -> None:
            self.declare_parameter(name, value, ParameterDescriptor(description=description, **limits))

        declare("bundle_path", "", "model bundle folder; empty: the installed committed bundle", read_only=True)
        declare("mode", "mixed-horizon", f"default rollout mode: {', '.join(MODES)}")
        declare("max_steps", 120, "largest rollout (steps) a request or action may ask for",
                integer_range=[IntegerRange(from_value=1, to_value=1000, step=1)])  # fmt: skip
        declare("max_input_age", 1.0, "seconds a received cloud stays usable for an action",
                floating_point_range=[FloatingPointRange(from_value=0.0, to_value=3600.0)])  # fmt: skip
        declare("frame_id", "", "frame the clouds and actions must be in; empty: any, outputs in the input frame")
        declare("sensor_qos", "sensor_data", f"QoS of the cloud subscriptions: {', '.join(QOS_CHOICES)}",
                read_only=True)  # fmt: skip
        # One thread: torch's pool stalls when another process holds a core (a 10-step rollout took 18 s
        # with 2 threads and 0.2-0.6 s with 1 on a busy 2-core machine); 0 leaves torch's default.
        declare("torch_threads", 1, "torch intra-op threads; 0: torch's default (all cores)", read_only=True,
                integer_range=[IntegerRange(from_value=0, to_value=256, step=1)])  # fmt: skip
        declare("device", "cpu", "torch device: cpu or cuda", read_only=True)
        for name, allowed in (("mode", tuple(MODES)), ("sensor_qos", QOS_CHOICES), ("device", ("cpu", "cuda"))):
            value = self.get_parameter(name).value
            if value not in allowed:
                raise BagDynamicsError(f"parameter {name} is {value!r}; allowed: {', '.join(allowed)}")

    def _check_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        for p in parameters:
            if p.name == "mode" and p.value not in MODES:
                return SetParametersResult(successful=False, reason=f"mode must be one of {', '.join(MODES)}")
        return SetParametersResult(successful=True)

    # --- topics ----------------------------------------------------------------------------------
    def _on_keypoints(self, msg: PointCloud2) -> None:
        self._received["keypoints"].append((msg, time.monotonic()))

    def _on_spheres(self, msg: PointCloud2) -> None:
        self._received["spheres"].append((msg, time.monotonic()))

    def _bad(self, what: str, error: Exception) -> None:
        self.bad_messages += 1
        self.get_logger().warn(f"ignored {what}: {error} ({self.bad_messages} bad so far)", throttle_duration_sec=5.0)

    def _on_action(self, action: Action) -> None:
        try:
            steps = min(len(action.positions) - 1, self.get_parameter("max_steps").value)
            if steps < 1:
                raise RequestError("an action needs at least 2 positions (now and one step later)")
            clouds = self._fresh_clouds(action.time_step)
            rollout = self._predict(*clouds, action, steps, MODES[self.get_parameter("mode").value])
        except BagDynamicsError as error:
            self._bad("action", error)
            return
        self.rollout_pub.publish(rollout)
        self.final_keypoints_pub.publish(rollout.keypoints[-1])
        self.final_spheres_pub.publish(rollout.spheres[-1])

    def _fresh_clouds(
        self, time_step: float
    ) -> tuple[PointCloud2, PointCloud2, PointCloud2 | None, PointCloud2 | None]:
        """(keypoints, spheres, previous keypoints, previous spheres): the
        latest clouds and, for a history bundle, those one time step before."""
        max_age = self.get_parameter("max_input_age").value
        now = time.monotonic()
        clouds: list[PointCloud2 | None] = []
        for name in ("keypoints", "spheres"):
            if not self._received[name]:
                raise RequestError(f"no {name} cloud received yet on /bag_dynamics/{name}")
            msg, received = self._received[name][-1]
            if now - received > max_age:
                raise RequestError(f"the latest {name} cloud is {now - received:.2f} s old (max_input_age {max_age})")
            clouds.append(msg)
        for name, latest in (("keypoints", clouds[0]), ("spheres", clouds[1])):
            clouds.append(self._previous(name, latest, time_step) if self.adapter.needs_history else None)
        return clouds[0], clouds[1], clouds[2], clouds[3]

    def _previous(self, name: str, latest: PointCloud2, time_step: float) -> PointCloud2:
        if not (time_step > 0 and time_step < 3600):
            raise RequestError(f"action time_step must be in (0, 3600) seconds, got {time_step}")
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
        try:
            mode = request.mode or MODES[self.get_parameter("mode").value]
            max_steps = self.get_parameter("max_steps").value
            if not 1 <= request.steps <= max_steps:
                raise RequestError(f"steps must be 1 .. {max_steps} (max_steps), got {request.steps}")
            if request.keypoints.width * request.keypoints.height == 0:
                if request.previous_keypoints.width * request.previous_keypoints.height:
                    raise RequestError("previous clouds were given without the current ones")
                clouds = self._fresh_clouds(request.action.time_step)
            else:
                clouds = (request.keypoints, request.spheres, request.previous_keypoints, request.previous_spheres)
            response.rollout = self._predict(*clouds, request.action, request.steps, mode)
        except BagDynamicsError as error:
            response.success, response.message = False, str(error)
            return response
        response.success = True
        response.message = f"predicted {request.steps} steps ({MODE_NAMES.get(mode, mode)})"
        return response

    # --- shared ----------------------------------------------------------------------------------
    def _predict(
        self,
        keypoints: PointCloud2,
        spheres: PointCloud2,
        previous_keypoints: PointCloud2 | None,
        previous_spheres: PointCloud2 | None,
        action: Action,
        steps: int,
        mode: int,
    ) -> Rollout:
        scene = self.adapter.scene(keypoints, spheres, previous_keypoints, previous_spheres)
        wanted = self.get_parameter("frame_id").value
        if wanted and scene.header.frame_id != wanted:
            raise RequestError(f"clouds are in frame '{scene.header.frame_id}', parameter frame_id is '{wanted}'")
        trajectory = self.adapter.trajectory(action, steps, scene.header.frame_id)
        kp, sp = self.adapter.predict(scene, trajectory, action.radius, steps, mode)
        return self.adapter.rollout_message(scene, kp, sp, mode, action.time_step)


def main(args: list[str] | None = None) -> None:
    rclpy.init(args=args)
    try:
        node = PredictorNode()
    except BagDynamicsError as error:
        rclpy.logging.get_logger("bag_dynamics_predictor").fatal(f"cannot start: {error}")
        rclpy.try_shutdown()
        sys.exit(1)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
