# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""
The bundles installed with the package (``share/bag_dynamics_predictor/bundles/task<N>``).

The node's ``task`` parameter names one; :func:`installed_bundle` refuses a
task none is installed for and lists those that are.
"""

from __future__ import annotations

from pathlib import Path

from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
from bag_dynamics_training.errors import BagDynamicsError

PACKAGE = "bag_dynamics_predictor"
BUNDLES = "bundles"  # in the package's share/: the committed bundles, bundles/task<N>


def installed_bundles() -> dict[int, Path]:
    """Map each task index to its bundle folder installed with the package."""
    try:
        share = Path(get_package_share_directory(PACKAGE)) / BUNDLES
    except PackageNotFoundError:
        return {}
    found = {}
    for folder in share.glob("task*"):
        suffix = folder.name.removeprefix("task")
        if suffix.isdigit() and (folder / "manifest.json").is_file():
            found[int(suffix)] = folder
    return dict(sorted(found.items()))


def installed_bundle(task: int) -> Path:
    """Find the installed bundle of ``task``; refuse a task none is installed for, naming those that are."""
    bundles = installed_bundles()
    if task not in bundles:
        installed = ", ".join(map(str, bundles)) or "none"
        raise BagDynamicsError(
            f"parameter task is {task}: no bundle is installed for it (installed tasks: {installed}); "
            "set bundle_path to a bundle folder, or make one with bagdyn zoo"
        )
    return bundles[task]
