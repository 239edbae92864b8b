# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""
Messages a publisher sent that never reached our callback, counted from publication sequence numbers.

The middleware stamps every sample with its writer's sequence number (rmw_fastrtps
and rmw_cyclonedds pass it to rclpy's message info). A gap between two samples of
one publisher is what the queues lost on the way: the subscription's history
overwritten in a burst, or the writer's own. The message info carries no publisher
id, so gaps are counted only while exactly one publisher is matched (interleaved
publishers' numbers mean nothing to each other); a number that goes back is a
publisher that restarted, and starts the count again.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any


class LostMessages:
    """Per counter name: how many messages the sequence numbers say were lost."""

    def __init__(self) -> None:
        self._last: dict[str, int] = {}
        self._lost: dict[str, int] = {}
        self._lock = threading.Lock()

    def saw(self, name: str, info: dict[str, Any], publishers: int) -> int:
        """Count the gap before this sample (``info``: rclpy's message info); return it."""
        sequence = info.get("publication_sequence_number")
        with self._lock:
            self._lost.setdefault(name, 0)
            last = self._last.pop(name, None)
            if sequence is None or publishers != 1:
                return 0  # not countable: the next sample starts again
            self._last[name] = sequence
            if last is None or sequence <= last:
                return 0
            gap = sequence - last - 1
            self._lost[name] += gap
            return gap

    def counting(
        self, name: str, callback: Callable[[Any], None], publishers: Callable[[], int]
    ) -> Callable[[Any, dict[str, Any]], None]:
        """Wrap a subscription callback: rclpy then passes the message info, which is counted first."""

        def on_message(message: Any, info: dict[str, Any]) -> None:
            self.saw(name, info, publishers())
            callback(message)

        return on_message

    def counts(self) -> dict[str, int]:
        with self._lock:
            return dict(self._lost)
