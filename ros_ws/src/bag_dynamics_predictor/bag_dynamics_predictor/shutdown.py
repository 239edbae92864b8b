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


def spin_until_signal(
    executor: Executor, cancellation: Cancellation, in_flight: Callable[[], int], timeout: float = STOP_TIMEOUT
) -> str:
    """Spin until SIGINT / SIGTERM (or rclpy shuts down); return the signal's name ("" for a shutdown)."""
    stopping = threading.Event()
    received: list[str] = []

    def on_signal(signum: int, frame: object) -> None:
        received.append(signal.Signals(signum).name)
        cancellation.cancel(f"the node is stopping ({received[-1]})")
        stopping.set()

    previous = {signum: signal.signal(signum, on_signal) for signum in (signal.SIGINT, signal.SIGTERM)}
    try:
        while rclpy.ok() and not stopping.is_set():
            executor.spin_once(timeout_sec=SPIN_PERIOD)
        deadline = time.monotonic() + timeout
        while rclpy.ok() and in_flight() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=SPIN_PERIOD)
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    return received[0] if received else ""
