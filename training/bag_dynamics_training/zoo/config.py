# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""What a zoo is made with, recorded in ``<out>/zoo.json``: a resumed zoo
refuses other settings (its finished tasks would not be comparable)."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bag_dynamics_training.atomic import write_json
from bag_dynamics_training.errors import ConfigError
from bag_dynamics_training.model.config import (
    CONFIG_DIR,
    DEVICES,
    RUN_FIELDS,
    TrainConfig,
    from_dict,
    load_train_config,
    to_dict,
)
from bag_dynamics_training.sim.episode import SimSettings
from bag_dynamics_training.sim.generate import settings_record
from bag_dynamics_training.tasks import SPLITS, TASKS

CONFIG_FILE = "zoo.json"


def normalized_run(record: dict[str, Any]) -> dict[str, Any]:
    """A TrainConfig record with every field present (the defaults filled in),
    so a record written before a field was added compares equal to its
    current form; refuses unknown keys like :func:`from_dict`."""
    return _json_plain(to_dict(from_dict(TrainConfig, record)))


# What a run is given rather than what it learns, less what the zoo's summary names elsewhere or not at all:
# early stopping's patience is budget the zoo never changes, so a task trained with another is named.
UNNAMED_RUN_FIELDS = tuple(f for f in RUN_FIELDS if f != "patience")


def recipe_difference(
    record: dict[str, Any], base: dict[str, Any] | None = None, module: str = "ppm"
) -> dict[str, Any]:
    """The settings in which the TrainConfig ``record`` differs from ``base`` (a record or a recipe file
    such as an ablation's chosen config; by default the zoo's default recipe of ``module``, "ppm" or "apm"),
    by field name (a ModelConfig field by its own name), with ``record``'s values; fields either lacks take
    their defaults. Raises ConfigError (a ValueError) or TypeError on a record TrainConfig refuses."""

    def flat(run: dict[str, Any]) -> dict[str, Any]:
        return {**{k: v for k, v in run.items() if k != "model" and k not in UNNAMED_RUN_FIELDS}, **run["model"]}

    if base is None:
        if module not in ("ppm", "apm"):
            raise ConfigError(f"module: {module!r} is not 'ppm' or 'apm'")
        base = to_dict(ZooConfig().ppm if module == "ppm" else ZooConfig().apm)
    mine = flat(normalized_run(record))
    theirs = flat(normalized_run(base))
    return {k: v for k, v in mine.items() if v != theirs[k]}


def settings_text(changes: dict[str, Any]) -> str:
    """``{"first_step_weight": 32.0, "core_node": [128, 64]}`` as "first_step_weight 32.0, core_node 128x64"."""
    return ", ".join(f"{k} {'x'.join(map(str, v)) if isinstance(v, list) else v}" for k, v in changes.items())


def _json_plain(record: dict[str, Any]) -> dict[str, Any]:
    """``record`` as it reads back from JSON (tuples become lists), to compare with a saved one."""
    return json.loads(json.dumps(record))


