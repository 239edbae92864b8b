"""HDF5 -> bag -> arrays, for both layouts; the bag opens with rosbags and with
the mcap reader; bad bags are refused; an interrupted conversion leaves no bag
that looks complete."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from bag_dynamics_training.bags import schema
from bag_dynamics_training.bags.convert import convert_folder, convert_task_file
from bag_dynamics_training.bags.read import read_bag
from bag_dynamics_training.errors import DatasetError
from bag_dynamics_training.hdf5_layout import TaskFile, write_task_file
from bag_dynamics_training.keypoints import published_spec
from bag_dynamics_training.synthetic import random_trajectory
from bag_dynamics_training.tasks import task
from support import SMALL_SPEC, kill_once


def _unity_to_rep103_by_hand(v):
    return np.stack([v[..., 2], -v[..., 0], v[..., 1]], axis=-1)


def test_published_layout_reads_back_exactly(published_file, tmp_path):
    import h5py

    path, _ = published_file
    bag = convert_task_file(path, tmp_path / "bags", progress=False)
    assert bag.name == "s3_soft_ballin_circle_f_ballnomove_noeffector_test"
    contents = read_bag(bag)
    spec = published_spec()
    assert contents.custom[schema.META_SOURCE] == "published"
    assert "source file frame: unity" in contents.custom[schema.META_FRAME]
    assert contents.spec == spec and len(contents.episodes) == 3
    with h5py.File(path) as f:
        for i, episode in enumerate(contents.episodes):
            cloth = _unity_to_rep103_by_hand(f["posCloth"][i])
            np.testing.assert_allclose(episode.keypoints, cloth[:, list(spec.keypoint_indices)], atol=1e-6)
            m = int(f["numRigid"][i])
            assert episode.spheres.shape == (12, m, 3)
            np.testing.assert_allclose(
                episode.spheres, _unity_to_rep103_by_hand(f["posRigid"][i, :, :m, :3]), atol=1e-6
            )
            np.testing.assert_array_equal(episode.sphere_radii, f["posRigid"][i, :, :m, 3])
            # The hand is the 6th grasped vertex of the left handle (the reference's choice).
            hand = cloth[np.arange(12), f["graspind_l"][i, :, 5]]
            np.testing.assert_allclose(episode.controlled, hand, atol=1e-6)
            assert episode.controlled_radius == pytest.approx(schema.HANDLE_RADIUS)
            held = set(f["graspind_l"][i, 0, : f["graspnum_l"][i, 0]]) | set(
                f["graspind_r"][i, 0, : f["graspnum_r"][i, 0]]
            )
            expected = [v in held for v in spec.keypoint_indices]
            np.testing.assert_array_equal(episode.grasped[0], expected)
            assert episode.grasped[0].any()
            assert episode.meta["task_index"] == 3 and episode.meta["split"] == 2
            assert episode.meta["source"] == 1 and episode.meta["trajectory_index"] == i


def test_generated_layout_reads_back_exactly(generated_file, tmp_path):
    path, trajectories = generated_file
    bag = convert_task_file(path, tmp_path / "bags", progress=False)
    contents = read_bag(bag)
    assert contents.custom[schema.META_SOURCE] == "generated" and contents.spec == SMALL_SPEC
    indices = list(SMALL_SPEC.keypoint_indices)
    for trajectory, episode in zip(trajectories, contents.episodes, strict=True):
        np.testing.assert_array_equal(episode.keypoints, trajectory.cloth[:, indices])
        np.testing.assert_array_equal(episode.spheres, trajectory.rigid[..., :3])
        np.testing.assert_array_equal(episode.controlled, trajectory.effector[:, :3])
        assert episode.controlled_radius == pytest.approx(trajectory.effector[0, 3])
        assert episode.meta["seed"] == trajectory.seed and episode.meta["source"] == 0
        assert episode.meta["name"] == trajectory.name and episode.meta["num_frames"] == 10


def test_bag_opens_with_rosbags_and_mcap(generated_file, tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader

    path, _ = generated_file
    bag = convert_task_file(path, tmp_path / "bags", include_mesh=True, progress=False)
    mcap_files = list(bag.glob("*.mcap"))
    assert len(mcap_files) == 1

    with AnyReader([bag], default_typestore=schema.typestore()) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts[schema.KEYPOINTS_TOPIC] == counts[schema.MESH_TOPIC] == 40
        assert counts[schema.EPISODE_TOPIC] == 4 and counts[schema.TF_STATIC_TOPIC] == 1

    # The mcap reader decodes with the schemas embedded in the file, as Foxglove does.
    seen = {}
    with mcap_files[0].open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        for schema_, channel, _, decoded in reader.iter_decoded_messages():
            seen.setdefault(channel.topic, (schema_.name, decoded))
    assert seen[schema.EPISODE_TOPIC][0] == "bag_dynamics_msgs/msg/Episode"
    assert seen[schema.EPISODE_TOPIC][1].task_index == 1
    assert seen[schema.ACTION_TOPIC][1].controlled_object == 0
    assert len(seen[schema.ACTION_TOPIC][1].positions) == 10  # frame 0 of a 10-frame episode: the whole plan
    cloud = seen[schema.KEYPOINTS_TOPIC][1]
    assert cloud.header.frame_id == schema.DATA_FRAME and cloud.width == SMALL_SPEC.num_keypoints
    tf = seen[schema.TF_STATIC_TOPIC][1].transforms[0]
    assert (tf.header.frame_id, tf.child_frame_id) == (schema.ROOT_FRAME, schema.DATA_FRAME)
    assert seen[schema.MESH_TOPIC][1].width == SMALL_SPEC.mesh_vertices


def test_truncated_mcap_is_refused(generated_file, tmp_path):
    path, _ = generated_file
    bag = convert_task_file(path, tmp_path / "bags", progress=False)
    mcap = next(bag.glob("*.mcap"))
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError, match=rf"{bag.name}: (cannot read the bag|episode .* lacks)"):
        read_bag(bag)


def test_bag_with_unknown_topics_is_refused(generated_file, tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer

    bag = tmp_path / "odd"
    store = schema.typestore()
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connection = writer.add_connection("/chatter", "std_msgs/msg/String", typestore=store)
        message = store.types["std_msgs/msg/String"](data="hi")
        writer.write(connection, 1, store.serialize_cdr(message, "std_msgs/msg/String"))
    with pytest.raises(DatasetError, match=r"odd: unknown topics \['/chatter'\]"):
        read_bag(bag)
    with pytest.raises(DatasetError, match="not a rosbag2 folder"):
        read_bag(tmp_path)


def test_existing_bag_is_not_overwritten_and_folders_skip_done(generated_file, tmp_path):
    path, _ = generated_file
    out = tmp_path / "bags"
    bag = convert_task_file(path, out, progress=False)
    with pytest.raises(DatasetError, match="already exists"):
        convert_task_file(path, out, progress=False)
    before = bag.stat().st_mtime_ns
    assert convert_folder(path.parent, out, progress=False) == [bag]
    assert bag.stat().st_mtime_ns == before


def test_interrupted_conversion_leaves_no_bag(generated_file, tmp_path, monkeypatch):
    path, _ = generated_file
    out = tmp_path / "bags"
    original = TaskFile.trajectory

    def interrupted(self, i):
        if i == 2:
            raise KeyboardInterrupt
        return original(self, i)

    monkeypatch.setattr(TaskFile, "trajectory", interrupted)
    with pytest.raises(KeyboardInterrupt):
        convert_task_file(path, out, progress=False)
    assert list(out.iterdir()) == []


@pytest.mark.slow
def test_killed_conversion_leaves_no_bag_and_reruns(tmp_path):
    rng = np.random.default_rng(3)
    t = task(2)
    folder = tmp_path / "generated"
    trajectories = [random_trajectory(rng, t, SMALL_SPEC, index=i, frames=61) for i in range(150)]
    path = write_task_file(folder / t.file_name("valid"), trajectories)
    (folder / "keypoint_spec.json").write_text(SMALL_SPEC.to_json())
    out = tmp_path / "bags"
    command = [
        sys.executable,
        "-m",
        "bag_dynamics_training.cli",
        "convert",
        str(path),
        "--out",
        str(out),
        "--quiet",
    ]
    kill_once(command, lambda: bool(list(out.glob(".*.partial-*/*/*.mcap"))), "conversion", timeout=60)
    assert not (out / path.stem).exists()
    assert [p.name for p in out.iterdir() if not p.name.startswith(".")] == []
    bag = convert_task_file(path, out, progress=False)
    assert len(read_bag(bag).episodes) == 150
    assert [p.name for p in out.iterdir()] == [bag.name]  # the killed run's staging folder is gone


def read_custom_data_of(bag):
    from bag_dynamics_training.bags.read import read_custom_data

    return read_custom_data(bag)


def _odd_bag(path, topics):
    """A bag with the given (topic, type, message) writes and no custom data."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = schema.typestore()
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        for topic, msgtype, message in topics:
            connection = writer.add_connection(topic, msgtype, typestore=store)
            writer.write(connection, 1, store.serialize_cdr(message(store), msgtype))
    return path


