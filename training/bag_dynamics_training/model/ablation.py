# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Which inputs, noise and model size pay off: PPM h=1 variants trained on the
same bags at the same budget, scored single-step on a test split.

Each variant is a :class:`~bag_dynamics_training.model.config.TrainConfig`
change from a base config; every run is an ordinary resumable training run
(``<out>/<variant>/``), so an interrupted ablation continues. The table gives
the test single-step keypoint error of the one-stage PPM (mean over frames,
t >= 1), its ratio to the best variant, the GFLOP of one pass on the
published-size graph and the zero-motion and damped-velocity baselines of
the same frames. ``choose`` picks the cheapest variant within ``tolerance``
of the best error.
"""

from __future__ import annotations

import json
import multiprocessing
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from bag_dynamics_training.dataset.cache import load_episodes
from bag_dynamics_training.dataset.samples import HorizonSamples
from bag_dynamics_training.model.config import ModelConfig, TrainConfig, from_dict, to_dict
from bag_dynamics_training.model.evaluate import BASELINE, DAMPED_VELOCITY, _baselines, fit_damping, frame_errors
from bag_dynamics_training.model.train import load_best, train

HALF = {"encoder_node": (32, 32), "encoder_edge": (32, 32), "encoder_global": (64,), "core_node": (64, 32),
        "core_edge": (64, 32), "core_global": (64,)}  # fmt: skip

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
    # Sizes around any base (scripts/make_bundle.sh SIZES=1 runs them on the default config).
    "base": ({}, {}),
    "half-latent": ({}, HALF),
    "3-steps": ({}, {"processing_steps": 3}),
    "2-steps": ({}, {"processing_steps": 2}),
    "half-latent-3-steps": ({}, {**HALF, "processing_steps": 3}),
    "half-latent-2-steps": ({}, {**HALF, "processing_steps": 2}),
}
SIZE_VARIANTS = ("base", "half-latent", "3-steps", "2-steps", "half-latent-3-steps", "half-latent-2-steps")


def variant_config(base: TrainConfig, name: str) -> TrainConfig:
    train_changes, model_changes = VARIANTS[name]
    model = from_dict(ModelConfig, {**to_dict(base.model), **model_changes})
    return from_dict(TrainConfig, {**to_dict(base), **train_changes, "module": "ppm", "horizon": 1, "model": model})


def pass_gflop(config: ModelConfig, keypoints: int = 31, spheres: int = 5) -> float:
    """GFLOP (matmuls) of one PPM pass over one scene of the published size."""
    from torch.utils.flop_counter import FlopCounterMode

    from bag_dynamics_training.model.modules import PositionModel

    model = PositionModel(config).eval()
    kp, sp = torch.zeros(1, keypoints, 3), torch.zeros(1, spheres, 3)
    connectivity = torch.zeros(keypoints, keypoints, dtype=torch.bool)
    inputs = (kp, torch.zeros(1, keypoints, dtype=torch.bool), connectivity, sp, torch.full((1, spheres), 0.04),
              torch.ones(1, spheres, dtype=torch.bool), torch.zeros(1, 3), torch.zeros(1, 3), torch.full((1,), 0.03),
              kp, sp)  # fmt: skip
    with FlopCounterMode(display=False) as counter, torch.inference_mode():
        model(*inputs)
    return counter.get_total_flops() / 1e9


def test_error(run: Path, samples: HorizonSamples, damping: np.ndarray) -> dict[str, float]:
    """Single-step keypoint errors (m) of the run's best PPM and the baselines on the test samples."""
    model, _ = load_best(run)
    errors: dict[str, list[np.ndarray]] = {"ppm": [], BASELINE: [], DAMPED_VELOCITY: []}
    with torch.inference_mode():
        for start in range(0, len(samples), 256):
            batch, targets = samples.collate([samples[i] for i in range(start, min(start + 256, len(samples)))])
            kp, _ = model(*batch.inputs())
            truth = targets.keypoints.numpy()
            errors["ppm"].append(frame_errors(kp.numpy(), truth))
            base = _baselines(batch.keypoints.numpy(), batch.previous_keypoints.numpy(), 1, damping)
            errors[BASELINE].append(frame_errors(base[BASELINE], truth))
            errors[DAMPED_VELOCITY].append(frame_errors(base[DAMPED_VELOCITY], truth))
    return {name: float(np.concatenate(v).mean()) for name, v in errors.items()}


