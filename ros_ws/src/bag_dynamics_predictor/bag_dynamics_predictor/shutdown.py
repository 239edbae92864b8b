# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""
Spinning a node until SIGINT or SIGTERM, with an answer for every call in flight.

rclpy's own handler shuts the context down at once, under the predictions in
flight (a 64 x 120 call ran on for 24 s and was never answered). Here a
signal cancels them; the executor keeps spinning while they stop at their
next chunk and answer, at most ``STOP_TIMEOUT`` seconds, and then returns.
Initialise rclpy with ``SignalHandlerOptions.NO`` to use it.
"""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Callable

import rclpy
from rclpy.executors import Executor

from bag_dynamics_predictor.concurrency import Cancellation

SPIN_PERIOD = 0.1  # s between looks at the stop flag
STOP_TIMEOUT = 1.5  # s a signal waits for cancelled predictions to answer (the bar: the node ends within 2 s)


class StopSignals:
    """
    SIGINT / SIGTERM from construction until :meth:`close`, recorded instead of raising.

    Installed before the node starts: a ``KeyboardInterrupt`` raised while
    the main thread is inside rclpy's C++ code (a lifecycle transition as the
    node activates) can be swallowed there, and the node then spun on with the
    signal lost. A signal cancels ``cancellation`` once the node has set it.
    """

    def __init__(self) -> None:
        self.received: list[str] = []
        self.stopping = threading.Event()
        self.cancellation: Cancellation | None = None
        self._previous = {signum: signal.signal(signum, self._on_signal) for signum in (signal.SIGINT, signal.SIGTERM)}

    def _on_signal(self, signum: int, frame: object) -> None:
        self.received.append(signal.Signals(signum).name)
        if self.cancellation is not None:
            self.cancellation.cancel(f"the node is stopping ({self.received[-1]})")
        self.stopping.set()

    def close(self) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)


def spin_until_signal(
    executor: Executor, signals: StopSignals, in_flight: Callable[[], int], timeout: float = STOP_TIMEOUT
) -> str:
    """
    Spin until SIGINT / SIGTERM (or rclpy shuts down); return the signal's name ("" for a shutdown).

    A signal received before the call (while the node started) returns at once.
    """
    try:
        while rclpy.ok() and not signals.stopping.is_set():
            executor.spin_once(timeout_sec=SPIN_PERIOD)
        deadline = time.monotonic() + timeout
        while rclpy.ok() and in_flight() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=SPIN_PERIOD)
    finally:
        signals.close()
    return signals.received[0] if signals.received else ""
