# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""
What the package's command-line clients of the node share.

``replay`` and ``example_client`` parse their own options (ROS arguments,
``--ros-args ... --``, may stand anywhere and go to rclpy), run one node
under ``--namespace`` and report a BagDynamicsError as one line and exit
status 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

import rclpy
from bag_dynamics_training.errors import BagDynamicsError
from rclpy.node import Node
from rclpy.utilities import remove_ros_args


def run_tool(
    prog: str,
    parser: argparse.ArgumentParser,
    argv: list[str] | None,
    node_name: str,
    body: Callable[[Node, argparse.Namespace], int],
) -> int:
    """Run ``body(node, args)`` with rclpy up; the parser must have ``--namespace``."""
    argv = sys.argv[1:] if argv is None else argv
    args = parser.parse_args(remove_ros_args([prog, *argv])[1:])
    rclpy.init(args=[prog, *argv])
    node = Node(node_name, namespace=args.namespace)
    try:
        return body(node, args)
    except BagDynamicsError as error:
        print(f"{prog}: {error}", file=sys.stderr)
        return 2
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
