# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Publishing a finished task of a zoo into the repository: its bundle where
the predictor package installs bundles from, its report, test bag and budget
under ``models/task<N>/``. Each folder is copied beside its target and
renamed over it, so a published folder is never half-written."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from bag_dynamics_training.atomic import staged, write_text
from bag_dynamics_training.model.ablation import copy_outputs
from bag_dynamics_training.model.bundle import BundleError, read_manifest
from bag_dynamics_training.model.config import BUNDLE_MODULES
from bag_dynamics_training.zoo.config import ZooConfig, recipe_difference, settings_text
from bag_dynamics_training.zoo.stages import BUDGET_FILE, REPORT_FILE, TaskFolder

BUNDLES = Path("ros_ws/src/bag_dynamics_predictor/bundles")
MODELS = Path("models")


def bundle_dir(root: Path, index: int) -> Path:
    return root / BUNDLES / f"task{index}"


def models_dir(root: Path, index: int) -> Path:
    return root / MODELS / f"task{index}"


def _replace_dir(source: Path, target: Path) -> None:
    with staged(target) as staging:
        shutil.copytree(source, staging)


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
    if folder.chosen_config.is_file():  # an ablating zoo: the table its PPMs' recipe was chosen from
        with staged(models / ABLATION_DIR) as staging:
            copy_outputs(folder.ablation, staging)
    readme = models / "README.md"
    if not readme.is_file() or readme.read_text().startswith(README_MARK):  # never over a README written by hand
        write_text(readme, task_readme(folder))
    return models


README_MARK = "<!-- written by bagdyn zoo; edits are overwritten when the task is published again -->"
ABLATION_DIR = "zoo_ablation"  # under models/task<N>/: the zoo's own ablation (not the variants' training runs)


def task_readme(folder: TaskFolder) -> str:
    """What a published task was made with and what its evaluation says, from its files."""
    from bag_dynamics_training.hdf5_layout import TaskFile
    from bag_dynamics_training.sim.generate import STATISTICS
    from bag_dynamics_training.tasks import SPLITS, task

    t = task(folder.index)
    budget = json.loads((folder.root / BUDGET_FILE).read_text()) if (folder.root / BUDGET_FILE).is_file() else {}
    lines = [README_MARK, f"# Task {t.index} ({t.describe().split(': ', 1)[1]})", ""]
    data = []
    for split in SPLITS:
        path = folder.data / t.file_name(split)
        if path.is_file():
            with TaskFile(path) as f:
                attrs = {k: float(f.file.attrs[k]) for k in STATISTICS if k in f.file.attrs}
                data.append(f"{split} {len(f)} trajectories ({int(f.file.attrs.get('resampled_failures', 0))} "
                            f"re-sampled), frame-0 mean speed {attrs.get('frame0_mean_speed_mm_s', float('nan')):.2f} "
                            f"mm/s, bag moved in {100 * attrs.get('bag_moved_share', float('nan')):.0f}%")  # fmt: skip
    seconds = budget.get("seconds", {})
    train_s = sum(v for k, v in seconds.items() if k.startswith("train_"))
    epochs = budget.get("epochs", {})
    lines += [
        f"Made by `bagdyn zoo` (stages and their logs in the zoo's `task{t.index}/`): "
        + (
            "; ".join(data)
            if data
            else "its bags were in the task's folder before the zoo ran (made by "
            "`scripts/make_bundle.sh`, whose history is in `HISTORY.md` where one exists), so the zoo did not "
            "simulate them"
        )
        + ".",
        "",
        f"Budget: epochs PPM h=1 / h=5 {epochs.get('ppm_h1', '?')} / {epochs.get('ppm_h5', '?')}, APM "
        f"{epochs.get('apm_h1', '?')} / {epochs.get('apm_h5', '?')}; wall time: simulation "
        + (f"{seconds['simulate'] / 3600:.2f} h" if "simulate" in seconds else "not by the zoo")
        + f", conversion {seconds.get('data', 0) / 60:.1f} min, training "
        f"{train_s / 3600:.2f} h (4 runs), export and evaluation {seconds.get('evaluate', 0) / 60:.1f} min "
        "(`budget.json`; one core each, beside other stages).",
        "",
        f"The bundle is `{BUNDLES / f'task{t.index}'}`; `report/` is its evaluation (baselines beside every "
        "figure, per episode), `test_bag/` its test split.",
        "",
    ]
    if (folder.ablation / "ablation.json").is_file() and folder.chosen_config.is_file():
        ablation = json.loads((folder.ablation / "ablation.json").read_text())
        variants = ", ".join(r["variant"] for r in ablation["rows"])
        # Trained on the chosen variant with more changed (`bagdyn zoo --ppm-config`): those changes too.
        more = _recipe_beyond(folder, json.loads(folder.chosen_config.read_text()))
        lines += [f"PPMs: the variant `{ablation['chosen']}`, chosen on the {ablation.get('scored_on', 'test')} "
                  f"split among {variants} (`{ABLATION_DIR}/ablation.md`)"
                  + (f", with {settings_text(more)}." if more else "."), ""]  # fmt: skip
    elif changes := _recipe_beyond(folder, None):
        lines += [f"PPMs: the zoo's default recipe with {settings_text(changes)} (`bagdyn zoo --ppm-config`).", ""]
    if changes := _recipe_beyond(folder, None, module="apm"):
        lines += [f"APMs: the zoo's default recipe with {settings_text(changes)} (`bagdyn zoo --apm-config`).", ""]
    report = (folder.report / REPORT_FILE).read_text()
    if "## What the numbers say" in report:
        said = report.split("## What the numbers say", 1)[1].split("\n## ", 1)[0].strip()
        lines += ["## What the numbers say (test split)", "", said, ""]
    return "\n".join(lines)


def _recipe_beyond(folder: TaskFolder, base: dict | None, module: str = "ppm") -> dict:
    """What the folder's PPM (h=1), or APM, was trained with beyond ``base`` (a recipe; None: the zoo's
    default of that module)."""
    try:
        record = read_manifest(folder.bundle)["modules"][f"{module}_h1"]["config"]
        return recipe_difference(record, base, module)
    except (BundleError, KeyError, ValueError, TypeError):  # ConfigError is a ValueError
        return {}


def published_with(root: Path, index: int, config: ZooConfig, folder: TaskFolder | None = None) -> bool:
    """Whether the repository already holds task ``index`` made with this zoo's
    models and budget (bundle and report): such a task is not made again.
    With an ablating zoo, its PPMs must be the recipe the task's ablation in
    ``folder`` chose."""
    chosen = config.chosen_ppm(folder) if folder is not None else None
    bundle = bundle_dir(root, index)
    if not (models_dir(root, index) / "report" / REPORT_FILE).is_file() or not bundle.is_dir():
        return False
    try:
        manifest = read_manifest(bundle)
    except BundleError:
        return False
    for module, horizon in BUNDLE_MODULES:
        run = manifest["modules"].get(f"{module}_h{horizon}", {})
        if not config.trains_run_as(module, horizon, run.get("config", {}), chosen):
            return False
    return True
