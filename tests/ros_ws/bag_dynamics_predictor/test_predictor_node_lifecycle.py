"""predictor_node as a managed node and under a namespace, over real DDS: the
installed executable with ``autostart:=false`` walks configure / activate /
deactivate / cleanup on a lifecycle manager's requests, and every name moves
with ``-r __ns:=...``."""

from __future__ import annotations

import time

import pytest
from support import wait_for_line

from .conftest import start_node
from .test_predictor_node import request

# Several busy processes, or answers timed under load: one such module's tests at a time (tests/conftest.py).
pytestmark = pytest.mark.serial


class LifecycleClient:
    def __init__(self, context, namespace: str) -> None:
        import rclpy
        from bag_dynamics_msgs.srv import PredictRollout
        from lifecycle_msgs.srv import ChangeState, GetState
        from rclpy.executors import SingleThreadedExecutor

        self.node = rclpy.create_node("lifecycle_test_client", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.namespace = namespace
        prefix = f"{namespace}/bag_dynamics_predictor"
        self.change = self.node.create_client(ChangeState, f"{prefix}/change_state")
        self.get = self.node.create_client(GetState, f"{prefix}/get_state")
        self.predict = self.node.create_client(PredictRollout, f"{namespace}/predict_rollout")
        assert self.change.wait_for_service(timeout_sec=30) and self.get.wait_for_service(timeout_sec=30)

    def call(self, client, req):
        future = client.call_async(req)
        deadline = time.monotonic() + 60
        while not future.done() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)
        assert future.done(), f"no answer from {client.srv_name}"
        return future.result()

    def state(self) -> str:
        from lifecycle_msgs.srv import GetState

        return self.call(self.get, GetState.Request()).current_state.label

    def transition(self, transition_id: int) -> bool:
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState

        return self.call(self.change, ChangeState.Request(transition=Transition(id=transition_id))).success

    def services(self) -> set[str]:
        """Names with a server (a client alone also puts a name in the graph)."""
        return {name for name, _ in self.node.get_service_names_and_types() if self.node.count_services(name)}

    def wait_services(self, present: bool, name: str, timeout: float = 30.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if bool(self.node.count_services(name)) == present:
                return True
            self.executor.spin_once(timeout_sec=0.1)
        return False

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


@pytest.mark.dds
@pytest.mark.slow
def test_lifecycle_transitions_under_a_namespace(processes, ros_domain, bundle, rclpy_context):
    from lifecycle_msgs.msg import Transition

    node = start_node(processes, f"bundle_path:={bundle}", "autostart:=false", namespace="/robot1")
    client = LifecycleClient(rclpy_context, "/robot1")
    try:
        assert client.state() == "unconfigured"
        assert not client.node.count_services("/robot1/predict_rollout")  # no model, no service yet

        assert client.transition(Transition.TRANSITION_CONFIGURE)
        wait_for_line(node, "loaded bundle", timeout=60)
        assert client.state() == "inactive" and client.predict.wait_for_service(timeout_sec=30)
        refused = client.call(client.predict, request())
        assert not refused.success and "the node is not active" in refused.message

        assert client.transition(Transition.TRANSITION_ACTIVATE) and client.state() == "active"
        answered = client.call(client.predict, request(steps=3))
        assert answered.success and answered.rollout.steps == 3

        assert client.transition(Transition.TRANSITION_DEACTIVATE) and client.state() == "inactive"
        assert not client.call(client.predict, request()).success

        assert client.transition(Transition.TRANSITION_CLEANUP) and client.state() == "unconfigured"
        assert client.wait_services(False, "/robot1/predict_rollout"), "cleanup left the service up"
        wait_for_line(node, "cleaned up: bundle released", timeout=20)
        # And it can be configured again.
        assert client.transition(Transition.TRANSITION_CONFIGURE) and client.state() == "inactive"
        assert not any(name.startswith("/bag_dynamics/") for name in client.services())
    finally:
        client.close()
    assert node.poll() is None


@pytest.mark.dds
def test_every_name_moves_with_the_namespace(processes, ros_domain, bundle, rclpy_context):
    node = start_node(processes, f"bundle_path:={bundle}", namespace="/robot2")
    wait_for_line(node, "active: predicting", timeout=60)
    client = LifecycleClient(rclpy_context, "/robot2")
    try:
        assert client.predict.wait_for_service(timeout_sec=30)
        assert client.call(client.predict, request(steps=2)).success
        topics: set[str] = set()
        wanted = {f"/robot2/{t}" for t in ("keypoints", "spheres", "action", "rollout", "predicted_keypoints",
                                           "predicted_spheres", "rollout_markers")}  # fmt: skip
        deadline = time.monotonic() + 30
        while not wanted <= topics and time.monotonic() < deadline:
            client.executor.spin_once(timeout_sec=0.1)
            topics = {name for name, _ in client.node.get_topic_names_and_types()}
        assert wanted <= topics, wanted - topics
        assert not any(name.startswith("/bag_dynamics/") for name in topics | client.services())
    finally:
        client.close()


def _long_batch(candidates: int, steps: int):
    """A predict_rollouts request that keeps the node busy for seconds: straight pushes at the bag."""
    from .test_predictor_node import batch

    trajectories = [[(0.3 - 0.002 * k, 0.01 * i, 0.03) for k in range(steps + 1)] for i in range(candidates)]
    return batch(trajectories, steps=steps, mode=3)


def _serving_node(processes, bundle, rclpy_context, namespace: str):
    """A node that allows the largest calls (120 steps), a lifecycle client and a predict_rollouts client."""
    from bag_dynamics_msgs.srv import PredictRollouts

    node = start_node(processes, f"bundle_path:={bundle}", "max_steps:=120", namespace=namespace)
    wait_for_line(node, "loaded bundle", timeout=60)
    client = LifecycleClient(rclpy_context, namespace)
    batch_client = client.node.create_client(PredictRollouts, f"{namespace}/predict_rollouts")
    assert batch_client.wait_for_service(timeout_sec=30)
    return node, client, batch_client


def _answered(client, future, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not future.done() and time.monotonic() < deadline:
        client.executor.spin_once(timeout_sec=0.05)
    return future.done()


@pytest.mark.dds
@pytest.mark.slow
@pytest.mark.parametrize("transitions", [("deactivate", "cleanup"), ("deactivate", "shutdown"), ("shutdown",)])
def test_transitions_with_calls_in_flight_answer_every_call_and_the_node_lives(
    processes, ros_domain, bundle, rclpy_context, transitions
):
    """cleanup or shutdown while batched and single calls run: each call is answered (success or
    'cancelled: ...'), the node stays up, and after cleanup it configures and serves again."""
    from lifecycle_msgs.msg import Transition

    # Shut down from active when it comes first, from inactive after a deactivate.
    shutdown = Transition.TRANSITION_ACTIVE_SHUTDOWN if transitions[0] == "shutdown" else (
        Transition.TRANSITION_INACTIVE_SHUTDOWN)  # fmt: skip
    ids = {"deactivate": Transition.TRANSITION_DEACTIVATE, "cleanup": Transition.TRANSITION_CLEANUP,
           "shutdown": shutdown}  # fmt: skip
    node, client, batch_client = _serving_node(processes, bundle, rclpy_context, "/busy")
    try:
        # The largest call takes tens of seconds here: one still unanswered after a second is in flight.
        calls = [batch_client.call_async(_long_batch(256, 120)), client.predict.call_async(request(steps=10))]
        _answered(client, calls[0], 1.0)
        assert not calls[0].done(), "the long call ended before the transitions"
        for name in transitions:
            assert client.transition(ids[name]), name
        for call in calls:
            assert _answered(client, call, 30), "a call in flight was never answered"
            response = call.result()
            assert response.success or response.message.startswith("cancelled: the node is"), response.message
        assert not any(c.result().success for c in calls[:1]), "the long call should have been cancelled"
        assert node.poll() is None, "the node died"
        if transitions[-1] == "cleanup":
            assert client.state() == "unconfigured"
            assert client.transition(Transition.TRANSITION_CONFIGURE)
            assert client.transition(Transition.TRANSITION_ACTIVATE)
            assert client.wait_services(True, "/busy/predict_rollout")
            assert client.call(client.predict, request(steps=5)).success
        else:
            assert client.state() == "finalized"
    finally:
        client.node.destroy_client(batch_client)
        client.close()


@pytest.mark.dds
@pytest.mark.slow
@pytest.mark.parametrize("signum", ["SIGINT", "SIGTERM"])
def test_a_signal_during_the_largest_call_ends_the_node_with_an_answer(
    processes, ros_domain, bundle, rclpy_context, signum
):
    import signal

    node, client, batch_client = _serving_node(processes, bundle, rclpy_context, "/signal")
    try:
        call = batch_client.call_async(_long_batch(256, 120))  # the largest call the defaults allow
        _answered(client, call, 1.0)  # under way
        assert not call.done(), "the call ended before the signal"
        sent = time.monotonic()
        node.send_signal(getattr(signal, signum))
        assert _answered(client, call, 5.0), "the caller got no answer"
        assert call.result().message.startswith("cancelled: the node is stopping"), call.result().message
        # Before the cancellation the call ran to its end (24 s for 64 x 120 with the default model) and was
        # never answered; the node now stops at the next chunk. The time is a figure, not a bar: under load
        # it varies (measured here: 1.2-2.0 s with three busy processes on two cores).
        node.wait(timeout=15)
        print(f"{signum}: the node ended {time.monotonic() - sent:.2f} s after the signal, the call answered")
        assert node.returncode == 0
    finally:
        client.node.destroy_client(batch_client)
        client.close()
