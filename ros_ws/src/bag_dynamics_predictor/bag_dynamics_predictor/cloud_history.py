# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""
The clouds a node received, and the ones an action is predicted on.

:class:`CloudHistory` keeps the last ``depth`` clouds of each topic with the
time they arrived (node clock). :meth:`CloudHistory.latest` is the newest
one if it is fresh enough; :meth:`CloudHistory.previous` is the one whose
header stamp is nearest to one time step before a given cloud's: the motion
history of a bundle that reads it.
"""

from __future__ import annotations

import threading
from collections import deque

from bag_dynamics_training.bags.read import stamp_ns
from sensor_msgs.msg import PointCloud2

from bag_dynamics_predictor.limits import STEP_TOLERANCE, RequestError

DEPTH = 64  # clouds kept per topic: a few seconds of a fast sensor


def stamp_seconds(msg: PointCloud2) -> float:
    return stamp_ns(msg) / 1e9


class CloudHistory:
    """The last ``depth`` clouds per topic name, each with its arrival time (ns)."""

    def __init__(self, names: tuple[str, ...] = ("keypoints", "spheres"), depth: int = DEPTH) -> None:
        self._kept: dict[str, deque[tuple[PointCloud2, int]]] = {name: deque(maxlen=depth) for name in names}
        self._received = dict.fromkeys(names, 0)
        self._lock = threading.Lock()

    def keep(self, name: str, msg: PointCloud2, arrived_ns: int) -> None:
        with self._lock:
            self._kept[name].append((msg, arrived_ns))
            self._received[name] += 1

    def received(self) -> dict[str, int]:
        """Count the clouds received per topic since the start (``<name>_clouds``), for diagnostics."""
        with self._lock:
            return {f"{name}_clouds": n for name, n in self._received.items()}

    def clear(self) -> None:
        with self._lock:
            for kept in self._kept.values():
                kept.clear()

    def latest(self, name: str, now_ns: int, max_age: float, topic: str = "") -> PointCloud2:
        """Return the newest cloud of ``name``; refuse it when it arrived over ``max_age`` s before ``now_ns``."""
        with self._lock:
            kept = list(self._kept[name])
        if not kept:
            raise RequestError(f"no {name} cloud received yet on {topic or name}")
        msg, arrived = kept[-1]
        age = 1e-9 * (now_ns - arrived)
        if age > max_age:
            raise RequestError(f"the latest {name} cloud is {age:.2f} s old (max_input_age {max_age})")
        return msg

    def age(self, name: str, now_ns: int) -> float | None:
        """Return the seconds since the latest cloud of ``name`` arrived; None before the first."""
        with self._lock:
            kept = self._kept[name]
            return None if not kept else 1e-9 * (now_ns - kept[-1][1])

    def previous(self, name: str, latest: PointCloud2, time_step: float) -> PointCloud2:
        """Return the kept cloud of ``name`` (not the latest) stamped nearest to ``time_step`` before ``latest``."""
        with self._lock:
            candidates = [msg for msg, _ in list(self._kept[name])[:-1]]
        if not candidates:
            raise RequestError(f"this bundle uses motion history: only one {name} cloud received yet")
        wanted = stamp_seconds(latest) - time_step
        best = min(candidates, key=lambda msg: abs(stamp_seconds(msg) - wanted))
        if abs(stamp_seconds(best) - wanted) > STEP_TOLERANCE * time_step:
            raise RequestError(
                f"this bundle uses motion history: no {name} cloud stamped {time_step:.3f} s before the latest "
                f"(the nearest is {stamp_seconds(latest) - stamp_seconds(best):.3f} s before it)"
            )
        return best
