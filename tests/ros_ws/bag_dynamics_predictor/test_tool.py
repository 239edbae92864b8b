"""tool.call over real DDS: a call whose answer is lost is sent again; one that is
never answered ends in an error that names the service."""

from __future__ import annotations

import threading
import time

import pytest


class AnswerLostError(Exception):
    """Raised by the test server's callback: no response goes out for that call."""


@pytest.fixture
def server_and_client(rclpy_context):
    """A PredictRollout server that loses the answers to its first ``server.lose`` calls, spun in a thread,
    and a client node with an executor of its own."""
    from bag_dynamics_msgs.srv import PredictRollout
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    server = Node("losing_server", namespace="/tool_test", context=rclpy_context)
    server.calls, server.lose = 0, 1

    def answer(request, response):
        server.calls += 1
        if server.calls <= server.lose:
            raise AnswerLostError
        response.success, response.message = True, f"answer to call {server.calls} ({request.steps} steps)"
        return response

    server.create_service(PredictRollout, "predict_rollout", answer)
    server_executor = SingleThreadedExecutor(context=rclpy_context)
    server_executor.add_node(server)
    running = True

    def spin() -> None:
        while running:
            try:
                server_executor.spin_once(timeout_sec=0.05)
            except AnswerLostError:
                pass

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    node = Node("tool_client", namespace="/tool_test", context=rclpy_context)
    client = node.create_client(PredictRollout, "predict_rollout")
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    assert client.wait_for_service(timeout_sec=20)
    try:
        yield server, node, client, executor
    finally:
        running = False
        thread.join(timeout=5)
        executor.shutdown()
        server_executor.shutdown()
        node.destroy_node()
        server.destroy_node()


@pytest.mark.dds
def test_a_call_whose_answer_is_lost_is_sent_again(server_and_client):
    from bag_dynamics_msgs.srv import PredictRollout
    from bag_dynamics_predictor.tool import call

    server, node, client, executor = server_and_client
    response, resent = call(node, client, PredictRollout.Request(steps=7), timeout=20, resend_after=0.5,
                            executor=executor)  # fmt: skip
    assert response.success and response.message == "answer to call 2 (7 steps)"
    assert resent == 1 and server.calls == 2
    response, resent = call(node, client, PredictRollout.Request(steps=3), timeout=20, resend_after=0.5,
                            executor=executor)  # fmt: skip
    assert response.message == "answer to call 3 (3 steps)" and resent == 0  # answered: sent once


@pytest.mark.dds
def test_a_call_never_answered_ends_in_an_error_naming_the_service(server_and_client):
    from bag_dynamics_msgs.srv import PredictRollout
    from bag_dynamics_predictor.tool import call
    from bag_dynamics_training.errors import BagDynamicsError

    server, node, client, executor = server_and_client
    server.lose = 1_000
    started = time.monotonic()
    with pytest.raises(BagDynamicsError, match=r"/tool_test/predict_rollout did not answer within 1\.6 s "
                                               r"\(the call sent 3 times\)"):  # fmt: skip
        call(node, client, PredictRollout.Request(), timeout=1.6, resend_after=0.4, executor=executor)
    assert time.monotonic() - started < 10
    assert server.calls == 3  # at 0, 0.4 and 1.2 s: the waits double
