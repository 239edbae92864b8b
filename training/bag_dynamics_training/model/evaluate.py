# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Offline evaluation of a predictor on dataset bags, as in the paper, with
the physics baselines beside every figure.

* single-step: every (t, t + 1) pair of a split with t >= 1 (frame t - 1 is
  the motion history, and every model and baseline is scored on the same
  frames), one-stage and two-stage; the error of a frame is the mean
  Euclidean distance over its keypoints (and over its spheres, separately);
  reported as mean and std over all frames and per episode;
* long-horizon: from frame 0 of each episode, T steps fed back in each of the
  three modes; the error per step and its mean over steps 1..T, mean and std
  over episodes. Frame 0 of generated data is at rest, so its previous state
  is frame 0 itself;
* baselines: zero-motion (nothing moves), constant-velocity (each point keeps
  its last one-step displacement) and damped-velocity (the displacement over
  h steps is c_h times the last one-step displacement, c_h fitted by least
  squares on the training split for every horizon h);
* action-aware baselines (model/linear.py), fitted on the training split
  too: linear dynamics (a per-keypoint least-squares step of the models'
  inputs; single step, and rolled out with its own predictions fed back) and
  linear follow (open loop, rollouts only);
* paired comparisons: on how many episodes a model's mean error is below
  each baseline's (and mixed-horizon's below two-stage's).

Results go to ``results.json`` and CSV files, and PNG plots in the style of
the paper's figures plus per-episode margins.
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
from tqdm import tqdm

from bag_dynamics_training.bags.read import EpisodeArrays
from bag_dynamics_training.dataset.samples import HorizonSamples
from bag_dynamics_training.errors import DatasetError
from bag_dynamics_training.keypoints import KeypointSpec
from bag_dynamics_training.model.linear import LINEAR_DYNAMICS, LINEAR_FOLLOW, LinearBaselines
from bag_dynamics_training.model.predictor import MODES, ONE_STAGE, TWO_STAGE
from bag_dynamics_training.tasks import Action

SINGLE_STEP_MODES = {"one-stage": ONE_STAGE, "two-stage": TWO_STAGE}
BASELINE = "zero-motion"
CONSTANT_VELOCITY = "constant-velocity"
DAMPED_VELOCITY = "damped-velocity"
BASELINES = (BASELINE, CONSTANT_VELOCITY, DAMPED_VELOCITY)
SINGLE_STEP_BASELINES = (*BASELINES, LINEAR_DYNAMICS)
ROLLOUT_BASELINES = (*BASELINES, LINEAR_DYNAMICS, LINEAR_FOLLOW)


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


def fit_damping(episodes: Sequence[EpisodeArrays], max_horizon: int) -> np.ndarray:
    """c (max_horizon + 1,): c[h] minimises the squared error of
    x[t + h] = x[t] + c[h] (x[t] - x[t - 1]) over keypoints and spheres, t >= 1."""
    numerator = np.zeros(max_horizon + 1)
    denominator = np.zeros(max_horizon + 1)
    for e in episodes:
        points = np.concatenate([e.keypoints, e.spheres], axis=1).astype(np.float64)  # (F, P, 3)
        velocity = points[1:-1] - points[:-2]  # at t = 1 .. F-2
        for h in range(1, min(max_horizon, e.num_frames - 2) + 1):
            v = velocity[: e.num_frames - 1 - h]
            change = points[1 + h :] - points[1 : e.num_frames - h]
            numerator[h] += float((change * v).sum())
            denominator[h] += float((v * v).sum())
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(denominator > 0, numerator / np.maximum(denominator, 1e-30), 0.0)


def _baselines(current: np.ndarray, previous: np.ndarray, horizon: int, damping: np.ndarray) -> dict[str, np.ndarray]:
    velocity = current - previous
    return {
        BASELINE: current,
        CONSTANT_VELOCITY: current + horizon * velocity,
        DAMPED_VELOCITY: current + float(damping[horizon]) * velocity,
    }


