# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""aim_push: where a push may start."""

from __future__ import annotations

import numpy as np
from bag_dynamics_training.sim.pushes import CLEARANCE, aim_push

# Two spheres 9 cm apart, as in task 1's planning start 12: behind one lies the other.
CLOSE_PAIR = [(np.array([-0.126, -0.192]), 0.032), (np.array([-0.159, -0.274]), 0.037)]


def test_a_push_never_starts_inside_or_against_a_sphere():
    radius = 0.0317
    behind = 0
    for seed in range(400):
        push = aim_push(np.random.default_rng(seed), CLOSE_PAIR, radius, 6.0)
        behind += not push.near_bag
        for position, r in CLOSE_PAIR:
            gap = np.linalg.norm(push.origin[:2] - position) - radius - r
            assert gap > CLEARANCE - 1e-12, (seed, push.origin, position)
    assert behind > 100  # the branch that placed effectors inside the neighbour is exercised


def test_a_lone_sphere_keeps_the_datasets_draws():
    # One sphere: nothing to avoid, so the first draw stands and committed data stays reproducible.
    sphere = [(np.array([0.25, 0.05]), 0.03)]
    push = aim_push(np.random.default_rng(3), sphere, 0.03, 6.0)
    rng = np.random.default_rng(3)
    towards_bag = bool(rng.integers(2))
    near_bag = towards_bag and bool(rng.integers(2))
    assert push.near_bag == near_bag and push.towards_bag == towards_bag
