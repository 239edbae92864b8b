# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Publishing a finished task of a zoo into the repository: its bundle where
the predictor package installs bundles from, its report, test bag and budget
under ``models/task<N>/``. Each folder is copied beside its target and
renamed over it, so a published folder is never half-written."""

from __future__ import annotations

import json
import os
import shutil
import uuid
from pathlib import Path

from bag_dynamics_training.model.bundle import BundleError, read_manifest
from bag_dynamics_training.zoo.config import ZooConfig
from bag_dynamics_training.zoo.stages import REPORT_FILE, RUNS, TaskFolder

BUNDLES = Path("ros_ws/src/bag_dynamics_predictor/bundles")
MODELS = Path("models")
BUDGET_FILE = "budget.json"


def bundle_dir(root: Path, index: int) -> Path:
    return root / BUNDLES / f"task{index}"


def models_dir(root: Path, index: int) -> Path:
    return root / MODELS / f"task{index}"


def _replace_dir(source: Path, target: Path) -> None:
    target.parent.mkdir(parents=True, exist_ok=True)
    staging = target.parent / f".{target.name}.partial-{uuid.uuid4().hex[:8]}"
    shutil.copytree(source, staging)
    old = target.parent / f".{target.name}.old-{uuid.uuid4().hex[:8]}"
    if target.exists():
        os.replace(target, old)
    os.replace(staging, target)
    shutil.rmtree(old, ignore_errors=True)


def publish(folder: TaskFolder, root: Path) -> Path:
    """Copy a finished task (bundle, report, test bag, budget) into the repository at ``root``."""
    if not folder.done():
        raise BundleError(f"{folder.root}: the task has no report yet; nothing to publish")
    read_manifest(folder.bundle)  # a damaged bundle is not published
    _replace_dir(folder.bundle, bundle_dir(root, folder.index))
    models = models_dir(root, folder.index)
    _replace_dir(folder.report, models / "report")
    _replace_dir(folder.bag("test"), models / "test_bag")
    budget = folder.root / BUDGET_FILE
    if budget.is_file():
        shutil.copy2(budget, models / BUDGET_FILE)
    return models


def published_with(root: Path, index: int, config: ZooConfig) -> bool:
    """Whether the repository already holds task ``index`` made with this zoo's
    models and budget (bundle and report): such a task is not made again."""
    bundle = bundle_dir(root, index)
    if not (models_dir(root, index) / "report" / REPORT_FILE).is_file() or not bundle.is_dir():
        return False
    try:
        manifest = read_manifest(bundle)
    except BundleError:
        return False
    for module, horizon in RUNS:
        run = manifest["modules"].get(f"{module}_h{horizon}", {})
        wanted = json.loads(json.dumps(config.record()["runs"][f"{module}_h{horizon}"]))
        if run.get("config") != wanted:
            return False
    return True
