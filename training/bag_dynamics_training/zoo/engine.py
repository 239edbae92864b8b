# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""The zoo's engine: every stage of every task needs one CPU (one torch thread)
and runs as a Ray task, on a local Ray that the run starts (the default) or on a
running cluster (``address``) whose nodes share the output folder, or with
``engine="local"`` as a child process of the driver, without Ray
(:mod:`.executors`).

The driver keeps at most as many Ray tasks in flight as the cluster has CPUs,
and submits the next stage of the earliest task first (an earlier task's trainings before
a later task's simulation), so tasks finish one after another, not all at the end. A
worker that dies is retried by Ray; a killed run continues when it is started
again, because each stage skips what is done (:mod:`.stages`). Per task it
keeps ``zoo.log`` (stages started and finished) and ``budget.json``
(trajectories, epochs and seconds per stage, summed over resumed runs).
"""

from __future__ import annotations

import contextlib
import json
import signal
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from bag_dynamics_training.atomic import write_json
from bag_dynamics_training.model.config import BUNDLE_MODULES
from bag_dynamics_training.model.train import SUMMARY_FILE
from bag_dynamics_training.zoo import stages
from bag_dynamics_training.zoo.config import ZooConfig
from bag_dynamics_training.zoo.errors import ZooInterruptedError
from bag_dynamics_training.zoo.executors import Executor, check_engine, make_executor
from bag_dynamics_training.zoo.publish import BUDGET_FILE, publish, published_with
from bag_dynamics_training.zoo.stages import TaskFolder


@contextlib.contextmanager
def terminate_as_interrupt() -> Iterator[None]:
    """SIGTERM (``kill PID``) stops the run like Ctrl-C: it logs what was
    interrupted and shuts Ray down. A zoo started in the background by a
    non-interactive shell ignores SIGINT, so this is the way to stop it.
    Only the main thread can take signals; elsewhere this does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@dataclass
class TaskState:
    """Where one task stands in this run."""

    folder: TaskFolder
    shards: deque = field(default_factory=deque)  # (Job, shard folder) not yet submitted
    running: int = 0  # stages in flight
    stage: str = "simulate"  # simulate, data, train, evaluate, publish, done, failed
    runs_left: set = field(default_factory=set)
    error: str = ""
    budget: dict[str, Any] = field(default_factory=dict)

    @property
    def finished(self) -> bool:
        return self.stage in ("done", "failed")

    def log(self, text: str) -> None:
        self.folder.root.mkdir(parents=True, exist_ok=True)
        with (self.folder.root / "zoo.log").open("a") as f:
            f.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')} {text}\n")

    def add_budget(self, stage: str, result: dict) -> None:
        seconds = self.budget.setdefault("seconds", {})
        seconds[stage] = round(seconds.get(stage, 0.0) + float(result.get("seconds", 0.0)), 1)
        if "failures" in result:
            self.budget["resampled_failures"] = self.budget.get("resampled_failures", 0) + int(result["failures"])
        stages.update_core_seconds(self.budget)
        self.save_budget()

    def save_budget(self) -> None:
        # Epochs from the runs themselves: a run finished by an earlier (killed) zoo reported to no driver.
        epochs = {}
        for module, horizon in BUNDLE_MODULES:
            summary = self.folder.run(module, horizon) / SUMMARY_FILE
            if summary.is_file():
                epochs[f"{module}_h{horizon}"] = int(json.loads(summary.read_text())["epochs"])
        self.budget["epochs"] = epochs
        write_json(self.folder.root / BUDGET_FILE, self.budget)


@dataclass
class ZooResult:
    done: list[int]
    failed: dict[int, str]
    skipped: list[int]  # already published with these settings


class Zoo:
    """One zoo run over ``tasks`` into ``out``; ``publish_root`` (a repository
    root) receives each finished task and the summary of all published ones."""

    def __init__(
        self, config: ZooConfig, out: Path | str, tasks: Sequence[int], publish_root: Path | None = None
    ) -> None:
        self.config, self.out, self.tasks = config, Path(out).resolve(), list(tasks)
        self.publish_root = publish_root.resolve() if publish_root else None

    def run(
        self,
        *,
        engine: str = "ray",
        address: str | None = None,
        cpus: int | None = None,
        progress: bool = True,
        retrain: bool = False,
    ) -> ZooResult:
        """``engine``: ``ray`` (a local Ray of ``cpus`` CPUs, or the cluster at
        ``address``) or ``local`` (``cpus`` child processes, no Ray).
        ``retrain``: take other training settings than the zoo was started
        with (see :meth:`ZooConfig.save_or_check`); tasks trained otherwise are
        trained again on their data and published again."""
        check_engine(engine, address, cpus)
        self.config.save_or_check(self.out, retrain=retrain)
        skipped = [i for i in self.tasks if self.publish_root
                   and published_with(self.publish_root, i, self.config, TaskFolder.of(self.out, i))]  # fmt: skip
        states = [self._state(i) for i in self.tasks if i not in skipped]
        if not states:
            return ZooResult(done=[], failed={}, skipped=skipped)
        executor = make_executor(engine, address=address, cpus=cpus)
        try:
            with terminate_as_interrupt():
                self._drive(states, executor, progress)
        except KeyboardInterrupt:
            for state in states:
                if not state.finished:
                    state.log("interrupted")
            raise ZooInterruptedError(
                "interrupted; what finished is kept, run the same command again to continue"
            ) from None
        finally:
            executor.close()
        return ZooResult(
            done=[s.folder.index for s in states if s.stage == "done"],
            failed={s.folder.index: s.error for s in states if s.stage == "failed"},
            skipped=skipped,
        )

    def _state(self, index: int) -> TaskState:
        folder = TaskFolder.of(self.out, index)
        state = TaskState(folder)
        retired = stages.retire_stale_runs(self.config, folder)
        if retired:
            state.log(f"runs made with other training settings moved to {retired}; training again")
        budget = folder.root / BUDGET_FILE
        state.budget = json.loads(budget.read_text()) if budget.is_file() else {}
        state.budget["trajectories"] = self.config.split_counts
        if folder.done():
            state.stage = "publish"
        elif folder.data_done():
            state.stage = "train"
        else:
            plan = stages.simulation_plan(self.config, folder)
            state.shards.extend(plan.jobs)
            if not plan.jobs:
                state.stage = "data"
        state.runs_left = {key for key in BUNDLE_MODULES if not folder.run_done(*key)}
        if state.stage == "train" and self._ablation_pending(folder):
            state.stage = "ablate"
        elif state.stage == "train" and not state.runs_left:
            state.stage = "evaluate"
        return state

    def _ablation_pending(self, folder: TaskFolder) -> bool:
        return bool(self.config.ablate) and not folder.ablation_done(self.config.ablate)

    def _work(self, state: TaskState, room: int) -> list[tuple[str, Callable, tuple]]:
        """Up to ``room`` stages of ``state`` that may start now."""
        c, f = self.config, state.folder
        if room <= 0 or state.finished:
            return []
        if state.stage == "simulate":
            work = []
            while state.shards and len(work) < room:
                job, shard_dir = state.shards.popleft()
                work.append(("simulate", stages.simulate, (c, f, job, shard_dir)))
            return work
        if state.stage == "train":
            return self._runs(state, room)
        if state.running:
            return []
        if state.stage == "data":
            return [("data", stages.make_data, (c, f))]
        if state.stage == "ablate":
            return [("ablate", stages.ablate_task, (c, f))]
        if state.stage == "evaluate":
            return [("evaluate", stages.export_and_evaluate, (c, f))]
        return []

    def _runs(self, state: TaskState, room: int) -> list[tuple[str, Callable, tuple]]:
        keys = [key for key in BUNDLE_MODULES if key in state.runs_left][:room]
        state.runs_left -= set(keys)  # submitted; a failure fails the task
        return [(f"train_{m}_h{h}", stages.train_run, (self.config, state.folder, m, h)) for m, h in keys]

    def _drive(self, states: list[TaskState], executor: Executor, progress: bool) -> None:
        capacity = executor.capacity
        units = sum(
            len(s.shards)
            + (s.stage in ("simulate", "data"))
            + len(s.runs_left)
            + (s.stage != "publish")
            + (s.stage in ("simulate", "data", "ablate") and bool(self.config.ablate))
            for s in states
        )
        bar = tqdm(total=units, desc="zoo", unit="stage", disable=not progress)
        in_flight: dict[Any, tuple[TaskState, str]] = {}

        def submit(state: TaskState, stage: str, fn: Callable, args: tuple) -> None:
            state.running += 1
            state.log(f"{stage} started")
            in_flight[executor.submit(fn, args)] = (state, stage)

        while True:
            for state in states:
                if state.stage == "publish":
                    self._publish(state)
            # At most one stage per CPU in flight, the earliest task's first: tasks finish in the order given,
            # and a later task's stages only fill what the earlier ones cannot use.
            for state in states:
                for stage, fn, args in self._work(state, capacity - len(in_flight)):
                    submit(state, stage, fn, args)
            if not in_flight:
                break
            # A timeout, so Ctrl-C reaches Python between waits (a blocking wait would hold it back).
            ready = executor.wait(list(in_flight), timeout=0.5)
            if ready is None:
                continue
            state, stage = in_flight.pop(ready)
            state.running -= 1
            try:
                result = executor.result(ready)
            except Exception as cause:  # a stage's own error, or its worker died RETRIES times
                state.stage, state.error = "failed", f"{stage}: {type(cause).__name__}: {cause}"
                state.shards.clear()
                state.log(f"FAILED {state.error} (see logs/{stage.split('_')[0]}*.log)")
                tqdm.write(f"task {state.folder.index} failed: {state.error}")
                continue
            bar.update()
            state.add_budget(stage, result)
            state.log(f"{stage} finished in {result.get('seconds', 0.0):.1f} s")
            self._advance(state)
            bar.set_postfix_str(", ".join(f"{s.folder.index}:{s.stage}" for s in states if not s.finished)[:60])
        bar.close()

    def _advance(self, state: TaskState) -> None:
        if state.stage == "failed" or state.running:
            return
        nxt = {"simulate": "data", "data": "ablate" if self.config.ablate else "train", "ablate": "train",
               "train": "evaluate", "evaluate": "publish"}  # fmt: skip
        if (state.stage == "simulate" and state.shards) or (state.stage == "train" and state.runs_left):
            return
        if state.stage in nxt:
            state.stage = nxt[state.stage]
            if state.stage == "ablate" and not self._ablation_pending(state.folder):
                state.stage = "train"
            if state.stage == "train":
                state.runs_left = {key for key in BUNDLE_MODULES if not state.folder.run_done(*key)}
                if not state.runs_left:
                    state.stage = "evaluate"

    def _publish(self, state: TaskState) -> None:
        state.save_budget()
        if self.publish_root:
            from bag_dynamics_training.zoo.summary import write_summary

            where = publish(state.folder, self.publish_root)
            write_summary(self.publish_root)  # at once, so a zoo stopped later keeps what it finished
            state.log(f"published to {where}")
        state.stage = "done"
        state.log("done")
