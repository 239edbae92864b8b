# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Openings of the bag by its left handle, drawn as the dataset's are.

An opening pulls the left handle straight along the horizontal line from the
right handle to the left one, turned by a deflection angle, by a distance, at
constant speed over the episode. Numpy only (no MuJoCo), so that a planner
can sample and search openings from what a scene shows; the simulator draws
its dataset openings with the same function and the same random draws.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bag_dynamics_training.tasks import TIME_STEP

DEFLECTION_RANGE = (-0.3, 0.3)  # rad, from the right-to-left handle line
DISTANCE_RANGE = (0.04, 0.1)  # m over the episode
OPENING_MIN_STD = (0.01, 0.002)  # CEM's floor of an opening's spread: rad, m


@dataclass(frozen=True)
class Opening:
    """The left handle from ``origin`` along ``base`` turned by ``deflection`` (rad, about z), by
    ``distance`` m in ``duration`` s. ``base``: the unit horizontal right-to-left handle line."""

    origin: np.ndarray  # (3,) m, the controlled handle at rest
    base: np.ndarray  # (3,) unit, horizontal
    deflection: float
    distance: float
    duration: float

    @property
    def direction(self) -> np.ndarray:
        c, s = math.cos(self.deflection), math.sin(self.deflection)
        return np.array([c * self.base[0] - s * self.base[1], s * self.base[0] + c * self.base[1], 0.0])

    def displacement(self, t: float) -> np.ndarray:
        """Where the handle is at time ``t`` (s) relative to ``origin``; it stops at ``duration``."""
        return self.direction * self.distance * min(max(t, 0.0), self.duration) / self.duration

    def position(self, t: float) -> np.ndarray:
        return self.origin + self.displacement(t)

    def positions(self, steps: int, time_step: float = TIME_STEP) -> np.ndarray:
        """float32 (steps + 1, 3): now and after each step."""
        return np.stack([self.position(k * time_step) for k in range(steps + 1)]).astype(np.float32)

    def moved(self, origin: np.ndarray) -> Opening:
        """The same opening of a handle at ``origin`` (the simulator's hand, which holds the handle's
        vertices at an offset: the two move together)."""
        return Opening(np.asarray(origin, np.float64), self.base, self.deflection, self.distance, self.duration)

    def record(self) -> dict[str, float | list[float]]:
        return {"origin": self.origin.tolist(), "deflection": self.deflection, "distance": self.distance}


def handle_line(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """The unit horizontal direction from the right handle to the left one."""
    base = np.asarray(left, np.float64) - np.asarray(right, np.float64)
    base[2] = 0.0
    return base / max(float(np.linalg.norm(base)), 1e-9)


def draw_opening(rng: np.random.Generator, origin: np.ndarray, base: np.ndarray, duration: float) -> Opening:
    """An opening drawn as the dataset's: deflection, then distance, uniform in their ranges."""
    deflection = float(rng.uniform(*DEFLECTION_RANGE))
    distance = float(rng.uniform(*DISTANCE_RANGE))
    return Opening(np.asarray(origin, np.float64), np.asarray(base, np.float64), deflection, distance, duration)


TURN = 0.1  # rad: how far a replan may turn an opening (its range is 0.6 wide)


def clip_openings(population: np.ndarray) -> np.ndarray:
    """(deflection, distance) rows clipped to the dataset's ranges: what the model has seen."""
    population = np.array(population, dtype=np.float64)
    population[:, 0] = np.clip(population[:, 0], *DEFLECTION_RANGE)
    population[:, 1] = np.clip(population[:, 1], *DISTANCE_RANGE)
    return population


def continue_opening(
    rng: np.random.Generator, opening: Opening, here: np.ndarray, n: int, remaining: int, episode_s: float
) -> list[Opening]:
    """``n`` openings from the handle seen at ``here`` over the ``remaining`` steps: ``opening``'s rest
    first (its direction and speed), then deflections within ``TURN`` of its own at speeds around its
    own, inside the dataset's ranges (a speed: a distance of ``DISTANCE_RANGE`` over ``episode_s``)."""
    duration = remaining * TIME_STEP
    speeds = (DISTANCE_RANGE[0] / episode_s, DISTANCE_RANGE[1] / episode_s)
    speed = opening.distance / opening.duration

    def moved(deflection: float, speed: float) -> Opening:
        return Opening(np.asarray(here, np.float64), opening.base, deflection, speed * duration, duration)

    options = [moved(opening.deflection, speed)]
    for _ in range(n - 1):
        deflection = float(np.clip(opening.deflection + rng.uniform(-TURN, TURN), *DEFLECTION_RANGE))
        options.append(moved(deflection, float(np.clip(speed * rng.uniform(0.5, 1.5), *speeds))))
    return options
