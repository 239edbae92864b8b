# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Generate task files: trajectories in parallel processes, resumable.

Each finished trajectory is written at once, atomically, as a shard
(``<out>/.shards/<file stem>/<index>.npz``); a task file is assembled from its
shards in the published layout when all exist, and the shards are removed. A
killed run therefore loses at most the trajectories in flight, and running
the same command again continues. A larger count for a split whose file
exists grows it: trajectory i depends only on the seed and i, so the file's
trajectories are kept and only the new ones simulated (the file records its
seed and settings, which must match). Beside the task files go
``keypoint_spec.json`` and ``topo_<split>.pkl`` (the mesh's faces, in the
published topology format). Physics failures are re-sampled and counted.
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import shutil
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from bag_dynamics_training.atomic import staged
from bag_dynamics_training.bags.convert import KEYPOINT_SPEC_FILE
from bag_dynamics_training.errors import ConfigError
from bag_dynamics_training.hdf5_layout import TaskFile, Trajectory, write_task_file
from bag_dynamics_training.keypoints import KeypointSpec
from bag_dynamics_training.sim.bag_mesh import build_bag
from bag_dynamics_training.sim.episode import SimSettings, Simulator
from bag_dynamics_training.tasks import SPLITS, Task, check_split, task
from bag_dynamics_training.topology import save_topology

SHARDS = ".shards"
SETTINGS_FILE = "settings.json"
RECORD_ATTR = "simulation"  # a task file's seed and settings (JSON), which growing it must match
DEFAULT_COUNTS = {"train": 800, "valid": 100, "test": 100}


@dataclass(frozen=True)
class Job:
    task_index: int
    split: str
    index: int
    seed: int


@dataclass
class Report:
    files: list[Path]
    trajectories: int
    failures: Counter  # task file stem -> re-sampled attempts
    statistics: dict[str, dict[str, float]] = dataclasses.field(default_factory=dict)  # file name -> attributes

    def summary(self) -> str:
        failed = sum(self.failures.values())
        rate = failed / max(self.trajectories + failed, 1)
        lines = [f"{len(self.files)} task files, {self.trajectories} trajectories simulated now, "
                 f"{failed} physics failures re-sampled ({100 * rate:.1f}% of attempts)"]  # fmt: skip
        for name, stats in self.statistics.items():
            mean, peak = stats["frame0_mean_speed_mm_s"], stats["frame0_max_speed_mm_s"]
            median, first = stats["frame0_median_max_speed_mm_s"], stats["first_step_keypoint_mm"]
            lines.append(f"  {name}: frame 0 mean speed {mean:.2f} mm/s, fastest point {peak:.2f} mm/s (median "
                         f"over trajectories {median:.2f}), first step {first:.3f} mm; bag moved "
                         f"(> {MOVED * 1000:.0f} mm) in {100 * stats['bag_moved_share']:.0f}%")  # fmt: skip
        return "\n".join(lines)


_SIMULATOR: Simulator | None = None


def _init_worker(settings: SimSettings) -> None:
    global _SIMULATOR
    _SIMULATOR = Simulator(settings)


def _run_job(job: Job, shard_dir: str) -> tuple[Job, int]:
    assert _SIMULATOR is not None
    trajectory, failures = _SIMULATOR.trajectory(task(job.task_index), job.split, job.index, job.seed)
    path = Path(shard_dir) / f"{job.index:05d}.npz"
    with staged(path) as tmp, tmp.open("wb") as f:
        np.savez(f, **{k: np.asarray(v) for k, v in dataclasses.asdict(trajectory).items()}, failures=failures)
    return job, failures


def _run_star(args: tuple[Job, str]) -> tuple[Job, int]:
    return _run_job(*args)


def _load_shard(path: Path) -> tuple[Trajectory, int]:
    with np.load(path, allow_pickle=False) as data:
        values = {}
        for f in dataclasses.fields(Trajectory):
            value = data[f.name]
            values[f.name] = value.item() if value.ndim == 0 else value
        return Trajectory(**values), int(data["failures"])


def settings_record(settings: SimSettings) -> dict:
    return json.loads(json.dumps(dataclasses.asdict(settings)))


@dataclass
class Plan:
    """What :func:`prepare` found to do in an output folder: the trajectories
    still to simulate (each with its shard folder) and the task files to
    assemble once their shards exist."""

    out: Path
    settings: SimSettings
    seed: int
    counts: dict[str, int]
    mesh_vertices: int
    spec: KeypointSpec
    jobs: list[tuple[Job, str]]
    targets: list[tuple[Task, str, Path, Path]]  # task, split, task file, shard folder


