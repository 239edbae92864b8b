# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""
``replay``: evaluate a running predictor_node on a dataset bag, over DDS.

    ros2 run bag_dynamics_predictor replay BAG --out REPORT [--rate fast|recorded]

Every prediction the offline evaluation makes (single steps over all frames,
60-step rollouts in each mode) is asked of the node through its
``predict_rollout`` service, one scene at a time, so the errors measure the
node itself; the report (results.json, CSV, PNG) is the offline evaluation's,
and so are its numbers, to float tolerance. the rosbag2 folder ``replay/`` (MCAP) holds the ground
truth and the node's mixed-horizon predictions side by side, for Foxglove.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
import torch
from bag_dynamics_msgs.msg import Action
from bag_dynamics_msgs.srv import PredictRollout
from bag_dynamics_training.bags import schema
from bag_dynamics_training.dataset.cache import load_episodes
from bag_dynamics_training.errors import BagDynamicsError
from bag_dynamics_training.model.evaluate import evaluate
from bag_dynamics_training.model.report import markdown
from bag_dynamics_training.scene import SceneState
from rclpy.node import Node
from rclpy.serialization import serialize_message
from std_msgs.msg import Header
from torch import Tensor

from bag_dynamics_predictor.markers import edges
from bag_dynamics_predictor.point_cloud import keypoints_to_cloud, spheres_to_cloud
from bag_dynamics_predictor.requests import action_message, rollout_request
from bag_dynamics_predictor.rollout_adapter import pose_array, pose_array_points, rollout_arrays
from bag_dynamics_predictor.tool import call, run_tool

PROG = "replay"
SERVICE = "predict_rollout"  # relative, like every name here: -r __ns:=... moves them all
DISCOVERY_TIMEOUT = 60.0  # s: the first match and the warm-up rollout on a loaded machine


class ReplayError(BagDynamicsError):
    """The node refused a request or did not answer."""


