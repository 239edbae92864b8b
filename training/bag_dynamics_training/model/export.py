# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Export four trained runs (APM and PPM at h=1 and h=5) of one task as a bundle."""

from __future__ import annotations

import json
from pathlib import Path

from bag_dynamics_training.dataset.cache import load_episodes
from bag_dynamics_training.keypoints import KeypointSpec
from bag_dynamics_training.model.bundle import MODULES, BundleError, export_bundle
from bag_dynamics_training.model.evaluate import fit_damping
from bag_dynamics_training.model.gating import tune_gate
from bag_dynamics_training.model.train import SPEC_FILE, SUMMARY_FILE, load_best
from bag_dynamics_training.tasks import TASKS

DAMPING_HORIZON = 120  # the damped-velocity baseline's factors, for horizons 1..this


def run_name(module: str, horizon: int) -> str:
    return f"{module}_h{horizon}"


def export_runs(runs: Path | str, out: Path | str) -> Path:
    """``runs/{apm,ppm}_h{1,5}`` (each a finished ``bagdyn train`` run) -> bundle ``out``."""
    runs = Path(runs)
    modules, configs, training = {}, {}, {}
    specs: dict[Path, KeypointSpec] = {}
    tasks = set()
    for module, horizon in MODULES:
        run = runs / run_name(module, horizon)
        modules[(module, horizon)], configs[(module, horizon)] = load_best(run)
        summary_path = run / SUMMARY_FILE
        if not summary_path.is_file():
            raise BundleError(f"{summary_path}: missing; the run has not finished")
        summary = json.loads(summary_path.read_text())
        training[run_name(module, horizon)] = summary
        tasks.add(summary["task"])
        specs[run] = KeypointSpec.load(run / SPEC_FILE)
    first_run, first_spec = next(iter(specs.items()))
    for run, other in specs.items():
        if other != first_spec:
            raise BundleError(f"{run}: trained on another keypoint spec than {first_run} "
                              f"({other.difference(first_spec)})")  # fmt: skip
    if len(tasks) != 1:
        raise BundleError(f"{runs}: the runs were trained on different tasks ({sorted(tasks)})")
    stem = tasks.pop()
    task = next((t for t in TASKS.values() if t.stem() == stem), None)
    if task is None:
        raise BundleError(f"{runs}: unknown task {stem!r}")
    spec = first_spec
    # The gate of the two-stage model, per horizon: chosen on the validation split for positions (gating.py).
    valid_bags = training[run_name("ppm", 1)]["bags"]["valid"]
    valid = [e for bag in valid_bags for e in _episodes(bag, spec)]
    gates = {
        h: tune_gate(modules[("apm", h)], modules[("ppm", h)], valid, spec, h, configs[("apm", h)].moved_threshold)
        for h in (1, 5)
    }
    train_bags = training[run_name("ppm", 1)]["bags"]["train"]
    episodes = [e for bag in train_bags for e in _episodes(bag, spec)]
    baselines = {"damping": fit_damping(episodes, DAMPING_HORIZON).tolist(), "fitted_on": train_bags}
    return export_bundle(
        out, task, spec, modules, configs, training,
        thresholds={h: gate.threshold for h, gate in gates.items()},
        gates={f"h{h}": {**gate.record(), "fitted_on": valid_bags} for h, gate in gates.items()},
        baselines=baselines,
    )  # fmt: skip


def _episodes(bag: str, spec: KeypointSpec) -> list:
    contents = load_episodes(Path(bag))
    if contents.spec != spec:
        raise BundleError(f"{bag}: its keypoint spec is not the runs' ({contents.spec.difference(spec)})")
    return contents.episodes
