"""Offline evaluation of a predictor on dataset bags, as in the paper.

* single-step: every (t, t + 1) pair of a split, one-stage and two-stage; the
  error of a frame is the mean Euclidean distance over its keypoints (and over
  its spheres, separately); reported as mean and std over all frames;
* long-horizon: from frame 0 of each episode, T steps fed back in each of the
  three modes; the error per step, mean and std over episodes;
* a zero-motion baseline (predict no change) beside every figure.

Results go to ``results.json`` and CSV files, and PNG plots in the style of
the paper's figures: single-step bars per split, per stiffness, and error
over steps per action.
"""

from __future__ import annotations

import csv
import json
import math
import warnings
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from bag_dynamics_training.bags.read import EpisodeArrays
from bag_dynamics_training.dataset.samples import HorizonSamples
from bag_dynamics_training.keypoints import KeypointSpec
from bag_dynamics_training.model.predictor import MIXED_HORIZON, ONE_STAGE, TWO_STAGE
from bag_dynamics_training.scene import SceneBatch
from bag_dynamics_training.tasks import Action

SINGLE_STEP_MODES = {"one-stage": ONE_STAGE, "two-stage": TWO_STAGE}
ROLLOUT_MODES = {"one-stage": ONE_STAGE, "two-stage": TWO_STAGE, "mixed-horizon": MIXED_HORIZON}
BASELINE = "zero-motion"


def frame_errors(predicted: np.ndarray, truth: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """Mean Euclidean error per frame: (..., P, 3) -> (...), over valid points.
    Frames without a valid point are NaN."""
    distances = np.linalg.norm(predicted - truth, axis=-1)
    if mask is None:
        return distances.mean(axis=-1)
    count = mask.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, (distances * mask).sum(axis=-1) / np.maximum(count, 1), np.nan)


def summary(values: np.ndarray) -> dict[str, float]:
    values = values[~np.isnan(values)]
    if values.size == 0:
        return {"mean": math.nan, "std": math.nan, "count": 0}
    return {"mean": float(values.mean()), "std": float(values.std()), "count": int(values.size)}


def single_step(
    predictor: torch.jit.ScriptModule | torch.nn.Module, episodes: Sequence[EpisodeArrays], spec: KeypointSpec,
    batch_size: int = 256,
) -> dict[str, dict[str, np.ndarray]]:  # fmt: skip
    """Per-frame errors {mode or baseline: {"keypoints": (S,), "spheres": (S,)}}."""
    samples = HorizonSamples(episodes, spec, 1)
    errors: dict[str, dict[str, list[np.ndarray]]] = defaultdict(lambda: defaultdict(list))
    with torch.inference_mode():
        for start in range(0, len(samples), batch_size):
            batch, targets = samples.collate([samples[i] for i in range(start, min(start + batch_size, len(samples)))])
            truth_k, truth_s = targets.keypoints.numpy(), targets.spheres.numpy()
            mask = batch.sphere_mask.numpy()
            predictions = {BASELINE: (batch.keypoints, batch.spheres)}
            for name, mode in SINGLE_STEP_MODES.items():
                predictions[name] = predictor.step(mode, 1, *batch.inputs())
            for name, (kp, sp) in predictions.items():
                errors[name]["keypoints"].append(frame_errors(kp.numpy(), truth_k))
                errors[name]["spheres"].append(frame_errors(sp.numpy(), truth_s, mask))
    return {name: {k: np.concatenate(v) for k, v in parts.items()} for name, parts in errors.items()}