class ServicePredictor:
    """
    The scripted predictor's ``step`` / ``rollout``, answered by the node.

    Each scene of a batch becomes one service request, answered with the
    rollout's flat arrays; with ``include_poses`` with its PoseArrays too,
    which are then what is read.
    """

    def __init__(
        self, node: Node, controlled: int, time_step: float, timeout: float = 60.0, rate: str = "fast"
    ) -> None:
        self.node = node
        self.controlled = controlled
        self.time_step = time_step  # the recording's frame period: every action's time_step
        self.timeout = timeout
        self.rate = rate
        self.include_poses = False
        self.client = node.create_client(PredictRollout, SERVICE)
        self.name = node.resolve_service_name(SERVICE)
        if not self.client.wait_for_service(timeout_sec=timeout):
            raise ReplayError(f"{self.name} is not offered: is predictor_node running on this ROS_DOMAIN_ID?")
        self.round_trips: list[float] = []
        self.resent = 0  # calls sent again after a lost answer (tool.call)
        self.recorded: list[tuple[np.ndarray, np.ndarray]] = []  # mixed-horizon rollouts, for the bag

    def step(self, mode: int, horizon: int, keypoints: Tensor, grasped: Tensor, connectivity: Tensor,
             spheres: Tensor, sphere_radii: Tensor, sphere_mask: Tensor, action_start: Tensor, action_end: Tensor,
             action_radius: Tensor, previous_keypoints: Tensor, previous_spheres: Tensor,
             ) -> tuple[Tensor, Tensor]:  # fmt: skip
        if horizon != 1:
            raise ReplayError("the node's service predicts rollouts of 1-step predictions; horizon must be 1")
        trajectory = torch.stack([action_start, action_end], dim=1)
        kp, sp = self.rollout(mode, 1, keypoints, grasped, connectivity, spheres, sphere_radii, sphere_mask,
                              trajectory, action_radius, previous_keypoints, previous_spheres)  # fmt: skip
        return kp[:, 0], sp[:, 0]

    def rollout(self, mode: int, steps: int, keypoints: Tensor, grasped: Tensor, connectivity: Tensor,
                spheres: Tensor, sphere_radii: Tensor, sphere_mask: Tensor, trajectory: Tensor,
                action_radius: Tensor, previous_keypoints: Tensor, previous_spheres: Tensor,
                ) -> tuple[Tensor, Tensor]:  # fmt: skip
        b = keypoints.shape[0]
        out_kp = np.zeros((b, steps, keypoints.shape[1], 3), np.float32)
        out_sp = np.repeat(spheres.numpy()[:, None], steps, axis=1)  # padding slots stay as given
        for i in range(b):
            valid = sphere_mask[i].numpy()
            state = SceneState(keypoints[i].numpy(), grasped[i].numpy(), spheres[i].numpy()[valid],
                               sphere_radii[i].numpy()[valid], previous_keypoints[i].numpy(),
                               previous_spheres[i].numpy()[valid])  # fmt: skip
            request = rollout_request(state, trajectory[i].numpy(), controlled_object=self.controlled,
                                      radius=float(action_radius[i]), time_step=self.time_step,
                                      header=self._header(), steps=steps, mode=mode)  # fmt: skip
            request.include_poses = self.include_poses
            response = self._call(request)
            if self.include_poses:
                out_kp[i] = [pose_array_points(a) for a in response.rollout.keypoints]
                predicted_spheres = np.array([pose_array_points(a) for a in response.rollout.spheres])
            else:
                out_kp[i], predicted_spheres = rollout_arrays(response.rollout)
            if valid.any():
                out_sp[i][:, valid] = predicted_spheres
            if mode == 3 and steps > 1:
                self.recorded.append((out_kp[i], out_sp[i][:, valid]))
        return torch.from_numpy(out_kp), torch.from_numpy(out_sp)

    def _header(self) -> Header:
        """Return the current clouds' header: stamped at 1 s, so the previous state's stamp stays positive."""
        header = Header(frame_id=schema.DATA_FRAME)
        header.stamp.sec = 1
        return header

    def _call(self, request: PredictRollout.Request) -> PredictRollout.Response:
        start = time.perf_counter()
        response, resent = call(self.node, self.client, request, self.timeout)
        elapsed = time.perf_counter() - start
        self.resent += resent
        if not resent:  # a resent call's time holds the silence before it: not a round trip
            self.round_trips.append(elapsed)
        if not response.success:
            raise ReplayError(f"the node refused a request: {response.message}")
        if self.rate == "recorded":  # one request per recorded frame, as a live robot would send
            time.sleep(max(0.0, self.time_step - elapsed))
        return response


