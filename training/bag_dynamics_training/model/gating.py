# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""The two-stage model's gate: the APM decision threshold above which a node
takes the PPM's position (below it, the node stays where it is).

The gate exists to make positions better, so its threshold is chosen on the
validation split for the two-stage keypoint error, the metric every report
shows. The APM's own balanced-accuracy threshold (train.classification_report)
froze too much for rollouts: measured on task 3, the h=5 APM's balanced
threshold 0.85 left the mixed-horizon rollout at 30.9 mm over 60 steps, 0.5 at
29.7 mm and 0.15 at 26.3 mm.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch.utils.data import DataLoader

from bag_dynamics_training.dataset.samples import EpisodeArrays, HorizonSamples
from bag_dynamics_training.keypoints import KeypointSpec
from bag_dynamics_training.model.modules import ActivityModel, PositionModel

GRID = tuple(round(0.05 * i, 2) for i in range(1, 20))  # 0.05 .. 0.95


@dataclass(frozen=True)
class Gate:
    """The chosen threshold of one horizon, what it was chosen on, and the APM's classes there."""

    horizon: int
    threshold: float
    keypoint_error_m: float  # two-stage, validation, at the threshold
    one_stage_error_m: float  # the PPM alone (every node takes its prediction)
    errors_m: dict[float, float]  # two-stage error per grid threshold
    moved_precision: float
    moved_recall: float
    still_precision: float
    still_recall: float

    def record(self) -> dict:
        return {
            "threshold": self.threshold,
            "chosen_on": "two-stage keypoint error, validation split",
            "keypoint_error_m": self.keypoint_error_m,
            "one_stage_error_m": self.one_stage_error_m,
            "errors_m": {f"{t:.2f}": e for t, e in self.errors_m.items()},
            "moved_precision": self.moved_precision,
            "moved_recall": self.moved_recall,
            "still_precision": self.still_precision,
            "still_recall": self.still_recall,
        }


@torch.no_grad()
def tune_gate(
    apm: ActivityModel,
    ppm: PositionModel,
    episodes: Sequence[EpisodeArrays],
    spec: KeypointSpec,
    horizon: int,
    moved_threshold: float,
    grid: Sequence[float] = GRID,
) -> Gate:
    """The grid threshold with the smallest mean two-stage keypoint error over
    ``episodes`` (the validation split) at ``horizon``; ties go to the higher
    threshold (the one that trusts the APM more)."""
    samples = HorizonSamples(episodes, spec, horizon)
    if len(samples) == 0:
        raise ValueError(f"no samples at horizon {horizon}: the episodes are too short")
    apm.eval()
    ppm.eval()
    probabilities, moved_error, still_error, labels = [], [], [], []
    for batch, targets in DataLoader(samples, batch_size=256, shuffle=False, collate_fn=samples.collate):
        inputs = batch.tensors()
        p, _ = apm(inputs)
        predicted, _ = ppm(inputs)
        probabilities.append(p.flatten())
        moved_error.append((predicted - targets.keypoints).norm(dim=-1).flatten())
        still_error.append((batch.keypoints - targets.keypoints).norm(dim=-1).flatten())
        labels.append(((targets.keypoints - batch.keypoints).norm(dim=-1) > moved_threshold).flatten())
    p, moved, still, y = (torch.cat(x) for x in (probabilities, moved_error, still_error, labels))
    errors = {float(t): float(torch.where(p > t, moved, still).mean()) for t in grid}
    best = min(errors.values())
    threshold = max(t for t, e in errors.items() if e == best)
    decided = p > threshold

    def share(hit: torch.Tensor, of: torch.Tensor) -> float:
        return float((hit & of).sum()) / max(float(of.sum()), 1.0)

    return Gate(
        horizon=horizon,
        threshold=threshold,
        keypoint_error_m=best,
        one_stage_error_m=float(moved.mean()),
        errors_m=errors,
        moved_precision=share(y, decided),
        moved_recall=share(decided, y),
        still_precision=share(~y, ~decided),
        still_recall=share(~decided, ~y),
    )
