# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""The model-predictive example: plan an action with the model, execute it in MuJoCo.

The bundle's task says what is planned (planning/actions.py): a push of the
sphere effector (pushing tasks) or an opening by the left handle (opening
tasks: direction and distance of the pull). For each of ``starts`` seeded
start scenes, at rest as the simulator sets them up:

1. the goal: the bag's keypoint shape after a hidden action (sampled the way
   the dataset's are, simulated), so every goal is physically reachable;
2. ``candidates`` actions sampled the same way; the bundle predicts each one's
   rollout in one batch, and the one whose predicted final keypoints lie
   nearest the goal shape (mean distance) is chosen;
3. the chosen push and one candidate drawn at random are executed in the
   simulator, and their simulated final shapes scored against the goal; with
   the oracle (the default), every candidate is, so the best one is known;
4. with ``cem_iterations`` (I > 0) the cross-entropy method searches from the
   N candidates for I iterations (N x I predicted rollouts), and random
   shooting gets the same model calls (the best predicted of N x I aimed
   pushes, the N candidates first); both chosen pushes are executed too, and
   compared with each other and with the best of the N candidates.

Reported per start and in sum: the simulated cost of the chosen and the
random push (and of doing nothing), whether the chosen one beat the random
one, the chosen rollout's prediction error against its simulation, and the
planning time; with the oracle also the best candidate's cost, the median
candidate's, the chosen one's rank among the candidates by simulated cost,
the regret (chosen minus best, and random minus best), and the Spearman rank
correlation between predicted and simulated costs, per start and over all
candidates: the number a planner lives on. Every start's result is written when it is done (temp file,
then rename), so a killed run resumes where it stopped; results depend only
on the seed.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bag_dynamics_training.atomic import write_json
from bag_dynamics_training.bags.convert import episode_frames
from bag_dynamics_training.claims import claimed, owner
from bag_dynamics_training.errors import ConfigError
from bag_dynamics_training.model.bundle import PREDICTOR_FILE, load_bundle
from bag_dynamics_training.model.predictor import MODES
from bag_dynamics_training.planning.actions import StartScene, draw_start, family_of
from bag_dynamics_training.planning.bag import write_start_bag
from bag_dynamics_training.planning.cem import CemConfig, plan_cem
from bag_dynamics_training.planning.closed_loop import closed_lines, run_closed_loop, summarize_closed
from bag_dynamics_training.planning.planner import Planner, PlanningError, shape_cost
from bag_dynamics_training.scene import SceneState
from bag_dynamics_training.sim.episode import PhysicsError, SimSettings, Simulator
from bag_dynamics_training.sim.live import LiveWorld
from bag_dynamics_training.tasks import FRAMES_PER_TRAJECTORY, TASKS

POLL_S = 5.0  # s between looks at starts another process has claimed
RESULTS = "results.json"
REPORT = "report.md"
FIGURE = "plans.png"


@dataclass(frozen=True)
class PlanningConfig:
    starts: int = 10
    candidates: int = 32
    steps: int = FRAMES_PER_TRAJECTORY - 1
    mode: str = "mixed-horizon"
    seed: int = 0
    oracle: bool = True  # simulate every candidate, not only the chosen and the random one
    cem_iterations: int = 0  # > 0: also plan by CEM, against random shooting at the same model calls
    replan_every: int = 0  # > 0: also run each start in a closed loop, replanning every this many frames

    def __post_init__(self) -> None:
        if self.cem_iterations < 0 or self.cem_iterations == 1:
            raise ConfigError(f"cem_iterations must be 0 (none) or >= 2, got {self.cem_iterations}")
        if self.starts < 1:
            raise ConfigError(f"starts must be >= 1, got {self.starts}")
        if self.candidates < 2:
            raise ConfigError(f"candidates must be >= 2 (the chosen and a random one), got {self.candidates}")
        if not 1 <= self.steps <= FRAMES_PER_TRAJECTORY - 1:
            raise ConfigError(f"steps must be 1 .. {FRAMES_PER_TRAJECTORY - 1}, got {self.steps}")
        if not 0 <= self.replan_every < self.steps:
            raise ConfigError(f"replan_every must be 0 (open loop only) or 1 .. {self.steps - 1} frames, "
                              f"got {self.replan_every}")  # fmt: skip
        if self.mode not in MODES:
            raise ConfigError(f"mode must be one of {', '.join(MODES)}, got {self.mode!r}")