@dataclass(frozen=True)
class ZooConfig:
    """Budget and models of every task of a zoo; the defaults are the committed bundles' (scripts/make_bundle.sh)."""

    counts: tuple[int, int, int] = (64, 8, 16)  # trajectories per split: train, valid, test
    seed: int = 0
    ppm: TrainConfig = field(default_factory=lambda: load_train_config(CONFIG_DIR / "default.json"))
    apm: TrainConfig = field(default_factory=lambda: load_train_config(CONFIG_DIR / "apm.json"))
    ppm_epochs: int = 24
    apm_epochs: int = 5
    batches: int = 60  # per epoch; 0: all
    steps: int = 60  # long-horizon evaluation
    sim: SimSettings = field(default_factory=SimSettings)
    device: str = "cpu"  # the trainings' torch device (recorded in each run: another device trains again)
    # PPM variants (model/ablation.py) each task ablates on its own data before training; the one chosen on
    # its validation split (rollout error, cheapest within 5% of the best) is its PPMs' recipe. (): none.
    ablate: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if len(self.counts) != len(SPLITS) or min(self.counts) < 1:
            raise ConfigError(f"counts must be {len(SPLITS)} numbers >= 1 (train valid test), got {self.counts}")
        checks = {
            "ppm_epochs": self.ppm_epochs >= 1,
            "apm_epochs": self.apm_epochs >= 1,
            "batches": self.batches >= 0,
            "steps": self.steps >= 1,
        }
        for name, ok in checks.items():
            if not ok:
                raise ConfigError(f"{name} is out of range: {getattr(self, name)!r}")
        if self.steps > self.sim.frames - 1:
            raise ConfigError(f"steps {self.steps} exceeds the trajectories' {self.sim.frames - 1} steps")
        if self.device not in DEVICES:
            raise ConfigError(f"device must be one of {', '.join(DEVICES)}, got {self.device!r}")
        if self.ablate:
            from bag_dynamics_training.model.ablation import VARIANTS

            unknown = [name for name in self.ablate if name not in VARIANTS]
            if unknown or len(self.ablate) < 2 or len(set(self.ablate)) != len(self.ablate):
                raise ConfigError(f"ablate must name two or more different variants of {', '.join(VARIANTS)}; "
                                  f"got {list(self.ablate)}")  # fmt: skip

    @property
    def split_counts(self) -> dict[str, int]:
        return dict(zip(SPLITS, self.counts, strict=True))

    def train_config(self, module: str, horizon: int, chosen: TrainConfig | None = None) -> TrainConfig:
        """The run of one module at one horizon: one torch thread (one core per run), on the zoo's device;
        ``chosen``: the recipe a task's ablation chose for its PPMs (:meth:`chosen_ppm`)."""
        base, epochs = (self.ppm, self.ppm_epochs) if module == "ppm" else (self.apm, self.apm_epochs)
        if module == "ppm" and chosen is not None:
            base = chosen
        return dataclasses.replace(
            base,
            module=module,
            horizon=horizon,
            seed=self.seed,
            max_epochs=epochs,
            max_batches_per_epoch=self.batches,
            threads=1,
            device=self.device,
        )

    def chosen_ppm(self, folder: Any) -> TrainConfig | None:
        """The PPM recipe a task's finished ablation chose (``folder``: its TaskFolder); None without one."""
        if not self.ablate or not folder.ablation_done(self.ablate):
            return None
        return load_train_config(folder.chosen_config)

    def trains_run_as(self, module: str, horizon: int, record: Any, chosen: TrainConfig | None = None) -> bool:
        """Whether a run recorded as ``record`` (a TrainConfig's JSON) is the run
        this zoo trains for ``module`` at ``horizon`` (with a task's ``chosen``
        PPM recipe): fields added since the record was written take their
        defaults; an unreadable record is not."""
        if module == "ppm" and self.ablate and chosen is None:
            return False  # the task's ablation has not chosen yet
        try:
            return normalized_run(record) == _json_plain(to_dict(self.train_config(module, horizon, chosen)))
        except (ConfigError, TypeError, ValueError):
            return False

    def record(self) -> dict[str, Any]:
        return {
            "counts": list(self.counts),
            "seed": self.seed,
            "runs": {f"{m}_h{h}": to_dict(self.train_config(m, h)) for m in ("apm", "ppm") for h in (1, 5)},
            "steps": self.steps,
            "sim": settings_record(self.sim),
            # Only when set, so that a zoo recorded before the field existed compares equal.
            **({"ablate": list(self.ablate)} if self.ablate else {}),
        }

    def save_or_check(self, out: Path, *, retrain: bool = False) -> None:
        """Write ``zoo.json`` into a new zoo; refuse to resume one made with other
        settings. With ``retrain``, other training settings ("runs") are taken
        and recorded (the zoo then trains every task again on its data); other
        data settings are refused all the same."""
        path = out / CONFIG_FILE
        record = _json_plain(self.record())
        if path.is_file():
            try:
                saved = json.loads(path.read_text())
            except json.JSONDecodeError as error:
                raise ConfigError(f"{path}: not readable JSON ({error})") from error
            if isinstance(saved.get("runs"), dict):
                with contextlib.suppress(ConfigError, TypeError):
                    saved["runs"] = {name: normalized_run(run) for name, run in saved["runs"].items()}
            changed = sorted(k for k in set(saved) | set(record) if saved.get(k) != record.get(k))
            if retrain and changed and set(changed) <= {"runs", "ablate"}:
                write_json(path, record)
                return
            if changed:
                raise ConfigError(
                    f"{path}: the zoo was started with other settings ({', '.join(changed)} differ); "
                    + ("use --retrain to train its tasks again with these, or another output folder"
                       if set(changed) <= {"runs", "ablate"} else "use another output folder")
                )  # fmt: skip
            return
        out.mkdir(parents=True, exist_ok=True)
        write_json(path, record)


def parse_tasks(items: list[str]) -> list[int]:
    """``["11", "1-3", "2,7"]`` -> ``[11, 1, 2, 3, 7]``: unique, in the order given (the order the zoo
    works in); refuses unknown tasks."""
    indices: dict[int, None] = {}
    for item in items:
        for part in filter(None, item.split(",")):
            match = re.fullmatch(r"(\d+)(?:-(\d+))?", part.strip())
            if not match:
                raise ConfigError(f"tasks: {part!r} is not N or N-M")
            first, last = int(match[1]), int(match[2] or match[1])
            if first > last:
                raise ConfigError(f"tasks: {part!r} is an empty range")
            indices.update(dict.fromkeys(range(first, last + 1)))
    unknown = sorted(set(indices) - set(TASKS))
    if unknown:
        raise ConfigError(f"tasks: {unknown} are not tasks of the dataset (1..{max(TASKS)})")
    if not indices:
        raise ConfigError("tasks: none given")
    return list(indices)