def single_step(
    predictor: torch.jit.ScriptModule | torch.nn.Module, episodes: Sequence[EpisodeArrays], spec: KeypointSpec,
    damping: np.ndarray, linear: LinearBaselines, batch_size: int = 256, progress: bool = False,
) -> tuple[dict[str, dict[str, np.ndarray]], np.ndarray]:  # fmt: skip
    """Per-frame errors {mode or baseline: {"keypoints": (S,), "spheres": (S,)}}
    and each frame's episode index (S,)."""
    samples = HorizonSamples(episodes, spec, 1)
    errors: dict[str, dict[str, list[np.ndarray]]] = defaultdict(lambda: defaultdict(list))
    starts = range(0, len(samples), batch_size)
    with torch.inference_mode():
        for start in tqdm(starts, desc="single step", unit="batch", disable=not progress, leave=False):
            batch, targets = samples.collate([samples[i] for i in range(start, min(start + batch_size, len(samples)))])
            truth_k, truth_s = targets.keypoints.numpy(), targets.spheres.numpy()
            mask = batch.sphere_mask.numpy()
            predictions: dict[str, tuple[np.ndarray, np.ndarray]] = {}
            kp_base = _baselines(batch.keypoints.numpy(), batch.previous_keypoints.numpy(), 1, damping)
            sp_base = _baselines(batch.spheres.numpy(), batch.previous_spheres.numpy(), 1, damping)
            for name in BASELINES:
                predictions[name] = (kp_base[name], sp_base[name])
            predictions[LINEAR_DYNAMICS] = linear.dynamics.step(
                batch.keypoints.numpy(), batch.previous_keypoints.numpy(), batch.spheres.numpy(),
                batch.previous_spheres.numpy(), batch.action_start.numpy(), batch.action_end.numpy(),
            )  # fmt: skip
            for name, mode in SINGLE_STEP_MODES.items():
                kp, sp = predictor.step(mode, 1, *batch.tensors())
                predictions[name] = (kp.numpy(), sp.numpy())
            for name, (kp, sp) in predictions.items():
                errors[name]["keypoints"].append(frame_errors(kp, truth_k))
                errors[name]["spheres"].append(frame_errors(sp, truth_s, mask))
    episode_of = np.array([e for e, _ in samples.index], dtype=np.int64)
    return {name: {k: np.concatenate(v) for k, v in parts.items()} for name, parts in errors.items()}, episode_of


def long_horizon(
    predictor: torch.jit.ScriptModule | torch.nn.Module, episodes: Sequence[EpisodeArrays],
    spec: KeypointSpec, steps: int, damping: np.ndarray, linear: LinearBaselines, batch_size: int = 64,
    modes: dict[str, int] | None = None,
) -> dict[str, dict[str, np.ndarray]]:  # fmt: skip
    """Per-episode, per-step errors {mode or baseline: {"keypoints": (E, T), "spheres": (E, T)}}
    (``modes``: the predictor's rollout modes to run, default all three)."""
    modes = MODES if modes is None else modes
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
            kp0, sp0 = torch.from_numpy(keypoints[:, 0].copy()), torch.from_numpy(spheres[:, 0].copy())
            grasped = torch.from_numpy(np.stack([e.grasped[0] for e in group]))
            radius = torch.tensor([e.controlled_radius for e in group], dtype=torch.float32)
            truth_k, truth_s = keypoints[:, 1:], spheres[:, 1:]
            step_mask = np.broadcast_to(mask[:, None], (b, steps, m))
            # The recording starts at rest: frame 0 is its own previous state,
            # so the velocity baselines start from zero velocity.
            rollouts: dict[str, tuple[np.ndarray, np.ndarray]] = {}
            previous_k, previous_s = keypoints[:, 0], spheres[:, 0]
            kp_base = [_baselines(keypoints[:, 0], previous_k, h, damping) for h in range(1, steps + 1)]
            sp_base = [_baselines(spheres[:, 0], previous_s, h, damping) for h in range(1, steps + 1)]
            for name in BASELINES:
                rollouts[name] = (np.stack([b[name] for b in kp_base], axis=1),
                                  np.stack([b[name] for b in sp_base], axis=1))  # fmt: skip
            plan = trajectory.numpy()
            rollouts[LINEAR_DYNAMICS] = linear.dynamics.rollout(keypoints[:, 0], spheres[:, 0], plan, steps)
            rollouts[LINEAR_FOLLOW] = linear.follow.rollout(keypoints[:, 0], spheres[:, 0], plan, steps)
            for name, mode in modes.items():
                kp, sp = predictor.rollout(
                    mode, steps, kp0, grasped, connectivity, sp0, torch.from_numpy(radii), torch.from_numpy(mask),
                    trajectory, radius, kp0, sp0,
                )  # fmt: skip
                rollouts[name] = (kp.numpy(), sp.numpy())
            for name, (kp, sp) in rollouts.items():
                out[name]["keypoints"].append(frame_errors(kp, truth_k))
                out[name]["spheres"].append(frame_errors(sp, truth_s, step_mask))
    return {name: {k: np.concatenate(v) for k, v in parts.items()} for name, parts in out.items()}


