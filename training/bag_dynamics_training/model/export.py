# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Export four trained runs (APM and PPM at h=1 and h=5) of one task as a bundle."""

from __future__ import annotations

import json
from pathlib import Path

from bag_dynamics_training.dataset.cache import load_episodes
from bag_dynamics_training.keypoints import KeypointSpec
from bag_dynamics_training.model.bundle import BundleError, export_bundle, make_predictor
from bag_dynamics_training.model.config import BUNDLE_MODULES
from bag_dynamics_training.model.evaluate import fit_damping, long_horizon
from bag_dynamics_training.model.gating import tune_gate
from bag_dynamics_training.model.linear import LinearBaselines
from bag_dynamics_training.model.predictor import MODES
from bag_dynamics_training.model.train import SPEC_FILE, SUMMARY_FILE, load_best
from bag_dynamics_training.tasks import TASKS, TIME_STEP

DAMPING_HORIZON = 120  # the damped-velocity baseline's factors, for horizons 1..this
SERVING_STEPS = 60  # the horizon the served mode is chosen for: a planner's


def run_name(module: str, horizon: int) -> str:
    return f"{module}_h{horizon}"


def export_runs(runs: Path | str, out: Path | str) -> Path:
    """``runs/{apm,ppm}_h{1,5}`` (each a finished ``bagdyn train`` run) -> bundle ``out``."""
    runs = Path(runs)
    modules, configs, training = {}, {}, {}
    specs: dict[Path, KeypointSpec] = {}
    tasks = set()
    for module, horizon in BUNDLE_MODULES:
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
        # The APM's label threshold in metres as its run resolved it (moved_threshold_units "step": the task's scale).
        h: tune_gate(
            modules[("apm", h)],
            modules[("ppm", h)],
            valid,
            spec,
            h,
            float(training[run_name("apm", h)].get("moved_threshold_m", configs[("apm", h)].moved_threshold)),
        )
        for h in (1, 5)
    }
    train_bags = training[run_name("ppm", 1)]["bags"]["train"]
    episodes = [e for bag in train_bags for e in _episodes(bag, spec)]
    damping = fit_damping(episodes, DAMPING_HORIZON)
    linear = LinearBaselines.fit(episodes)
    baselines = {"damping": damping.tolist(), "linear": linear.to_dict(), "fitted_on": train_bags}
    thresholds = {h: gate.threshold for h, gate in gates.items()}
    steps = {float(e.meta.get("time_step", TIME_STEP)) for e in episodes}
    if len(steps) != 1:
        raise BundleError(f"{runs}: the training episodes have several time steps {sorted(steps)}")
    return export_bundle(
        out, task, spec, modules, configs, training,
        thresholds=thresholds,
        gates={f"h{h}": {**gate.record(), "fitted_on": valid_bags} for h, gate in gates.items()},
        baselines=baselines,
        serving={**choose_serving_mode(modules, spec, thresholds, valid, damping, linear), "chosen_on": valid_bags},
        time_step=steps.pop(),
    )  # fmt: skip


def choose_serving_mode(
    modules: dict, spec: KeypointSpec, thresholds: dict[int, float], valid: list, damping: object,
    linear: LinearBaselines,
) -> dict:  # fmt: skip
    """The rollout mode with the smallest mean keypoint error over steps
    1..60 from frame 0 on the validation episodes, and every mode's figure."""

    predictor = make_predictor(modules, spec, thresholds)
    errors = long_horizon(predictor, valid, spec, SERVING_STEPS, damping, linear)  # type: ignore[arg-type]
    means = {name: float(errors[name]["keypoints"].mean()) for name in errors}
    mode = min(MODES, key=lambda name: means[name])
    return {"mode": mode, "steps": SERVING_STEPS, "validation_mean_error_m": means}


def _episodes(bag: str, spec: KeypointSpec) -> list:
    contents = load_episodes(Path(bag))
    if contents.spec != spec:
        raise BundleError(f"{bag}: its keypoint spec is not the runs' ({contents.spec.difference(spec)})")
    return contents.episodes
