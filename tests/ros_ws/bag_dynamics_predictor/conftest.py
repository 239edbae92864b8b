"""The predictor node's fixtures: a small untrained bundle, the installed
executable started with it, and a test-side client node."""

from __future__ import annotations

import time

import pytest
from support import ROOT, SMALL_SPEC, make_bundle, wait_for_line

__all__ = ["make_bundle"]

EXECUTABLE = (
    ROOT / "ros_ws" / "install" / "bag_dynamics_predictor" / "lib" / "bag_dynamics_predictor" / "predictor_node"
)
K = SMALL_SPEC.num_keypoints
SERVICE_NAMESPACE = "/bag_dynamics_services"


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    return make_bundle(tmp_path_factory.mktemp("bundle") / "b")


@pytest.fixture(scope="module")
def history_bundle(tmp_path_factory):
    return make_bundle(tmp_path_factory.mktemp("bundle") / "h", history=True)


def start_node(processes, *params: str, namespace: str = "/bag_dynamics", env: dict[str, str] | None = None):
    args = [str(EXECUTABLE), "--ros-args", "-r", f"__ns:={namespace}"]
    for p in params:
        args += ["-p", p]
    return processes.start(args, env=env)


@pytest.fixture
def node(processes, ros_domain, bundle):
    process = start_node(processes, f"bundle_path:={bundle}", "max_steps:=20", "max_input_age:=5.0")
    wait_for_line(process, "loaded bundle", timeout=60)
    return process


@pytest.fixture(scope="module")
def service_node(module_processes, ros_domain, bundle):
    """One node for the tests of a module that only call its services (no topics, no parameters)."""
    # A namespace of its own: the other tests' nodes run beside it under /bag_dynamics.
    process = start_node(module_processes, f"bundle_path:={bundle}", "max_steps:=20", "max_input_age:=5.0",
                         namespace=SERVICE_NAMESPACE)  # fmt: skip
    wait_for_line(process, "loaded bundle", timeout=60)
    return process


@pytest.fixture
def history_node(processes, ros_domain, history_bundle):
    process = start_node(processes, f"bundle_path:={history_bundle}", "max_steps:=20", "max_input_age:=5.0")
    wait_for_line(process, "loaded bundle", timeout=60)
    return process


class Client:
    """A test-side node: publishes clouds and actions, calls the service."""

    def __init__(self, context, namespace: str = "/bag_dynamics"):
        import rclpy
        from bag_dynamics_msgs.msg import Action, Rollout
        from bag_dynamics_msgs.srv import PredictRollout, PredictRollouts
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseArray
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import PointCloud2

        self.namespace = namespace
        self.node = rclpy.create_node("predictor_test_client", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.client = self.node.create_client(PredictRollout, f"{namespace}/predict_rollout")
        self.batch_client = self.node.create_client(PredictRollouts, f"{namespace}/predict_rollouts")
        self.keypoints_pub = self.node.create_publisher(PointCloud2, f"{namespace}/keypoints", 10)
        self.spheres_pub = self.node.create_publisher(PointCloud2, f"{namespace}/spheres", 10)
        self.action_pub = self.node.create_publisher(Action, f"{namespace}/action", 10)
        self.rollouts, self.finals = [], []
        self.received: dict[str, int] = {}  # the node's cloud counts in its latest /diagnostics report
        self.published = {"keypoints_clouds": 0, "spheres_clouds": 0}
        subs = [
            self.node.create_subscription(Rollout, f"{namespace}/rollout", self.rollouts.append, 10),
            self.node.create_subscription(PoseArray, f"{namespace}/predicted_keypoints", self.finals.append, 10),
        ]
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 10)
        assert self.client.wait_for_service(timeout_sec=30), "predict_rollout is not offered"
        assert self.batch_client.wait_for_service(timeout_sec=30), "predict_rollouts is not offered"
        # Matched both ways before a test publishes once: on a loaded machine discovery takes seconds.
        pubs = [self.keypoints_pub, self.spheres_pub, self.action_pub]
        assert self.spin_until(
            lambda: all(p.get_subscription_count() for p in pubs) and all(s.get_publisher_count() for s in subs)
        ), "the node's topics did not match"

    def _on_diagnostics(self, message) -> None:
        for status in message.status:
            values = {v.key: v.value for v in status.values}
            if "keypoints_clouds" in values and status.name.startswith(self.namespace.rstrip("/") + "/"):
                self.received = {k: int(values[k]) for k in self.published if k in values}

    def publish_clouds(self, keypoints, spheres, timeout=30.0) -> None:
        """Publish a keypoint and a sphere cloud and wait until the node reports both received
        (its /diagnostics counts), so that what the test sends next comes after them."""
        self.spheres_pub.publish(spheres)
        self.keypoints_pub.publish(keypoints)
        self.published["keypoints_clouds"] += 1
        self.published["spheres_clouds"] += 1
        assert self.spin_until(lambda: all(self.received.get(k, 0) >= n for k, n in self.published.items()),
                               timeout), f"the node reported {self.received}, {self.published} were sent"  # fmt: skip

    def spin_until(self, done, timeout=30.0):
        deadline = time.monotonic() + timeout
        while not done() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)
        return done()

    def call(self, request, timeout=30.0):
        """Call predict_rollout, or predict_rollouts for its request type."""
        from bag_dynamics_msgs.srv import PredictRollouts

        client = self.batch_client if isinstance(request, PredictRollouts.Request) else self.client
        future = client.call_async(request)
        assert self.spin_until(future.done, timeout), f"no response from {client.srv_name}"
        return future.result()

    def set_parameter(self, name, value: str, node_name: str = "bag_dynamics_predictor"):
        """Set a string parameter of the node through its set_parameters service; the SetParametersResult."""
        from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
        from rcl_interfaces.srv import SetParameters

        setter = self.node.create_client(SetParameters, f"{self.namespace}/{node_name}/set_parameters")
        try:
            assert setter.wait_for_service(timeout_sec=20)
            req = SetParameters.Request(parameters=[Parameter(
                name=name, value=ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value))])  # fmt: skip
            future = setter.call_async(req)
            assert self.spin_until(future.done)
            return future.result().results[0]
        finally:
            self.node.destroy_client(setter)

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()


@pytest.fixture
def client(node, rclpy_context):
    c = Client(rclpy_context)
    yield c
    c.close()


@pytest.fixture
def service_client(service_node, rclpy_context):
    c = Client(rclpy_context, SERVICE_NAMESPACE)
    yield c
    c.close()


@pytest.fixture
def history_client(history_node, rclpy_context):
    c = Client(rclpy_context)
    yield c
    c.close()
