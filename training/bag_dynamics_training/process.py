# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Process-wide settings for a process that trains, called only at entry
points (the CLI's ``train``, an ablation worker, a zoo stage on a Ray worker),
never by library functions: they change every thread's torch and the
allocator of the whole process."""

from __future__ import annotations

import torch

from bag_dynamics_training.memory import keep_freed_memory


def configure_training_process(threads: int) -> None:
    """``threads`` torch intra-op threads (0 leaves torch's default) and the
    allocator that keeps a training step's freed pages (memory.py)."""
    if threads:
        torch.set_num_threads(threads)
    keep_freed_memory()
