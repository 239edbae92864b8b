# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Keep freed memory in the process for the next allocation of the same size.

glibc serves an allocation above its mmap threshold (128 KiB at first) with
fresh pages from the kernel and hands them back on free, so every training
step faults in the pages of its edge tensors (tens of MB each) again. With the
threshold at glibc's maximum and the heap never trimmed, measured on a
32-scene training step: half the page faults gone, the default model's step
1.15x faster (paired runs, both cores busy), the paper-size one's within the
noise. Numerics do not change: only where the memory comes from.
"""

from __future__ import annotations

import ctypes
import ctypes.util

M_TRIM_THRESHOLD = -1  # glibc's mallopt parameters (malloc.h)
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD_MAX = 32 * 1024 * 1024  # glibc's upper limit on 64-bit machines
TRIM_THRESHOLD = 2**31 - 1  # the largest int: freed memory stays with the process


def keep_freed_memory() -> bool:
    """Raise glibc's mmap threshold to its maximum and stop it trimming the
    heap, for this whole process. True when glibc took both settings; False
    with another C library, which manages its memory its own way."""
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    mallopt = getattr(ctypes.CDLL(name), "mallopt", None)
    if mallopt is None:
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_MAX) == 1 and mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1
