"""Export four trained runs (APM and PPM at h=1 and h=5) of one task as a bundle."""

from __future__ import annotations

import json
from pathlib import Path

from bag_dynamics_training.keypoints import KeypointSpec
from bag_dynamics_training.model.bundle import MODULE_FILES, BundleError, export_bundle
from bag_dynamics_training.model.train import SPEC_FILE, SUMMARY_FILE, load_best
from bag_dynamics_training.tasks import TASKS


def run_name(module: str, horizon: int) -> str:
    return f"{module}_h{horizon}"


def export_runs(runs: Path | str, out: Path | str) -> Path:
    """``runs/{apm,ppm}_h{1,5}`` (each a finished ``bagdyn train`` run) -> bundle ``out``."""
    runs = Path(runs)
    modules, configs, training = {}, {}, {}
    specs, tasks = set(), set()
    for module, horizon in MODULE_FILES:
        run = runs / run_name(module, horizon)
        modules[(module, horizon)], configs[(module, horizon)] = load_best(run)
        summary_path = run / SUMMARY_FILE
        if not summary_path.is_file():
            raise BundleError(f"{summary_path}: missing; the run has not finished")
        summary = json.loads(summary_path.read_text())
        training[run_name(module, horizon)] = summary
        tasks.add(summary["task"])
        specs.add((run / SPEC_FILE).read_text())
    if len(tasks) != 1 or len(specs) != 1:
        raise BundleError(f"{runs}: the runs were trained on different tasks or keypoint specs ({sorted(tasks)})")
    stem = tasks.pop()
    task = next((t for t in TASKS.values() if t.stem() == stem), None)
    if task is None:
        raise BundleError(f"{runs}: unknown task {stem!r}")
    spec = KeypointSpec.from_json(specs.pop(), str(runs / SPEC_FILE))
    return export_bundle(out, task, spec, modules, configs, training)
