"""Replay through the node over DDS gives the offline evaluation's errors, and
writes a bag of ground truth beside the node's predictions."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest
from bag_dynamics_training.bags.convert import convert_task_file
from bag_dynamics_training.dataset.cache import load_episodes
from bag_dynamics_training.hdf5_layout import write_task_file
from bag_dynamics_training.model.bundle import load_bundle
from bag_dynamics_training.model.evaluate import evaluate
from bag_dynamics_training.synthetic import random_trajectory
from bag_dynamics_training.tasks import task
from support import ROOT, SMALL_SPEC

from .conftest import SERVICE_NAMESPACE

REPLAY = ROOT / "ros_ws" / "install" / "bag_dynamics_predictor" / "lib" / "bag_dynamics_predictor" / "replay"
# Both tools talk to the module's one node (it serves them in turn; replay's topic latency step uses its topics).
AT_NODE = ["--ros-args", "-r", f"__ns:={SERVICE_NAMESPACE}", "--"]


@pytest.fixture
def test_bag(tmp_path):
    rng = np.random.default_rng(11)
    folder = tmp_path / "gen"
    trajectories = [random_trajectory(rng, task(1), SMALL_SPEC, index=i, frames=7, num_spheres=1 + i % 2)
                    for i in range(3)]  # fmt: skip
    path = write_task_file(folder / task(1).file_name("test"), trajectories)
    (folder / "keypoint_spec.json").write_text(SMALL_SPEC.to_json())
    return convert_task_file(path, tmp_path / "bags", progress=False)


@pytest.mark.dds
def test_replay_through_the_node_equals_offline_evaluation(service_node, bundle, test_bag, tmp_path):
    out = tmp_path / "replay_report"
    result = subprocess.run([str(REPLAY), *AT_NODE, str(test_bag), "--out", str(out), "--steps", "5",
                             "--latency-repeats", "3"], capture_output=True, text=True, timeout=300)  # fmt: skip
    assert result.returncode == 0, result.stdout + result.stderr
    replayed = json.loads((out / "results.json").read_text())

    offline = evaluate(load_bundle(bundle).predictor, SMALL_SPEC, {"test": load_episodes(test_bag).episodes},
                       tmp_path / "offline", steps=5)  # fmt: skip
    for model, parts in offline["single_step"]["test"].items():
        for part, figures in parts.items():
            got = replayed["single_step"]["test"][model][part]
            assert got["count"] == figures["count"]
            assert got["mean"] == pytest.approx(figures["mean"], abs=1e-5), (model, part)
            assert got["std"] == pytest.approx(figures["std"], abs=1e-5), (model, part)
    for model, figures in offline["long_horizon"]["pushing"].items():
        np.testing.assert_allclose(replayed["long_horizon"]["pushing"][model]["keypoints_mean"],
                                   figures["keypoints_mean"], atol=1e-5, err_msg=model)  # fmt: skip
    # The fixture's APM splits the nodes: the modes differ, so a node that ran one mode for another would fail.
    single = replayed["single_step"]["test"]
    assert single["one-stage"]["keypoints"]["mean"] != pytest.approx(single["two-stage"]["keypoints"]["mean"])
    long = replayed["long_horizon"]["pushing"]
    assert long["two-stage"]["keypoints_mean"] != pytest.approx(long["mixed-horizon"]["keypoints_mean"])
    assert long["one-stage"]["keypoints_mean"] != pytest.approx(long["two-stage"]["keypoints_mean"])
    for key in ("latency_60_step_rollout", "latency_60_step_rollout_with_poses"):  # arrays, then with PoseArrays
        latency = replayed[key]
        assert latency["steps"] == 6 and 0 < latency["p50_ms"] <= latency["p99_ms"], key
    assert replayed["latency_topic_to_rollout"]["p50_ms"] > 0
    for name in ("report.md", "single_step.csv", "long_horizon_pushing.png"):
        assert (out / name).stat().st_size > 0

    from rosbags.highlevel import AnyReader

    assert sorted(p.name for p in (out / "replay").iterdir()) == ["metadata.yaml", "replay_0.mcap"]  # rosbag2's names
    with AnyReader([out / "replay"]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        markers = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages()
                   if c.topic == "/predicted/markers"]  # fmt: skip
    assert counts["/truth/keypoints"] == 3 * 6 and counts["/predicted/keypoints"] == 3 * 5
    assert counts["/truth/markers"] == 3 * 6 and counts["/predicted/markers"] == 3 * 5
    lines = [m for m in markers[0].markers if m.ns == "keypoints"]
    assert len(lines) == 1 and len(lines[0].points) == 2 * int(SMALL_SPEC.connectivity().sum()) // 2


@pytest.mark.dds
def test_replay_without_a_node_fails_clearly(ros_domain, test_bag, tmp_path):
    # ROS arguments anywhere on the line are the node's, not replay's (stripped with rclpy's helper).
    result = subprocess.run([str(REPLAY), "--ros-args", "-r", "__ns:=/nowhere", "--", str(test_bag),
                             "--out", str(tmp_path / "r"), "--timeout", "2"],
                            capture_output=True, text=True, timeout=120)  # fmt: skip
    assert result.returncode == 2, result.stderr
    assert "/nowhere/predict_rollout is not offered: is predictor_node running" in result.stderr


@pytest.mark.dds
def test_replay_refuses_a_bundle_of_another_task(ros_domain, test_bag, tmp_path):
    # The bag is task 1's; task 5's committed bundle would give the wrong baseline beside the wrong model.
    other = ROOT / "ros_ws" / "src" / "bag_dynamics_predictor" / "bundles" / "task5"
    result = subprocess.run([str(REPLAY), str(test_bag), "--out", str(tmp_path / "r"), "--bundle", str(other),
                             "--timeout", "2"], capture_output=True, text=True, timeout=120)  # fmt: skip
    assert result.returncode == 2, result.stdout + result.stderr
    assert f"--bundle {other}: its field task.index is 5, the bag's episodes are of task 1" in result.stderr
    assert not (tmp_path / "r").exists()


@pytest.mark.dds
def test_example_client_prints_the_nodes_prediction(service_node, test_bag):
    client = REPLAY.with_name("example_client")
    result = subprocess.run([str(client), *AT_NODE, str(test_bag), "--episode", "1", "--steps", "4"],
                            capture_output=True, text=True, timeout=120)  # fmt: skip
    assert result.returncode == 0, result.stdout + result.stderr
    assert "predicted 4 steps (mixed-horizon): keypoints move" in result.stdout and "mean error" in result.stdout
    missing = subprocess.run([str(client), str(test_bag), "--episode", "7"], capture_output=True, text=True,
                             timeout=120)  # fmt: skip
    assert missing.returncode == 2 and "--episode 7, the bag has 3 episodes" in missing.stderr
