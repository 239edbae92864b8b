# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Training one module (APM or PPM) at one horizon from dataset bags.

The reference's recipe: Adam, batch 32, Gaussian noise on the input
positions, the loss averaged over the outputs of all processing steps, early
stopping after ``patience`` epochs without a better validation loss.

A run folder holds ``config.json`` (the :class:`TrainConfig`),
``checkpoint.pt`` (model, optimizer, epoch; written atomically after every
epoch and loaded with ``weights_only=True``), ``best.pt`` (the best weights
so far) and ``metrics.jsonl`` (one line per epoch). Running again on the same
folder resumes where it stopped. Shuffling and noise are seeded per (seed,
epoch), so a resumed run computes exactly what an uninterrupted one would.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor
from torch.utils.data import DataLoader
from tqdm import tqdm

from bag_dynamics_training.atomic import staged, write_json, write_text
from bag_dynamics_training.dataset.cache import load_episodes
from bag_dynamics_training.dataset.samples import HorizonSamples
from bag_dynamics_training.dataset.windows import RolloutWindow, WindowSamples
from bag_dynamics_training.errors import ConfigError, DatasetError
from bag_dynamics_training.keypoints import KeypointSpec
from bag_dynamics_training.model.config import TrainConfig, from_dict, to_dict
from bag_dynamics_training.model.modules import ActivityModel, PositionModel, SceneGraphModel
from bag_dynamics_training.scene import SceneBatch, SceneTargets

CONFIG_FILE = "config.json"
CHECKPOINT_FILE = "checkpoint.pt"
BEST_FILE = "best.pt"
METRICS_FILE = "metrics.jsonl"
SPEC_FILE = "keypoint_spec.json"
SUMMARY_FILE = "summary.json"


def make_model(config: TrainConfig) -> SceneGraphModel:
    return ActivityModel(config.model) if config.module == "apm" else PositionModel(config.model)


def node_mask(batch: SceneBatch) -> Tensor:
    return torch.cat([torch.ones_like(batch.grasped), batch.sphere_mask], dim=1)


def moved_labels(batch: SceneBatch, targets: SceneTargets, threshold: float) -> Tensor:
    """APM labels (B, N): 1 where a node moves more than ``threshold`` metres."""
    current = torch.cat([batch.keypoints, batch.spheres], dim=1)
    future = torch.cat([targets.keypoints, targets.spheres], dim=1)
    return ((future - current).norm(dim=-1) > threshold).long()


def with_noise(batch: SceneBatch, std: float, generator: torch.Generator) -> SceneBatch:
    """The batch with Gaussian noise (std metres) on the positions, as a
    random walk: the previous positions get e1, the current ones e1 + e2, so
    the velocity seen is off by e2 alone. Targets stay clean, so the model
    learns to correct a drifted state."""
    if std == 0:
        return batch

    def noise(x: Tensor) -> Tensor:
        return std * torch.randn(x.shape, generator=generator).to(x.device)

    e_kp, e_sp = noise(batch.keypoints), noise(batch.spheres)
    return batch.replace(
        keypoints=batch.keypoints + e_kp + noise(batch.keypoints),
        spheres=batch.spheres + e_sp + noise(batch.spheres),
        previous_keypoints=batch.previous_keypoints + e_kp,
        previous_spheres=batch.previous_spheres + e_sp,
    )


def step_std(samples: HorizonSamples) -> float:
    """Std (m, over coordinates) of one-step keypoint and sphere displacements."""
    values = [
        np.concatenate(
            [(e.keypoints[1:] - e.keypoints[:-1]).reshape(-1, 3), (e.spheres[1:] - e.spheres[:-1]).reshape(-1, 3)]
        )
        for e in samples.episodes
    ]
    return float(np.concatenate(values).std())


def noise_metres(config: TrainConfig, samples: HorizonSamples) -> float:
    return config.noise_std if config.noise_units == "m" else config.noise_std * step_std(samples)


