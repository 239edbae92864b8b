# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""
Ask a running predictor_node for a rollout of a dataset scene and print it.

``ros2 run bag_dynamics_predictor example_client BAG``.

The smallest complete use of the service: frame 0 of an episode of a dataset
bag (a scene at rest, so it is its own previous state), the episode's planned
motion of the controlled object as the action, a ``--steps`` rollout in the
node's default mode; it prints how far the bag's keypoints are predicted to
move, next to how far they moved in the recording.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from bag_dynamics_msgs.srv import PredictRollout
from bag_dynamics_training.bags import schema
from bag_dynamics_training.dataset.cache import load_episodes
from bag_dynamics_training.errors import BagDynamicsError
from bag_dynamics_training.scene import SceneState
from rclpy.node import Node
from std_msgs.msg import Header

from bag_dynamics_predictor.requests import rollout_request
from bag_dynamics_predictor.rollout_adapter import rollout_arrays
from bag_dynamics_predictor.tool import call, run_tool

PROG = "example_client"


def build_request(episode: object, steps: int) -> PredictRollout.Request:
    """Frame 0 of ``episode`` (at rest: its own previous state) and its planned trajectory as a request."""
    state = SceneState.at_rest(episode.keypoints[0], episode.grasped[0], episode.spheres[0], episode.sphere_radii[0])
    return rollout_request(state, episode.controlled, controlled_object=int(episode.controlled_object),
                           radius=float(episode.controlled_radius), time_step=episode.time_step,
                           header=Header(frame_id=schema.DATA_FRAME), steps=steps)  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    parser.add_argument("bag", type=Path, help="a dataset bag folder (e.g. models/task1/test_bag)")
    parser.add_argument("--episode", type=int, default=0, help="which episode of the bag (default 0)")
    parser.add_argument("--steps", type=int, default=30, help="rollout length in the bag's steps (default 30)")
    parser.add_argument("--namespace", default="/bag_dynamics", help="the node's namespace (default /bag_dynamics)")
    parser.add_argument("--timeout", type=float, default=30.0,
                        help="seconds to wait for the service, and for its answer (default 30)")  # fmt: skip
    return run_tool(PROG, parser, argv, "bag_dynamics_example_client", _ask)


def _ask(node: Node, args: argparse.Namespace) -> int:
    episodes = load_episodes(args.bag).episodes
    if not 0 <= args.episode < len(episodes):
        raise BagDynamicsError(f"{args.bag}: --episode {args.episode}, the bag has {len(episodes)} episodes")
    episode = episodes[args.episode]
    steps = min(args.steps, episode.num_frames - 1)
    client = node.create_client(PredictRollout, "predict_rollout")
    if not client.wait_for_service(timeout_sec=args.timeout):
        raise BagDynamicsError(f"{node.resolve_service_name('predict_rollout')} is not offered")
    request = build_request(episode, steps)
    response, _ = call(node, client, request, args.timeout)
    if not response.success:
        raise BagDynamicsError(f"the node refused: {response.message}")
    final = rollout_arrays(response.rollout)[0][-1]  # (steps, K, 3): the last step's keypoints
    predicted = 1000 * np.linalg.norm(final - episode.keypoints[0], axis=1)
    recorded = 1000 * np.linalg.norm(episode.keypoints[steps] - episode.keypoints[0], axis=1)
    error = 1000 * np.linalg.norm(final - episode.keypoints[steps], axis=1)
    print(f"{response.message}: keypoints move {predicted.mean():.1f} mm on average (at most "
          f"{predicted.max():.1f} mm) after {steps * episode.time_step:.1f} s; recorded {recorded.mean():.1f} mm; "
          f"mean error {error.mean():.1f} mm")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
