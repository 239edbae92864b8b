# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Pieces of work shared by processes through a folder: a process claims a piece by creating its
claim file (exclusively), does it, and removes the claim; the others skip it. A claim whose process
is gone (killed, or its machine rebooted) is taken over, so an interrupted run never blocks one that
resumes. Claims name their host and process id: processes of one machine share a folder safely;
across machines a dead claim is taken over only by its own host."""

from __future__ import annotations

import contextlib
import os
import socket
from collections.abc import Iterator
from pathlib import Path


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: alive
        return True
    return True


def owner() -> str:
    """This process, as a claim names it: host and process id."""
    return f"{socket.gethostname()} {os.getpid()}"


def try_claim(path: Path) -> bool:
    """Create the claim ``path`` for this process; False when a live process holds it."""
    for _ in range(2):  # a dead claim is removed, then taken once more
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            try:
                host, _, pid = path.read_text().partition(" ")
            except FileNotFoundError:  # released between the two calls
                continue
            if host != socket.gethostname() or not pid.strip().isdigit() or _alive(int(pid)):
                return False  # held (or just being written: its owner is alive)
            path.unlink(missing_ok=True)
            continue
        with os.fdopen(fd, "w") as claim:
            claim.write(owner())
        return True
    return False


@contextlib.contextmanager
def claimed(path: Path) -> Iterator[bool]:
    """``with claimed(path) as mine:`` do the work when ``mine``; the claim is released after it."""
    mine = try_claim(path)
    try:
        yield mine
    finally:
        if mine:
            path.unlink(missing_ok=True)
