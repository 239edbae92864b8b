# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""``main()`` of a node, as in the Jazzy demos: how a node starts, and a plain node's spin."""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable, Iterator

import rclpy
from bag_dynamics_training.errors import BagDynamicsError
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from bag_dynamics_predictor.shutdown import StopSignals, spin_until_signal


@contextlib.contextmanager
def starting(name: str) -> Iterator[None]:
    """
    Around a node's start-up, before it spins.

    A node that cannot start (a bad parameter, a bundle or scene error) ends
    the process with status 1 and one fatal line naming the problem; Ctrl-C
    while it starts (a bundle loading, a scene settling) ends it quietly.
    """
    try:
        yield
    except (BagDynamicsError, ParameterException) as error:
        rclpy.logging.get_logger(name).fatal(f"cannot start: {error}")
        rclpy.try_shutdown()
        sys.exit(1)
    except KeyboardInterrupt:
        rclpy.try_shutdown()
        sys.exit(0)


def run(make_node: Callable[[], Node], name: str, args: list[str] | None = None) -> None:
    """
    Spin the node ``make_node`` builds until SIGINT, SIGTERM or shutdown.

    The signals are recorded from before the node is built (``StopSignals``):
    with rclpy's own handler, a Ctrl-C while a node started (a scene settling)
    shut the context down under it, and the next publisher it made raised
    ``RCLError``, a traceback and status 1. Now the node is built, then ends.
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    signals = StopSignals()
    with starting(name):
        node = make_node()
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        spin_until_signal(executor, signals, lambda: 0)  # a plain node has no calls to see answered
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown(timeout_sec=0)
        node.destroy_node()
        rclpy.try_shutdown()
