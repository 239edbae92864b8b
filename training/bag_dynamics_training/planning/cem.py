# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""The cross-entropy method over action parameters, and over pushes through the model.

Each iteration scores a population in one call (for pushes: one batched
rollout of every candidate through the bundle's predictor), keeps the
``elites`` cheapest, refits a diagonal Gaussian to them and samples the next
population from it; the first population is given (pushes aimed as the
dataset's, so the search starts among pushes that reach the bag). The best
candidate seen in any iteration is the answer, so more iterations never make
it worse. Model calls are counted, to compare with random shooting at equal
cost.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from bag_dynamics_training.errors import ConfigError
from bag_dynamics_training.planning.planner import Planner
from bag_dynamics_training.scene import SceneState
from bag_dynamics_training.sim.pushes import Push, bag_footprint

# A push as parameters: start x, start y (m), heading (rad), speed (m/s).
PUSH_PARAMETERS = ("x", "y", "heading", "speed")
SPEED_RANGE = (0.02, 0.2)  # m/s, the range continue_push keeps to
PUSH_MIN_STD = (0.005, 0.005, 0.02, 0.005)  # CEM's floor of a push's spread per parameter


@dataclass(frozen=True)
class CemConfig:
    population: int = 32
    elites: int = 6
    iterations: int = 3
    # Floors of the sampling spread per parameter, so that the search never collapses to one point.
    min_std: tuple[float, ...] = PUSH_MIN_STD
    seed: int = 0

    def __post_init__(self) -> None:
        if self.population < 2:
            raise ConfigError(f"population must be >= 2, got {self.population}")
        if not 1 <= self.elites < self.population:
            raise ConfigError(f"elites must be 1 .. population - 1 ({self.population - 1}), got {self.elites}")
        if self.iterations < 1:
            raise ConfigError(f"iterations must be >= 1, got {self.iterations}")
        if any(not (math.isfinite(s) and s >= 0) for s in self.min_std):
            raise ConfigError(f"min_std must be finite and >= 0, got {self.min_std}")


@dataclass
class CemResult:
    best: np.ndarray  # the cheapest parameters seen
    cost: float
    calls: int  # candidates scored
    best_per_iteration: list[float] = field(default_factory=list)  # the best cost so far after each


class CemSearch:
    """The method step by step (ask / tell), for callers whose costs come back later (a service
    call): :attr:`population` is what to score next, :meth:`tell` takes its costs, :attr:`done` says
    whether ``config.iterations`` populations were scored."""

    def __init__(
        self,
        first: np.ndarray,
        config: CemConfig,
        project: Callable[[np.ndarray], np.ndarray] | None = None,
    ) -> None:
        if first.ndim != 2 or first.shape[0] < 2:
            raise ConfigError(f"the first population must be (P >= 2, D), got {first.shape}")
        if len(config.min_std) != first.shape[1]:
            raise ConfigError(f"min_std has {len(config.min_std)} entries, the parameters {first.shape[1]}")
        self.config, self.project = config, project
        self.rng = np.random.default_rng(config.seed)
        self.population = np.asarray(first, np.float64)
        self.result = CemResult(self.population[0].copy(), math.inf, 0)

    @property
    def done(self) -> bool:
        return len(self.result.best_per_iteration) >= self.config.iterations

    def tell(self, costs: np.ndarray) -> None:
        """Take the costs of :attr:`population`; sample the next one unless done."""
        costs = np.asarray(costs, np.float64)
        if costs.shape != (len(self.population),):
            raise ConfigError(f"{len(costs)} costs for a population of {len(self.population)}")
        r = self.result
        r.calls += len(costs)
        order = np.argsort(costs, kind="stable")
        if costs[order[0]] < r.cost:
            r.best, r.cost = self.population[order[0]].copy(), float(costs[order[0]])
        r.best_per_iteration.append(r.cost)
        if self.done:
            return
        elites = self.population[order[: min(self.config.elites, len(costs) - 1)]]
        mean, std = elites.mean(axis=0), np.maximum(elites.std(axis=0), self.config.min_std)
        self.population = mean + std * self.rng.standard_normal((self.config.population, mean.shape[0]))
        if self.project is not None:
            self.population = self.project(self.population)


def cem_minimize(
    cost: Callable[[np.ndarray], np.ndarray],
    first: np.ndarray,
    config: CemConfig,
    *,
    project: Callable[[np.ndarray], np.ndarray] | None = None,
) -> CemResult:
    """Minimise ``cost`` (P, D) -> (P,) from the population ``first`` (P, D); ``project`` maps
    sampled parameters into the feasible set (clipping)."""
    search = CemSearch(first, config, project)
    while not search.done:
        search.tell(cost(search.population))
    return search.result


def push_parameters(push: Push) -> np.ndarray:
    return np.array([push.origin[0], push.origin[1], math.atan2(push.direction[1], push.direction[0]), push.speed])


def push_of(parameters: np.ndarray, height: float) -> Push:
    """The push of parameters (x, y, heading, speed), its effector ``height`` above the floor."""
    x, y, heading, speed = (float(v) for v in parameters)
    return Push(np.array([x, y, height]), np.array([math.cos(heading), math.sin(heading), 0.0]), speed)


def _clip_speeds(population: np.ndarray) -> np.ndarray:
    population = population.copy()
    population[:, 3] = np.clip(population[:, 3], *SPEED_RANGE)
    return population


def feasible_pushes(keypoints: np.ndarray, radius: float) -> Callable[[np.ndarray], np.ndarray]:
    """Speeds clipped to SPEED_RANGE and starts moved out of the bag's footprint (``keypoints``' reach
    from their centroid, plus the effector and 1 cm): a start inside the bag is no push a robot can
    begin, and a model has never seen one, so its predictions there are not to be trusted."""
    centre, reach = bag_footprint(keypoints)
    reach += radius + 0.01

    def project(population: np.ndarray) -> np.ndarray:
        population = _clip_speeds(population)
        offset = population[:, :2] - centre
        distance = np.linalg.norm(offset, axis=1, keepdims=True)
        inside = distance[:, 0] < reach
        bearing = np.where(distance > 1e-9, offset / np.maximum(distance, 1e-9), (1.0, 0.0))  # the centre: any
        population[inside, :2] = centre + bearing[inside] * reach
        return population

    return project


def pushes_from(start: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    """A replan's projection: every push starts at ``start`` (xy, where the effector is); speeds clipped."""

    def project(population: np.ndarray) -> np.ndarray:
        population = _clip_speeds(population)
        population[:, :2] = start
        return population

    return project


def plan_push_cem(
    planner: Planner,
    state: SceneState,
    first: list[Push],
    radius: float,
    steps: int,
    goal: np.ndarray,
    config: CemConfig,
) -> tuple[Push, CemResult]:
    """The push whose predicted final keypoints lie nearest ``goal`` (K, 3), searched by CEM from the
    pushes ``first`` (aimed as the dataset's): ``config.iterations`` batched rollouts of
    ``config.population`` candidates each (the first population is ``first``)."""
    height = float(first[0].origin[2])
    result = plan_cem(
        planner, state, np.stack([push_parameters(p) for p in first]),
        lambda population: np.stack([push_of(p, height).positions(steps) for p in population]),
        radius, steps, goal, config, feasible_pushes(state.keypoints, radius),
    )  # fmt: skip
    return push_of(result.best, height), result


def plan_cem(
    planner: Planner,
    state: SceneState,
    first: np.ndarray,
    trajectories: Callable[[np.ndarray], np.ndarray],
    radius: float,
    steps: int,
    goal: np.ndarray,
    config: CemConfig,
    project: Callable[[np.ndarray], np.ndarray] | None = None,
) -> CemResult:
    """CEM over any action's parameters: ``trajectories`` maps a population (P, D) to the controlled
    object's paths (P, steps + 1, 3); the cost is the predicted final keypoints' distance to ``goal``."""

    def cost(population: np.ndarray) -> np.ndarray:
        return planner.plan(state, trajectories(population), radius, steps, goal).costs

    return cem_minimize(cost, first, config, project=project)
