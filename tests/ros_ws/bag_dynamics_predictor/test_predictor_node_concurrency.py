"""predictor_node under load, over real DDS: a service call is answered while a
topic rollout runs, concurrent clients are all served, and a burst of
actions ends in the latest one's rollout with the drops and the losses
(publication sequence numbers) counted on /diagnostics. Latencies are printed, never asserted."""

from __future__ import annotations

import statistics
import time

import numpy as np
import pytest
import rclpy
from bag_dynamics_predictor.rollout_adapter import rollout_arrays
from support import wait_for_line

from .conftest import Client, start_node
from .test_predictor_node import action, clouds, request

# Several busy processes, or answers timed under load: one such module's tests at a time (tests/conftest.py).
pytestmark = pytest.mark.serial

LONG = 60  # steps of the topic rollout a short call must not wait behind


@pytest.fixture
def busy_node(processes, ros_domain, bundle):
    process = start_node(processes, f"bundle_path:={bundle}", "max_steps:=200", "max_input_age:=60.0", "workers:=2")
    wait_for_line(process, "loaded bundle", timeout=60)
    return process


@pytest.fixture
def client(busy_node, rclpy_context):
    c = Client(rclpy_context)
    yield c
    c.close()


def _timed_call(client: Client, r: object) -> float:
    start = time.perf_counter()
    response = client.call(r)
    assert response.success, response.message
    return time.perf_counter() - start


@pytest.mark.dds
@pytest.mark.slow
def test_a_short_call_does_not_wait_behind_a_topic_rollout(client):
    client.publish_clouds(*clouds())
    alone = [_timed_call(client, request(steps=1, mode=3)) for _ in range(5)]

    def topic_alone() -> float:
        client.rollouts.clear()
        sent = time.perf_counter()
        client.action_pub.publish(action(points=LONG + 1))
        assert client.spin_until(lambda: bool(client.rollouts), timeout=60), "no topic rollout"
        return time.perf_counter() - sent

    long_alone = [topic_alone() for _ in range(2)][-1]
    # 1-step calls back to back from the moment the action is sent until its rollout arrives. Behind the
    # topic rollout (one executor thread for both) no call would be answered once the node has taken the
    # action, so only the calls before that (a few ms) could be; beside it they keep being answered.
    answered, during = [], []
    for _ in range(2):
        client.rollouts.clear()
        client.action_pub.publish(action(points=LONG + 1))
        count = 0
        while not client.rollouts:
            start = time.perf_counter()
            future = client.client.call_async(request(steps=1, mode=3))
            assert client.spin_until(future.done, timeout=60) and future.result().success
            if not client.rollouts:
                count += 1
                during.append(time.perf_counter() - start)
        answered.append(count)
    print(f"\n1-step call alone: median {1000 * statistics.median(alone):.0f} ms; {LONG}-step topic rollout alone: "
          f"{1000 * long_alone:.0f} ms; 1-step calls answered during it: {answered} (median "
          f"{1000 * statistics.median(during or [0.0]):.0f} ms)")  # fmt: skip
    assert max(answered) >= 3, answered  # behind the rollout: 0 to 2 (one before the action is taken, one queued)