def write_replay_bag(
    path: Path, episodes: list, recorded: list[tuple[np.ndarray, np.ndarray]], pairs: np.ndarray
) -> Path:
    """
    Write ground truth beside the node's predictions, per frame, as a rosbag2 folder.

    Ground truth: clouds and grey markers; predictions (mixed-horizon):
    PoseArray and coloured markers. The MCAP file is named as rosbag2 names
    it (``<folder>_0.mcap``).
    """
    import yaml
    from bag_dynamics_training.atomic import staged
    from rosbags.rosbag2 import StoragePlugin, Writer

    from bag_dynamics_predictor.markers import rollout_markers

    store = schema.typestore()
    with staged(path, nest=True) as bag:
        with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
            truth_kp = writer.add_connection("/truth/keypoints", schema.POINT_CLOUD, typestore=store)
            truth_sp = writer.add_connection("/truth/spheres", schema.POINT_CLOUD, typestore=store)
            pred_kp = writer.add_connection("/predicted/keypoints", "geometry_msgs/msg/PoseArray", typestore=store)
            pred_sp = writer.add_connection("/predicted/spheres", "geometry_msgs/msg/PoseArray", typestore=store)
            marker_type = "visualization_msgs/msg/MarkerArray"
            truth_markers = writer.add_connection("/truth/markers", marker_type, typestore=store)
            pred_markers = writer.add_connection("/predicted/markers", marker_type, typestore=store)
            t0 = 1_000_000_000
            for e, (episode, (kp, sp)) in enumerate(zip(episodes, recorded, strict=False)):
                for k in range(kp.shape[0] + 1):
                    stamp = t0 + round((e * (episode.num_frames + 10) + k) * episode.time_step * 1e9)
                    header = Header(frame_id=schema.DATA_FRAME)
                    header.stamp.sec, header.stamp.nanosec = divmod(stamp, 1_000_000_000)
                    radii = episode.sphere_radii[k]
                    clouds = (keypoints_to_cloud(episode.keypoints[k], episode.grasped[k], header),
                              spheres_to_cloud(episode.spheres[k], radii, header))  # fmt: skip
                    writer.write(truth_kp, stamp, serialize_message(clouds[0]))
                    writer.write(truth_sp, stamp, serialize_message(clouds[1]))
                    truth = rollout_markers(header, episode.keypoints[k : k + 1], episode.spheres[k : k + 1], radii,
                                            pairs, colour=TRUTH_COLOUR)  # fmt: skip
                    writer.write(truth_markers, stamp, serialize_message(truth))
                    if k:
                        writer.write(pred_kp, stamp, serialize_message(pose_array(kp[k - 1], header)))
                        writer.write(pred_sp, stamp, serialize_message(pose_array(sp[k - 1], header)))
                        predicted = rollout_markers(header, kp[k - 1 : k], sp[k - 1 : k], radii[: sp.shape[1]], pairs)
                        writer.write(pred_markers, stamp, serialize_message(predicted))
        # rosbags names the file <folder>.mcap, rosbag2 <folder>_0.mcap: rename it and say so in the metadata.
        named = bag / f"{path.name}_0.mcap"
        (bag / f"{path.name}.mcap").rename(named)
        meta_path = bag / "metadata.yaml"
        meta = yaml.safe_load(meta_path.read_text())
        info = meta["rosbag2_bagfile_information"]
        info["relative_file_paths"] = [named.name]
        for entry in info.get("files", []):
            entry["path"] = named.name
        meta_path.write_text(yaml.safe_dump(meta, sort_keys=False))
    return path


TRUTH_COLOUR = (0.6, 0.6, 0.6)


def latency(
    predictor: ServicePredictor, episode: object, repeats: int = 20, include_poses: bool = False
) -> dict[str, float]:
    """Service round trip of a 60-step mixed-horizon rollout (p50, p99 in ms); ``include_poses``: with PoseArrays."""
    steps = min(60, episode.num_frames - 1)
    inputs = _scene_tensors(episode, steps)
    predictor.round_trips.clear()
    predictor.include_poses = include_poses
    try:
        for _ in range(repeats):
            predictor.rollout(3, steps, *inputs)
    finally:
        predictor.include_poses = False
    times = np.array(predictor.round_trips) * 1000
    return {"steps": steps, "p50_ms": float(np.percentile(times, 50)), "p99_ms": float(np.percentile(times, 99))}


