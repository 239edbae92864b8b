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
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node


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
    """Spin the node ``make_node`` builds until SIGINT or shutdown."""
    rclpy.init(args=args)
    with starting(name):
        node = make_node()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