def prepare(
    tasks: Sequence[int],
    splits: Sequence[str],
    counts: dict[str, int],
    out: Path | str,
    *,
    seed: int = 0,
    settings: SimSettings | None = None,
) -> Plan:
    """Check an output folder against the settings and seed, write the files
    beside the data and list the trajectories not yet simulated."""
    out = Path(out)
    settings = settings or SimSettings()
    for split in splits:
        check_split(split)
        if counts.get(split, 0) < 1:
            raise ConfigError(f"count for split {split!r} must be >= 1, got {counts.get(split)}")
    chosen: list[Task] = [task(i) for i in tasks]
    out.mkdir(parents=True, exist_ok=True)
    shards = out / SHARDS
    record = _record(seed, settings)
    settings_path = shards / SETTINGS_FILE
    if settings_path.is_file() and json.loads(settings_path.read_text()) != record:
        raise ConfigError(f"{settings_path}: unfinished shards were made with other settings or seed; "
                          "use another output folder or remove the shards")  # fmt: skip
    finals = {(t.index, split): out / t.file_name(split) for t in chosen for split in splits}
    # Every existing file is checked before anything is written, so a refused run leaves the folder as it was.
    held = {key: _held(final, record, counts[key[1]]) if final.exists() else 0 for key, final in finals.items()}
    shards.mkdir(exist_ok=True)
    settings_path.write_text(json.dumps(record, indent=1))

    mesh = build_bag(settings.shape)  # each worker builds its own simulator
    spec_path = out / KEYPOINT_SPEC_FILE
    if spec_path.is_file() and spec_path.read_text() != mesh.spec.to_json():
        raise ConfigError(f"{spec_path}: the folder holds data of another mesh; use another output folder")
    spec_path.write_text(mesh.spec.to_json())
    for split in splits:
        save_topology(out / f"topo_{split}.pkl", mesh.faces)

    jobs: list[tuple[Job, str]] = []
    targets: list[tuple[Task, str, Path, Path]] = []
    for t in chosen:
        for split in splits:
            final = finals[t.index, split]
            shard_dir = shards / final.stem
            targets.append((t, split, final, shard_dir))
            if held[t.index, split] == counts[split]:
                continue
            shard_dir.mkdir(exist_ok=True)
            for index in range(held[t.index, split], counts[split]):
                if not (shard_dir / f"{index:05d}.npz").exists():
                    jobs.append((Job(t.index, split, index, seed), str(shard_dir)))
    return Plan(out, settings, seed, dict(counts), mesh.num_vertices, mesh.spec, jobs, targets)


def _record(seed: int, settings: SimSettings) -> dict:
    """What a folder's shards (settings.json) and its task files (RECORD_ATTR) were made with."""
    return {"seed": seed, "settings": settings_record(settings)}


def _record_attr(record: dict) -> str:
    return json.dumps(record, sort_keys=True)


def _held(final: Path, record: dict, count: int) -> int:
    """How many trajectories an existing task file holds, checked for growing to ``count``."""
    with TaskFile(final) as f:
        held, attrs = len(f), dict(f.file.attrs)
    if held > count:
        raise ConfigError(f"{final}: holds {held} trajectories, {count} were asked for; "
                          "use another output folder for fewer")  # fmt: skip
    if held < count and attrs.get(RECORD_ATTR) != _record_attr(record):
        raise ConfigError(f"{final}: holds {held} trajectories made with other settings or seed (or does not "
                          f"record them), so it cannot grow to {count}; use another output folder")  # fmt: skip
    return held


def simulate_job(settings: SimSettings, job: Job, shard_dir: str) -> tuple[Job, int]:
    """Simulate one trajectory into its shard, with this process's simulator
    (built once per settings): the unit of work a process pool or a cluster
    engine runs."""
    if _SIMULATOR is None or _SIMULATOR.settings != settings:
        _init_worker(settings)
    return _run_job(job, shard_dir)


def generate(
    tasks: Sequence[int],
    splits: Sequence[str],
    counts: dict[str, int],
    out: Path | str,
    *,
    seed: int = 0,
    settings: SimSettings | None = None,
    workers: int = 1,
    progress: bool = True,
) -> Report:
    plan = prepare(tasks, splits, counts, out, seed=seed, settings=settings)
    jobs = plan.jobs
    failures: Counter = Counter()
    bar = tqdm(total=len(jobs), desc="trajectories", unit="traj", disable=not progress)
    if jobs:
        if workers <= 1:
            _init_worker(plan.settings)
            results = map(_run_star, jobs)
            _consume(results, failures, bar)
        else:
            context = multiprocessing.get_context("spawn")
            with context.Pool(workers, initializer=_init_worker, initargs=(plan.settings,)) as pool:
                _consume(pool.imap_unordered(_run_star, jobs), failures, bar)
    bar.close()
    report = assemble(plan)
    report.trajectories, report.failures = len(jobs), failures
    return report


