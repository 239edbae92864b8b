# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Files and folders written whole or not at all: into a staging name beside the target, then renamed
over it (a rename within one folder is atomic), so a killed job never leaves a half-written result
under the target's name, and a reader never sees one.

* :func:`staged` is the context manager every writer uses: it yields the staging path, renames it to
  the target when the block ends normally and removes it when the block raises;
* :func:`write_text` / :func:`write_json` are the one-call forms for small files.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

STAGING = ".partial-"  # staging names: .<target name>.partial-<random>


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


def clear_stale(target: Path) -> None:
    """Remove what killed writers left staged beside ``target``."""
    for stale in target.parent.glob(f".{target.name}{STAGING}*"):
        _remove(stale)


@contextlib.contextmanager
def staged(target: Path | str, *, folder: bool = False, nest: bool = False, replace: bool = True) -> Iterator[Path]:
    """Yield a staging path beside ``target`` and rename it to ``target`` when the block ends.

    ``folder``: the staging path is created as an empty folder (else the block creates the file).
    ``nest``: for writers that name their output after its folder (rosbag2 names the MCAP file
    after the bag folder), yield ``<staging folder>/<target name>`` and rename that.
    ``replace``: an existing target is replaced (a folder is moved aside first and removed after
    the rename); otherwise it is an error before anything is written. When the block raises,
    everything staged is removed and the target is left as it was."""
    target = Path(target)
    if target.exists() and not replace:
        raise FileExistsError(f"{target}: already exists")
    target.parent.mkdir(parents=True, exist_ok=True)
    staging = target.parent / f".{target.name}{STAGING}{uuid.uuid4().hex[:8]}"
    if folder or nest:
        staging.mkdir()
    written = staging / target.name if nest else staging
    try:
        yield written
        if target.is_dir() and not target.is_symlink():  # a folder cannot be renamed over: move it aside
            old = target.parent / f".{target.name}{STAGING}{uuid.uuid4().hex[:8]}-old"
            os.replace(target, old)
            try:
                os.replace(written, target)
            except BaseException:
                os.replace(old, target)
                raise
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(written, target)
    finally:
        _remove(staging)


def write_text(path: Path, text: str) -> Path:
    with staged(path) as tmp:
        tmp.write_text(text)
    return path


def write_json(path: Path, data: Any) -> Path:
    return write_text(path, json.dumps(data, indent=1))