def _train_one(args: tuple[TrainConfig, list[Path], list[Path], Path]) -> str:
    config, train_bags, valid_bags, run = args
    torch.set_num_threads(1)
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
) -> dict:
    """Train every variant (resuming finished or interrupted runs), score it, write ablation.json/.md/.png."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(variant_config(base, name), list(train_bags), list(valid_bags), out / name) for name in variants]
    if workers > 1:
        with multiprocessing.get_context("spawn").Pool(workers) as pool:
            list(pool.imap_unordered(_train_one, jobs))
    else:
        for job in jobs:
            _train_one(job)
    damping = fit_damping([e for bag in train_bags for e in load_episodes(bag).episodes], 1)
    # The test bags are read once for every variant.
    tests = [load_episodes(bag) for bag in test_bags]
    samples = HorizonSamples([e for contents in tests for e in contents.episodes], tests[0].spec, 1)
    rows = []
    for name, (config, *_, run) in zip(variants, jobs, strict=True):
        errors = test_error(run, samples, damping)
        summary = json.loads((run / "summary.json").read_text())
        rows.append({"variant": name, "test_error_m": errors["ppm"], "zero_motion_m": errors[BASELINE],
                     "damped_velocity_m": errors[DAMPED_VELOCITY], "gflop_per_pass": pass_gflop(config.model),
                     "epochs": summary["epochs"], "noise_std_m": summary["noise_std_m"],
                     "config": to_dict(config)})  # fmt: skip
    best = min(r["test_error_m"] for r in rows)
    for r in rows:
        r["ratio_to_best"] = r["test_error_m"] / best
    chosen = choose(rows, tolerance)
    result = {"rows": rows, "chosen": chosen, "tolerance": tolerance}
    (out / "ablation.json").write_text(json.dumps(result, indent=1))
    # The chosen variant as a --config for `bagdyn train`: what it learns, not the budget or the run.
    config = next(r["config"] for r in rows if r["variant"] == chosen)
    run_only = ("module", "horizon", "seed", "device", "threads", "max_epochs", "max_batches_per_epoch", "patience")
    keep = {k: v for k, v in config.items() if k not in run_only}
    (out / "chosen_config.json").write_text(json.dumps(keep, indent=1))
    (out / "ablation.md").write_text(markdown(result))
    _plot(result, out / "ablation.png")
    return result


def choose(rows: Sequence[dict], tolerance: float) -> str:
    """The cheapest variant (GFLOP per pass) whose error is within ``tolerance`` of the best."""
    best = min(r["test_error_m"] for r in rows)
    fit = [r for r in rows if r["test_error_m"] <= (1 + tolerance) * best]
    return min(fit, key=lambda r: (r["gflop_per_pass"], r["test_error_m"]))["variant"]


def markdown(result: dict) -> str:
    lines = ["# PPM h=1 ablation (test split, single step, mean keypoint error per frame)", "",
             "| variant | error (mm) | x best | zero-motion (mm) | damped-velocity (mm) | GFLOP/pass | epochs "
             "| noise (mm) |",
             "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in result["rows"]:
        lines.append(f"| {r['variant']} | {r['test_error_m'] * 1000:.3f} | {r['ratio_to_best']:.3f} | "
                     f"{r['zero_motion_m'] * 1000:.3f} | {r['damped_velocity_m'] * 1000:.3f} | "
                     f"{r['gflop_per_pass']:.3f} | {r['epochs']} | {r['noise_std_m'] * 1000:.3f} |")  # fmt: skip
    lines += [
        "",
        f"Chosen (cheapest within {100 * result['tolerance']:.0f}% of the best error): {result['chosen']}",
        "",
    ]
    return "\n".join(lines)


def _plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    rows = result["rows"]
    fig, ax = plt.subplots(figsize=(7.5, 4))
    # Labels alternate above and below their points: variants of equal cost would overlap.
    for i, r in enumerate(sorted(rows, key=lambda r: r["gflop_per_pass"])):
        chosen = r["variant"] == result.get("chosen")
        ax.scatter(r["gflop_per_pass"], r["test_error_m"] * 1000, color="tab:red" if chosen else "tab:blue")
        ax.annotate(r["variant"] + (" (chosen)" if chosen else ""), (r["gflop_per_pass"], r["test_error_m"] * 1000),
                    fontsize=7, xytext=(4, 6 if i % 2 else -11), textcoords="offset points")  # fmt: skip
    ax.axhline(rows[0]["zero_motion_m"] * 1000, color="0.55", ls="--", label="zero-motion")
    ax.axhline(rows[0]["damped_velocity_m"] * 1000, color="tab:purple", ls="--", label="damped-velocity")
    ax.set_xscale("log")
    ax.xaxis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xticks([0.01, 0.03, 0.1, 0.3, 1.0])
    ax.set_xlim(0.7 * min(r["gflop_per_pass"] for r in rows), 2.5 * max(r["gflop_per_pass"] for r in rows))
    ax.set_xlabel("GFLOP per pass (31 keypoints, 5 spheres)")
    ax.set_ylabel("test single-step keypoint error (mm)")
    ax.set_ylim(bottom=0)
    ax.set_title("PPM h=1: accuracy against cost (same data and budget)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


__all__ = ["VARIANTS", "ablate", "choose", "variant_config"]
