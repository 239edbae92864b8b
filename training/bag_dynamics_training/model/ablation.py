# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Which inputs, noise, priors, training and model size pay off: PPM h=1
variants trained on the same bags at the same budget, scored on a test split
single step and over a 60-step one-stage rollout from frame 0, beside the
baselines of the same frames (zero-motion, damped velocity, and the linear
dynamics and linear follow models of model/linear.py, all fitted on the
training bags).

Each variant is a :class:`~bag_dynamics_training.model.config.TrainConfig`
change from a base config; every run is an ordinary resumable training run
(``<out>/<variant>/``), so an interrupted ablation continues. The table gives
the test single-step keypoint error of the one-stage PPM (mean over frames,
t >= 1), its ratio to the best variant, the GFLOP of one pass on the
published-size graph and the zero-motion and damped-velocity baselines of
the same frames. ``choose`` picks the cheapest variant within ``tolerance``
of the best error (single step, or the rollout's with ``metric``).
"""

from __future__ import annotations

import json
import multiprocessing
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from bag_dynamics_training.atomic import write_json, write_text
from bag_dynamics_training.dataset.cache import load_episodes
from bag_dynamics_training.dataset.samples import HorizonSamples
from bag_dynamics_training.model.config import RUN_FIELDS, ModelConfig, TrainConfig, from_dict, to_dict
from bag_dynamics_training.model.evaluate import (
    BASELINE,
    DAMPED_VELOCITY,
    _baselines,
    fit_damping,
    frame_errors,
    long_horizon,
)
from bag_dynamics_training.model.linear import LINEAR_DYNAMICS, LINEAR_FOLLOW, LinearBaselines
from bag_dynamics_training.model.modules import ActivityModel, PositionModel
from bag_dynamics_training.model.predictor import ONE_STAGE, Predictor
from bag_dynamics_training.model.train import load_best, train
from bag_dynamics_training.scene import SceneBatch

HALF = {"encoder_node": (32, 32), "encoder_edge": (32, 32), "encoder_global": (64,), "core_node": (64, 32),
        "core_edge": (64, 32), "core_global": (64,)}  # fmt: skip
# Twice the default recipe's widths (training/configs/default.json): issue 21's option (e).
DOUBLE = {"encoder_node": (64, 64), "encoder_edge": (64, 64), "encoder_global": (128,), "core_node": (128, 64),
          "core_edge": (128, 64), "core_global": (128,)}  # fmt: skip

# name -> (TrainConfig changes, ModelConfig changes) from the base.
VARIANTS: dict[str, tuple[dict[str, Any], dict[str, Any]]] = {
    "reference-inputs": ({}, {"motion_history": False}),
    "history": ({}, {}),
    "history-velocity-residual": ({}, {"velocity_residual": True}),
    "history-velocity-residual-noise-0": ({"noise_std": 0.0}, {"velocity_residual": True}),
    "history-noise-0": ({"noise_std": 0.0}, {}),
    "history-noise-1": ({"noise_std": 1.0}, {}),
    "history-half-latent": ({}, HALF),
    "history-3-steps": ({}, {"processing_steps": 3}),
    "history-2-steps": ({}, {"processing_steps": 2}),
    "history-half-latent-2-steps": ({}, {**HALF, "processing_steps": 2}),
    # Sizes around any base (bagdyn ablate --variants base half-latent ..., or bagdyn zoo --ablate).
    "base": ({}, {}),
    "half-latent": ({}, HALF),
    "3-steps": ({}, {"processing_steps": 3}),
    "2-steps": ({}, {"processing_steps": 2}),
    "half-latent-3-steps": ({}, {**HALF, "processing_steps": 3}),
    "half-latent-2-steps": ({}, {**HALF, "processing_steps": 2}),
    "4-steps": ({}, {"processing_steps": 4}),
    "double-latent": ({}, DOUBLE),
}
SIZE_VARIANTS = ("base", "half-latent", "3-steps", "2-steps", "half-latent-3-steps", "half-latent-2-steps")
# Issue 21's options around the default recipe (training/configs/default.json), each alone and together:
# (a) mesh space, (b) the linear prior, (c) training on 8-step rollouts, (e) more message passing.
LINEAR_PRIOR = {"linear_prior": True, "velocity_residual": False}
ROLLOUT = {"rollout_steps": 8, "batch_size": 16}
RADIUS_RECIPE = {"mesh_space": True, **LINEAR_PRIOR, "edges": "radius", "edge_radius": 0.1}
VARIANTS.update({
    "mesh-space": ({}, {"mesh_space": True}),
    "linear-prior": ({}, LINEAR_PRIOR),
    "rollout-8": (ROLLOUT, {}),
    "mesh-space-linear-prior": ({}, {"mesh_space": True, **LINEAR_PRIOR}),
    "mesh-space-rollout-8": (ROLLOUT, {"mesh_space": True}),
    "linear-prior-rollout-8": (ROLLOUT, LINEAR_PRIOR),
    "mesh-space-linear-prior-rollout-8": (ROLLOUT, {"mesh_space": True, **LINEAR_PRIOR}),
    "mesh-space-linear-prior-rollout-8-4-steps": (ROLLOUT, {"mesh_space": True, **LINEAR_PRIOR,
                                                           "processing_steps": 4}),
    # Issue 25: the same recipe on MeshGraphNets' mesh + world edges instead of every pair.
    "mesh-space-linear-prior-rollout-8-radius": (ROLLOUT, RADIUS_RECIPE),
    "mesh-space-linear-prior-rollout-8-radius-0.15": (ROLLOUT, {**RADIUS_RECIPE, "edge_radius": 0.15}),
    # Between the zoo's 0.1 m and 0.15 m: the bag is 0.12 m deep, so its front and back walls begin to see each
    # other (on task 1's test frames 227 and 252 edges a scene against 161 and 389).
    "mesh-space-linear-prior-rollout-8-radius-0.12": (ROLLOUT, {**RADIUS_RECIPE, "edge_radius": 0.12}),
    "mesh-space-linear-prior-rollout-8-radius-0.125": (ROLLOUT, {**RADIUS_RECIPE, "edge_radius": 0.125}),
    # The 0.1 m radius between surfaces: a sphere is linked to what it could touch within 0.1 m.
    "mesh-space-linear-prior-rollout-8-radius-surface": (ROLLOUT, {**RADIUS_RECIPE, "edge_distance": "surface"}),
    # The default recipe with the rollout loss's first step weighing 8 or 32 against 1 for each of the seven
    # after it, and with the one-step loss alone (the first step's weight taken to infinity).
    "mesh-space-linear-prior-rollout-8-radius-first-step-8": ({**ROLLOUT, "first_step_weight": 8.0}, RADIUS_RECIPE),
    "mesh-space-linear-prior-rollout-8-radius-first-step-32": ({**ROLLOUT, "first_step_weight": 32.0}, RADIUS_RECIPE),
    "mesh-space-linear-prior-radius": ({"rollout_steps": 1, "batch_size": 32}, RADIUS_RECIPE),
})  # fmt: skip
RECIPE_VARIANTS = ("mesh-space-linear-prior-rollout-8", "base", "mesh-space", "linear-prior", "rollout-8",
                   "mesh-space-linear-prior", "mesh-space-rollout-8", "linear-prior-rollout-8",
                   "mesh-space-linear-prior-rollout-8-4-steps")  # fmt: skip
ROLLOUT_STEPS = 60
SCORE_FILE = "score.json"
CHOSEN_FILE = "chosen_config.json"  # the chosen variant as a --config: written last, a finished ablation's mark
# What a finished ablation folder holds beside its variants' training runs: what is copied to show it.
OUTPUT_FILES = ("ablation.json", "ablation.md", "ablation.png", CHOSEN_FILE)


def copy_outputs(folder: Path, target: Path) -> None:
    """Copy a finished ablation's table, results, figure and choice (not its training runs) into ``target``."""
    target.mkdir(parents=True, exist_ok=True)
    for name in OUTPUT_FILES:
        shutil.copy2(folder / name, target / name)


def variant_config(base: TrainConfig, name: str) -> TrainConfig:
    train_changes, model_changes = VARIANTS[name]
    model = from_dict(ModelConfig, {**to_dict(base.model), **model_changes})
    return from_dict(TrainConfig, {**to_dict(base), **train_changes, "module": "ppm", "horizon": 1, "model": model})


def pass_gflop(config: ModelConfig, keypoints: int = 31, spheres: int = 5, scenes: SceneBatch | None = None) -> float:
    """GFLOP (matmuls) of one PPM pass over one scene of the published size.
    A radius graph's edges depend on where the nodes are: its figure is the
    mean per scene over ``scenes`` (real frames), which it needs."""
    from torch.utils.flop_counter import FlopCounterMode

    from bag_dynamics_training.model.modules import PositionModel

    model = PositionModel(config).eval()
    if scenes is not None:
        keypoints = scenes.num_keypoints
    elif config.edges != "full":
        raise ValueError(f"the GFLOP of a pass over {config.edges!r} edges needs real scenes")
    # The buffers sized by the keypoint count, as training would fit them (their values cost nothing).
    model.template = torch.zeros(keypoints, 3)
    model.linear_keypoint = torch.zeros(keypoints, model.linear_sphere.shape[0], 3)
    if scenes is None:
        kp, sp = torch.zeros(1, keypoints, 3), torch.zeros(1, spheres, 3)
        connectivity = torch.zeros(keypoints, keypoints, dtype=torch.bool)
        scenes = SceneBatch(kp, torch.zeros(1, keypoints, dtype=torch.bool), connectivity, sp,
                            torch.full((1, spheres), 0.04), torch.ones(1, spheres, dtype=torch.bool),
                            torch.zeros(1, 3), torch.zeros(1, 3), torch.full((1,), 0.03), kp, sp)  # fmt: skip
    with FlopCounterMode(display=False) as counter, torch.inference_mode():
        model(scenes.tensors())
    return counter.get_total_flops() / 1e9 / scenes.batch_size


def flop_scenes(samples: HorizonSamples, count: int = 64) -> SceneBatch:
    """Up to ``count`` test frames spread over the split, for :func:`pass_gflop`."""
    stride = max(1, len(samples) // count)
    scenes, _ = samples.collate([samples[i] for i in range(0, len(samples), stride)][:count])
    return scenes


def test_error(run: Path, samples: HorizonSamples, damping: np.ndarray, linear: LinearBaselines) -> dict[str, float]:
    """Single-step keypoint errors (m) of the run's best PPM and the baselines on the test samples."""
    model, _ = load_best(run)
    errors: dict[str, list[np.ndarray]] = {"ppm": [], BASELINE: [], DAMPED_VELOCITY: [], LINEAR_DYNAMICS: []}
    with torch.inference_mode():
        for start in range(0, len(samples), 256):
            batch, targets = samples.collate([samples[i] for i in range(start, min(start + 256, len(samples)))])
            kp, _ = model(batch.tensors())
            truth = targets.keypoints.numpy()
            errors["ppm"].append(frame_errors(kp.numpy(), truth))
            base = _baselines(batch.keypoints.numpy(), batch.previous_keypoints.numpy(), 1, damping)
            errors[BASELINE].append(frame_errors(base[BASELINE], truth))
            errors[DAMPED_VELOCITY].append(frame_errors(base[DAMPED_VELOCITY], truth))
            lin, _ = linear.dynamics.step(batch.keypoints.numpy(), batch.previous_keypoints.numpy(),
                                          batch.spheres.numpy(), batch.previous_spheres.numpy(),
                                          batch.action_start.numpy(), batch.action_end.numpy())  # fmt: skip
            errors[LINEAR_DYNAMICS].append(frame_errors(lin, truth))
    return {name: float(np.concatenate(v).mean()) for name, v in errors.items()}


def rollout_error(
    run: Path, samples: HorizonSamples, damping: np.ndarray, linear: LinearBaselines, steps: int = ROLLOUT_STEPS
) -> dict[str, list[float]]:
    """Per test episode, the mean keypoint error (m) over steps 1..T of the run's
    PPM rolled out one-stage from frame 0, and of the rollout baselines."""
    model, config = load_best(run)
    if not isinstance(model, PositionModel):
        raise ValueError(f"{run}: an ablation run is a PPM")
    # One-stage rollouts call the h=1 PPM only; the APM slots are never run.
    unused = ActivityModel(config.model).eval()
    predictor = Predictor(unused, model, unused, model, samples.connectivity).eval()
    errors = long_horizon(predictor, samples.episodes, samples.spec, steps, damping, linear,
                          modes={"ppm": ONE_STAGE})  # fmt: skip
    names = ("ppm", BASELINE, LINEAR_DYNAMICS, LINEAR_FOLLOW)
    return {name: errors[name]["keypoints"].mean(axis=1).tolist() for name in names}


def _train_one(args: tuple[TrainConfig, list[Path], list[Path], Path]) -> str:
    from bag_dynamics_training.process import configure_training_process

    config, train_bags, valid_bags, run = args
    configure_training_process(1)  # a worker process's entry point: one core each
    train(config, train_bags, valid_bags, run, progress=False)
    return run.name


def ablate(
    base: TrainConfig,
    train_bags: Sequence[Path],
    valid_bags: Sequence[Path],
    test_bags: Sequence[Path],
    out: Path | str,
    *,
    variants: Sequence[str] = tuple(VARIANTS),
    workers: int = 1,
    tolerance: float = 0.05,
    metric: str = "test_error_m",
    rollout_steps: int = ROLLOUT_STEPS,
    scored_on: str = "test",
) -> dict:
    """Train every variant (resuming finished or interrupted runs), score it
    (``score.json`` in its run, so a finished variant is scored once), write
    ablation.json/.md/.png; ``metric`` is what ``choose`` compares
    (``test_error_m``: single step, ``rollout_error_m``: the rollout), on the
    ``test_bags`` (``scored_on`` names their split: the zoo chooses on
    validation). ``chosen_config.json`` is written last, so it marks a
    finished ablation."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(variant_config(base, name), list(train_bags), list(valid_bags), out / name) for name in variants]
    if workers > 1:
        with multiprocessing.get_context("spawn").Pool(workers) as pool:
            list(pool.imap_unordered(_train_one, jobs))
    else:
        for job in jobs:
            _train_one(job)
    train_episodes = [e for bag in train_bags for e in load_episodes(bag).episodes]
    damping = fit_damping(train_episodes, rollout_steps)
    linear = LinearBaselines.fit(train_episodes)
    # The test bags are read once for every variant.
    tests = [load_episodes(bag) for bag in test_bags]
    samples = HorizonSamples([e for contents in tests for e in contents.episodes], tests[0].spec, 1)
    rows = [
        score(name, config, run, samples, damping, linear, rollout_steps)
        for name, (config, *_, run) in zip(variants, jobs, strict=True)
    ]
    best = min(r["test_error_m"] for r in rows)
    best_rollout = min(r["rollout_error_m"] for r in rows)
    for r in rows:
        r["ratio_to_best"] = r["test_error_m"] / best
        r["rollout_ratio_to_best"] = r["rollout_error_m"] / best_rollout
    chosen = choose(rows, tolerance, metric)
    result = {"rows": rows, "chosen": chosen, "tolerance": tolerance, "metric": metric,
              "rollout_steps": rollout_steps, "scored_on": scored_on}  # fmt: skip
    write_json(out / "ablation.json", result)
    # The chosen variant as a --config for `bagdyn train`: what it learns, not the budget or the run.
    config = next(r["config"] for r in rows if r["variant"] == chosen)
    keep = {k: v for k, v in config.items() if k not in RUN_FIELDS}
    write_text(out / "ablation.md", markdown(result))
    _plot(result, out / "ablation.png")
    write_json(out / CHOSEN_FILE, keep)
    return result


def score(name: str, config: TrainConfig, run: Path, samples: HorizonSamples, damping: np.ndarray,
          linear: LinearBaselines, rollout_steps: int = ROLLOUT_STEPS) -> dict:  # fmt: skip
    """One variant's row (read from its ``score.json`` when its run was scored after it finished)."""
    summary = json.loads((run / "summary.json").read_text())
    path = run / SCORE_FILE
    if path.is_file():
        saved = json.loads(path.read_text())
        if (saved.get("epochs") == summary["epochs"] and saved.get("variant") == name
                and saved.get("rollout_steps", ROLLOUT_STEPS) == rollout_steps):  # fmt: skip
            return saved
    errors = test_error(run, samples, damping, linear)
    rollouts = rollout_error(run, samples, damping, linear, rollout_steps)
    ppm = np.asarray(rollouts["ppm"])
    row = {"variant": name, "test_error_m": errors["ppm"], "zero_motion_m": errors[BASELINE],
           "damped_velocity_m": errors[DAMPED_VELOCITY], "linear_dynamics_m": errors[LINEAR_DYNAMICS],
           "rollout_error_m": float(ppm.mean()), "rollout_zero_motion_m": float(np.mean(rollouts[BASELINE])),
           "rollout_linear_dynamics_m": float(np.mean(rollouts[LINEAR_DYNAMICS])),
           "rollout_linear_follow_m": float(np.mean(rollouts[LINEAR_FOLLOW])),
           "rollout_episodes": rollouts,
           "rollout_beats_linear": int((ppm < np.asarray(rollouts[LINEAR_DYNAMICS])).sum()),
           "episodes": int(ppm.size), "epochs": summary["epochs"], "rollout_steps": rollout_steps,
           "gflop_per_pass": pass_gflop(config.model, scenes=None if config.model.edges == "full" else
                                        flop_scenes(samples)),
           "noise_std_m": summary["noise_std_m"], "config": to_dict(config)}  # fmt: skip
    write_json(path, row)
    return row


def choose(rows: Sequence[dict], tolerance: float, metric: str = "test_error_m") -> str:
    """The cheapest variant (GFLOP per pass) whose ``metric`` is within ``tolerance`` of the best."""
    best = min(r[metric] for r in rows)
    fit = [r for r in rows if r[metric] <= (1 + tolerance) * best]
    return min(fit, key=lambda r: (r["gflop_per_pass"], r[metric]))["variant"]


def markdown(result: dict) -> str:
    steps, split = result.get("rollout_steps", ROLLOUT_STEPS), result.get("scored_on", "test")
    lines = [f"# PPM h=1 ablation ({split} split, mean keypoint error per frame, mm)", "",
             f"Single step over every frame t >= 1; rollout: one-stage from frame 0, {steps} steps fed back, the "
             f"mean over steps 1-{steps}. Baselines fitted on the same training bags; 'beats linear' counts the "
             f"{split} episodes whose rollout error is below the linear dynamics rollout's.", "",
             "| variant | single step | x best | single / linear dynamics | rollout | x best "
             "| rollout / linear dynamics | beats linear | GFLOP/pass | epochs |",
             "|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in result["rows"]:
        lines.append(f"| {r['variant']} | {r['test_error_m'] * 1000:.3f} | {r['ratio_to_best']:.3f} | "
                     f"{r['test_error_m'] / r['linear_dynamics_m']:.3f} | "
                     f"{r['rollout_error_m'] * 1000:.2f} | {r['rollout_ratio_to_best']:.3f} | "
                     f"{r['rollout_error_m'] / r['rollout_linear_dynamics_m']:.3f} | "
                     f"{r['rollout_beats_linear']}/{r['episodes']} | {r['gflop_per_pass']:.3f} | "
                     f"{r['epochs']} |")  # fmt: skip
    r = result["rows"][0]
    lines += [
        "",
        f"Baselines, single step: zero-motion {r['zero_motion_m'] * 1000:.3f}, damped-velocity "
        f"{r['damped_velocity_m'] * 1000:.3f}, linear dynamics {r['linear_dynamics_m'] * 1000:.3f}; rollout: "
        f"zero-motion {r['rollout_zero_motion_m'] * 1000:.2f}, linear dynamics "
        f"{r['rollout_linear_dynamics_m'] * 1000:.2f}, linear follow {r['rollout_linear_follow_m'] * 1000:.2f}.",
        "",
        f"Chosen (cheapest within {100 * result['tolerance']:.0f}% of the best "
        f"{'rollout' if result.get('metric') == 'rollout_error_m' else 'single-step'} error): {result['chosen']}",
        "",
    ]
    return "\n".join(lines)


def _plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    rows = result["rows"]
    steps = result.get("rollout_steps", ROLLOUT_STEPS)
    costs = [r["gflop_per_pass"] for r in rows]
    # Variants of one cost (other losses or budgets of one net) side by side, each episode's rollout a dot.
    by_cost = max(costs) > 1.01 * min(costs)
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.6 if by_cost else 5.6))
    panels = (
        ("test_error_m", "single-step keypoint error (mm)",
         (("zero_motion_m", "zero-motion", "0.55"), ("damped_velocity_m", "damped-velocity", "tab:purple"),
          ("linear_dynamics_m", "linear dynamics", "tab:red"))),
        ("rollout_error_m", f"one-stage rollout error, mean over steps 1-{steps} (mm)",
         (("rollout_zero_motion_m", "zero-motion", "0.55"), ("rollout_linear_dynamics_m", "linear dynamics", "tab:red"),
          ("rollout_linear_follow_m", "linear follow", "tab:brown"))),
    )  # fmt: skip
    for ax, (key, label, baselines) in zip(axes, panels, strict=True):
        if not by_cost:
            for i, r in enumerate(rows):
                chosen = r["variant"] == result.get("chosen")
                if key == "rollout_error_m":
                    episodes = np.asarray(r["rollout_episodes"]["ppm"]) * 1000
                    ax.scatter(np.full(episodes.size, i) + np.linspace(-0.15, 0.15, episodes.size), episodes,
                               s=8, color="0.6", zorder=1)  # fmt: skip
                ax.scatter(i, r[key] * 1000, color="tab:red" if chosen else "tab:blue", marker="D", zorder=2)
            for base, name, color in baselines:
                ax.axhline(rows[0][base] * 1000, color=color, ls="--", label=name)
            ax.set_xticks(range(len(rows)), [r["variant"] + (" (chosen)" if r["variant"] == result.get("chosen")
                                                             else "") for r in rows], rotation=12, ha="right",
                          fontsize=6)  # fmt: skip
            ax.set_ylabel(label + ("; dots: episodes" if key == "rollout_error_m" else ""))
            ax.set_ylim(bottom=0)
            ax.legend(fontsize=7)
            continue
        # Labels alternate above and below their points: variants of equal cost would overlap.
        for i, r in enumerate(sorted(rows, key=lambda r: (r["gflop_per_pass"], r[key]))):
            chosen = r["variant"] == result.get("chosen")
            ax.scatter(r["gflop_per_pass"], r[key] * 1000, color="tab:red" if chosen else "tab:blue")
            ax.annotate(r["variant"] + (" (chosen)" if chosen else ""), (r["gflop_per_pass"], r[key] * 1000),
                        fontsize=6, xytext=(4, 6 if i % 2 else -11), textcoords="offset points")  # fmt: skip
        for base, name, color in baselines:
            if base in rows[0]:
                ax.axhline(rows[0][base] * 1000, color=color, ls="--", label=name)
        ax.set_xscale("log")
        ax.xaxis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlim(0.7 * min(r["gflop_per_pass"] for r in rows), 2.5 * max(r["gflop_per_pass"] for r in rows))
        ax.set_xlabel("GFLOP per pass (31 keypoints, 5 spheres)")
        ax.set_ylabel(label)
        ax.set_ylim(bottom=0)
        ax.legend(fontsize=7)
    fig.suptitle("PPM h=1: accuracy against cost (same data and budget; test split)" if by_cost else
                 f"PPM h=1 variants of {costs[0]:.3g} GFLOP per pass (same data and budget; test split)")  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


RECIPE_TITLE = "The recipe ablation: PPM h=1 options on several tasks"
RECIPE_BASE = "the recipe the zoo used before: motion history, damped-velocity prior, one-step loss"


def summarize(results: dict[str, dict], out: Path | str, title: str = RECIPE_TITLE, base: str = RECIPE_BASE) -> Path:
    """One table and figure across tasks from each task's ``ablation.json``
    (``results``: task name -> that result): per variant and task the
    single-step error, the rollout error over the linear dynamics rollout's
    and the episodes beating it. Writes ``out/README.md`` and ``out/ablation.png``;
    ``title`` heads it and ``base`` says what the variants change."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    tasks = list(results)
    variants = list(dict.fromkeys(r["variant"] for result in results.values() for r in result["rows"]))
    rows = {(t, r["variant"]): r for t, result in results.items() for r in result["rows"]}
    steps = next(iter(results.values())).get("rollout_steps", ROLLOUT_STEPS)
    lines = [
        f"# {title}",
        "",
        f"Each variant is trained on the same bags at the same budget per task (the base is {base}) and scored "
        "on the task's test split: "
        f"single step (mm) and a one-stage rollout from frame 0 over {steps} steps (mean over steps, mm), beside "
        "the linear dynamics baseline fitted on the same training bags. Per task: `<task>/ablation.md`, "
        "`ablation.json` (per-episode errors) and `ablation.png`.",
        "",
        "| variant | GFLOP/pass | "
        + " | ".join(f"{t}: single | {t}: rollout | {t}: / linear | {t}: beats linear" for t in tasks)
        + " |",
        "|---|---|" + "---|---|---|---|" * len(tasks),
    ]
    for v in variants:
        cells = []
        for t in tasks:
            r = rows.get((t, v))
            cells += ([f"{r['test_error_m'] * 1000:.3f}", f"{r['rollout_error_m'] * 1000:.2f}",
                       f"{r['rollout_error_m'] / r['rollout_linear_dynamics_m']:.2f}",
                       f"{r['rollout_beats_linear']}/{r['episodes']}"] if r else ["-"] * 4)  # fmt: skip
        gflop = next(rows[(t, v)]["gflop_per_pass"] for t in tasks if (t, v) in rows)
        lines.append(f"| {v} | {gflop:.3f} | " + " | ".join(cells) + " |")
    lines += ["", "Baselines per task (test split):", ""]
    for t in tasks:
        r = results[t]["rows"][0]
        lines.append(f"- {t}: single step zero-motion {r['zero_motion_m'] * 1000:.3f}, damped-velocity "
                     f"{r['damped_velocity_m'] * 1000:.3f}, linear dynamics {r['linear_dynamics_m'] * 1000:.3f} mm; "
                     f"rollout zero-motion {r['rollout_zero_motion_m'] * 1000:.2f}, linear dynamics "
                     f"{r['rollout_linear_dynamics_m'] * 1000:.2f}, linear follow "
                     f"{r['rollout_linear_follow_m'] * 1000:.2f} mm; chosen there: "
                     f"{results[t]['chosen']}.")  # fmt: skip
    configs = [r["config"] for result in results.values() for r in result["rows"]]
    budgets = sorted({(c["max_epochs"], c["max_batches_per_epoch"], c["batch_size"], c.get("rollout_steps", 1))
                      for c in configs})  # fmt: skip
    lines += ["", "Budget per row: " + "; ".join(
        f"{e} epochs x {b or 'all'} batches of {n} {'windows of ' + str(k) + ' steps' if k > 1 else 'pairs'}"
        for e, b, n, k in budgets) + " (one core each).", ""]  # fmt: skip
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(max(7.0, 1.1 * len(variants) + 2), 4.2))
    width = 0.8 / len(tasks)
    for j, t in enumerate(tasks):
        ratios = [rows[(t, v)]["rollout_error_m"] / rows[(t, v)]["rollout_linear_dynamics_m"] if (t, v) in rows
                  else np.nan for v in variants]  # fmt: skip
        ax.bar(np.arange(len(variants)) + (j - (len(tasks) - 1) / 2) * width, ratios, width, label=t)
    ax.axhline(1.0, color="tab:red", ls="--", label="linear dynamics")
    ax.axhline(0.8, color="tab:red", ls=":", label="the bar: 0.8 x linear")
    ax.set_xticks(np.arange(len(variants)), variants, rotation=25, ha="right", fontsize=7)
    ax.set_ylabel(f"rollout error / linear dynamics ({steps} steps)")
    ax.set_title(f"{title}\none-stage rollout error against the linear baseline (test split)", fontsize=8)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "ablation.png", dpi=120)
    plt.close(fig)
    return write_text(out / "README.md", "\n".join(lines))


__all__ = ["VARIANTS", "ablate", "choose", "summarize", "variant_config"]
