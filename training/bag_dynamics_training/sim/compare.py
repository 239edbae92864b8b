# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Simulator settings compared on the same seeds: speed, and whether the data
still means the same (keypoint trajectories, frame-0 rest, failures).

A faster setting (a longer time step, fewer solver iterations, a looser
tolerance) is only worth having if its trajectories stay close to the current
ones. Contact-rich scenes amplify any change, so the deviation is put beside
the motion itself: the keypoints' mean displacement over the trajectory."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from bag_dynamics_training.sim.episode import SimSettings, Simulator
from bag_dynamics_training.sim.world import BagWorld
from bag_dynamics_training.tasks import task


@dataclass(frozen=True)
class SimRun:
    """One trajectory: its keypoints (frames, K, 3), cost and how it started."""

    task_index: int
    index: int
    keypoints: np.ndarray
    cpu_s: float
    simulated_s: float  # every physics step, settling and pre-roll included
    recorded_s: float
    failures: int
    frame0_mean_speed: float  # m/s, bag vertices and spheres

    @property
    def real_time_factor(self) -> float:
        return self.simulated_s / self.cpu_s


def simulate(settings: SimSettings, tasks: Sequence[int], per_task: int, seed: int = 0) -> list[SimRun]:
    """``per_task`` test trajectories of each task (one process; CPU time, so
    another busy process on the machine does not count)."""
    simulator = Simulator(settings)
    runs = []
    for index in tasks:
        for i in range(per_task):
            steps, started = BagWorld.steps_taken, time.process_time()
            trajectory, failures = simulator.trajectory(task(index), "test", i, seed)
            cpu = time.process_time() - started
            speeds = np.linalg.norm(trajectory.cloth_velocity[0], axis=1)
            if trajectory.rigid_velocity.shape[1]:
                speeds = np.concatenate([speeds, np.linalg.norm(trajectory.rigid_velocity[0], axis=1)])
            keypoints = trajectory.cloth[:, list(simulator.mesh.spec.keypoint_indices)]
            runs.append(SimRun(index, i, keypoints, cpu, (BagWorld.steps_taken - steps) * settings.physics.timestep,
                               (settings.frames - 1) * 0.1, failures, float(speeds.mean())))  # fmt: skip
    return runs


def deviation(base: SimRun, other: SimRun) -> dict[str, float]:
    """Mean keypoint distance between two runs of one seed (mean over frames, and at the last frame),
    and the base run's own motion (mean keypoint displacement from frame 0), all in metres."""
    distance = np.linalg.norm(other.keypoints - base.keypoints, axis=2).mean(axis=1)
    motion = np.linalg.norm(base.keypoints - base.keypoints[0], axis=2).mean(axis=1)
    return {"mean": float(distance.mean()), "last": float(distance[-1]), "motion": float(motion.mean())}


def compare(base: SimSettings, candidate: SimSettings, tasks: Sequence[int], per_task: int,
            seed: int = 0) -> dict:  # fmt: skip
    """Speed and deviation of ``candidate`` against ``base`` on the same seeds."""
    a, b = simulate(base, tasks, per_task, seed), simulate(candidate, tasks, per_task, seed)
    deviations = [deviation(x, y) for x, y in zip(a, b, strict=True)]
    return {
        "base_rtf": sum(r.simulated_s for r in a) / sum(r.cpu_s for r in a),
        "candidate_rtf": sum(r.simulated_s for r in b) / sum(r.cpu_s for r in b),
        "speedup": sum(r.cpu_s for r in a) / sum(r.cpu_s for r in b),
        "per_trajectory": [
            {
                "task": x.task_index,
                "index": x.index,
                **d,
                # A trajectory that failed once more in one run is another sample, not a deviation.
                "same_attempt": x.failures == y.failures,
                "base_cpu_s": x.cpu_s,
                "candidate_cpu_s": y.cpu_s,
                "base_failures": x.failures,
                "candidate_failures": y.failures,
                "base_frame0_mm_s": 1000 * x.frame0_mean_speed,
                "candidate_frame0_mm_s": 1000 * y.frame0_mean_speed,
            }
            for x, y, d in zip(a, b, deviations, strict=True)
        ],
    }


def physics_candidate(base: SimSettings, changes: Sequence[str]) -> SimSettings:
    """``base`` with ``PhysicsConfig`` fields changed, from ``["timestep=0.0125", "iterations=50"]``."""
    import dataclasses

    from bag_dynamics_training.errors import ConfigError

    names = [f.name for f in dataclasses.fields(base.physics)]
    values = {}
    for change in changes:
        name, _, text = change.partition("=")
        if name not in names or not text:
            raise ConfigError(f"--candidate {change!r}: expected FIELD=VALUE with a PhysicsConfig field "
                              f"({', '.join(names)})")  # fmt: skip
        current = getattr(base.physics, name)
        try:
            values[name] = type(current)(text)
        except (TypeError, ValueError) as error:
            raise ConfigError(f"--candidate {change!r}: {error}") from error
    return dataclasses.replace(base, physics=dataclasses.replace(base.physics, **values))


def table(result: dict) -> str:
    """The comparison as lines: speed, then per trajectory the deviation beside the motion."""
    lines = [
        f"current {result['base_rtf']:.2f}x real time per CPU second, candidate {result['candidate_rtf']:.2f}x: "
        f"{result['speedup']:.2f}x faster per trajectory",
        "task index  deviation mean / last (mm)  motion (mm)  frame-0 speed current / candidate (mm/s)  note",
    ]
    for r in result["per_trajectory"]:
        note = "" if r["same_attempt"] else "re-sampled differently (another trajectory)"
        lines.append(f"{r['task']:>4} {r['index']:>5}  {1000 * r['mean']:10.2f} / {1000 * r['last']:6.2f}  "
                     f"{1000 * r['motion']:11.1f}  {r['base_frame0_mm_s']:10.2f} / {r['candidate_frame0_mm_s']:.2f}"
                     f"  {note}")  # fmt: skip
    return "\n".join(lines)