def test_bag_with_a_topic_of_the_wrong_type_is_refused(tmp_path):
    bag = _odd_bag(tmp_path / "typed", [(schema.KEYPOINTS_TOPIC, "std_msgs/msg/String",
                                         lambda store: store.types["std_msgs/msg/String"](data="hi"))])  # fmt: skip
    with pytest.raises(DatasetError, match=rf"typed: topic {schema.KEYPOINTS_TOPIC} has type std_msgs/msg/String"):
        read_bag(bag)


def _edit_custom_data(bag, change):
    import yaml

    path = bag / "metadata.yaml"
    data = yaml.safe_load(path.read_text())
    change(data["rosbag2_bagfile_information"]["custom_data"])
    path.write_text(yaml.safe_dump(data))


def test_bag_without_a_keypoint_spec_is_refused(generated_file, tmp_path):
    bag = convert_task_file(generated_file[0], tmp_path / "bags", progress=False)
    _edit_custom_data(bag, lambda custom: custom.pop(schema.META_KEYPOINT_SPEC))
    with pytest.raises(DatasetError, match=f"metadata has no {schema.META_KEYPOINT_SPEC}; not a bag_dynamics"):
        read_bag(bag)


def test_bag_whose_clouds_disagree_with_its_spec_is_refused(generated_file, tmp_path):
    import dataclasses

    bag = convert_task_file(generated_file[0], tmp_path / "bags", progress=False)
    fewer = dataclasses.replace(SMALL_SPEC, keypoint_indices=SMALL_SPEC.keypoint_indices[:5], edges=(),
                                groups={}, handle_keypoint_indices=(3, 11))  # fmt: skip
    _edit_custom_data(bag, lambda custom: custom.update({schema.META_KEYPOINT_SPEC: fewer.to_json(indent=None)}))
    with pytest.raises(DatasetError, match=r"keypoint clouds hold \[6\] points, the spec 5"):
        read_bag(bag)