def mean_keypoint_step(episodes: Sequence) -> float:
    """Mean one-step keypoint displacement (m) of the episodes."""
    steps = [np.linalg.norm(e.keypoints[1:] - e.keypoints[:-1], axis=-1).ravel() for e in episodes]
    return float(np.concatenate(steps).mean())


def moved_threshold_metres(config: TrainConfig, samples: HorizonSamples) -> float:
    """The APM's "moved" label threshold in metres: as given, or on the task's
    own motion scale (the mean one-step keypoint displacement times the horizon)."""
    if config.moved_threshold_units == "m":
        return config.moved_threshold
    return config.moved_threshold * mean_keypoint_step(samples.episodes) * config.horizon


def _position_loss(outputs: list[Tensor], normalized: Tensor, mask: Tensor, valid: Tensor) -> Tensor:
    """MSE of the normalized target over valid nodes, averaged over the processing steps' outputs."""
    return torch.stack([(((o - normalized) ** 2).sum(-1) * mask).sum() / (3 * valid) for o in outputs]).mean()


def loss_and_metric(
    model: SceneGraphModel,
    config: TrainConfig,
    batch: SceneBatch,
    targets: SceneTargets,
    inputs: SceneBatch,
    moved_threshold: float | None = None,
) -> tuple[Tensor, Tensor, Tensor]:
    """(loss, metric sum, metric count) for one batch; ``inputs`` is the batch
    the model sees (noisy while training), ``batch`` the clean one.

    PPM: mean squared error of the head's normalized target (displacement or
    local position) over valid nodes, averaged over steps; the metric is the
    summed Euclidean error of keypoints at the last step.
    APM: cross entropy over valid nodes, averaged over steps; the metric is
    the number of correctly classified valid nodes at the last step.
    """
    outputs = model.step_outputs(inputs.tensors())
    mask = node_mask(batch).float()
    valid = mask.sum()
    k = batch.num_keypoints
    if config.module == "ppm":
        current = torch.cat([inputs.keypoints, inputs.spheres], dim=1)
        previous = torch.cat([inputs.previous_keypoints, inputs.previous_spheres], dim=1)
        target = torch.cat([targets.keypoints, targets.spheres], dim=1)
        normalized = model.normalized_target(target, current, previous, inputs.action_start, inputs.action_end)
        predicted = model.to_positions(outputs[-1], current, previous, inputs.action_start, inputs.action_end)
        metric = (predicted[:, :k] - target[:, :k]).norm(dim=-1).sum()
        loss = _position_loss(outputs, normalized, mask, valid)
        return loss, metric.detach(), torch.tensor(float(batch.batch_size * k))
    threshold = config.moved_threshold if moved_threshold is None else moved_threshold
    labels = moved_labels(batch, targets, threshold)
    losses = []
    for output in outputs:
        ce = torch.nn.functional.cross_entropy(output.reshape(-1, 2), labels.reshape(-1), reduction="none")
        losses.append((ce.view_as(mask) * mask).sum() / valid)
    correct = ((outputs[-1].argmax(-1) == labels).float() * mask).sum()
    return torch.stack(losses).mean(), correct.detach(), valid.detach()