def topic_latency(node: Node, episode: object, repeats: int = 20) -> dict[str, float]:
    """From publishing an action (after fresh clouds) to receiving the node's Rollout."""
    from bag_dynamics_msgs.msg import Rollout
    from sensor_msgs.msg import PointCloud2

    keypoints = node.create_publisher(PointCloud2, "keypoints", 10)
    spheres = node.create_publisher(PointCloud2, "spheres", 10)
    actions = node.create_publisher(Action, "action", 10)
    arrived: list[float] = []
    rollouts = node.create_subscription(Rollout, "rollout", lambda _: arrived.append(time.perf_counter()), 10)
    steps = min(60, episode.num_frames - 1)
    action = action_message(episode.controlled[: steps + 1], episode.controlled_object, episode.controlled_radius,
                            episode.time_step)  # fmt: skip
    sent_clouds = itertools.count()

    def next_clouds() -> Header:
        # Frame 0 is at rest, so every frame after it is frame 0 again. Each round trip sends one new
        # cloud per topic, a time step after the last: the last one is the new cloud's previous state
        # (for a history bundle). An action the node takes before this round's clouds arrive (they
        # come on other topics) then finds the last round's clouds and their previous state.
        # Resending a previous state every round instead made the latest cloud an old one there.
        header = Header(frame_id=schema.DATA_FRAME)
        header.stamp.sec, header.stamp.nanosec = divmod(100 * 10**9 + next(sent_clouds) * 10**8, 10**9)
        keypoints.publish(keypoints_to_cloud(episode.keypoints[0], episode.grasped[0], header))
        spheres.publish(spheres_to_cloud(episode.spheres[0], episode.sphere_radii[0], header))
        return header

    # Discovery both ways: the node's subscriptions must match our publishers, and its rollout
    # publisher our new subscription, or the first rollout is published to nobody.
    deadline = time.monotonic() + DISCOVERY_TIMEOUT
    while time.monotonic() < deadline and not (
        min(keypoints.get_subscription_count(), spheres.get_subscription_count(), actions.get_subscription_count())
        and rollouts.get_publisher_count()
    ):
        rclpy.spin_once(node, timeout_sec=0.1)

    def round_trip(wait: float) -> float | None:
        action.header = next_clouds()
        rclpy.spin_once(node, timeout_sec=0.05)
        arrived.clear()
        sent = time.perf_counter()
        actions.publish(action)
        end = time.monotonic() + wait
        while not arrived and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.01)
        return (arrived[0] - sent) * 1000 if arrived else None

    # The warm-up is not counted and is retried: the clouds go best-effort (sensor QoS), so one can be
    # lost while the matching settles.
    next_clouds()  # the first round trip's previous state
    deadline = time.monotonic() + DISCOVERY_TIMEOUT
    while round_trip(5.0) is None:
        if time.monotonic() > deadline:
            raise ReplayError(f"the node published no rollout for an action within {DISCOVERY_TIMEOUT:.0f} s")
    times = []
    for _ in range(repeats):
        took = round_trip(30.0)
        if took is None:
            raise ReplayError("the node published no rollout for an action within 30 s")
        times.append(took)
    times = np.array(times)
    return {"steps": steps, "p50_ms": float(np.percentile(times, 50)), "p99_ms": float(np.percentile(times, 99))}


def _scene_tensors(episode: object, steps: int) -> tuple[Tensor, ...]:
    m = episode.spheres.shape[1]
    return (
        torch.from_numpy(episode.keypoints[:1].copy()), torch.from_numpy(episode.grasped[:1].copy()),
        torch.zeros(1), torch.from_numpy(episode.spheres[:1].copy()), torch.from_numpy(episode.sphere_radii[:1].copy()),
        torch.ones(1, m, dtype=torch.bool), torch.from_numpy(episode.controlled[None, : steps + 1].copy()),
        torch.tensor([episode.controlled_radius], dtype=torch.float32),
        torch.from_numpy(episode.keypoints[:1].copy()), torch.from_numpy(episode.spheres[:1].copy()),
    )  # fmt: skip