def test_bag_with_a_changing_sphere_count_is_refused(tmp_path):
    rng = np.random.default_rng(3)
    trajectory = random_trajectory(rng, task(1), SMALL_SPEC, frames=5, num_spheres=2)
    folder = tmp_path / "gen"
    path = write_task_file(folder / task(1).file_name("train"), [trajectory])
    (folder / "keypoint_spec.json").write_text(SMALL_SPEC.to_json())
    bag = convert_task_file(path, tmp_path / "bags", progress=False)
    contents = read_bag(bag)
    assert contents.episodes[0].spheres.shape[1] == 2
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer

    store = schema.typestore()
    odd = tmp_path / "odd"
    with Reader(bag) as reader, Writer(odd, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connections = {c.id: writer.add_connection(c.topic, c.msgtype, typestore=store) for c in reader.connections}
        for key, value in read_custom_data_of(bag).items():
            writer.set_custom_data(key, value)
        frames = 0
        for connection, timestamp, raw in reader.messages():
            if connection.topic == schema.SPHERES_TOPIC:
                frames += 1
                if frames == 4:  # one point fewer in one frame's sphere cloud
                    message = store.deserialize_cdr(raw, connection.msgtype)
                    message.width -= 1
                    message.row_step = message.point_step * message.width
                    message.data = message.data[: message.row_step]
                    raw = store.serialize_cdr(message, connection.msgtype)
            writer.write(connections[connection.id], timestamp, raw)
    with pytest.raises(DatasetError, match="the number of spheres changes within the episode"):
        read_bag(odd)


def test_bag_without_episodes_is_refused(generated_file, tmp_path):
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer

    bag = convert_task_file(generated_file[0], tmp_path / "bags", progress=False)
    store = schema.typestore()
    bare = tmp_path / "bare"
    with Reader(bag) as reader, Writer(bare, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        kept = [c for c in reader.connections if c.topic != schema.EPISODE_TOPIC]
        connections = {c.id: writer.add_connection(c.topic, c.msgtype, typestore=store) for c in kept}
        for key, value in read_custom_data_of(bag).items():
            writer.set_custom_data(key, value)
        for connection, timestamp, raw in reader.messages(connections=kept):
            writer.write(connections[connection.id], timestamp, raw)
    with pytest.raises(DatasetError, match=f"bare: no episodes \\(no {schema.EPISODE_TOPIC} messages\\)"):
        read_bag(bare)
