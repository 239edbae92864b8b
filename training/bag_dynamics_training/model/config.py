# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Configuration dataclasses, checked on construction and saved beside every
checkpoint and model bundle (``to_dict`` / ``from_dict`` round-trip as JSON).

The defaults are the paper's reference implementation (see
shared/reference/original-dataset.md)."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from bag_dynamics_training.errors import ConfigError

T = TypeVar("T")

MODULE_KINDS = ("apm", "ppm")
# The four modules a bundle holds, (kind, horizon): what the zoo trains per task.
BUNDLE_MODULES = (("apm", 1), ("ppm", 1), ("apm", 5), ("ppm", 5))
# The committed training configurations (training/configs): the zoo's and `bagdyn train`'s defaults.
CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"
DEVICES = ("cpu", "cuda")
NOISE_UNITS = ("m", "step")
LR_SCHEDULES = ("constant", "cosine")
EDGE_SETS = ("full", "radius")
EDGE_DISTANCES = ("centre", "surface")


def _sizes(name: str, sizes: tuple[int, ...]) -> tuple[int, ...]:
    sizes = tuple(int(s) for s in sizes)
    if not sizes or any(s <= 0 for s in sizes):
        raise ConfigError(f"{name} must be a non-empty list of positive layer sizes, got {list(sizes)}")
    return sizes


@dataclass(frozen=True)
class ModelConfig:
    """Encode-process-decode graph network; every MLP ends with a LayerNorm."""

    encoder_node: tuple[int, ...] = (64, 64)
    encoder_edge: tuple[int, ...] = (64, 64)
    encoder_global: tuple[int, ...] = (128,)
    core_node: tuple[int, ...] = (128, 64)
    core_edge: tuple[int, ...] = (128, 64)
    core_global: tuple[int, ...] = (128,)
    processing_steps: int = 5
    layer_norm: bool = True
    keypoint_radius: float = 1e-5  # node radius feature of a keypoint
    predict_displacement: bool = False  # PPM head: position (reference) or displacement
    # Beyond the paper: each node's displacement over the previous step as a
    # node feature (the reference variant sees one frame of positions only).
    motion_history: bool = False
    # With history and displacements: the PPM predicts the displacement minus
    # c times the previous step's displacement, c fitted by least squares on
    # the training data (as GNS predicts an acceleration): an output of zero
    # is the damped-velocity baseline, and the network learns the correction.
    velocity_residual: bool = False
    # Mesh space beside world space (MeshGraphNets): each keypoint's position in
    # the rest template (fitted on the training data) as a node feature, a
    # keypoint/sphere flag, and on every edge the template offset and its norm
    # beside the world offset's norm (zeros for edges touching a sphere), so the
    # net knows which part of the bag a node is.
    mesh_space: bool = False
    # With history and displacements: the PPM predicts the correction to a
    # per-keypoint linear least-squares step of the same inputs (last
    # displacement, the controlled object's motion, the offset to it; spheres
    # share one map), fitted on the training data with the normalizers: an
    # output of zero is the linear dynamics baseline.
    linear_prior: bool = False
    # Which edges a scene's graph has. "full": every ordered pair of nodes, self
    # edges included (the paper's). "radius": MeshGraphNets' mesh and world
    # edges: the keypoint connectivity plus every pair of nodes closer than
    # edge_radius metres, no self edges (on the published bag at 0.1 m about a
    # quarter of the full graph's edges, so a pass costs about a quarter).
    edges: str = "full"
    edge_radius: float = 0.1
    # What edge_radius measures. "centre": the distance between node centres.
    # "surface": the gap between their surfaces (the distance less both radii:
    # a sphere's, ~0 for a keypoint), so a sphere touching the bag between two
    # keypoints is linked to them whatever its size, for a few more edges.
    edge_distance: str = "centre"

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if f.name.startswith(("encoder_", "core_")):
                object.__setattr__(self, f.name, _sizes(f.name, getattr(self, f.name)))
        if self.processing_steps < 1:
            raise ConfigError(f"processing_steps must be >= 1, got {self.processing_steps}")
        if not self.keypoint_radius > 0:
            raise ConfigError(f"keypoint_radius must be > 0, got {self.keypoint_radius}")
        if self.velocity_residual and not (self.motion_history and self.predict_displacement):
            raise ConfigError("velocity_residual needs motion_history and predict_displacement")
        if self.linear_prior and not (self.motion_history and self.predict_displacement):
            raise ConfigError("linear_prior needs motion_history and predict_displacement")
        if self.edges not in EDGE_SETS:
            raise ConfigError(f"edges must be one of {EDGE_SETS}, got {self.edges!r}")
        if not self.edge_radius > 0:
            raise ConfigError(f"edge_radius must be > 0 metres, got {self.edge_radius}")
        if self.edge_distance not in EDGE_DISTANCES:
            raise ConfigError(f"edge_distance must be one of {EDGE_DISTANCES}, got {self.edge_distance!r}")
        if self.linear_prior and self.velocity_residual:
            raise ConfigError("linear_prior and velocity_residual are two priors of the same step; choose one")

    @property
    def decoder_node(self) -> tuple[int, ...]:
        return self.encoder_node


# TrainConfig fields that say how a run is made (which module, where, on how much budget), not what it learns:
# a recipe written for `bagdyn train --config` leaves them out.
RUN_FIELDS = ("module", "horizon", "seed", "device", "threads", "max_epochs", "max_batches_per_epoch", "patience")


