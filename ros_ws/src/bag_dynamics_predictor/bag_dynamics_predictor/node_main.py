# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""``main()`` of a plain node, as in the Jazzy demos, for the world and the planner."""

from __future__ import annotations

import sys
from collections.abc import Callable

import rclpy
from bag_dynamics_training.errors import BagDynamicsError
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node


def run(make_node: Callable[[], Node], name: str, args: list[str] | None = None) -> None:
    """
    Spin the node ``make_node`` builds until SIGINT or shutdown.

    A node that cannot start (a bad parameter, a bundle or scene error) ends
    the process with status 1 and one fatal line naming the problem.
    """
    rclpy.init(args=args)
    try:
        node = make_node()
    except (BagDynamicsError, ParameterException) as error:
        rclpy.logging.get_logger(name).fatal(f"cannot start: {error}")
        rclpy.try_shutdown()
        sys.exit(1)
    except KeyboardInterrupt:  # Ctrl-C while starting (a scene settling, a bundle loading): a quiet end
        rclpy.try_shutdown()
        return
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
