"""A planning start's MCAP bag: what Foxglove plays, read back with rosbags and with mcap's own decoder."""

from __future__ import annotations

import numpy as np
import pytest
from bag_dynamics_training.bags import schema
from bag_dynamics_training.bags.read import read_custom_data
from bag_dynamics_training.clouds import unpack_keypoints, unpack_spheres
from bag_dynamics_training.errors import DatasetError
from bag_dynamics_training.planning.bag import GOAL_TOPIC, META_START, write_start_bag

K, STEPS = 5, 4


def arrays(rng):
    start = rng.normal(size=(K, 3)).astype(np.float32)
    moving = start + np.cumsum(rng.normal(scale=0.01, size=(STEPS + 1, K, 3)), axis=0).astype(np.float32)
    moving[0] = start
    path = np.linspace([0.2, 0.0, 0.03], [0.1, 0.0, 0.03], STEPS + 1).astype(np.float32)
    return {
        "start": start, "goal": start + 0.05, "predicted": moving[1:] + 0.001, "simulated_chosen": moving,
        "simulated_random": moving - 0.002, "chosen_path": path, "random_path": path[::-1].copy(),
    }  # fmt: skip


def read(bag):
    from rosbags.highlevel import AnyReader

    messages: dict[str, list] = {}
    with AnyReader([bag], default_typestore=schema.typestore()) as reader:
        for connection, stamp, raw in reader.messages():
            messages.setdefault(connection.topic, []).append((stamp, reader.deserialize(raw, connection.msgtype)))
    return messages


def test_a_start_bag_holds_truth_and_prediction_frame_by_frame(tmp_path):
    data = arrays(np.random.default_rng(0))
    closed = {"keypoints": data["simulated_chosen"] + 0.003, "path": data["chosen_path"]}
    bag = write_start_bag(tmp_path / "003_bag", data, closed, 0.03, '{"index": 3}')
    assert (bag / "003_bag.mcap").is_file() and not list(tmp_path.glob(".*partial*"))
    assert read_custom_data(bag)[META_START] == '{"index": 3}'
    messages = read(bag)
    assert len(messages[GOAL_TOPIC]) == 1 and len(messages[schema.TF_STATIC_TOPIC]) == 1
    np.testing.assert_allclose(unpack_keypoints(messages[GOAL_TOPIC][0][1]).positions, data["goal"], atol=1e-6)
    predicted = np.concatenate([data["start"][None], data["predicted"]])  # frame 0: the start scene
    for topic, frames in (("/planning/chosen/simulated", data["simulated_chosen"]),
                          ("/planning/random/simulated", data["simulated_random"]),
                          ("/planning/closed_loop/simulated", closed["keypoints"]),
                          ("/planning/chosen/predicted", predicted)):  # fmt: skip
        got = messages[topic]
        assert len(got) == STEPS + 1, topic
        for k, (stamp, message) in enumerate(got):
            assert stamp == message.header.stamp.sec * 1_000_000_000 + message.header.stamp.nanosec
            assert message.header.frame_id == schema.DATA_FRAME
            np.testing.assert_allclose(unpack_keypoints(message).positions, frames[k], atol=1e-6, err_msg=topic)
    stamps = [stamp for stamp, _ in messages["/planning/chosen/simulated"]]
    assert np.allclose(np.diff(stamps), 100_000_000)  # the dataset's 0.1 s a frame
    effector = unpack_spheres(messages["/planning/random/controlled"][-1][1])
    np.testing.assert_allclose(effector.positions[0], data["random_path"][-1], atol=1e-6)
    assert effector.radii[0] == pytest.approx(0.03)


def test_a_plan_the_simulator_could_not_run_has_no_simulated_frames(tmp_path):
    data = arrays(np.random.default_rng(1))
    data["simulated_random"] = np.full_like(data["simulated_random"], np.nan)
    messages = read(write_start_bag(tmp_path / "bag", data, None, 0.03, "{}"))
    assert "/planning/random/simulated" not in messages and "/planning/closed_loop/simulated" not in messages
    assert len(messages["/planning/chosen/simulated"]) == STEPS + 1


def test_the_bag_opens_with_mcaps_own_decoder_as_foxglove_does(tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    bag = write_start_bag(tmp_path / "bag", arrays(np.random.default_rng(2)), None, 0.03, "{}")
    with (bag / "bag.mcap").open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        seen = {channel.topic: schema_.name for schema_, channel, _, _ in reader.iter_decoded_messages()}
    assert seen["/planning/chosen/predicted"] == "sensor_msgs/msg/PointCloud2"


def test_missing_arrays_are_named_and_nothing_is_left(tmp_path):
    data = arrays(np.random.default_rng(3))
    del data["goal"]
    with pytest.raises(DatasetError, match=r"the start's arrays lack \['goal'\]"):
        write_start_bag(tmp_path / "bag", data, None, 0.03, "{}")
    assert not list(tmp_path.iterdir())
