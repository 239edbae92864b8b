# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""
What the package's command-line clients of the node share.

``replay`` and ``example_client`` parse their own options (ROS arguments,
``--ros-args ... --``, may stand anywhere and go to rclpy), run one node
under ``--namespace``, call the node's services with :func:`call` (which
sends a call again when its answer is lost) and report a BagDynamicsError as
one line and exit status 2.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from typing import Any

import rclpy
from bag_dynamics_training.errors import BagDynamicsError
from rclpy.client import Client
from rclpy.executors import Executor
from rclpy.node import Node
from rclpy.utilities import remove_ros_args

# Seconds without an answer before a call is sent again, doubled at each resend: a 60-step rollout takes
# about 0.1 s, so a silence this long is an answer lost, not a slow one (and a resent call queued behind a
# slow one is only wasted work: predictions have no side effects).
RESEND_AFTER = 5.0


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


def call(
    node: Node,
    client: Client,
    request: Any,
    timeout: float,
    resend_after: float = RESEND_AFTER,
    executor: Executor | None = None,
) -> tuple[Any, int]:
    """
    Call ``client``'s service and return (its response, how many times the call was sent again).

    DDS may drop the answer to a client whose response reader the server has
    not matched yet (a known rmw race for new clients, after
    ``wait_for_service`` already saw the server), and that call would wait
    forever: a call with no answer after ``resend_after`` s (doubled at each
    resend) is withdrawn and sent again, until ``timeout`` s have passed in
    all. Raises BagDynamicsError then. ``executor``: the one that spins
    ``node`` (default rclpy's global executor).
    """
    deadline = time.monotonic() + timeout
    wait, resent = resend_after, 0
    while True:
        future = client.call_async(request)
        rclpy.spin_until_future_complete(node, future, executor=executor,
                                         timeout_sec=max(0.0, min(wait, deadline - time.monotonic())))  # fmt: skip
        if future.done():
            return future.result(), resent
        client.remove_pending_request(future)
        if time.monotonic() >= deadline:
            raise BagDynamicsError(
                f"{node.resolve_service_name(client.srv_name)} did not answer within {timeout:g} s "
                f"(the call sent {resent + 1} times)"
            )
        resent, wait = resent + 1, 2 * wait
