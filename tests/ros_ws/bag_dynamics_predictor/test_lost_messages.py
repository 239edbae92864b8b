"""Lost messages from publication sequence numbers: gaps of one publisher count, interleaved
publishers and restarts do not, and the wrapped callback still gets every message."""

from __future__ import annotations

from bag_dynamics_predictor.lost_messages import LostMessages


def info(sequence: int | None) -> dict:
    return {"publication_sequence_number": sequence, "source_timestamp": 0, "received_timestamp": 0}


def test_gaps_of_one_publisher_are_counted():
    lost = LostMessages()
    assert [lost.saw("lost_actions", info(s), 1) for s in (4, 5, 8, 9, 20)] == [0, 0, 2, 0, 10]
    assert lost.counts() == {"lost_actions": 12}


def test_the_first_sample_is_a_baseline_not_a_loss():
    """What a publisher sent before we matched it was never ours to lose."""
    lost = LostMessages()
    lost.saw("lost_keypoints_clouds", info(491), 1)
    assert lost.counts() == {"lost_keypoints_clouds": 0}


def test_interleaved_publishers_are_not_counted_and_one_publisher_starts_again():
    lost = LostMessages()
    lost.saw("lost_actions", info(10), 1)
    for sequence in (3, 11, 4, 12):  # two publishers: their numbers mean nothing to each other
        assert lost.saw("lost_actions", info(sequence), 2) == 0
    assert lost.saw("lost_actions", info(40), 1) == 0  # one again: a new baseline, not 27 lost
    assert lost.saw("lost_actions", info(42), 1) == 1
    assert lost.counts() == {"lost_actions": 1}


def test_a_restarted_publisher_or_a_missing_number_is_not_a_loss():
    lost = LostMessages()
    for sequence in (100, 1, 2):  # 1: the publisher restarted
        lost.saw("lost_actions", info(sequence), 1)
    lost.saw("lost_actions", info(None), 1)  # a middleware that does not fill it
    assert lost.saw("lost_actions", info(5), 1) == 0
    assert lost.counts() == {"lost_actions": 0}


def test_the_wrapped_callback_gets_every_message_and_the_counts_are_kept_per_name():
    lost = LostMessages()
    got: list[str] = []
    actions = lost.counting("lost_actions", got.append, lambda: 1)
    clouds = lost.counting("lost_spheres_clouds", got.append, lambda: 1)
    for sequence, message in ((1, "a"), (4, "b")):
        actions(message, info(sequence))
    clouds("c", info(7))
    assert got == ["a", "b", "c"]
    assert lost.counts() == {"lost_actions": 2, "lost_spheres_clouds": 0}
