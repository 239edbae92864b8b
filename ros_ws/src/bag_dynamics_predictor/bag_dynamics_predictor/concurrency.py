# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""
What the node needs to serve requests in parallel and keep only the latest action.

* :class:`BoundedCallbackGroup`: a callback group whose callbacks run in
  parallel up to a limit (rclpy has only "one at a time" and "unbounded"),
  so ``workers`` service requests are predicted at once and executor threads
  stay free for the cloud and action subscriptions.
* :class:`LatestSlot`: holds the newest unprocessed value; putting a value
  over one nobody took counts a drop, so a burst of actions ends in a
  rollout of the latest one instead of a queue of stale ones.
* :class:`Counters`: thread-safe event counts for diagnostics.
* :class:`Cancellation`: a flag that long predictions check between chunks,
  so a lifecycle transition or a signal ends them with an answer instead of
  waiting for them (or destroying the service under them).
"""

from __future__ import annotations

import threading
from collections import Counter
from typing import Generic, TypeVar

from bag_dynamics_training.errors import BagDynamicsError
from rclpy.callback_groups import CallbackGroup

T = TypeVar("T")


class BoundedCallbackGroup(CallbackGroup):
    """Callbacks run in parallel, at most ``limit`` at once."""

    def __init__(self, limit: int) -> None:
        super().__init__()
        if limit < 1:
            raise ValueError(f"a callback group needs a limit >= 1, got {limit}")
        self.limit = limit
        self._active = 0
        self._lock = threading.Condition()

    def can_execute(self, entity: object) -> bool:
        with self._lock:
            return self._active < self.limit

    def beginning_execution(self, entity: object) -> bool:
        with self._lock:
            if self._active < self.limit:
                self._active += 1
                return True
            return False

    def ending_execution(self, entity: object) -> None:
        # The executor calls this after a service callback's response was sent.
        with self._lock:
            self._active -= 1
            self._lock.notify_all()

    @property
    def active(self) -> int:
        with self._lock:
            return self._active

    def drain(self, timeout: float) -> bool:
        """Wait until no callback of the group runs (responses sent); False on timeout."""
        with self._lock:
            return self._lock.wait_for(lambda: self._active == 0, timeout)


class CancelledError(BagDynamicsError):
    """A prediction stopped between chunks because the node is leaving the active state."""


class Cancellation:
    """Set by a lifecycle transition or a signal; checked by predictions between chunks."""

    def __init__(self) -> None:
        self._reason = ""
        self._event = threading.Event()
        self._lock = threading.Lock()

    def cancel(self, reason: str) -> None:
        with self._lock:
            self._reason = reason
            self._event.set()

    def reset(self) -> None:
        with self._lock:
            self._reason = ""
            self._event.clear()

    def check(self) -> None:
        """Raise :class:`CancelledError` with the reason once cancelled."""
        if self._event.is_set():
            with self._lock:
                raise CancelledError(f"cancelled: {self._reason}")


class LatestSlot(Generic[T]):
    """The newest value not yet taken; a value replaced before it was taken is a drop."""

    def __init__(self) -> None:
        self._value: T | None = None
        self._lock = threading.Lock()
        self.dropped = 0

    def put(self, value: T) -> bool:
        """Store ``value``; True when it replaced one that was never taken."""
        with self._lock:
            replaced = self._value is not None
            self.dropped += replaced
            self._value = value
            return replaced

    def take(self) -> T | None:
        with self._lock:
            value, self._value = self._value, None
            return value


class Counters:
    """Named event counts, safe to bump from any executor thread."""

    def __init__(self) -> None:
        self._counts: Counter[str] = Counter()
        self._lock = threading.Lock()

    def add(self, name: str, n: int = 1) -> int:
        with self._lock:
            self._counts[name] += n
            return self._counts[name]

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self._counts)