def long_horizon(
    predictor: torch.jit.ScriptModule | torch.nn.Module, episodes: Sequence[EpisodeArrays], spec: KeypointSpec,
    steps: int, batch_size: int = 64,
) -> dict[str, dict[str, np.ndarray]]:  # fmt: skip
    """Per-episode, per-step errors {mode or baseline: {"keypoints": (E, T), "spheres": (E, T)}}."""
    steps = min(steps, min(e.num_frames for e in episodes) - 1)
    connectivity = torch.from_numpy(spec.connectivity())
    out: dict[str, dict[str, list[np.ndarray]]] = defaultdict(lambda: defaultdict(list))
    with torch.inference_mode():
        for start in range(0, len(episodes), batch_size):
            group = episodes[start : start + batch_size]
            m = max(e.spheres.shape[1] for e in group)
            b = len(group)
            spheres = np.zeros((b, steps + 1, m, 3), np.float32)
            radii = np.ones((b, m), np.float32)
            mask = np.zeros((b, m), bool)
            for i, e in enumerate(group):
                n = e.spheres.shape[1]
                spheres[i, :, :n] = e.spheres[: steps + 1]
                radii[i, :n] = e.sphere_radii[0]
                mask[i, :n] = True
            keypoints = np.stack([e.keypoints[: steps + 1] for e in group])
            trajectory = torch.from_numpy(np.stack([e.controlled[: steps + 1] for e in group]))
            scene = SceneBatch(
                keypoints=torch.from_numpy(keypoints[:, 0].copy()),
                grasped=torch.from_numpy(np.stack([e.grasped[0] for e in group])),
                connectivity=connectivity,
                spheres=torch.from_numpy(spheres[:, 0].copy()),
                sphere_radii=torch.from_numpy(radii),
                sphere_mask=torch.from_numpy(mask),
                action_start=trajectory[:, 0],
                action_end=trajectory[:, 1],
                action_radius=torch.tensor([e.controlled_radius for e in group], dtype=torch.float32),
            )
            truth_k, truth_s = keypoints[:, 1:], spheres[:, 1:]
            step_mask = np.broadcast_to(mask[:, None], (b, steps, m))
            rollouts = {BASELINE: (np.broadcast_to(keypoints[:, :1], truth_k.shape),
                                   np.broadcast_to(spheres[:, :1], truth_s.shape))}  # fmt: skip
            for name, mode in ROLLOUT_MODES.items():
                kp, sp = predictor.rollout(
                    mode, steps, scene.keypoints, scene.grasped, connectivity, scene.spheres, scene.sphere_radii,
                    scene.sphere_mask, trajectory, scene.action_radius,
                )  # fmt: skip
                rollouts[name] = (kp.numpy(), sp.numpy())
            for name, (kp, sp) in rollouts.items():
                out[name]["keypoints"].append(frame_errors(kp, truth_k))
                out[name]["spheres"].append(frame_errors(sp, truth_s, step_mask))
    return {name: {k: np.concatenate(v) for k, v in parts.items()} for name, parts in out.items()}


