"""predictor_node under load, over real DDS: a service call is answered while a
topic rollout runs, concurrent clients are all served, and a burst of
actions ends in the latest one's rollout with the drops counted on
/diagnostics. Latencies are printed, never asserted."""

from __future__ import annotations

import statistics
import time

import pytest
from support import wait_for_line

from .conftest import Client, start_node
from .test_predictor_node import action, clouds, request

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
    kp, sp = clouds()
    client.keypoints_pub.publish(kp)
    client.spheres_pub.publish(sp)
    client.spin_until(lambda: False, timeout=0.5)
    alone = [_timed_call(client, request(steps=1, mode=3)) for _ in range(5)]

    def topic_alone() -> float:
        client.rollouts.clear()
        sent = time.perf_counter()
        client.action_pub.publish(action(points=LONG + 1))
        assert client.spin_until(lambda: bool(client.rollouts), timeout=60), "no topic rollout"
        return time.perf_counter() - sent

    long_alone = [topic_alone() for _ in range(2)][-1]
    during, order = [], []
    for _ in range(3):
        client.rollouts.clear()
        client.action_pub.publish(action(points=LONG + 1))
        client.spin_until(lambda: False, timeout=min(0.05, long_alone / 4))  # the topic rollout is running now
        start = time.perf_counter()
        future = client.client.call_async(request(steps=1, mode=3))
        assert client.spin_until(lambda f=future: f.done() or bool(client.rollouts), timeout=60)
        order.append("call" if future.done() and not client.rollouts else "rollout")
        assert client.spin_until(future.done, timeout=60) and future.result().success
        during.append(time.perf_counter() - start)
        assert client.spin_until(lambda: bool(client.rollouts), timeout=60)
    print(f"\n1-step call alone: median {1000 * statistics.median(alone):.0f} ms; {LONG}-step topic rollout alone: "
          f"{1000 * long_alone:.0f} ms; 1-step call during it: median {1000 * statistics.median(during):.0f} ms "
          f"(answered first {order.count('call')}/3)")  # fmt: skip
    # Behind the topic rollout (one executor thread for both) every call would come after the rollout.
    assert order.count("call") >= 2, order


@pytest.mark.dds
@pytest.mark.slow
def test_concurrent_clients_are_all_served(client):
    r = request(steps=10, mode=3)
    alone = [_timed_call(client, r) for _ in range(3)]
    start = time.perf_counter()
    futures = [client.client.call_async(request(steps=10, mode=3)) for _ in range(8)]
    assert client.spin_until(lambda: all(f.done() for f in futures), timeout=120)
    total = time.perf_counter() - start
    assert all(f.result().success for f in futures), [f.result().message for f in futures]
    print(f"\n10-step call alone: median {1000 * statistics.median(alone):.0f} ms; 8 concurrent: all answered in "
          f"{1000 * total:.0f} ms ({1000 * total / 8:.0f} ms per call; 2 workers)")  # fmt: skip


@pytest.mark.dds
@pytest.mark.slow
def test_a_burst_of_actions_ends_in_the_latest_and_counts_the_drops(client):
    from diagnostic_msgs.msg import DiagnosticArray

    reports: list[dict[str, str]] = []
    client.node.create_subscription(
        DiagnosticArray, "/diagnostics", lambda m: reports.extend({v.key: v.value for v in s.values} for s in m.status),
        10,
    )  # fmt: skip
    kp, sp = clouds()
    client.keypoints_pub.publish(kp)
    client.spheres_pub.publish(sp)
    client.spin_until(lambda: False, timeout=0.5)
    for _ in range(50):
        client.action_pub.publish(action(points=31))
    client.action_pub.publish(action(points=7))  # the latest: a 6-step rollout

    def settled() -> bool:
        if not reports:
            return False
        last = reports[-1]
        n = {k: int(last.get(k, 0)) for k in ("actions", "topic_rollouts", "dropped_actions", "bad_messages")}
        return n["actions"] > 0 and n["actions"] == n["topic_rollouts"] + n["dropped_actions"] + n["bad_messages"]

    assert client.spin_until(lambda: settled() and bool(client.rollouts) and len(client.rollouts[-1].keypoints) == 6,
                             timeout=60), (reports[-1:], [len(r.keypoints) for r in client.rollouts])  # fmt: skip
    last = reports[-1]
    print(f"\nburst of 51 actions: {last['actions']} received, {last['topic_rollouts']} predicted, "
          f"{last['dropped_actions']} dropped for a newer one")  # fmt: skip
    assert int(last["dropped_actions"]) > 0 and int(last["bad_messages"]) == 0
    assert 1 <= len(client.rollouts) <= int(last["topic_rollouts"]) < 51
    # Beside the counts: input rates, the clouds' age and the latency of the predictions.
    assert int(last["keypoints_clouds"]) >= 1 and float(last["keypoints_clouds_per_s"]) >= 0
    assert float(last["keypoints_age_s"]) >= 0
    ran = [r for r in reports if r.get("latency_p50_ms", "none yet") != "none yet"]
    assert ran and float(ran[-1]["latency_p95_ms"]) >= float(ran[-1]["latency_p50_ms"]) > 0
