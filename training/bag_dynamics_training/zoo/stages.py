# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""The stages of one task of a zoo, each a plain function that skips what is
done and resumes what was interrupted, so any engine (a process, Ray) may run
it again after a kill. The folder of a task is the one scripts/make_bundle.sh
writes, so either continues the other's work::

    <out>/task<N>/data/     task files (HDF5) and, while simulating, .shards/
                  bags/     MCAP bags, one per split
                  runs/     apm_h1 ppm_h1 apm_h5 ppm_h5 (bagdyn train runs)
                  bundle/   the exported bundle
                  report/   the evaluation (report.md, results.json, CSV, PNG)
                  logs/     one log per stage
"""

from __future__ import annotations

import contextlib
import os
import shutil
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from bag_dynamics_training.atomic import clear_stale, staged, write_json
from bag_dynamics_training.errors import DatasetError
from bag_dynamics_training.model.config import BUNDLE_MODULES
from bag_dynamics_training.sim.generate import Job, Plan, assemble, prepare, simulate_job
from bag_dynamics_training.tasks import SPLITS, task
from bag_dynamics_training.zoo.config import ZooConfig

REPORT_FILE = "report.md"
BUDGET_FILE = "budget.json"


def update_core_seconds(budget: dict) -> None:
    """Set ``core_seconds``, the sum of the stages' wall seconds (each stage holds
    one core), and drop ``cpu_seconds``, its older name (it never was CPU time)."""
    budget.pop("cpu_seconds", None)
    budget["core_seconds"] = round(sum(budget.get("seconds", {}).values()), 1)


@dataclass(frozen=True)
class TaskFolder:
    """The paths of one task of a zoo."""

    root: Path
    index: int

    @classmethod
    def of(cls, out: Path | str, index: int) -> TaskFolder:
        return cls(Path(out).resolve() / f"task{index}", index)

    @property
    def data(self) -> Path:
        return self.root / "data"

    @property
    def bags(self) -> Path:
        return self.root / "bags"

    def bag(self, split: str) -> Path:
        return self.bags / task(self.index).file_name(split).removesuffix(".h5")

    def run(self, module: str, horizon: int) -> Path:
        return self.root / "runs" / f"{module}_h{horizon}"

    @property
    def bundle(self) -> Path:
        return self.root / "bundle"

    @property
    def ablation(self) -> Path:
        return self.root / "ablation"

    @property
    def chosen_config(self) -> Path:
        from bag_dynamics_training.model.ablation import CHOSEN_FILE

        return self.ablation / CHOSEN_FILE

    def ablation_done(self, variants: tuple[str, ...]) -> bool:
        """Whether the task's ablation of exactly ``variants`` has chosen (its chosen_config.json is
        written last)."""
        import json

        if not self.chosen_config.is_file():
            return False
        try:
            rows = json.loads((self.ablation / "ablation.json").read_text())["rows"]
        except (OSError, ValueError, KeyError):
            return False
        return sorted(r.get("variant") for r in rows) == sorted(variants)

    @property
    def report(self) -> Path:
        return self.root / "report"

    def log(self, stage: str) -> Path:
        return self.root / "logs" / f"{stage}.log"

    def data_done(self) -> bool:
        return all(self.bag(split).is_dir() for split in SPLITS)

    def run_done(self, module: str, horizon: int) -> bool:
        from bag_dynamics_training.model.train import SUMMARY_FILE

        return (self.run(module, horizon) / SUMMARY_FILE).is_file()

    def done(self) -> bool:
        return (self.report / REPORT_FILE).is_file()


def _node() -> str:
    """The Ray node this stage runs on (its id), or ``local`` outside Ray."""
    ray = sys.modules.get("ray")
    if ray is not None and ray.is_initialized():
        return ray.get_runtime_context().get_node_id()
    return "local"


@contextlib.contextmanager
def logged(folder: TaskFolder, stage: str) -> Iterator[None]:
    """Send what a stage prints (and its traceback, if it fails) to the task's log of that stage."""
    path = folder.log(stage)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a", buffering=1) as log:
        log.write(f"--- {stage}, pid {os.getpid()}, {time.strftime('%Y-%m-%d %H:%M:%S')}, node {_node()}\n")
        with contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
            try:
                yield
            except BaseException:
                import traceback

                traceback.print_exc(file=log)
                raise


def retire_stale_runs(config: ZooConfig, folder: TaskFolder) -> Path | None:
    """Move the runs, bundle and report of a task aside when a run was made with
    other training settings than ``config``'s (the zoo trains them again on the
    same data); returns where they went, None when nothing was stale. Nothing
    is deleted: ``previous/<time>/`` keeps them, budget.json included."""
    import json

    from bag_dynamics_training.model.train import CONFIG_FILE

    def stale(module: str, horizon: int) -> bool:
        path = folder.run(module, horizon) / CONFIG_FILE
        if not path.is_file():
            return False
        try:
            record = json.loads(path.read_text())
        except ValueError:
            return True
        return not config.trains_run_as(module, horizon, record, chosen)

    chosen = config.chosen_ppm(folder)
    if not any(stale(m, h) for m, h in BUNDLE_MODULES):
        return None
    target = folder.root / "previous" / time.strftime("%Y%m%d-%H%M%S")
    target.mkdir(parents=True, exist_ok=True)
    for name in ("runs", "bundle", "report"):
        if (folder.root / name).exists():
            os.replace(folder.root / name, target / name)
    budget_path = folder.root / BUDGET_FILE
    if budget_path.is_file():  # the simulation's share stays: the data is kept
        shutil.copy2(budget_path, target / BUDGET_FILE)
        budget = json.loads(budget_path.read_text())
        seconds = {k: v for k, v in budget.get("seconds", {}).items() if k in ("simulate", "data")}
        budget.update(seconds=seconds, epochs={})
        update_core_seconds(budget)
        write_json(budget_path, budget)
    return target


