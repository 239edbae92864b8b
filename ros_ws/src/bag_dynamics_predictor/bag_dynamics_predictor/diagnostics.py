# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""
What the node reports on ``/diagnostics``: event counts, input rates, cloud ages and inference latency.

:class:`DiagnosticsReport` remembers what it reported last, so a status is
WARN exactly when a count of trouble grew since the previous report, and
the rates are per second since then. :class:`Latencies` collects each
prediction's seconds between reports (percentiles, then cleared).
"""

from __future__ import annotations

import threading

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

# What /diagnostics reports, always all of them.
COUNTERS = ("actions", "topic_rollouts", "dropped_actions", "bad_messages", "requests", "refused_requests",
            "candidate_rollouts", "internal_errors", "keypoints_clouds", "spheres_clouds",
            "lost_actions", "lost_keypoints_clouds", "lost_spheres_clouds")  # fmt: skip
RATES = ("keypoints_clouds", "spheres_clouds", "actions")  # reported per second too
# Counts whose growth is a warning. dropped: received, then replaced by a newer action before it was
# predicted (latest wins); lost: sent by the publisher, never received (lost_messages.py).
TROUBLE = ("dropped_actions", "lost_actions", "bad_messages")


class DiagnosticsReport:
    def __init__(self, name: str, hardware_id: str) -> None:
        self.name = name
        self.hardware_id = hardware_id
        self._reported = dict.fromkeys((*TROUBLE, *RATES), 0)

    def array(
        self, counts: dict[str, int], elapsed: float, measures: dict[str, float | None] | None = None
    ) -> DiagnosticArray:
        """
        Build the DiagnosticArray of ``counts`` (missing counters are 0).

        Beside them: rates over the ``elapsed`` seconds since the last
        report, and ``measures`` (None: not measured yet). The caller stamps
        the header.
        """
        counts = dict.fromkeys(COUNTERS, 0) | counts
        grown = {k: counts.get(k, 0) - v for k, v in self._reported.items()}
        new = {k: grown[k] for k in TROUBLE}
        self._reported = {k: counts.get(k, 0) for k in self._reported}
        level, message = DiagnosticStatus.OK, "predicting"
        if any(new.values()):
            level = DiagnosticStatus.WARN
            message = ", ".join(f"{n} new {k.replace('_', ' ')}" for k, n in new.items() if n)
        status = DiagnosticStatus(level=level, name=self.name, message=message, hardware_id=self.hardware_id)
        values = {k: str(v) for k, v in counts.items()}
        values |= {f"{k}_per_s": f"{grown[k] / elapsed:.2f}" if elapsed > 0 else "nan" for k in RATES}
        values |= {k: "none yet" if v is None else f"{v:.4g}" for k, v in (measures or {}).items()}
        status.values = [KeyValue(key=k, value=v) for k, v in sorted(values.items())]
        return DiagnosticArray(status=[status])


class Latencies:
    """Seconds of each prediction since the last report, from any thread."""

    def __init__(self) -> None:
        self._seconds: list[float] = []
        self._lock = threading.Lock()

    def add(self, seconds: float) -> None:
        with self._lock:
            self._seconds.append(seconds)

    def report(self) -> dict[str, float | None]:
        """Return p50, p95 and the largest latency (ms) since the last report, None when none ran; clear."""
        with self._lock:
            seconds, self._seconds = self._seconds, []
        if not seconds:
            return {"latency_p50_ms": None, "latency_p95_ms": None, "latency_max_ms": None}
        ms = 1000 * np.asarray(seconds)
        return {"latency_p50_ms": float(np.percentile(ms, 50)), "latency_p95_ms": float(np.percentile(ms, 95)),
                "latency_max_ms": float(ms.max())}  # fmt: skip
