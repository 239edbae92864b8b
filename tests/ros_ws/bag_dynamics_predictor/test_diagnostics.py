"""The /diagnostics report: every counter, WARN exactly when trouble grew since the last report."""

from bag_dynamics_predictor.diagnostics import COUNTERS, DiagnosticsReport
from diagnostic_msgs.msg import DiagnosticStatus


def _values(array):
    return {kv.key: kv.value for kv in array.status[0].values}


def test_counts_and_warnings():
    report = DiagnosticsReport("/ns/node: rollouts", "cpu")
    first = report.array({"actions": 3})
    status = first.status[0]
    assert status.level == DiagnosticStatus.OK and status.message == "predicting"
    assert status.name == "/ns/node: rollouts" and status.hardware_id == "cpu"
    assert set(_values(first)) == set(COUNTERS) and _values(first)["actions"] == "3"
    second = report.array({"actions": 5, "dropped_actions": 2, "bad_messages": 1})
    assert second.status[0].level == DiagnosticStatus.WARN
    assert second.status[0].message == "2 new dropped actions, 1 new bad messages"
    # Nothing new since: OK again, the totals stay.
    third = report.array({"actions": 5, "dropped_actions": 2, "bad_messages": 1})
    assert third.status[0].level == DiagnosticStatus.OK and _values(third)["dropped_actions"] == "2"
