# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""The zoo's exceptions, below both the engine and the executors that raise them."""

from __future__ import annotations

from bag_dynamics_training.errors import BagDynamicsError


class ZooError(BagDynamicsError):
    """A zoo could not run (Ray would not start, or a task failed)."""


class ZooInterruptedError(ZooError):
    """The zoo was stopped (Ctrl-C); finished stages are kept."""