@pytest.mark.dds
@pytest.mark.slow
def test_concurrent_clients_are_all_served_each_with_its_own_answer(client, rclpy_context):
    """Eight client nodes call at once, each with another request (3 to 10 steps): every call is
    answered, and each with the rollout of its own request (the one a lone call of it gets)."""
    from bag_dynamics_msgs.srv import PredictRollout

    requests = [request(steps=steps, mode=3) for steps in range(3, 11)]
    nodes = [rclpy.create_node(f"concurrent_client_{i}", context=rclpy_context) for i in range(len(requests))]
    try:
        callers = [n.create_client(PredictRollout, f"{client.namespace}/predict_rollout") for n in nodes]
        alone, expected, resent = [], [], 0
        for node, caller, r in zip(nodes, callers, requests, strict=True):
            client.executor.add_node(node)
            assert caller.wait_for_service(timeout_sec=30)
            # Each client's own lone call first. wait_for_service sees the server, not the server seeing
            # this new client's response reader: DDS may drop an answer sent before that match (a known
            # rmw race for fresh clients), so the lone call is sent again after a silence.
            for _ in range(3):
                started = time.perf_counter()
                future = caller.call_async(r)
                if client.spin_until(future.done, timeout=15):
                    break
                caller.remove_pending_request(future)
                resent += 1
            assert future.done() and future.result().success, "a lone call was never answered"
            alone.append(time.perf_counter() - started)
            expected.append(rollout_arrays(future.result().rollout)[0][-1])
        start = time.perf_counter()
        futures = [caller.call_async(r) for caller, r in zip(callers, requests, strict=True)]
        assert client.spin_until(lambda: all(f.done() for f in futures), timeout=120), "a call was never answered"
        total = time.perf_counter() - start
        for r, future, final in zip(requests, futures, expected, strict=True):
            response = future.result()
            assert response.success, response.message
            assert response.rollout.steps == r.steps, "an answer to another request"
            np.testing.assert_allclose(rollout_arrays(response.rollout)[0][-1], final, atol=1e-6)
    finally:
        for node in nodes:
            client.executor.remove_node(node)
            node.destroy_node()
    print(f"\n3- to 10-step calls alone: {1000 * sum(alone):.0f} ms in all ({resent} lone calls sent again); "
          f"8 clients at once: all answered in {1000 * total:.0f} ms (2 workers)")  # fmt: skip


@pytest.mark.dds
@pytest.mark.slow
def test_a_burst_of_actions_ends_in_the_latest_and_counts_the_drops(client):
    from diagnostic_msgs.msg import DiagnosticArray

    reports: list[dict[str, str]] = []
    client.node.create_subscription(
        DiagnosticArray, "/diagnostics", lambda m: reports.extend({v.key: v.value for v in s.values} for s in m.status),
        10,
    )  # fmt: skip
    client.publish_clouds(*clouds())
    client.action_pub.publish(action(points=2))  # the sequence numbers' baseline: wait until it is predicted
    assert client.spin_until(lambda: bool(client.rollouts), timeout=60), "no rollout of the first action"
    burst = 500
    for _ in range(burst - 1):
        client.action_pub.publish(action(points=31))
    client.action_pub.publish(action(points=7))  # the latest: a 6-step rollout

    def count(report: dict[str, str], key: str) -> int:
        return int(report.get(key, 0))

    def settled() -> bool:
        if not reports:
            return False
        last = reports[-1]
        n = {k: count(last, k) for k in ("actions", "topic_rollouts", "dropped_actions", "bad_messages")}
        handled = n["actions"] == n["topic_rollouts"] + n["dropped_actions"] + n["bad_messages"]
        return handled and n["actions"] + count(last, "lost_actions") == 1 + burst

    assert client.spin_until(lambda: settled() and len(client.rollouts[-1].keypoints) == 6, timeout=60), (
        reports[-1:], [len(r.keypoints) for r in client.rollouts])  # fmt: skip
    last = reports[-1]
    print(
        f"\nburst of {burst} actions: {last['actions']} received, {last['lost_actions']} lost before the node "
        f"(sequence numbers), {last['topic_rollouts']} predicted, {last['dropped_actions']} dropped for a newer one"
    )
    # Every action is accounted for: received (predicted or dropped for a newer one) or counted as lost.
    assert count(last, "lost_actions") > 0 and count(last, "dropped_actions") > 0 and count(last, "bad_messages") == 0
    assert 2 <= len(client.rollouts) <= count(last, "topic_rollouts") < burst
    # Beside the counts: input rates, the clouds' age and the latency of the predictions.
    assert int(last["keypoints_clouds"]) >= 1 and float(last["keypoints_clouds_per_s"]) >= 0
    assert float(last["keypoints_age_s"]) >= 0
    ran = [r for r in reports if r.get("latency_p50_ms", "none yet") != "none yet"]
    assert ran and float(ran[-1]["latency_p95_ms"]) >= float(ran[-1]["latency_p50_ms"]) > 0
