# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""
What the node reports on ``/diagnostics``: its event counts, and a warning when drops or refusals are new.

:class:`DiagnosticsReport` remembers what it reported last, so a status is
WARN exactly when a count of trouble grew since the previous report.
"""

from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

# What /diagnostics reports, always all of them.
COUNTERS = ("actions", "topic_rollouts", "dropped_actions", "bad_messages", "requests", "refused_requests",
            "candidate_rollouts", "internal_errors")  # fmt: skip
TROUBLE = ("dropped_actions", "bad_messages")  # counts whose growth is a warning


class DiagnosticsReport:
    def __init__(self, name: str, hardware_id: str) -> None:
        self.name = name
        self.hardware_id = hardware_id
        self._reported = dict.fromkeys(TROUBLE, 0)

    def array(self, counts: dict[str, int]) -> DiagnosticArray:
        """The DiagnosticArray of ``counts`` (missing counters are 0); the caller stamps its header."""
        counts = dict.fromkeys(COUNTERS, 0) | counts
        new = {k: counts.get(k, 0) - v for k, v in self._reported.items()}
        self._reported = {k: counts.get(k, 0) for k in self._reported}
        level, message = DiagnosticStatus.OK, "predicting"
        if any(new.values()):
            level = DiagnosticStatus.WARN
            message = ", ".join(f"{n} new {k.replace('_', ' ')}" for k, n in new.items() if n)
        status = DiagnosticStatus(level=level, name=self.name, message=message, hardware_id=self.hardware_id)
        status.values = [KeyValue(key=k, value=str(v)) for k, v in sorted(counts.items())]
        return DiagnosticArray(status=[status])