def simulation_plan(config: ZooConfig, folder: TaskFolder) -> Plan:
    """The trajectories of the task still to simulate (none once its data is converted)."""
    return prepare([folder.index], SPLITS, config.split_counts, folder.data, seed=config.seed, settings=config.sim)


def simulate(config: ZooConfig, folder: TaskFolder, job: Job, shard_dir: str) -> dict:
    """One trajectory into its shard."""
    started = time.perf_counter()
    with logged(folder, "simulate"):
        _, failures = simulate_job(config.sim, job, shard_dir)
        print(f"{job.split} {job.index}: {failures} re-sampled, {time.perf_counter() - started:.1f} s")
    return {"seconds": time.perf_counter() - started, "failures": failures}


def make_data(config: ZooConfig, folder: TaskFolder) -> dict:
    """Task files from the finished shards, then one MCAP bag per split."""
    from bag_dynamics_training.bags.convert import convert_folder

    started = time.perf_counter()
    with logged(folder, "data"):
        plan = simulation_plan(config, folder)
        if plan.jobs:
            raise DatasetError(f"{folder.data}: {len(plan.jobs)} trajectories are not simulated yet")
        report = assemble(plan)
        print(report.summary())
        convert_folder(folder.data, folder.bags, progress=False)
    return {"seconds": time.perf_counter() - started, "statistics": report.statistics}


def train_run(config: ZooConfig, folder: TaskFolder, module: str, horizon: int) -> dict:
    """One module at one horizon (resumed from its checkpoint when it was interrupted)."""
    import json

    from bag_dynamics_training.model.train import SUMMARY_FILE, train
    from bag_dynamics_training.process import configure_training_process

    started = time.perf_counter()
    run = folder.run(module, horizon)
    train_config = config.train_config(module, horizon, config.chosen_ppm(folder))
    configure_training_process(train_config.threads)  # a Ray task is its worker's entry point
    with logged(folder, f"train_{module}_h{horizon}"):
        if folder.run_done(module, horizon):
            summary = json.loads((run / SUMMARY_FILE).read_text())
        else:
            summary = train(train_config, [folder.bag("train")], [folder.bag("valid")], run, progress=False)
        print(
            f"{module} h={horizon}: {summary['epochs']} epochs, best validation loss {summary['best_valid_loss']:.4g}"
        )
    return {"seconds": time.perf_counter() - started, "epochs": summary["epochs"]}


def ablate_task(config: ZooConfig, folder: TaskFolder) -> dict:
    """The task's PPM h=1 variants (``config.ablate``) at the zoo's PPM budget, trained on its training
    split and scored on its validation split (the test split stays unseen until the evaluation); the
    cheapest within 5% of the best rollout error becomes its PPMs' recipe (resumed like the trainings)."""
    from bag_dynamics_training.model.ablation import ablate
    from bag_dynamics_training.process import configure_training_process

    started = time.perf_counter()
    base = config.train_config("ppm", 1)
    configure_training_process(base.threads)
    with logged(folder, "ablate"):
        result = ablate(base, [folder.bag("train")], [folder.bag("valid")], [folder.bag("valid")], folder.ablation,
                        variants=config.ablate, workers=1, metric="rollout_error_m", rollout_steps=config.steps,
                        scored_on="validation")  # fmt: skip
        print(f"chosen on the validation split: {result['chosen']}")
    return {"seconds": time.perf_counter() - started}


def export_and_evaluate(config: ZooConfig, folder: TaskFolder) -> dict:
    """The bundle of the four runs, then its report on every split (written
    into a staging folder and renamed, so a report folder is always whole)."""
    import torch

    from bag_dynamics_training.model.export import export_runs
    from bag_dynamics_training.model.report import evaluate_bundle_on_bags

    started = time.perf_counter()
    with logged(folder, "evaluate"):
        torch.set_num_threads(1)
        if not (folder.bundle / "manifest.json").is_file():
            shutil.rmtree(folder.bundle, ignore_errors=True)
            export_runs(folder.root / "runs", folder.bundle)
        if not folder.done():
            clear_stale(folder.report)
            splits = {split: [folder.bag(split)] for split in SPLITS}
            with staged(folder.report, folder=True) as staging:
                evaluate_bundle_on_bags(folder.bundle, splits, staging, steps=config.steps, progress=False)
        print((folder.report / REPORT_FILE).read_text())
    return {"seconds": time.perf_counter() - started}