def rollout_loss_and_metric(
    model: PositionModel, config: TrainConfig, window: RolloutWindow, first: SceneBatch
) -> tuple[Tensor, Tensor, Tensor]:
    """(loss, metric sum, metric count) of a PPM rolled out over a window, its
    own predictions fed back, with gradients through every step (``first`` is
    the first step's scene as the model sees it, noisy while training).

    Each step's loss is the one-step loss against the truth from the predicted
    state, so it is the squared position error in units of the target's std,
    averaged over processing steps; the window's loss is the mean over its
    steps, the first weighing ``config.first_step_weight`` and each later one 1.
    The metric is the summed keypoint error at the window's last step."""
    scene = first
    mask = node_mask(scene).float()
    valid = mask.sum()
    k = scene.num_keypoints
    h = config.horizon
    current = torch.cat([scene.keypoints, scene.spheres], dim=1)
    previous = torch.cat([scene.previous_keypoints, scene.previous_spheres], dim=1)
    step_losses = []
    predicted = current
    for j in range(window.steps):
        start, end = window.controlled[:, j], window.controlled[:, j + 1]
        if j > 0:
            scene = scene.replace(keypoints=current[:, :k], spheres=current[:, k:], previous_keypoints=previous[:, :k],
                                  previous_spheres=previous[:, k:], action_start=start, action_end=end)  # fmt: skip
        outputs = model.step_outputs(scene.tensors())
        target = torch.cat([window.keypoints[:, j], window.spheres[:, j]], dim=1)
        normalized = model.normalized_target(target, current, previous, start, end)
        step_losses.append(_position_loss(outputs, normalized, mask, valid))
        predicted = model.to_positions(outputs[-1], current, previous, start, end)
        # The next step's history: this step's motion (per frame, for h > 1).
        previous = predicted - (predicted - current) / h
        current = predicted
    truth = window.keypoints[:, -1]
    metric = (predicted[:, :k] - truth).norm(dim=-1).sum()
    losses = torch.stack(step_losses)
    if config.first_step_weight != 1.0:
        weights = torch.ones_like(losses)
        weights[0] = config.first_step_weight
        loss = (weights * losses).sum() / weights.sum()
    else:
        loss = losses.mean()  # the plain mean, so earlier runs resume to the same numbers
    return loss, metric.detach(), torch.tensor(float(window.batch_size * k))


def batch_loss(
    model: SceneGraphModel, config: TrainConfig, item: tuple[SceneBatch, SceneTargets] | RolloutWindow,
    noise: float = 0.0, generator: torch.Generator | None = None, moved_threshold: float | None = None,
) -> tuple[Tensor, Tensor, Tensor]:  # fmt: skip
    """The loss of one batch of either kind of samples (noise on the first state only)."""
    if isinstance(item, RolloutWindow):
        first = item.scene if generator is None else with_noise(item.scene, noise, generator)
        return rollout_loss_and_metric(model, config, item, first)  # type: ignore[arg-type]
    batch, targets = item
    inputs = batch if generator is None else with_noise(batch, noise, generator)
    return loss_and_metric(model, config, batch, targets, inputs, moved_threshold)


def training_samples(config: TrainConfig, samples: HorizonSamples) -> HorizonSamples | WindowSamples:
    """What a run trains and validates on: one-step pairs, or rollout windows."""
    if config.rollout_steps == 1:
        return samples
    return WindowSamples(samples.episodes, samples.spec, config.horizon, config.rollout_steps)


@dataclass(frozen=True)
class TrainData:
    task: str  # the task file stem the bags come from
    spec: KeypointSpec
    train: HorizonSamples
    valid: HorizonSamples
    bags: dict[str, list[str]]  # split -> bag folders
    content_keys: dict[str, str]  # bag folder -> the cache's content key


def load_data(config: TrainConfig, train_bags: Sequence[Path], valid_bags: Sequence[Path]) -> TrainData:
    from bag_dynamics_training.bags.schema import META_TASK

    specs, splits, keys, tasks = [], {}, {}, set()
    for split, bags in (("train", train_bags), ("valid", valid_bags)):
        if not bags:
            raise DatasetError(f"no {split} bags given")
        episodes = []
        for bag in bags:
            contents = load_episodes(bag)
            specs.append((bag, contents.spec))
            tasks.add(contents.custom.get(META_TASK, "?"))
            episodes += contents.episodes
            keys[str(bag)] = contents.content_key
        splits[split] = episodes
    spec = specs[0][1]
    for bag, other in specs[1:]:
        if other != spec:
            raise DatasetError(f"{bag}: its keypoint spec differs from {specs[0][0]}'s ({other.difference(spec)}); "
                               "train on one task's bags")  # fmt: skip
    if len(tasks) != 1:
        raise DatasetError(f"the bags hold several tasks {sorted(tasks)}; models are task-specific")
    return TrainData(
        task=tasks.pop(),
        spec=spec,
        train=HorizonSamples(splits["train"], spec, config.horizon),
        valid=HorizonSamples(splits["valid"], spec, config.horizon),
        bags={"train": [str(b) for b in train_bags], "valid": [str(b) for b in valid_bags]},
        content_keys=keys,
    )