class Experiment:
    def __init__(
        self, bundle_path: Path | str, config: PlanningConfig, out: Path | str, settings: SimSettings | None = None
    ) -> None:
        self.bundle = load_bundle(bundle_path)
        self.task = TASKS[self.bundle.task_index]
        self.config = config
        self.out = Path(out)
        # The dataset's simulator settings unless told (tests use a coarse mesh); frames: the horizon.
        self.sim = Simulator(dataclasses.replace(settings or SimSettings(), frames=config.steps + 1))
        difference = self.sim.mesh.spec.difference(self.bundle.spec)
        if difference:
            raise PlanningError(f"{bundle_path}: its keypoint spec is not the simulator's ({difference})")
        try:
            self.family = family_of(self.task, self.sim, self.bundle.spec)
        except PlanningError as error:
            raise PlanningError(f"{bundle_path}: {error}") from None
        self.planner = Planner(self.bundle, config.mode)
        self._warm = False
        self._world: LiveWorld | None = None  # the closed loop's, made when first needed

    def keypoints_of(self, trajectory: Any) -> np.ndarray:
        """The bag's keypoints (frames, K, 3) of a simulated trajectory, as the bundle's spec picks them."""
        return episode_frames(self.task, trajectory, self.bundle.spec).keypoints

    def one(self, index: int) -> dict[str, Any]:
        """Plan, execute and score start ``index``; its arrays go to ``starts/<index>.npz``."""
        c = self.config
        seed = c.seed * 100_000 + index
        family = self.family
        drawn = draw_start(family, seed, c.candidates)
        scene, goal_action, actions, rng = drawn.scene, drawn.goal_action, drawn.candidates, drawn.rng
        frame, state = scene.frame, scene.state
        goal = self.keypoints_of(family.execute(scene, goal_action))[-1]
        trajectories = np.stack([p.positions(c.steps) for p in actions])
        if not self._warm:
            self.planner.warm_up(state, trajectories, scene.radius)
            self._warm = True
        plan = self.planner.plan(state, trajectories, scene.radius, c.steps, goal)
        random_index = int(rng.integers(c.candidates))
        executed = range(c.candidates) if c.oracle else sorted({plan.best, random_index})
        # A candidate the simulator cannot run (a sphere thrown out, the bag through the table) is that
        # candidate's failure, not the start's: its keypoints are nan, its cost nan, and it beats nothing.
        outcomes = {i: self._run(scene, actions[i]) for i in executed}
        runs = {i: keypoints for i, (keypoints, _) in outcomes.items()}
        failures = {i: reason for i, (_, reason) in outcomes.items() if reason is not None}
        simulated = {"chosen": runs[plan.best], "random": runs[random_index]}
        chosen_sim = simulated["chosen"]
        cost = {name: float(shape_cost(kp[-1][None], goal)[0]) for name, kp in simulated.items()}
        cost["no push"] = float(shape_cost(frame.keypoints[0][None], goal)[0])  # doing nothing, any action's key
        prediction_error = float(np.linalg.norm(plan.keypoints[plan.best] - chosen_sim[1:], axis=-1).mean())
        np.savez_compressed(
            self.out / "starts" / f"{index:03d}.npz", start=frame.keypoints[0], goal=goal,
            predicted=plan.keypoints[plan.best], simulated_chosen=chosen_sim, simulated_random=simulated["random"],
            chosen_path=trajectories[plan.best], random_path=trajectories[random_index],
            controlled_radius=scene.radius,
        )  # fmt: skip
        oracle: dict[str, Any] = {}
        if c.oracle:
            costs = np.array([float(shape_cost(runs[i][-1][None], goal)[0]) for i in range(c.candidates)])
            ran = np.isfinite(costs)
            if not ran.any():
                raise PhysicsError(f"no candidate could be simulated (the first: {next(iter(failures.values()))})")
            best = float(costs[ran].min())
            rank, rho = ranked_choice(plan.costs, costs, plan.best)
            oracle = {
                "simulated_costs_m": costs.tolist(),
                "predicted_costs_m": plan.costs.tolist(),
                "oracle_index": int(np.argmin(np.where(ran, costs, np.inf))),
                "oracle_cost_m": best,
                "median_candidate_cost_m": float(np.median(costs[ran])),
                "chosen_rank": rank,
                "regret_m": cost["chosen"] - best,
                "random_regret_m": cost["random"] - best,
                "spearman": rho,
            }
        if c.cem_iterations:
            oracle |= self._cem(scene, state, actions, goal, rng, cost, oracle.get("oracle_cost_m"))
        return {
            **oracle,
            "index": index,
            "seed": seed,
            "chosen": plan.best,
            "random": random_index,
            "predicted_cost_chosen_m": float(plan.costs[plan.best]),
            "predicted_cost_random_m": float(plan.costs[random_index]),
            "simulated_cost_m": cost,
            "chosen_beats_random": beats(cost["chosen"], cost["random"]),
            "chosen_beats_no_push": beats(cost["chosen"], cost["no push"]),
            "failed_candidates": {str(i): why for i, why in failures.items()},
            "prediction_error_m": prediction_error,
            "planning_s": plan.seconds,
            "action": family.noun,
            "goal_push": family.record(goal_action),
            "chosen_push": family.record(actions[plan.best]),
        }

    def closed(self, row: dict[str, Any]) -> dict[str, Any]:
        """Run open-loop start ``row`` in a closed loop (planning/closed_loop.py); arrays to
        ``starts/<index>.closed.npz``."""
        c, family, index = self.config, self.family, row["index"]
        drawn = draw_start(family, row["seed"], c.candidates)  # the open loop's scene and candidates
        scene, actions = drawn.scene, drawn.candidates
        goal = np.load(self.out / "starts" / f"{index:03d}.npz")["goal"]
        if self._world is None:
            self._world = LiveWorld(self.task, self.sim.settings, row["seed"])
        else:
            self._world.reset(row["seed"])
        if not np.allclose(self._world.frame.keypoints, scene.frame.keypoints[0], atol=1e-5):
            raise PlanningError(f"start {index}: the live world's scene of seed {row['seed']} is not the planned one")
        rng = np.random.default_rng([row["seed"], 2])
        try:
            closed, keypoints, path = run_closed_loop(self._world, family, self.planner, scene,
                                                      actions[row["chosen"]], goal, c.steps, c.replan_every,
                                                      c.candidates, rng)  # fmt: skip
        except PhysicsError as error:
            return {"replan_every": c.replan_every, "failed": str(error)}
        np.savez_compressed(self.out / "starts" / f"{index:03d}.closed.npz", keypoints=keypoints, path=path)
        return closed

    def _cem(
        self,
        scene: StartScene,
        state: SceneState,
        actions: list[Any],
        goal: np.ndarray,
        rng: np.random.Generator,
        cost: dict[str, float],
        best: float | None,
    ) -> dict[str, Any]:
        """CEM from the candidates, and random shooting at its model calls; both executed."""
        c, family = self.config, self.family
        config = CemConfig(population=c.candidates, elites=max(1, c.candidates // 5), iterations=c.cem_iterations,
                           min_std=family.min_std, seed=int(rng.integers(2**31)))  # fmt: skip
        started = time.perf_counter()
        result = plan_cem(
            self.planner, state, np.stack([family.parameters(p) for p in actions]),
            lambda population: np.stack([family.of(scene, p).positions(c.steps) for p in population]),
            scene.radius, c.steps, goal, config, family.project(scene),
        )  # fmt: skip
        cem_action = family.of(scene, result.best)
        cem_seconds = time.perf_counter() - started
        more = actions + family.sample(scene, rng, result.calls - len(actions))
        shot = self.planner.plan(state, np.stack([p.positions(c.steps) for p in more]), scene.radius, c.steps, goal)
        simulated = {name: self._simulated_cost(scene, push, goal)
                     for name, push in (("cem", cem_action), ("shooting", more[shot.best]))}  # fmt: skip
        row = {
            "cem": {
                "calls": result.calls, "predicted_cost_m": result.cost, "simulated_cost_m": simulated["cem"],
                "best_per_iteration_m": result.best_per_iteration, "planning_s": cem_seconds,
                "push": family.record(cem_action),
            },
            "shooting_equal_calls": {
                "calls": len(more), "predicted_cost_m": float(shot.costs[shot.best]),
                "simulated_cost_m": simulated["shooting"], "planning_s": shot.seconds,
                "push": family.record(more[shot.best]),
            },
            # A push the simulator could not run (nan) beats nothing.
            "cem_beats_shooting": bool(simulated["cem"] < simulated["shooting"]),
            "cem_beats_random": bool(simulated["cem"] < cost["random"]),
        }  # fmt: skip
        if best is not None:
            row["cem"]["regret_m"] = simulated["cem"] - best
            row["shooting_equal_calls"]["regret_m"] = simulated["shooting"] - best
        return row

    def _run(self, scene: StartScene, action: Any) -> tuple[np.ndarray, str | None]:
        """An action's simulated keypoints (frames, K, 3) and None; all nan and the simulator's reason
        when it cannot run it."""
        try:
            return self.keypoints_of(self.family.execute(scene, action)), None
        except PhysicsError as error:
            nan = np.full((self.config.steps + 1, self.bundle.spec.num_keypoints, 3), np.nan, np.float32)
            return nan, str(error)

    def _simulated_cost(self, scene: StartScene, action: Any, goal: np.ndarray) -> float:
        """The simulated final shape's cost of one action; nan when the simulator cannot run it."""
        final = self._run(scene, action)[0][-1]  # nan keypoints give a nan cost
        return float(shape_cost(final[None], goal)[0])

    def _path(self, index: int) -> Path:
        return self.out / "starts" / f"{index:03d}.json"

    def _done(self, index: int) -> bool:
        """Start ``index`` planned (and run in a closed loop, when one is asked for)."""
        path = self._path(index)
        if not path.is_file():
            return False
        row = json.loads(path.read_text())
        wanted = self.config.replan_every
        return not wanted or "failed" in row or row.get("closed_loop", {}).get("replan_every") == wanted

    def _work(self, index: int) -> None:
        """Plan start ``index`` and, when asked, run it in a closed loop; each part written when done."""
        path = self._path(index)
        if not path.is_file():
            started = time.perf_counter()
            try:
                row = self.one(index)
            except PhysicsError as error:  # a failed simulation is a result too, not a crash
                row = {"index": index, "failed": str(error)}
            row["wall_s"], row["planned_by"] = time.perf_counter() - started, owner()
            write_json(path, row)
            if "failed" not in row:
                plot_start(self.out, row)
                self.write_bag(row)
        row = json.loads(path.read_text())
        if not self._done(index):
            started = time.perf_counter()
            row["closed_loop"] = self.closed(row)
            row["closed_loop"]["wall_s"], row["closed_loop"]["planned_by"] = time.perf_counter() - started, owner()
            write_json(path, row)
            plot_start(self.out, row)
            self.write_bag(row)

    def write_bag(self, row: dict[str, Any]) -> Path:
        """``starts/<index>_bag/``: the start as an MCAP bag for Foxglove (planning/bag.py), from its arrays."""
        starts = self.out / "starts"
        data = np.load(starts / f"{row['index']:03d}.npz")
        closed_path = starts / f"{row['index']:03d}.closed.npz"
        closed = None
        if "simulated_cost_m" in row.get("closed_loop", {}):
            if not closed_path.is_file():
                raise PlanningError(f"{closed_path}: start {row['index']} ran in a closed loop; its arrays are gone")
            closed = np.load(closed_path)
        return write_start_bag(
            starts / f"{row['index']:03d}_bag",
            data,
            closed,
            float(data["controlled_radius"]),
            json.dumps({"index": row["index"], "seed": row["seed"], "task": self.task.index}),
        )

    def run(self, progress: bool = True, success_m: float | None = None) -> dict[str, Any]:
        """Plan every start not done yet, then report; ``success_m``: the report's success distance
        (the action's default unless given; it changes the report, not the run)."""
        from tqdm import tqdm

        if success_m is not None and not (math.isfinite(success_m) and success_m > 0):
            raise ConfigError(f"the success distance must be > 0 m, got {success_m}")
        (self.out / "starts").mkdir(parents=True, exist_ok=True)
        settings = self.out / "config.json"
        # The model by content, not path: a bundle retrained in place must not extend another's report.
        digest = self.bundle.manifest["files"][PREDICTOR_FILE]
        saved = {"config": asdict(self.config), "bundle": str(self.bundle.path), "predictor_sha256": digest}
        if settings.is_file():
            before = json.loads(settings.read_text())
            if _open_loop(before["config"]) != _open_loop(saved["config"]):
                raise ConfigError(f"{settings}: this folder holds a run with other settings; use another --out")
            if before.get("predictor_sha256", digest) != digest:  # folders made before the digest: by path only
                raise ConfigError(f"{settings}: this folder's starts were planned with another model (predictor "
                                  f"sha256 {before['predictor_sha256'][:12]}..., {self.bundle.path}'s is "
                                  f"{digest[:12]}...); use another --out")  # fmt: skip
        write_json(settings, saved)
        # Starts are claimed (claims.py): several processes may share one folder, each start done once.
        todo = [i for i in range(self.config.starts) if not self._done(i)]
        with tqdm(total=self.config.starts, initial=self.config.starts - len(todo), desc="starts", unit="start",
                  disable=not progress) as bar:  # fmt: skip
            while todo:
                for index in list(todo):
                    with claimed(self._path(index).with_suffix(".claim")) as mine:
                        if mine and not self._done(index):  # done by another since the last look
                            self._work(index)
                    if self._done(index):
                        todo.remove(index)
                        bar.update()
                if todo:  # the rest is claimed by other processes: wait for them
                    time.sleep(POLL_S)
        rows = [json.loads(self._path(i).read_text()) for i in range(self.config.starts)]
        success = self.family.success_m if success_m is None else success_m
        results = summarize(rows, self.config, self.bundle.path, success)
        results["predictor_sha256"] = digest
        write_json(self.out / RESULTS, results)
        (self.out / REPORT).write_text(markdown(results))
        plot(self.out, [r for r in rows if "failed" not in r])
        return results


def _open_loop(config: dict[str, Any]) -> dict[str, Any]:
    """A saved config without the closed loop's settings: a closed loop is added to an open-loop folder."""
    return {k: v for k, v in config.items() if k != "replan_every"}


def beats(cost: float, other: float) -> bool:
    """``cost`` is lower than ``other``; a simulation that failed (nan) beats nothing and loses to any that ran."""
    return bool(math.isfinite(cost) and (cost < other or math.isnan(other)))


def share_beaten(cost: float, others: Any) -> float:
    """The share of ``others`` (simulated costs) that ``cost`` beats, as :func:`beats` counts."""
    others = np.asarray(others, np.float64)
    return float(np.mean([beats(cost, o) for o in others])) if len(others) else float("nan")


def _shooting_beats_random(row: dict[str, Any]) -> bool:
    return beats(row["shooting_equal_calls"]["simulated_cost_m"], row["simulated_cost_m"]["random"])


def _share_of_others(row: dict[str, Any]) -> float:
    """The share of a start's other candidates that its chosen one beats."""
    costs = np.asarray(row["simulated_costs_m"], np.float64)
    return share_beaten(costs[row["chosen"]], np.delete(costs, row["chosen"]))


def ranked_choice(predicted: np.ndarray, simulated: np.ndarray, chosen: int) -> tuple[int, float]:
    """The chosen candidate's rank by simulated cost (1: the best; ties take the better rank; a candidate
    that failed, nan, ranks below every one that ran) and the Spearman correlation of predicted and
    simulated costs over the candidates that ran."""
    simulated = np.asarray(simulated, np.float64)
    ran = np.isfinite(simulated)
    ranked = np.where(ran, simulated, np.inf)
    return int((ranked < ranked[chosen]).sum()) + 1, spearman(np.asarray(predicted)[ran], simulated[ran])


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman's rank correlation of two samples (ties take their mean rank); nan when either is constant."""

    def ranks(x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, np.float64)
        order = np.argsort(x, kind="stable")
        r = np.empty(len(x))
        r[order] = np.arange(len(x), dtype=np.float64)
        for value in np.unique(x):  # ties: the mean of their ranks
            tied = x == value
            r[tied] = r[tied].mean()
        return r

    ra, rb = ranks(a), ranks(b)
    if ra.std() == 0 or rb.std() == 0:
        return float("nan")
    return float(np.corrcoef(ra, rb)[0, 1])


def _about_median(rows: list[dict[str, Any]], key: str) -> np.ndarray:
    """Every start's costs of the candidates that ran minus their median, concatenated: costs
    comparable across starts."""
    chunks = []
    for r in rows:
        ran = np.isfinite(r["simulated_costs_m"])
        values = np.asarray(r[key], np.float64)[ran]
        chunks.append(values - np.median(values))
    return np.concatenate(chunks)


def summarize(rows: list[dict[str, Any]], config: PlanningConfig, bundle: Path, success_m: float) -> dict[str, Any]:
    done = [r for r in rows if "failed" not in r]
    results: dict[str, Any] = {
        "action": next((r["action"] for r in done if "action" in r), "push"),
        "config": asdict(config),
        "bundle": str(bundle),
        "starts": len(rows),
        "failed": [r for r in rows if "failed" in r],
        "chosen_beats_random": sum(r["chosen_beats_random"] for r in done),
        # The random draw may pick the chosen candidate itself (1 in N): a tie, neither a win nor a loss.
        "random_is_chosen": sum(r["chosen"] == r["random"] for r in done),
        "chosen_beats_no_push": sum(r["chosen_beats_no_push"] for r in done),
        "rows": rows,
    }
    if done:
        # Means over the starts whose push ran; the pushes the simulator could not run are counted.
        results["mean_simulated_cost_m"] = {
            k: _nanmean([r["simulated_cost_m"][k] for r in done]) for k in ("chosen", "random", "no push")
        }
        results["simulation_failed"] = {
            k: int(sum(math.isnan(r["simulated_cost_m"][k]) for r in done)) for k in ("chosen", "random")
        }
        results["failed_candidates"] = int(sum(len(r.get("failed_candidates", {})) for r in done))
        results["mean_prediction_error_m"] = _nanmean([r["prediction_error_m"] for r in done])
        results["median_planning_s"] = float(np.median([r["planning_s"] for r in done]))
        results["success_m"] = success_m
        results["success"] = _successes(done, success_m)
        closed = summarize_closed(done, success_m)
        if closed:
            results["closed_loop"] = closed
    searched = [r for r in done if "cem" in r]
    if searched:
        results["cem"] = {
            "starts": len(searched),
            "calls": searched[0]["cem"]["calls"],
            "cem_beats_shooting": sum(r["cem_beats_shooting"] for r in searched),
            "cem_beats_random": sum(r["cem_beats_random"] for r in searched),
            "mean_simulated_cost_m": {
                k: float(np.nanmean([r[k]["simulated_cost_m"] for r in searched]))
                for k in ("cem", "shooting_equal_calls")
            },
            "shooting_beats_random": sum(_shooting_beats_random(r) for r in searched),
            "physics_failures": int(sum(np.isnan(r["cem"]["simulated_cost_m"]) for r in searched)),
            "median_planning_s": float(np.median([r["cem"]["planning_s"] for r in searched])),
        }
        if all("oracle_cost_m" in r for r in searched):  # against the best of the candidates (can be < 0)
            results["cem"]["mean_regret_m"] = {
                k: _nanmean([r[k]["simulated_cost_m"] - r["oracle_cost_m"] for r in searched])
                for k in ("cem", "shooting_equal_calls")
            }
    judged = [r for r in done if "oracle_cost_m" in r]
    if judged:
        results["oracle"] = {
            "starts": len(judged),
            "mean_oracle_cost_m": float(np.mean([r["oracle_cost_m"] for r in judged])),
            "mean_median_candidate_cost_m": float(np.mean([r["median_candidate_cost_m"] for r in judged])),
            "mean_regret_m": _nanmean([r["regret_m"] for r in judged]),
            "mean_random_regret_m": _nanmean([r["random_regret_m"] for r in judged]),
            "median_chosen_rank": float(np.median([r["chosen_rank"] for r in judged])),
            "mean_spearman_per_start": float(np.nanmean([r["spearman"] for r in judged])),
            # Over all candidates of all starts, each start's costs taken relative to its own median.
            "spearman_all": spearman(
                _about_median(judged, "predicted_costs_m"), _about_median(judged, "simulated_costs_m")
            ),
            # The chance that the chosen candidate beats a random other one, per start (the report's single
            # draw is one sample of it): the mean share of the other candidates it beats.
            "mean_share_beaten": float(np.mean([_share_of_others(r) for r in judged])),
        }
        if all("cem" in r for r in judged):  # CEM's push is none of the candidates: against all of them
            results["oracle"]["cem_mean_share_beaten"] = float(np.mean(
                [share_beaten(r["cem"]["simulated_cost_m"], r["simulated_costs_m"]) for r in judged]))  # fmt: skip
    return results


def _nanmean(values: list[float]) -> float:
    """The mean of the finite values; nan when there is none."""
    finite = [v for v in values if math.isfinite(v)]
    return float(np.mean(finite)) if finite else float("nan")


def _successes(done: list[dict[str, Any]], success_m: float) -> dict[str, int]:
    """Starts whose simulated final shape lies within ``success_m`` of the goal, per planner."""
    costs: dict[str, list[float]] = {
        k: [r["simulated_cost_m"][k] for r in done] for k in ("chosen", "random", "no push")
    }
    if all("oracle_cost_m" in r for r in done):
        costs["best candidate"] = [r["oracle_cost_m"] for r in done]
    if all("cem" in r for r in done):
        costs["cem"] = [r["cem"]["simulated_cost_m"] for r in done]
        costs["shooting_equal_calls"] = [r["shooting_equal_calls"]["simulated_cost_m"] for r in done]
    return {k: int(sum(c <= success_m for c in v)) for k, v in costs.items()}  # nan (a failed simulation) fails


def markdown(results: dict[str, Any]) -> str:
    c = results["config"]
    done = [r for r in results["rows"] if "failed" not in r]
    noun = results.get("action", "push")
    plural = noun + ("es" if noun.endswith("sh") else "s")
    lines = [
        f"# Planning {'an' if noun[0] in 'aeiou' else 'a'} {noun} with the model, executed in MuJoCo",
        "",
        f"Bundle `{results['bundle']}`{_digest(results)}, mode {c['mode']}, {c['candidates']} candidate {plural} "
        f"x {c['steps']} steps per start, {results['starts']} seeded start scenes (seed {c['seed']}). Cost: mean "
        f"distance (mm) of the bag's final keypoints to the goal shape (the shape a hidden {noun} gives), in the "
        "simulator.",
        "",
        f"**The chosen {noun} beats a random candidate on {results['chosen_beats_random']}/{len(done)} starts** "
        f"(on {results['random_is_chosen']} other(s) the random draw was the chosen candidate itself: a tie) "
        f"and doing nothing on {results['chosen_beats_no_push']}/{len(done)}; "
        f"median planning time {results['median_planning_s']:.2f} s "
        f"({c['candidates'] * c['steps'] / results['median_planning_s']:,.0f} scene-steps/s)."
        if done
        else "No start finished.",
        "",
    ]
    if results.get("failed_candidates"):
        failed = results["simulation_failed"]
        lines += [f"The simulator could not run {results['failed_candidates']} of the candidates (a sphere thrown "
                  f"out of the scene, the bag through the table): each counts as a failure of that {noun}, which "
                  f"beats nothing and loses to any that ran, and the means leave it out; the chosen {noun} failed "
                  f"on {failed['chosen']} start(s), the random one on {failed['random']}.", ""]  # fmt: skip
    if done:
        names = {"chosen": "chosen", "random": "random", "no push": "nothing", "best candidate": "best candidate",
                 "cem": "CEM", "shooting_equal_calls": "shooting at CEM's calls"}  # fmt: skip
        counts = ", ".join(f"{names[k]} {n}/{len(done)}" for k, n in results["success"].items())
        lines += [f"Success (the simulated final shape within {results['success_m'] * 1000:g} mm of the goal): "
                  f"{counts}.", ""]  # fmt: skip
    oracle = results.get("oracle")
    if oracle:
        lines += [
            f"With every candidate simulated ({oracle['starts']} starts): best candidate "
            f"{oracle['mean_oracle_cost_m'] * 1000:.1f} mm, median candidate "
            f"{oracle['mean_median_candidate_cost_m'] * 1000:.1f} mm on average; regret (simulated cost minus the "
            f"best candidate's) of the chosen {noun} {oracle['mean_regret_m'] * 1000:.1f} mm, of the random one "
            f"{oracle['mean_random_regret_m'] * 1000:.1f} mm; the chosen {noun}'s median rank "
            f"{oracle['median_chosen_rank']:.0f} of {c['candidates']}. Spearman rank correlation of predicted "
            f"and simulated costs: {oracle['mean_spearman_per_start']:.2f} within a start (mean), "
            f"{oracle['spearman_all']:.2f} over all candidates (each start about its median).",
            "",
        ]
        if "mean_share_beaten" in oracle:
            lines += [f"The chance that the chosen {noun} beats a random other candidate (the share of a start's "
                      f"other candidates it beats, mean over starts; the random draw above is one sample of it per "
                      f"start): {100 * oracle['mean_share_beaten']:.0f}%"
                      + (f"; CEM's {noun}, against all {c['candidates']} candidates: "
                         f"{100 * oracle['cem_mean_share_beaten']:.0f}%." if "cem_mean_share_beaten" in oracle
                         else "."), ""]  # fmt: skip
    cem = results.get("cem")
    if cem:
        m = cem["mean_simulated_cost_m"]
        lines += [
            f"The cross-entropy method ({c['cem_iterations']} iterations of {c['candidates']}: {cem['calls']} "
            f"predicted rollouts) against random shooting at the same {cem['calls']} rollouts: CEM's {noun} is "
            f"better in the simulator on {cem['cem_beats_shooting']}/{cem['starts']} starts, better than the "
            f"random candidate on {cem['cem_beats_random']}/{cem['starts']}; mean simulated cost CEM "
            f"{m['cem'] * 1000:.1f} mm, shooting {m['shooting_equal_calls'] * 1000:.1f} mm; CEM's median planning "
            f"time {cem['median_planning_s']:.2f} s.",
            "",
        ]
        if "mean_regret_m" in cem and oracle:
            regret = cem["mean_regret_m"]
            lines += [
                f"Shooting at CEM's calls beats the random candidate on {cem['shooting_beats_random']}/"
                f"{cem['starts']} starts. Regret against the best of the {c['candidates']} candidates (below 0 where "
                f"the search found a better {noun}): CEM {regret['cem'] * 1000:.1f} mm, shooting at its calls "
                f"{regret['shooting_equal_calls'] * 1000:.1f} mm, the random candidate "
                f"{oracle['mean_random_regret_m'] * 1000:.1f} mm.",
                "",
            ]
    if "closed_loop" in results:
        lines += closed_lines(results["closed_loop"], noun, results["success_m"])
    lines += [
        "| start | chosen (mm) | random (mm) | nothing (mm) | best candidate (mm) | chosen's rank "
        "| chosen beats random | predicted chosen (mm) | prediction error of chosen (mm) | Spearman | planning (s) "
        "| closed loop (mm) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results["rows"]:
        if "failed" in r:
            lines.append(f"| {r['index']} | failed: {r['failed']} | | | | | | | | | | |")
            continue
        s = r["simulated_cost_m"]
        best = f"{r['oracle_cost_m'] * 1000:.1f}" if "oracle_cost_m" in r else ""
        rank = f"{r['chosen_rank']}" if "chosen_rank" in r else ""
        rho = f"{r['spearman']:.2f}" if "spearman" in r else ""
        lines.append(f"| {r['index']} | {_mm(s['chosen'])} | {_mm(s['random'])} | "
                     f"{_mm(s['no push'])} | {best} | {rank} | {_verdict(r)} | "
                     f"{_mm(r['predicted_cost_chosen_m'])} | {_mm(r['prediction_error_m'])} | {rho} | "
                     f"{r['planning_s']:.2f} | {_closed_cell(r)} |")  # fmt: skip
    if done:
        m = results["mean_simulated_cost_m"]
        best = f"{oracle['mean_oracle_cost_m'] * 1000:.1f}" if oracle else ""
        closed = results.get("closed_loop")
        closed_mean = f"{closed['mean_simulated_cost_m']['closed loop'] * 1000:.1f}" if closed else ""
        lines += [f"| mean | {m['chosen'] * 1000:.1f} | {m['random'] * 1000:.1f} | {m['no push'] * 1000:.1f} | "
                  f"{best} | | {results['chosen_beats_random']}/{len(done)} | | "
                  f"{results['mean_prediction_error_m'] * 1000:.1f} | | | {closed_mean} |"]  # fmt: skip
    lines += ["", f"![plans]({FIGURE})", ""]
    return "\n".join(lines)


def _digest(results: dict[str, Any]) -> str:
    digest = results.get("predictor_sha256")
    return f" (predictor sha256 {digest[:12]}...)" if digest else ""


def _mm(metres: float) -> str:
    """A cost cell in mm; "failed" where the simulator could not run the push."""
    return "failed" if math.isnan(metres) else f"{metres * 1000:.1f}"


def _closed_cell(row: dict[str, Any]) -> str:
    closed = row.get("closed_loop")
    if not closed:
        return ""
    return f"failed: {closed['failed']}" if "failed" in closed else f"{closed['simulated_cost_m'] * 1000:.1f}"


def _verdict(row: dict[str, Any]) -> str:
    if row["chosen"] == row["random"]:
        return "tie (same candidate)"
    return "yes" if row["chosen_beats_random"] else "no"


def _top_view(ax: Any, data: Any, row: dict[str, Any], closed: Any = None) -> None:
    """One start from above: start, goal, the chosen plan's predicted and simulated final shapes, the paths."""
    for key, style, label in (("start", dict(c="0.6", marker="o", s=12), "start"),
                              ("goal", dict(c="tab:green", marker="*", s=60), "goal")):  # fmt: skip
        ax.scatter(data[key][:, 0], data[key][:, 1], label=label, **style)
    ax.scatter(*data["predicted"][-1][:, :2].T, c="tab:blue", marker="x", s=25, label="chosen: predicted")
    ax.scatter(*data["simulated_chosen"][-1][:, :2].T, c="tab:orange", marker="+", s=40, label="chosen: simulated")
    ax.scatter(*data["simulated_random"][-1][:, :2].T, c="tab:red", marker=".", s=20, label="random: simulated")
    for path, color in ((data["chosen_path"], "tab:orange"), (data["random_path"], "tab:red")):
        ax.annotate("", xy=path[-1, :2], xytext=path[0, :2], arrowprops=dict(arrowstyle="->", color=color))
    s = row["simulated_cost_m"]
    title = f"start {row['index']}: chosen {s['chosen'] * 1000:.1f} mm, random {s['random'] * 1000:.1f} mm"
    if closed is not None:
        ax.scatter(*closed["keypoints"][-1][:, :2].T, c="tab:purple", marker="1", s=40, label="closed loop: simulated")
        ax.plot(*closed["path"][:, :2].T, c="tab:purple", lw=1)
        title += f", closed loop {row['closed_loop']['simulated_cost_m'] * 1000:.1f} mm"
    ax.set_title(title, fontsize=9)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def plot_start(out: Path, row: dict[str, Any]) -> Path:
    """``starts/<index>.png``: the start from above, and each candidate's predicted against simulated cost."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = np.load(out / "starts" / f"{row['index']:03d}.npz")
    fig, axes = plt.subplots(1, 2, figsize=(9, 4.2))
    closed_path = out / "starts" / f"{row['index']:03d}.closed.npz"
    done = "simulated_cost_m" in row.get("closed_loop", {}) and closed_path.is_file()
    closed = np.load(closed_path) if done else None
    _top_view(axes[0], data, row, closed)
    axes[0].legend(fontsize=7, loc="lower left")
    ax = axes[1]
    if "simulated_costs_m" in row:
        predicted, simulated = np.array(row["predicted_costs_m"]) * 1000, np.array(row["simulated_costs_m"]) * 1000
        ax.scatter(predicted, simulated, c="0.5", s=18, label="candidates")
        for key, color, face in (("chosen", "tab:orange", "tab:orange"), ("random", "tab:red", "none")):
            ax.scatter(predicted[row[key]], simulated[row[key]], s=60, marker="o", label=key, edgecolors=color,
                       facecolors=face)  # fmt: skip
        top = np.nanmax(np.concatenate([predicted, simulated])) * 1.05  # nan: a candidate that failed
        ax.plot([0, top], [0, top], c="0.8", lw=1)
        ax.set_title(f"cost per candidate: Spearman {row['spearman']:.2f}", fontsize=9)
        ax.legend(fontsize=7)
    else:
        ax.set_title("no oracle: only the chosen and the random candidate simulated", fontsize=9)
    ax.set_xlabel("predicted distance to goal (mm)")
    ax.set_ylabel("simulated distance to goal (mm)")
    fig.tight_layout()
    path = out / "starts" / f"{row['index']:03d}.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot(out: Path, rows: list[dict[str, Any]], panels: int = 4) -> None:
    """Top views of the first starts: start, goal, predicted and simulated final shapes; costs per start."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # The first starts whose arrays are here: a committed folder keeps its per-start arrays out of git.
    shown = [r for r in rows if (out / "starts" / f"{r['index']:03d}.npz").is_file()][:panels]
    fig, axes = plt.subplots(1, len(shown) + 1, figsize=(4 * (len(shown) + 1), 4), squeeze=False)
    for ax, row in zip(axes[0], shown, strict=False):
        _top_view(ax, np.load(out / "starts" / f"{row['index']:03d}.npz"), row)
    axes[0][0].legend(fontsize=7, loc="lower left")
    ax = axes[0][-1]
    index = np.arange(len(rows))
    for offset, key, color in ((-0.3, "chosen", "tab:orange"), (-0.1, "random", "tab:red"),
                               (0.1, "no push", "0.6")):  # fmt: skip
        ax.bar(index + offset, [r["simulated_cost_m"][key] * 1000 for r in rows], 0.2, color=color,
               label="nothing" if key == "no push" else key)  # fmt: skip
    if any("simulated_cost_m" in r.get("closed_loop", {}) for r in rows):
        ax.bar(index + 0.3, [r.get("closed_loop", {}).get("simulated_cost_m", np.nan) * 1000 for r in rows], 0.2,
               color="tab:purple", label="closed loop")  # fmt: skip
    ax.set_xlabel("start")
    ax.set_ylabel("simulated distance to goal (mm)")
    ax.set_title("cost in the simulator per start", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / FIGURE, dpi=110)
    plt.close(fig)
