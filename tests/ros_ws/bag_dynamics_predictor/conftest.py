"""The predictor node's fixtures: a small untrained bundle, the installed
executable started with it, and a test-side client node."""

from __future__ import annotations

import time

import pytest
from support import ROOT, SMALL_SPEC, wait_for_line

EXECUTABLE = (
    ROOT / "ros_ws" / "install" / "bag_dynamics_predictor" / "lib" / "bag_dynamics_predictor" / "predictor_node"
)
K = SMALL_SPEC.num_keypoints


def make_bundle(path, history: bool = False):
    import torch
    from bag_dynamics_training.model.bundle import export_bundle
    from bag_dynamics_training.model.config import ModelConfig, TrainConfig
    from bag_dynamics_training.model.modules import ActivityModel, PositionModel
    from bag_dynamics_training.tasks import task

    torch.manual_seed(0)
    config = ModelConfig(processing_steps=2, predict_displacement=True, motion_history=history)
    modules = {(m, h): (ActivityModel if m == "apm" else PositionModel)(config) for m in ("apm", "ppm") for h in (1, 5)}
    configs = {k: TrainConfig(module=k[0], horizon=k[1], model=config) for k in modules}
    # An untrained APM says about the same for every node: a threshold at the
    # median of its answers on scenes like the tests' splits the nodes, so
    # one-stage, two-stage and mixed-horizon outputs differ.
    g = torch.Generator().manual_seed(5)
    b, k, m = 16, SMALL_SPEC.num_keypoints, 2
    kp, sp = 0.1 * torch.randn(b, k, 3, generator=g), 0.2 * torch.randn(b, m, 3, generator=g)
    scene = (kp, torch.zeros(b, k, dtype=torch.bool), torch.from_numpy(SMALL_SPEC.connectivity()), sp,
             torch.full((b, m), 0.03), torch.ones(b, m, dtype=torch.bool), 0.1 * torch.randn(b, 3, generator=g),
             0.1 * torch.randn(b, 3, generator=g), torch.full((b,), 0.03), kp, sp)  # fmt: skip
    thresholds = {}
    with torch.no_grad():
        for h in (1, 5):
            p_kp, p_sp = modules[("apm", h)].eval()(*scene)
            thresholds[h] = float(torch.cat([p_kp, p_sp], dim=1).median())
    return export_bundle(path, task(1), SMALL_SPEC, modules, configs, thresholds=thresholds)


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    return make_bundle(tmp_path_factory.mktemp("bundle") / "b")


@pytest.fixture(scope="module")
def history_bundle(tmp_path_factory):
    return make_bundle(tmp_path_factory.mktemp("bundle") / "h", history=True)


def start_node(processes, *params: str, namespace: str = "/bag_dynamics"):
    args = [str(EXECUTABLE), "--ros-args", "-r", f"__ns:={namespace}"]
    for p in params:
        args += ["-p", p]
    return processes.start(args)


@pytest.fixture
def node(processes, ros_domain, bundle):
    process = start_node(processes, f"bundle_path:={bundle}", "max_steps:=20", "max_input_age:=5.0")
    wait_for_line(process, "loaded bundle", timeout=60)
    return process


@pytest.fixture
def history_node(processes, ros_domain, history_bundle):
    process = start_node(processes, f"bundle_path:={history_bundle}", "max_steps:=20", "max_input_age:=5.0")
    wait_for_line(process, "loaded bundle", timeout=60)
    return process


class Client:
    """A test-side node: publishes clouds and actions, calls the service."""

    def __init__(self, context):
        import rclpy
        from bag_dynamics_msgs.msg import Action, Rollout
        from bag_dynamics_msgs.srv import PredictRollout
        from geometry_msgs.msg import PoseArray
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import PointCloud2

        self.node = rclpy.create_node("predictor_test_client", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.client = self.node.create_client(PredictRollout, "/bag_dynamics/predict_rollout")
        self.keypoints_pub = self.node.create_publisher(PointCloud2, "/bag_dynamics/keypoints", 10)
        self.spheres_pub = self.node.create_publisher(PointCloud2, "/bag_dynamics/spheres", 10)
        self.action_pub = self.node.create_publisher(Action, "/bag_dynamics/action", 10)
        self.rollouts, self.finals = [], []
        subs = [
            self.node.create_subscription(Rollout, "/bag_dynamics/rollout", self.rollouts.append, 10),
            self.node.create_subscription(PoseArray, "/bag_dynamics/predicted_keypoints", self.finals.append, 10),
        ]
        assert self.client.wait_for_service(timeout_sec=30), "predict_rollout is not offered"
        # Matched both ways before a test publishes once: on a loaded machine discovery takes seconds.
        pubs = [self.keypoints_pub, self.spheres_pub, self.action_pub]
        assert self.spin_until(
            lambda: all(p.get_subscription_count() for p in pubs) and all(s.get_publisher_count() for s in subs)
        ), "the node's topics did not match"

    def spin_until(self, done, timeout=30.0):
        deadline = time.monotonic() + timeout
        while not done() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)
        return done()

    def call(self, request):
        future = self.client.call_async(request)
        assert self.spin_until(future.done), "no response from predict_rollout"
        return future.result()

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()


@pytest.fixture
def client(node, rclpy_context):
    c = Client(rclpy_context)
    yield c
    c.close()


@pytest.fixture
def history_client(history_node, rclpy_context):
    c = Client(rclpy_context)
    yield c
    c.close()
