"""The /diagnostics report: every counter, WARN exactly when trouble grew since the last report."""

import pytest
from bag_dynamics_predictor.diagnostics import COUNTERS, DiagnosticsReport, Latencies
from diagnostic_msgs.msg import DiagnosticStatus


def _values(array):
    return {kv.key: kv.value for kv in array.status[0].values}


def test_counts_and_warnings():
    report = DiagnosticsReport("/ns/node: rollouts", "cpu")
    first = report.array({"actions": 3, "keypoints_clouds": 20}, 2.0, {"keypoints_age_s": 0.25, "latency_p50_ms": None})
    status = first.status[0]
    assert status.level == DiagnosticStatus.OK and status.message == "predicting"
    assert status.name == "/ns/node: rollouts" and status.hardware_id == "cpu"
    values = _values(first)
    assert set(COUNTERS) <= set(values) and values["actions"] == "3"
    assert values["keypoints_clouds_per_s"] == "10.00" and values["actions_per_s"] == "1.50"
    assert values["keypoints_age_s"] == "0.25" and values["latency_p50_ms"] == "none yet"
    second = report.array({"actions": 5, "dropped_actions": 2, "bad_messages": 1}, 1.0)
    assert second.status[0].level == DiagnosticStatus.WARN
    assert second.status[0].message == "2 new dropped actions, 1 new bad messages"
    # Nothing new since: OK again, the totals stay.
    third = report.array({"actions": 5, "dropped_actions": 2, "bad_messages": 1}, 1.0)
    assert third.status[0].level == DiagnosticStatus.OK and _values(third)["dropped_actions"] == "2"


def test_latencies_are_percentiles_since_the_last_report():
    latencies = Latencies()
    assert latencies.report()["latency_p50_ms"] is None
    for seconds in (0.01, 0.02, 0.03, 0.04, 1.0):
        latencies.add(seconds)
    report = latencies.report()
    assert report["latency_p50_ms"] == pytest.approx(30.0) and report["latency_max_ms"] == pytest.approx(1000.0)
    assert 40.0 < report["latency_p95_ms"] < 1000.0
    assert latencies.report()["latency_max_ms"] is None  # cleared
