# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Another model or mode choosing among a finished oracle run's candidates, scored by its simulations.

An oracle run (``bagdyn plan``, the default) simulated every candidate of every start, and its
candidates follow from the seed alone. So how well another bundle, or another rollout mode, would
have planned those starts needs no simulation: redraw each start's scene and candidates, predict
them with the new model, take the one it predicts nearest the goal and read that candidate's
simulated cost from the run. Seconds a start instead of minutes, on exactly the same starts and
candidates, against the same random draw. The goal shapes are simulated once (the run's per-start
arrays hold them, but are not committed) and kept in ``goals.npz`` beside the run.

The redrawn candidates are checked against the run's record of its chosen one: when the sampling
code has changed since the run, rescoring refuses rather than scoring other actions.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np

from bag_dynamics_training.atomic import staged, write_json, write_text
from bag_dynamics_training.errors import ConfigError
from bag_dynamics_training.planning.actions import draw_start
from bag_dynamics_training.planning.experiment import Experiment, PlanningConfig, beats, ranked_choice
from bag_dynamics_training.planning.planner import PlanningError
from bag_dynamics_training.sim.episode import SimSettings

GOALS = "goals.npz"


def _same_record(a: Any, b: Any) -> bool:
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same_record(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(_same_record(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float | int) and isinstance(b, float | int):
        return bool(np.isclose(a, b, rtol=1e-9, atol=1e-12))
    return a == b


class Rescoring:
    """Re-plan the starts of the oracle run in ``folder`` with ``bundle`` in ``mode``."""

    def __init__(self, folder: Path | str, bundle: Path | str, mode: str, settings: SimSettings | None = None) -> None:
        self.folder = Path(folder)
        try:
            saved = json.loads((self.folder / "config.json").read_text())
            self.config = PlanningConfig(**{**saved["config"], "mode": mode})
        except (OSError, ValueError, KeyError, TypeError) as error:
            raise ConfigError(f"{self.folder}/config.json: not a planning run's settings ({error})") from None
        if not self.config.oracle:
            raise ConfigError(f"{self.folder}: run without the oracle, so only two candidates per start were "
                              "simulated; rescoring needs every candidate's simulated cost")  # fmt: skip
        self.run_bundle = saved.get("bundle", "?")
        # The run's closed loop is not rescored: it needs the simulator at every replan.
        self.experiment = Experiment(bundle, dataclasses.replace(self.config, replan_every=0), self.folder, settings)

    def rows(self) -> list[dict[str, Any]]:
        rows = []
        for index in range(self.config.starts):
            path = self.folder / "starts" / f"{index:03d}.json"
            if not path.is_file():
                raise ConfigError(f"{path}: start {index} of the run is not done; finish the run first")
            rows.append(json.loads(path.read_text()))
        return rows

    def goals(self) -> dict[int, np.ndarray]:
        """The goal keypoints simulated so far, per start index (``goals.npz``)."""
        path = self.folder / GOALS
        return {int(k): v for k, v in np.load(path).items()} if path.is_file() else {}

    def _save_goals(self, goals: dict[int, np.ndarray]) -> None:
        with staged(self.folder / GOALS) as tmp, tmp.open("wb") as f:
            np.savez_compressed(f, **{str(k): v for k, v in sorted(goals.items())})

    def one(self, row: dict[str, Any], goals: dict[int, np.ndarray]) -> dict[str, Any]:
        """Re-plan start ``row``; its goal is simulated (and kept in ``goals.npz``) if it is not there."""
        c, family = self.config, self.experiment.family
        drawn = draw_start(family, row["seed"], c.candidates)
        if not _same_record(family.record(drawn.candidates[row["chosen"]]), row["chosen_push"]):
            raise PlanningError(f"start {row['index']}: the redrawn candidate {row['chosen']} is not the run's "
                                "(sampling changed since the run): rescoring would score other actions")  # fmt: skip
        if row["index"] not in goals:
            if not _same_record(family.record(drawn.goal_action), row["goal_push"]):
                raise PlanningError(f"start {row['index']}: the redrawn goal action is not the run's "
                                    "(sampling changed since the run): its goal would be another shape")  # fmt: skip
            simulated = family.execute(drawn.scene, drawn.goal_action)
            goals[row["index"]] = self.experiment.keypoints_of(simulated)[-1]
            self._save_goals(goals)  # kept at once: a killed rescoring does not simulate it again
        scene = drawn.scene
        trajectories = np.stack([a.positions(c.steps) for a in drawn.candidates])
        plan = self.experiment.planner.plan(scene.state, trajectories, scene.radius, c.steps, goals[row["index"]])
        costs = np.asarray(row["simulated_costs_m"], np.float64)
        rank, rho = ranked_choice(plan.costs, costs, plan.best)
        chosen, random = float(costs[plan.best]), float(costs[row["random"]])
        return {
            "index": row["index"],
            "chosen": plan.best,
            "run_chosen": row["chosen"],
            "random": row["random"],
            "simulated_cost_m": {
                "chosen": chosen,
                "run chosen": row["simulated_cost_m"]["chosen"],
                "random": random,
                "best candidate": row["oracle_cost_m"],
            },
            "chosen_beats_random": beats(chosen, random),
            "regret_m": chosen - row["oracle_cost_m"],
            "random_regret_m": random - row["oracle_cost_m"],
            "chosen_rank": rank,
            "spearman": rho,
            "predicted_costs_m": plan.costs.tolist(),  # every candidate's, as the run's rows have them
            "planning_s": plan.seconds,
        }

    def run(self, out: Path | str, progress: bool = True) -> dict[str, Any]:
        from tqdm import tqdm

        scored = [r for r in self.rows() if "failed" not in r]
        if not scored:
            raise PlanningError(f"{self.folder}: no start of the run was scored")
        goals = self.goals()
        done = [self.one(r, goals) for r in tqdm(scored, desc="starts", unit="start", disable=not progress)]
        results = {
            "folder": str(self.folder),
            "run_bundle": self.run_bundle,
            "run_mode": json.loads((self.folder / "config.json").read_text())["config"]["mode"],
            "bundle": str(self.experiment.bundle.path),
            "mode": self.config.mode,
            "starts": len(done),
            "chosen_beats_random": sum(r["chosen_beats_random"] for r in done),
            "random_is_chosen": sum(r["chosen"] == r["random"] for r in done),
            "same_choice_as_run": sum(r["chosen"] == r["run_chosen"] for r in done),
            "mean_simulated_cost_m": {
                k: float(np.nanmean([r["simulated_cost_m"][k] for r in done])) for k in done[0]["simulated_cost_m"]
            },
            "mean_regret_m": float(np.nanmean([r["regret_m"] for r in done])),
            "mean_random_regret_m": float(np.nanmean([r["random_regret_m"] for r in done])),
            "median_chosen_rank": float(np.median([r["chosen_rank"] for r in done])),
            "mean_spearman_per_start": float(np.nanmean([r["spearman"] for r in done])),
            "rows": done,
        }
        out = Path(out)
        write_json(out / "rescore.json", results)
        write_text(out / "rescore.md", markdown(results))
        return results


def markdown(results: dict[str, Any]) -> str:
    n, m = results["starts"], results["mean_simulated_cost_m"]
    lines = [
        f"# Rescoring `{results['folder']}` with `{results['bundle']}`, mode {results['mode']}",
        "",
        f"The run's candidates (planned with `{results['run_bundle']}`, mode {results['run_mode']}), chosen again by "
        "this model and scored by the run's simulation of every candidate (no simulation here).",
        "",
        f"**The chosen action beats the run's random candidate on {results['chosen_beats_random']}/{n} starts** (a "
        f"tie, the random draw being the chosen candidate itself, on {results['random_is_chosen']}); the same "
        f"choice as the run's on {results['same_choice_as_run']}/{n}. Mean simulated cost: chosen "
        f"{m['chosen'] * 1000:.1f} mm, the run's chosen {m['run chosen'] * 1000:.1f} mm, random "
        f"{m['random'] * 1000:.1f} mm, best candidate {m['best candidate'] * 1000:.1f} mm; regret "
        f"{results['mean_regret_m'] * 1000:.1f} mm against the random candidate's "
        f"{results['mean_random_regret_m'] * 1000:.1f} mm; median rank {results['median_chosen_rank']:.0f}; "
        f"Spearman within a start {results['mean_spearman_per_start']:.2f}.",
        "",
        "| start | chosen | run's chosen | chosen (mm) | run's chosen (mm) | random (mm) | best (mm) | rank "
        "| beats random | Spearman |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results["rows"]:
        s = r["simulated_cost_m"]
        verdict = "tie" if r["chosen"] == r["random"] else ("yes" if r["chosen_beats_random"] else "no")
        lines.append(f"| {r['index']} | {r['chosen']} | {r['run_chosen']} | {s['chosen'] * 1000:.1f} | "
                     f"{s['run chosen'] * 1000:.1f} | {s['random'] * 1000:.1f} | {s['best candidate'] * 1000:.1f} | "
                     f"{r['chosen_rank']} | {verdict} | {r['spearman']:.2f} |")  # fmt: skip
    return "\n".join(lines) + "\n"