def read_baselines(bundle: Path, task_index: int) -> tuple[tuple[list[float], str] | None, tuple[Any, str] | None]:
    """
    Return the damped-velocity factors and the linear baselines fitted on ``bundle``'s training data.

    Either is None where the bundle predates it. Refuses a bundle of another
    task than the replayed bag's: its baselines, and the model the node would
    be compared against, belong to another scene.
    """
    from bag_dynamics_training.model.bundle import read_manifest
    from bag_dynamics_training.model.linear import LinearBaselines

    manifest = read_manifest(bundle)
    bundle_task = manifest["task"].get("index")
    if bundle_task != task_index:
        raise ReplayError(
            f"--bundle {bundle}: its field task.index is {bundle_task}, the bag's episodes are of task "
            f"{task_index}; give the bundle of task {task_index} (and run the node with it)"
        )
    baselines = manifest.get("baselines") or {}
    where = f"training data of bundle {bundle.name}"
    damping = (baselines["damping"], where) if "damping" in baselines else None
    linear = (LinearBaselines.from_dict(baselines["linear"]), where) if "linear" in baselines else None
    return damping, linear


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    parser.add_argument("bag", type=Path, help="a dataset bag folder (e.g. a test split)")
    parser.add_argument("--out", type=Path, required=True, help="report folder")
    parser.add_argument("--split", default="test", help="name of the bag's split in the report")
    parser.add_argument("--steps", type=int, default=60, help="long-horizon rollout length (default 60)")
    parser.add_argument("--episodes", type=int, default=0,
                        help="replay only the bag's first N episodes (default 0: all)")  # fmt: skip
    parser.add_argument("--rate", choices=["fast", "recorded"], default="fast",
                        help="fast: as fast as the node answers; recorded: one request per recorded frame")  # fmt: skip
    parser.add_argument(
        "--latency-repeats", type=int, default=20, help="timed round trips per latency figure (default 20)"
    )
    parser.add_argument("--timeout", type=float, default=60.0, help="seconds to wait for each answer")
    parser.add_argument("--namespace", default="/bag_dynamics",
                        help="the node's namespace (default /bag_dynamics, the launch file's); "
                             "--ros-args -r __ns:=... overrides it")  # fmt: skip
    parser.add_argument("--bundle", type=Path,
                        help="the node's bundle: its training data's damped-velocity factors and linear baselines "
                             "are the baselines (default: fitted on the replayed bag)")  # fmt: skip
    return run_tool(PROG, parser, argv, "bag_dynamics_replay", _replay)


def _replay(node: Node, args: argparse.Namespace) -> int:
    contents = load_episodes(args.bag)
    if args.episodes > 0:
        contents.episodes = contents.episodes[: args.episodes]
    task_index = int(contents.episodes[0].meta["task_index"])
    damping, linear = read_baselines(args.bundle, task_index) if args.bundle else (None, None)
    predictor = ServicePredictor(node, contents.episodes[0].controlled_object, contents.episodes[0].time_step,
                                 args.timeout, args.rate)  # fmt: skip
    results = evaluate(predictor, contents.spec, {args.split: contents.episodes}, args.out, steps=args.steps,
                       title="replay through predictor_node", damping=damping, linear=linear,
                       progress=True)  # fmt: skip
    pairs = edges(contents.spec.connectivity())
    write_replay_bag(args.out / "replay", contents.episodes, predictor.recorded, pairs)
    results["latency_60_step_rollout"] = latency(predictor, contents.episodes[0], args.latency_repeats)
    results["latency_60_step_rollout_with_poses"] = latency(predictor, contents.episodes[0], args.latency_repeats,
                                                            include_poses=True)  # fmt: skip
    results["latency_topic_to_rollout"] = topic_latency(node, contents.episodes[0], args.latency_repeats)
    results["service_calls_resent"] = predictor.resent  # after a lost answer (tool.call); not in the latencies
    (args.out / "results.json").write_text(json.dumps(results, indent=1))
    manifest = {"task": {"index": task_index,
                         "stem": contents.custom.get(schema.META_TASK, "?")}}  # fmt: skip
    report = markdown(results, manifest)
    lat = results["latency_60_step_rollout"]
    heavy = results["latency_60_step_rollout_with_poses"]
    topic = results["latency_topic_to_rollout"]
    report += (f"\n## Latency\n\nService round trip of a {lat['steps']}-step mixed-horizon rollout: "
               f"p50 {lat['p50_ms']:.1f} ms, p99 {lat['p99_ms']:.1f} ms (the default answer, flat arrays); "
               f"p50 {heavy['p50_ms']:.1f} ms, p99 {heavy['p99_ms']:.1f} ms with include_poses. Action published to "
               f"rollout received ({topic['steps']} steps, the node's mode): p50 {topic['p50_ms']:.1f} ms, "
               f"p99 {topic['p99_ms']:.1f} ms.\n")  # fmt: skip
    (args.out / "report.md").write_text(report)
    print(report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