def _atomic_save(obj: object, path: Path) -> None:
    with staged(path) as tmp:
        torch.save(obj, tmp)


# Fields a resumed run may change: the budget and where it runs, not what it learns.
RESUMABLE_CHANGES = {"max_epochs", "patience", "device", "threads"}


def learning_rate(config: TrainConfig, epoch: float) -> float:
    """The learning rate at a (fractional) epoch of the run."""
    if config.lr_schedule == "constant":
        return config.learning_rate
    done = min(max(epoch / config.max_epochs, 0.0), 1.0)
    final = config.learning_rate * config.final_lr_factor
    return final + 0.5 * (config.learning_rate - final) * (1.0 + math.cos(math.pi * done))


def _check_config(run_dir: Path, config: TrainConfig) -> None:
    path = run_dir / CONFIG_FILE
    if path.is_file():
        saved = to_dict(from_dict(TrainConfig, json.loads(path.read_text())))
        changed = sorted(k for k, v in to_dict(config).items() if saved[k] != v and k not in RESUMABLE_CHANGES)
        if changed:
            raise ConfigError(f"{path}: the run was started with other {changed}; use a new run folder")
    write_json(path, to_dict(config))


def fit_normalization(model: SceneGraphModel, samples: HorizonSamples, config: TrainConfig) -> None:
    """The model's rest template and normalizers from the whole clean training split, in order."""
    if model.mesh_space:
        model.fit_template(torch.from_numpy(np.stack([e.keypoints[0] for e in samples.episodes])))
    loader = DataLoader(samples, batch_size=256, shuffle=False, collate_fn=samples.collate)
    device = next(model.parameters()).device
    batches = (
        (batch.to(device).tensors(), torch.cat([targets.keypoints, targets.spheres], dim=1).to(device))
        for batch, targets in loader
    )
    model.fit_normalization(batches)


def _truncate_metrics(path: Path, epochs: int) -> None:
    """Keep the lines of the first ``epochs`` epochs: a run killed after
    writing an epoch's line but before its checkpoint redoes that epoch."""
    if not path.is_file():
        return
    lines = [line for line in path.read_text().splitlines() if line.strip()]
    kept = [line for line in lines if json.loads(line)["epoch"] < epochs]
    if len(kept) != len(lines):
        write_text(path, "".join(line + "\n" for line in kept))


THRESHOLDS = tuple(round(0.05 * i, 2) for i in range(1, 20))


def classification_report(
    model: SceneGraphModel, config: TrainConfig, samples: HorizonSamples, moved_threshold: float | None = None
) -> dict:
    """The APM's decision threshold tuned on ``samples`` (validation) for the
    best balanced accuracy (the mean of the two classes' recalls: "moved" is
    the rarer class), with precision and recall per class there and at 0.5."""
    device = torch.device(config.device)
    loader = DataLoader(samples, batch_size=256, shuffle=False, collate_fn=samples.collate)
    probabilities, labels = [], []
    model.eval()
    with torch.no_grad():
        for batch, targets in loader:
            batch, targets = batch.to(device), targets.to(device)
            kp, sp = model(batch.tensors())
            mask = node_mask(batch)
            probabilities.append(torch.cat([kp, sp], dim=1)[mask].cpu())
            threshold = config.moved_threshold if moved_threshold is None else moved_threshold
            labels.append(moved_labels(batch, targets, threshold)[mask].cpu())
    p, y = torch.cat(probabilities), torch.cat(labels).bool()

    def scores(threshold: float) -> dict[str, float]:
        predicted = p > threshold
        out: dict[str, float] = {"threshold": threshold}
        for name, cls_predicted, cls_true in (("moved", predicted, y), ("still", ~predicted, ~y)):
            tp = float((cls_predicted & cls_true).sum())
            out[f"{name}_precision"] = tp / max(float(cls_predicted.sum()), 1.0)
            out[f"{name}_recall"] = tp / max(float(cls_true.sum()), 1.0)
        out["balanced_accuracy"] = (out["moved_recall"] + out["still_recall"]) / 2
        out["accuracy"] = float((predicted == y).float().mean())
        return out

    best = max((scores(t) for t in THRESHOLDS), key=lambda r: r["balanced_accuracy"])
    return {"tuned": best, "at_0.5": scores(0.5), "moved_share": float(y.float().mean()), "nodes": int(y.numel())}