def assemble(plan: Plan) -> Report:
    """Write each task file whose shards all exist (and remove them); stamp
    the statistics on files written without them. Raises if a shard is missing."""
    files = []
    statistics: dict[str, dict[str, float]] = {}
    record = _record_attr(_record(plan.seed, plan.settings))
    for _, split, final, shard_dir in plan.targets:
        kept: list[Trajectory] = []
        earlier_failures = 0
        if final.exists():
            with TaskFile(final) as f:
                if len(f) < plan.counts[split]:  # growing (prepare checked the record)
                    kept = [f.trajectory(i) for i in range(len(f))]
                    earlier_failures = int(f.file.attrs.get("resampled_failures", 0))
        if not final.exists() or kept:
            loaded = [_load_shard(shard_dir / f"{i:05d}.npz") for i in range(len(kept), plan.counts[split])]
            trajectories = kept + [tr for tr, _ in loaded]
            attrs = {
                "generator": "bag_dynamics_training.sim",
                "spacing": plan.settings.shape.spacing,
                "vertices": plan.mesh_vertices,
                "resampled_failures": earlier_failures + sum(f for _, f in loaded),
                "seed": plan.seed,
                RECORD_ATTR: record,
                **data_statistics(trajectories, plan.spec),
            }
            write_task_file(final, trajectories, attrs=attrs)  # replaces a grown file only once complete
            shutil.rmtree(shard_dir)
        else:
            with TaskFile(final) as f:
                stamped = "bag_moved_share" in f.file.attrs
            if not stamped:
                stamp_statistics(final, plan.spec)
        files.append(final)
        with TaskFile(final) as f:
            statistics[final.name] = {k: float(v) for k, v in f.file.attrs.items() if k in STATISTICS}
    shards = plan.out / SHARDS
    if shards.is_dir() and not any(p for p in shards.iterdir() if p.name != SETTINGS_FILE):
        shutil.rmtree(shards)
    return Report(files=files, trajectories=0, failures=Counter(), statistics=statistics)


MOVED = 0.005  # m: a trajectory whose bag moved less than this (net, away from the handles) showed nothing


def data_statistics(trajectories: Sequence[Trajectory], spec: KeypointSpec) -> dict[str, float]:
    """What the recordings start from and whether the action acted, as task
    file attributes: frame-0 speeds (mm/s) of the bag's vertices and spheres,
    the keypoints' mean displacement over the first step (mm), and the share
    of trajectories whose bag moved (some keypoint off the handles moved more
    than ``MOVED`` net, frame 0 to the last)."""
    off_handle = [i for i in spec.keypoint_indices if i not in set(spec.handle_keypoint_indices)]
    means, peaks, first_steps, moved = [], [], [], []
    for t in trajectories:
        speeds = np.linalg.norm(t.cloth_velocity[0], axis=1)
        if t.rigid_velocity.shape[1]:
            speeds = np.concatenate([speeds, np.linalg.norm(t.rigid_velocity[0], axis=1)])
        means.append(speeds.mean())
        peaks.append(speeds.max())
        keypoints = t.cloth[:, list(spec.keypoint_indices)]
        first_steps.append(np.linalg.norm(keypoints[1] - keypoints[0], axis=1).mean())
        net = np.linalg.norm(t.cloth[-1, off_handle] - t.cloth[0, off_handle], axis=1)
        moved.append(net.max() > MOVED)
    return {
        "frame0_mean_speed_mm_s": float(np.mean(means) * 1000),
        "frame0_max_speed_mm_s": float(np.max(peaks) * 1000),
        "frame0_median_max_speed_mm_s": float(np.median(peaks) * 1000),
        "first_step_keypoint_mm": float(np.mean(first_steps) * 1000),
        "bag_moved_share": float(np.mean(moved)),
    }


STATISTICS = ("frame0_mean_speed_mm_s", "frame0_max_speed_mm_s", "frame0_median_max_speed_mm_s",
              "first_step_keypoint_mm", "bag_moved_share")  # fmt: skip


def stamp_statistics(path: Path, spec: KeypointSpec) -> dict[str, float]:
    """Add :func:`data_statistics` to a task file written without them (in place, attributes only)."""
    import h5py

    with TaskFile(path) as f:
        stats = data_statistics([f.trajectory(i) for i in range(len(f))], spec)
    with h5py.File(path, "a") as out:
        for key, value in stats.items():
            out.attrs[key] = value
    return stats


def _consume(results: object, failures: Counter, bar: tqdm) -> None:
    for job, failed in results:
        failures[f"s{job.task_index}_{job.split}"] += failed
        bar.update()
        bar.set_postfix(resampled=sum(failures.values()))


__all__ = ["DEFAULT_COUNTS", "SPLITS", "Job", "Plan", "Report", "assemble", "generate", "prepare", "simulate_job"]
