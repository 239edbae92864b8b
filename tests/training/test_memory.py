"""The allocator setting: freed large blocks are reused, not faulted in again
(page faults counted in a fresh process, since the setting is process-wide)."""

import subprocess
import sys

import pytest

CHILD = """
import resource, sys
import numpy as np
from bag_dynamics_training.memory import keep_freed_memory
if sys.argv[1] == "keep":
    assert keep_freed_memory()
size = 20 * 1024 * 1024  # bytes: an edge tensor of a 32-scene batch is about this


def step():  # a few edge tensors alive at once, as in a training step: allocate, touch every page, free
    blocks = [np.ones(size // 8) for _ in range(4)]
    del blocks


step()  # the first blocks are faulted in either way
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(10):
    step()
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _faults(mode: str) -> int:
    out = subprocess.run([sys.executable, "-c", CHILD, mode], check=True, capture_output=True, text=True)
    return int(out.stdout.strip())


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_freed_large_blocks_are_reused_instead_of_faulted_in_again():
    pages = 10 * 4 * 20 * 1024 * 1024 // 4096
    assert _faults("default") > pages // 20  # glibc's default hands blocks back to the kernel
    assert _faults("keep") < pages // 100