def evaluate_loss(
    model: SceneGraphModel, config: TrainConfig, samples: HorizonSamples | WindowSamples,
    moved_threshold: float | None = None,
) -> tuple[float, float]:  # fmt: skip
    """(mean loss, metric) over a whole split, without noise."""
    device = torch.device(config.device)
    loader = DataLoader(samples, batch_size=max(config.batch_size, 64), shuffle=False, collate_fn=samples.collate)
    model.eval()
    total = metric = count = 0.0
    batches = 0
    with torch.no_grad():
        for item in loader:
            item = item.to(device) if isinstance(item, RolloutWindow) else (item[0].to(device), item[1].to(device))
            loss, m, n = batch_loss(model, config, item, moved_threshold=moved_threshold)
            size = item.batch_size if isinstance(item, RolloutWindow) else item[0].batch_size
            total += float(loss) * size
            batches += size
            metric += float(m)
            count += float(n)
    return total / max(batches, 1), metric / max(count, 1.0)


def train(
    config: TrainConfig,
    train_bags: Sequence[Path],
    valid_bags: Sequence[Path],
    run_dir: Path | str,
    *,
    progress: bool = True,
) -> dict:
    """Train (or resume) a run; returns the summary also written to metrics.
    ``config.threads`` is applied by the entry point (process.configure_training_process)."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    if config.device == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device 'cuda' was asked for but torch sees no CUDA device")
    _check_config(run_dir, config)
    data = load_data(config, train_bags, valid_bags)
    if len(data.train) == 0 or len(data.valid) == 0:
        raise DatasetError(f"no samples for horizon {config.horizon}: episodes are too short")
    spec_path = run_dir / SPEC_FILE
    if spec_path.is_file():
        started = KeypointSpec.load(spec_path)
        if started != data.spec:
            raise DatasetError(f"{spec_path}: the run was started on bags with another keypoint spec "
                               f"({data.spec.difference(started)}); use a new run folder")  # fmt: skip
    spec_path.write_text(data.spec.to_json())
    device = torch.device(config.device)

    torch.manual_seed(config.seed)
    model = make_model(config).to(device)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.learning_rate)
    start_epoch, best, bad_epochs = 0, math.inf, 0
    checkpoint_path = run_dir / CHECKPOINT_FILE
    if checkpoint_path.is_file():
        checkpoint = torch.load(checkpoint_path, map_location=device, weights_only=True)
        model.load_state_dict(checkpoint["model"])
        optimizer.load_state_dict(checkpoint["optimizer"])
        start_epoch, best, bad_epochs = checkpoint["epoch"], checkpoint["best"], checkpoint["bad_epochs"]
        if progress:
            tqdm.write(f"resuming {run_dir} at epoch {start_epoch} (best validation loss {best:.6g})")
        _truncate_metrics(run_dir / METRICS_FILE, start_epoch)
    else:
        fit_normalization(model, data.train, config)
    noise = noise_metres(config, data.train)
    moved_threshold = moved_threshold_metres(config, data.train)
    train_samples, valid_samples = training_samples(config, data.train), training_samples(config, data.valid)
    if len(train_samples) == 0 or len(valid_samples) == 0:
        raise DatasetError(
            f"no {config.rollout_steps}-step windows of horizon {config.horizon}: episodes are too short"
        )

    metric_name = "keypoint_error_m" if config.module == "ppm" else "accuracy"
    epoch = start_epoch
    for epoch in range(start_epoch, config.max_epochs):
        if bad_epochs >= config.patience:
            break
        shuffle = torch.Generator().manual_seed(config.seed * 1_000_003 + epoch)
        noise_stream = torch.Generator().manual_seed(config.seed * 1_000_033 + epoch)
        loader = DataLoader(
            train_samples, batch_size=config.batch_size, shuffle=True, generator=shuffle,
            collate_fn=train_samples.collate,
        )  # fmt: skip
        total = len(loader) if not config.max_batches_per_epoch else min(len(loader), config.max_batches_per_epoch)
        model.train()
        started = time.perf_counter()
        running = 0.0
        bar = tqdm(loader, total=total, desc=f"{config.module} h={config.horizon} epoch {epoch}", disable=not progress,
                   leave=False)  # fmt: skip
        for i, item in enumerate(bar):
            if i >= total:
                break
            item = item.to(device) if isinstance(item, RolloutWindow) else (item[0].to(device), item[1].to(device))
            for group in optimizer.param_groups:
                group["lr"] = learning_rate(config, epoch + i / total)
            loss, _, _ = batch_loss(model, config, item, noise, noise_stream, moved_threshold)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            running += float(loss.detach())
            bar.set_postfix(loss=f"{running / (i + 1):.3g}")
        bar.close()
        train_loss = running / max(total, 1)
        valid_loss, valid_metric = evaluate_loss(model, config, valid_samples, moved_threshold)
        improved = valid_loss < best
        if improved:
            best, bad_epochs = valid_loss, 0
            _atomic_save(model.state_dict(), run_dir / BEST_FILE)
        else:
            bad_epochs += 1
        record = {
            "epoch": epoch,
            "train_loss": train_loss,
            "valid_loss": valid_loss,
            f"valid_{metric_name}": valid_metric,
            "best_valid_loss": best,
            "seconds": time.perf_counter() - started,
            "batches": total,
        }
        with (run_dir / METRICS_FILE).open("a") as f:
            f.write(json.dumps(record) + "\n")
        _atomic_save(
            {"model": model.state_dict(), "optimizer": optimizer.state_dict(), "epoch": epoch + 1, "best": best,
             "bad_epochs": bad_epochs},
            checkpoint_path,
        )  # fmt: skip
        if progress:
            tqdm.write(
                f"{config.module} h={config.horizon} epoch {epoch}: train {train_loss:.4g}, valid {valid_loss:.4g}, "
                f"{metric_name} {valid_metric:.4g}{' (best)' if improved else ''}"
            )
    summary = {
        "task": data.task,
        "module": config.module,
        "horizon": config.horizon,
        "epochs": epoch + 1 if config.max_epochs > start_epoch else start_epoch,
        "best_valid_loss": best,
        "stopped_early": bad_epochs >= config.patience,
        "noise_std_m": noise,
        "moved_threshold_m": moved_threshold,
        "normalization": model.normalization(),
        "train_samples": len(data.train),
        "valid_samples": len(data.valid),
        "bags": data.bags,
        "content_keys": data.content_keys,
    }
    if config.module == "apm" and (run_dir / BEST_FILE).is_file():
        model.load_state_dict(torch.load(run_dir / BEST_FILE, map_location=device, weights_only=True))
        summary["classification"] = classification_report(model, config, data.valid, moved_threshold)
    write_json(run_dir / SUMMARY_FILE, summary)  # staged: the zoo takes a summary as "this run is done"
    return summary


def load_best(run_dir: Path | str) -> tuple[SceneGraphModel, TrainConfig]:
    """The best weights of a run and its config."""
    run_dir = Path(run_dir)
    config_path, best_path = run_dir / CONFIG_FILE, run_dir / BEST_FILE
    for path in (config_path, best_path):
        if not path.is_file():
            raise DatasetError(f"{path}: missing; has the run trained an epoch?")
    config = from_dict(TrainConfig, json.loads(config_path.read_text()))
    model = make_model(config)
    model.load_state_dict(torch.load(best_path, map_location="cpu", weights_only=True))
    return model.eval(), config