def evaluate(
    predictor: torch.jit.ScriptModule | torch.nn.Module,
    spec: KeypointSpec,
    splits: dict[str, Sequence[EpisodeArrays]],
    out_dir: Path | str,
    *,
    steps: int = 60,
    long_horizon_split: str = "test",
    title: str = "",
) -> dict:
    """Run both evaluations and write results.json, CSVs and PNGs to ``out_dir``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    results: dict = {"single_step": {}, "long_horizon": {}, "title": title}
    stiffness_errors: dict[str, dict[str, list[np.ndarray]]] = defaultdict(lambda: defaultdict(list))
    for split, episodes in splits.items():
        errors = single_step(predictor, episodes, spec)
        results["single_step"][split] = {
            name: {part: summary(values) for part, values in parts.items()} for name, parts in errors.items()
        }
        stiff = "stiff" if episodes[0].meta.get("stiffness") else "soft"
        for name, parts in errors.items():
            stiffness_errors[stiff][name].append(parts["keypoints"])
    results["single_step_by_stiffness"] = {
        stiff: {name: summary(np.concatenate(v)) for name, v in parts.items()}
        for stiff, parts in stiffness_errors.items()
    }
    per_action: dict[str, dict[str, np.ndarray]] = {}
    if long_horizon_split in splits:
        episodes = splits[long_horizon_split]
        by_action: dict[str, list[EpisodeArrays]] = defaultdict(list)
        for e in episodes:
            by_action[Action(int(e.meta.get("action", 0))).name.lower()].append(e)
        for action, group in by_action.items():
            errors = long_horizon(predictor, group, spec, steps)
            per_action[action] = {name: parts["keypoints"] for name, parts in errors.items()}
            results["long_horizon"][action] = {
                name: {
                    "keypoints_mean": np.nanmean(parts["keypoints"], axis=0).tolist(),
                    "keypoints_std": np.nanstd(parts["keypoints"], axis=0).tolist(),
                    "spheres_mean": _nanmean_or_nan(parts["spheres"]),
                    "episodes": int(parts["keypoints"].shape[0]),
                }
                for name, parts in errors.items()
            }
    (out_dir / "results.json").write_text(json.dumps(results, indent=1))
    _write_csvs(out_dir, results)
    _plot(out_dir, results, per_action, title)
    return results


def _nanmean_or_nan(values: np.ndarray) -> list[float]:
    with warnings.catch_warnings():  # a step where no episode has a sphere is NaN, quietly
        warnings.simplefilter("ignore", RuntimeWarning)
        return [float(v) for v in np.nanmean(values, axis=0)]


def _write_csvs(out_dir: Path, results: dict) -> None:
    with (out_dir / "single_step.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["split", "model", "part", "mean_m", "std_m", "frames"])
        for split, models in results["single_step"].items():
            for model, parts in models.items():
                for part, s in parts.items():
                    w.writerow([split, model, part, s["mean"], s["std"], s["count"]])
    with (out_dir / "long_horizon.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["action", "model", "step", "keypoint_mean_m", "keypoint_std_m"])
        for action, models in results["long_horizon"].items():
            for model, r in models.items():
                for step, (mean, std) in enumerate(zip(r["keypoints_mean"], r["keypoints_std"], strict=True), start=1):
                    w.writerow([action, model, step, mean, std])


def _plot(out_dir: Path, results: dict, per_action: dict[str, dict[str, np.ndarray]], title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [BASELINE, *SINGLE_STEP_MODES]
    colors = {BASELINE: "0.6", "one-stage": "tab:orange", "two-stage": "tab:blue", "mixed-horizon": "tab:green"}

    def bars(groups: dict[str, dict[str, dict]], path: Path, xlabel: str) -> None:
        fig, ax = plt.subplots(figsize=(6, 3.5))
        width = 0.8 / len(names)
        for j, name in enumerate(names):
            means = [groups[g][name]["mean"] * 1000 for g in groups]
            stds = [groups[g][name]["std"] * 1000 for g in groups]
            x = np.arange(len(groups)) + (j - (len(names) - 1) / 2) * width
            ax.bar(x, means, width, yerr=stds, capsize=3, label=name, color=colors[name])
        ax.set_xticks(np.arange(len(groups)), list(groups))
        ax.set_xlabel(xlabel)
        ax.set_ylabel("mean keypoint error (mm)")
        ax.set_title(f"{title} single-step prediction".strip())
        ax.legend()
        fig.tight_layout()
        fig.savefig(path, dpi=120)
        plt.close(fig)

    by_split = {split: {n: models[n]["keypoints"] for n in names} for split, models in results["single_step"].items()}
    bars(by_split, out_dir / "single_step_per_split.png", "split")
    bars(results["single_step_by_stiffness"], out_dir / "single_step_per_stiffness.png", "bag stiffness")
    for action, models in per_action.items():
        fig, ax = plt.subplots(figsize=(6, 3.5))
        for name, errors in models.items():
            mean, std = np.nanmean(errors, axis=0) * 1000, np.nanstd(errors, axis=0) * 1000
            steps = np.arange(1, mean.size + 1)
            ax.plot(steps, mean, label=name, color=colors[name])
            ax.fill_between(steps, mean - std, mean + std, color=colors[name], alpha=0.2)
        ax.set_xlabel("prediction step (0.1 s)")
        ax.set_ylabel("mean keypoint error (mm)")
        ax.set_title(f"{title} long horizon: {action}".strip())
        ax.legend()
        fig.tight_layout()
        fig.savefig(out_dir / f"long_horizon_{action}.png", dpi=120)
        plt.close(fig)