@dataclass(frozen=True)
class TrainConfig:
    """One module (APM or PPM) at one horizon for one task."""

    module: str = "ppm"
    horizon: int = 1
    learning_rate: float = 1e-4
    # "cosine": from learning_rate down to learning_rate * final_lr_factor at the
    # last batch of max_epochs (a function of the batch count, so a resumed run
    # follows the same curve).
    lr_schedule: str = "constant"
    final_lr_factor: float = 0.01
    batch_size: int = 32
    noise_std: float = 0.002  # Gaussian noise on input positions, in noise_units
    # "m": metres (the reference); "step": multiples of the training data's
    # per-step displacement std (the scale of the signal, as GNS sets it).
    noise_units: str = "m"
    moved_threshold: float = 0.001  # APM label: moved when the displacement exceeds this (moved_threshold_units)
    # "m": metres (the reference's 1 mm); "step": multiples of the training data's
    # mean one-step keypoint displacement times the horizon (the task's own
    # motion scale: the opening tasks move about 0.5 mm a step, below 1 mm).
    moved_threshold_units: str = "m"
    # Training for rollouts: the loss over this many steps of the module's own
    # predictions fed back (full backpropagation through the unroll), from
    # windows that start anywhere in an episode, frame 0 (at rest) included.
    # 1 is the one-step loss. PPM only; at horizon h > 1 each step spans h
    # frames and the next step's previous state is its mean one-frame motion.
    rollout_steps: int = 1
    # The rollout loss's weight on its first step, each later step weighing 1:
    # the single-step prediction is scored on its own, and a loss that only
    # averages the unroll trades it for the later steps (1 is the plain mean).
    first_step_weight: float = 1.0
    patience: int = 10  # early stopping: epochs without validation improvement
    max_epochs: int = 1000
    max_batches_per_epoch: int = 0  # 0: the whole training set every epoch
    seed: int = 0
    device: str = "cpu"
    threads: int = 0  # torch intra-op threads; 0 leaves torch's default
    model: ModelConfig = field(default_factory=ModelConfig)

    def __post_init__(self) -> None:
        if self.module not in MODULE_KINDS:
            raise ConfigError(f"module must be one of {MODULE_KINDS}, got {self.module!r}")
        if self.noise_units not in NOISE_UNITS:
            raise ConfigError(f"noise_units must be one of {NOISE_UNITS}, got {self.noise_units!r}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ConfigError(f"lr_schedule must be one of {LR_SCHEDULES}, got {self.lr_schedule!r}")
        if self.moved_threshold_units not in NOISE_UNITS:
            raise ConfigError(f"moved_threshold_units must be one of {NOISE_UNITS}, got {self.moved_threshold_units!r}")
        if self.rollout_steps < 1:
            raise ConfigError(f"rollout_steps must be >= 1, got {self.rollout_steps}")
        if self.rollout_steps > 1 and self.module != "ppm":
            raise ConfigError(f"rollout_steps > 1 trains a PPM's rollouts; the {self.module} takes 1")
        if self.first_step_weight != 1.0 and self.rollout_steps == 1:
            raise ConfigError(f"first_step_weight weighs a rollout loss's first step; with rollout_steps 1 it is "
                              f"the whole loss, got {self.first_step_weight}")  # fmt: skip
        if self.device not in DEVICES:
            raise ConfigError(f"device must be one of {DEVICES}, got {self.device!r}")
        checks = {
            "horizon": self.horizon >= 1,
            "learning_rate": self.learning_rate > 0,
            "final_lr_factor": 0 < self.final_lr_factor <= 1,
            "first_step_weight": self.first_step_weight > 0,
            "batch_size": self.batch_size >= 1,
            "noise_std": self.noise_std >= 0,
            "moved_threshold": self.moved_threshold > 0,
            "patience": self.patience >= 1,
            "max_epochs": self.max_epochs >= 1,
            "max_batches_per_epoch": self.max_batches_per_epoch >= 0,
            "threads": self.threads >= 0,
        }
        for name, ok in checks.items():
            if not ok:
                raise ConfigError(f"{name} is out of range: {getattr(self, name)!r}")
        if isinstance(self.model, dict):
            object.__setattr__(self, "model", from_dict(ModelConfig, self.model))


def to_dict(config: object) -> dict[str, Any]:
    return dataclasses.asdict(config)


def from_dict(cls: type[T], data: dict[str, Any]) -> T:
    """Build ``cls`` from a dict, refusing unknown keys (a typo is an error)."""
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"unknown {cls.__name__} keys: {unknown}")
    values = {}
    for f in dataclasses.fields(cls):
        if f.name in data:
            value = data[f.name]
            values[f.name] = tuple(value) if isinstance(value, list) else value
    try:
        return cls(**values)
    except TypeError as error:
        raise ConfigError(f"bad {cls.__name__}: {error}") from error


def load_train_config(path: Path | None) -> TrainConfig:
    """A TrainConfig from a JSON file of its fields ('model': ModelConfig fields); None or empty: the defaults."""
    text = path.read_text() if path else ""
    try:
        fields = json.loads(text) if text.strip() else {}
    except json.JSONDecodeError as error:
        raise ConfigError(f"{path}: not readable JSON ({error})") from error
    model = from_dict(ModelConfig, fields.pop("model", {}))
    return from_dict(TrainConfig, {**fields, "model": model})
