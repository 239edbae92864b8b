# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""The node's concurrency parts on their own: bounded callback group, latest-value slot, counters."""

from __future__ import annotations

import threading

import pytest
from bag_dynamics_predictor.concurrency import BoundedCallbackGroup, Counters, LatestSlot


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


def test_counters_from_many_threads():
    counters = Counters()
    threads = [threading.Thread(target=lambda: [counters.add("x") for _ in range(1000)]) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert counters.snapshot() == {"x": 4000}
