# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""The node's concurrency parts on their own: bounded callback group, latest-value slot, counters, cancellation."""

from __future__ import annotations

import threading
import time
from collections import Counter

import pytest
from bag_dynamics_predictor.concurrency import BoundedCallbackGroup, Cancellation, CancelledError, Counters, LatestSlot


def test_bounded_group_admits_up_to_its_limit():
    group = BoundedCallbackGroup(2)
    entity = object()
    assert group.can_execute(entity) and group.beginning_execution(entity)
    assert group.beginning_execution(entity)
    assert not group.can_execute(entity) and not group.beginning_execution(entity)
    group.ending_execution(entity)
    assert group.can_execute(entity) and group.beginning_execution(entity)
    with pytest.raises(ValueError, match="limit >= 1"):
        BoundedCallbackGroup(0)


def test_latest_slot_keeps_the_newest_and_counts_drops():
    slot: LatestSlot[int] = LatestSlot()
    assert slot.take() is None
    assert not slot.put(1)
    assert slot.put(2) and slot.put(3)  # 1 and 2 were never taken
    assert slot.take() == 3 and slot.take() is None
    assert not slot.put(4) and slot.dropped == 2


class _YieldingCounter(Counter):
    """A read that gives the other threads a turn, between an increment's read and its write."""

    def __getitem__(self, key: str) -> int:
        value = super().__getitem__(key)
        time.sleep(0)
        return value


def test_counters_from_many_threads():
    counters = Counters()
    # Without the lock, 4 x 1000 increments would fit in one GIL switch interval; the yielding read
    # interleaves them, so an unlocked add loses most of its updates.
    counters._counts = _YieldingCounter()
    threads = [threading.Thread(target=lambda: [counters.add("x") for _ in range(1000)]) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert counters.snapshot() == {"x": 4000}


def test_drain_waits_for_the_callbacks_in_flight():
    group = BoundedCallbackGroup(2)
    entity = object()
    assert group.drain(0.0)  # nothing in flight
    group.beginning_execution(entity)
    assert group.active == 1 and not group.drain(0.05)
    ended = threading.Timer(0.1, group.ending_execution, args=(entity,))
    ended.start()
    assert group.drain(5.0) and group.active == 0
    ended.join()


def test_cancellation_stops_checks_with_the_reason_until_reset():
    cancellation = Cancellation()
    cancellation.check()  # not cancelled: nothing happens
    cancellation.cancel("the node is cleaning up (lifecycle)")
    with pytest.raises(CancelledError, match=r"^cancelled: the node is cleaning up \(lifecycle\)$"):
        cancellation.check()
    cancellation.reset()
    cancellation.check()