def _per_episode(values: np.ndarray, episode_of: np.ndarray, episodes: int) -> np.ndarray:
    sums = np.bincount(episode_of, weights=values, minlength=episodes)
    counts = np.bincount(episode_of, minlength=episodes)
    return sums / np.maximum(counts, 1)


def _wins(model: np.ndarray, other: np.ndarray) -> dict[str, int]:
    return {"wins": int((model < other).sum()), "episodes": int(model.size)}


def evaluate(
    predictor: torch.jit.ScriptModule | torch.nn.Module,
    spec: KeypointSpec,
    splits: dict[str, Sequence[EpisodeArrays]],
    out_dir: Path | str,
    *,
    steps: int = 60,
    long_horizon_split: str = "test",
    damping_split: str = "train",
    title: str = "",
    progress: bool = False,
    damping: tuple[np.ndarray, str] | None = None,
    linear: tuple[LinearBaselines, str] | None = None,
    served_mode: str | None = None,
) -> dict:
    """Run both evaluations and write results.json, CSVs and PNGs to ``out_dir``.

    The damped-velocity baseline's factors are ``damping`` (factors, where
    they were fitted) when given (a bundle carries those of its training
    data); else they are fitted on ``damping_split`` (the training data) or,
    when it is not among ``splits``, on all given splits, and the results say
    which. The linear baselines likewise (``linear``: the bundle's).
    ``served_mode`` (the mode a node serves by default) is recorded beside."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if not splits or any(len(v) == 0 for v in splits.values()):
        raise DatasetError("evaluate needs at least one split, and every split at least one episode")
    if damping is not None and len(damping[0]) > steps:
        factors, fit_on = np.asarray(damping[0], np.float64), [damping[1]]
    else:
        fit_on = [damping_split] if damping_split in splits else list(splits)
        factors = fit_damping([e for s in fit_on for e in splits[s]], max(steps, 1))
    damping_factors = factors
    if linear is not None:
        linear_model, linear_fit_on = linear[0], [linear[1]]
    else:
        linear_fit_on = [damping_split] if damping_split in splits else list(splits)
        linear_model = LinearBaselines.fit([e for s in linear_fit_on for e in splits[s]])
    results: dict = {
        "title": title,
        "damping": {"fitted_on": fit_on, "factors": damping_factors.tolist()},
        "linear": {"fitted_on": linear_fit_on},
        **({"served_mode": served_mode} if served_mode else {}),
        "single_step": {},
        "single_step_episodes": {},
        "single_step_paired": {},
        "long_horizon": {},
        "long_horizon_paired": {},
    }
    stiffness_errors: dict[str, dict[str, list[np.ndarray]]] = defaultdict(lambda: defaultdict(list))
    for split, episodes in splits.items():
        errors, episode_of = single_step(predictor, episodes, spec, damping_factors, linear_model, progress=progress)
        results["single_step"][split] = {
            name: {part: summary(values) for part, values in parts.items()} for name, parts in errors.items()
        }
        per_episode = {name: _per_episode(parts["keypoints"], episode_of, len(episodes))
                       for name, parts in errors.items()}  # fmt: skip
        results["single_step_episodes"][split] = {name: v.tolist() for name, v in per_episode.items()}
        results["single_step_paired"][split] = {
            mode: {base: _wins(per_episode[mode], per_episode[base]) for base in SINGLE_STEP_BASELINES}
            for mode in SINGLE_STEP_MODES
        }
        results["single_step_paired"][split]["two-stage"]["one-stage"] = _wins(
            per_episode["two-stage"], per_episode["one-stage"]
        )
        for e, episode in enumerate(episodes):
            stiff = "stiff" if episode.meta.get("stiffness") else "soft"
            for name, parts in errors.items():
                stiffness_errors[stiff][name].append(parts["keypoints"][episode_of == e])
    results["single_step_by_stiffness"] = {
        stiff: {name: summary(np.concatenate(v)) for name, v in parts.items()}
        for stiff, parts in stiffness_errors.items()
    }
    per_action: dict[str, dict[str, np.ndarray]] = {}
    if long_horizon_split in splits:
        by_action: dict[str, list[EpisodeArrays]] = defaultdict(list)
        for e in splits[long_horizon_split]:
            by_action[Action(int(e.meta.get("action", 0))).name.lower()].append(e)
        for action, group in tqdm(by_action.items(), desc="long horizon", disable=not progress, leave=False):
            errors = long_horizon(predictor, group, spec, steps, damping_factors, linear_model)
            per_action[action] = {name: parts["keypoints"] for name, parts in errors.items()}
            means = {name: parts["keypoints"].mean(axis=1) for name, parts in errors.items()}
            results["long_horizon"][action] = {
                name: {
                    "keypoints_mean": np.nanmean(parts["keypoints"], axis=0).tolist(),
                    "keypoints_std": np.nanstd(parts["keypoints"], axis=0).tolist(),
                    "spheres_mean": _nanmean_or_nan(parts["spheres"]),
                    "episodes": int(parts["keypoints"].shape[0]),
                    "mean_over_steps": float(means[name].mean()),
                    "episode_means": means[name].tolist(),
                }
                for name, parts in errors.items()
            }
            paired = {mode: {base: _wins(means[mode], means[base]) for base in ROLLOUT_BASELINES}
                      for mode in MODES}  # fmt: skip
            paired["mixed-horizon"]["two-stage"] = _wins(means["mixed-horizon"], means["two-stage"])
            paired["two-stage"]["one-stage"] = _wins(means["two-stage"], means["one-stage"])
            results["long_horizon_paired"][action] = paired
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
    with (out_dir / "single_step_episodes.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["split", "episode", "model", "keypoint_mean_m"])
        for split, models in results["single_step_episodes"].items():
            for model, values in models.items():
                for e, value in enumerate(values):
                    w.writerow([split, e, model, value])
    with (out_dir / "long_horizon.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["action", "model", "step", "keypoint_mean_m", "keypoint_std_m"])
        for action, models in results["long_horizon"].items():
            for model, r in models.items():
                for step, (mean, std) in enumerate(zip(r["keypoints_mean"], r["keypoints_std"], strict=True), start=1):
                    w.writerow([action, model, step, mean, std])


COLORS = {BASELINE: "0.55", CONSTANT_VELOCITY: "0.8", DAMPED_VELOCITY: "tab:purple", LINEAR_DYNAMICS: "tab:red",
          LINEAR_FOLLOW: "tab:brown", "one-stage": "tab:orange", "two-stage": "tab:blue",
          "mixed-horizon": "tab:green"}  # fmt: skip


def _plot(out_dir: Path, results: dict, per_action: dict[str, dict[str, np.ndarray]], title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [*SINGLE_STEP_BASELINES, *SINGLE_STEP_MODES]
    prefix = f"{title}: " if title else ""

    def bars(groups: dict[str, dict[str, dict]], path: Path, xlabel: str, what: str) -> None:
        fig, ax = plt.subplots(figsize=(7.5, 3.8))
        width = 0.8 / len(names)
        for j, name in enumerate(names):
            means = np.array([groups[g][name]["mean"] * 1000 for g in groups])
            stds = np.array([groups[g][name]["std"] * 1000 for g in groups])
            x = np.arange(len(groups)) + (j - (len(names) - 1) / 2) * width
            # Error bars are clipped at zero: an error below zero does not exist.
            ax.bar(x, means, width, yerr=[np.minimum(stds, means), stds], capsize=2, label=name, color=COLORS[name])
        labels = [f"{g}\n({groups[g][BASELINE]['count']} frames)" for g in groups]
        ax.set_xticks(np.arange(len(groups)), labels)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("mean keypoint error (mm)")
        ax.set_ylim(bottom=0)
        ax.set_title(f"{prefix}single-step error per {what} (mean ± std over frames)")
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
        fig.tight_layout()
        fig.savefig(path, dpi=120)
        plt.close(fig)

    by_split = {split: {n: models[n]["keypoints"] for n in names} for split, models in results["single_step"].items()}
    bars(by_split, out_dir / "single_step_per_split.png", "split", "split")
    bars(results["single_step_by_stiffness"], out_dir / "single_step_per_stiffness.png", "bag stiffness", "stiffness")
    for split, models in results["single_step_episodes"].items():
        _episode_bars(plt, models, names, out_dir / f"single_step_episodes_{split}.png",
                      f"{prefix}single-step error per {split} episode")  # fmt: skip
    for action, models in per_action.items():
        fig, ax = plt.subplots(figsize=(7.5, 3.8))
        for name, errors in models.items():
            mean, std = np.nanmean(errors, axis=0) * 1000, np.nanstd(errors, axis=0) * 1000
            steps = np.arange(1, mean.size + 1)
            style = "--" if name in ROLLOUT_BASELINES else "-"
            ax.plot(steps, mean, style, label=f"{name} (mean {np.nanmean(mean):.1f})", color=COLORS[name])
            if name not in ROLLOUT_BASELINES or name == BASELINE:
                ax.fill_between(steps, np.maximum(mean - std, 0), mean + std, color=COLORS[name], alpha=0.15)
        episodes = next(iter(models.values())).shape[0]
        ax.set_xlabel("prediction step (0.1 s)")
        ax.set_ylabel("mean keypoint error (mm)")
        ax.set_ylim(bottom=0)
        ax.set_title(f"{prefix}long horizon from frame 0, {action} ({episodes} episodes, ± std)")
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
        fig.tight_layout()
        fig.savefig(out_dir / f"long_horizon_{action}.png", dpi=120)
        plt.close(fig)
        lh = results["long_horizon"][action]
        last = len(lh[BASELINE]["keypoints_mean"])
        _episode_bars(plt, {n: lh[n]["episode_means"] for n in lh},
                      [BASELINE, DAMPED_VELOCITY, LINEAR_DYNAMICS, LINEAR_FOLLOW, *MODES],
                      out_dir / f"long_horizon_episodes_{action}.png",
                      f"{prefix}mean error over steps 1-{last} per episode, {action}")  # fmt: skip


def _episode_bars(plt: object, models: dict[str, list[float]], names: list[str], path: Path, title: str) -> None:
    fig, ax = plt.subplots(figsize=(max(7.5, 0.45 * len(models[names[0]]) + 2), 3.8))
    width = 0.8 / len(names)
    episodes = len(models[names[0]])
    for j, name in enumerate(names):
        x = np.arange(episodes) + (j - (len(names) - 1) / 2) * width
        ax.bar(x, np.asarray(models[name]) * 1000, width, label=name, color=COLORS[name])
    ax.set_xticks(np.arange(episodes))
    ax.set_xlabel("episode")
    ax.set_ylabel("mean keypoint error (mm)")
    ax.set_title(title, fontsize=10)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
