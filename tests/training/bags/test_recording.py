"""A robot's plain recording of the node's input topics (30 Hz with jitter, a
pause, an unrelated topic) becomes a dataset bag at 10 Hz that training takes."""

from __future__ import annotations

import numpy as np
import pytest
from bag_dynamics_training.bags import schema
from bag_dynamics_training.bags.convert import BagMessages
from bag_dynamics_training.bags.read import read_bag
from bag_dynamics_training.bags.recording import import_recording
from bag_dynamics_training.cli import main
from bag_dynamics_training.clouds import pack_keypoints, pack_spheres
from bag_dynamics_training.errors import DatasetError
from bag_dynamics_training.tasks import task
from rosbags.rosbag2 import StoragePlugin, Writer
from support import SMALL_SPEC

K = SMALL_SPEC.num_keypoints


def _state(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Keypoints, sphere and effector at time t: everything drifts along x."""
    base = np.stack([np.linspace(-0.1, 0.1, K), np.zeros(K), np.full(K, 0.05)], axis=1)
    kp = (base + np.array([0.01 * t, 0.0, 0.0])).astype(np.float32)
    sphere = np.array([[0.2 + 0.02 * t, 0.0, 0.03]], np.float32)
    effector = np.array([0.3 - 0.05 * t, 0.0, 0.03], np.float32)
    return kp, sphere, effector


def record(path, spans=((0.0, 2.0), (5.0, 6.5)), controlled=0, rate=30.0, seed=0):
    """A rosbag2 recording like `ros2 bag record` of a robot's topics would hold."""
    rng = np.random.default_rng(seed)
    messages = BagMessages()
    store = messages.store
    pushing = task(1)
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        kp_c = writer.add_connection(schema.KEYPOINTS_TOPIC, schema.POINT_CLOUD, typestore=store)
        sp_c = writer.add_connection(schema.SPHERES_TOPIC, schema.POINT_CLOUD, typestore=store)
        ac_c = writer.add_connection(schema.ACTION_TOPIC, schema.ACTION, typestore=store)
        other = writer.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=store)
        for start, end in spans:
            for t in np.arange(start, end, 1 / rate):
                ns = int(1e9 * (100 + t + rng.uniform(-0.004, 0.004)))  # sensor jitter
                kp, sphere, effector = _state(t)
                writer.write(kp_c, ns, store.serialize_cdr(
                    messages.cloud(pack_keypoints(kp, np.zeros(K, bool)), ns), schema.POINT_CLOUD))  # fmt: skip
                writer.write(sp_c, ns + 1000, store.serialize_cdr(
                    messages.cloud(pack_spheres(sphere, np.array([0.03], np.float32)), ns + 1000),
                    schema.POINT_CLOUD))  # fmt: skip
                action = messages.action(pushing, np.stack([effector, effector]), 0.03, ns + 2000)
                action.controlled_object = controlled
                writer.write(ac_c, ns + 2000, store.serialize_cdr(action, schema.ACTION))
                empty = np.zeros(0, np.float64)
                joints = store.types["sensor_msgs/msg/JointState"](header=messages.header(ns), name=[], position=empty,
                                                                   velocity=empty, effort=empty)  # fmt: skip
                writer.write(other, ns, store.serialize_cdr(joints, "sensor_msgs/msg/JointState"))
    return path


def test_a_recording_becomes_10_hz_episodes_split_at_the_pause(tmp_path):
    bag = import_recording(record(tmp_path / "rec"), tmp_path / "dataset", SMALL_SPEC, task(1))
    contents = read_bag(bag)
    assert contents.spec == SMALL_SPEC and contents.custom[schema.META_SOURCE] == "recorded"
    frames = [e.num_frames for e in contents.episodes]
    # Ticks 0.0 .. 2.0 s and 5.0 .. 6.5 s (the last clouds, 1.967 and 6.467 s, lie within half a step).
    assert frames == [21, 16], frames
    first = contents.episodes[0]
    assert first.meta["source"] == 2 and first.meta["name"] == "rec#0" and first.meta["task_index"] == 1
    # Each frame is the recording's state nearest to its 0.1 s tick (within the jitter and 1/30 s).
    for k in (0, 7, 19):
        kp, sphere, effector = _state(0.1 * k)
        np.testing.assert_allclose(first.keypoints[k], kp, atol=0.01 * (1 / 30 + 0.01))
        np.testing.assert_allclose(first.spheres[k], sphere, atol=0.02 * (1 / 30 + 0.01))
        np.testing.assert_allclose(first.controlled[k], effector, atol=0.05 * (1 / 30 + 0.01))
    assert first.controlled_radius == pytest.approx(0.03) and first.controlled_object == 0


def test_training_takes_an_imported_recording(tmp_path, capsys):
    from bag_dynamics_training.model.config import ModelConfig, TrainConfig
    from bag_dynamics_training.model.train import train

    spec = tmp_path / "spec.json"
    spec.write_text(SMALL_SPEC.to_json())
    bags = []
    for split, seed in (("train", 1), ("valid", 2)):
        out = tmp_path / f"dataset_{split}"
        args = ["import-recording", str(record(tmp_path / f"rec_{split}", seed=seed)), "--spec", str(spec), "--task",
                "1", "--split", split, "--out", str(out)]  # fmt: skip
        assert main(args) == 0 and str(out) in capsys.readouterr().out
        bags.append(out)
    config = TrainConfig(module="ppm", horizon=1, batch_size=8, max_epochs=1, model=ModelConfig(processing_steps=2))
    summary = train(config, [bags[0]], [bags[1]], tmp_path / "run", progress=False)
    assert np.isfinite(summary["best_valid_loss"])
    # Trained on the recording's own 10 Hz frames: the (t, t + 1) pairs of each imported episode from
    # t = 1 (HorizonSamples), and normalization statistics fitted on them.
    for name, bag in (("train", bags[0]), ("valid", bags[1])):
        episodes = read_bag(bag).episodes
        assert len(episodes) == 2
        assert summary[f"{name}_samples"] == sum(e.num_frames - 1 - config.horizon for e in episodes) > 0
    assert [str(b) for b in summary["bags"]["train"]] == [str(bags[0])]
    assert summary["normalization"]["node"]["std"][0] != 1.0


def test_bad_recordings_are_refused(tmp_path):
    rec = record(tmp_path / "rec", controlled=1)
    with pytest.raises(DatasetError, match=r"actions control objects \[1\], task 1 controls 0"):
        import_recording(rec, tmp_path / "a", SMALL_SPEC, task(1))
    short = record(tmp_path / "short", spans=((0.0, 0.3),))
    with pytest.raises(DatasetError, match="no episode of at least 6 frames at 10 Hz"):
        import_recording(short, tmp_path / "b", SMALL_SPEC, task(1))
    with pytest.raises(DatasetError, match="not a rosbag2 folder"):
        import_recording(tmp_path / "nothing", tmp_path / "c", SMALL_SPEC, task(1))
    assert not any(p.name.startswith(("a", "b", "c")) for p in tmp_path.iterdir())
