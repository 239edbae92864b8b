# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Pushes of the sphere effector, aimed as the dataset's are, from what a scene shows.

Numpy only (no MuJoCo), so that a planner can sample candidate pushes from
observed spheres: the simulator aims its dataset pushes with the same
function and the same random draws.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bag_dynamics_training.sim.bag_mesh import BagShape
from bag_dynamics_training.tasks import TIME_STEP

CLEARANCE = 0.01  # m: the least gap between a push's starting effector and a sphere it is not aimed through


@dataclass(frozen=True)
class Push:
    """A straight push of the effector: from ``origin`` along the unit
    ``direction`` at ``speed`` (m/s); the flags say how it was aimed."""

    origin: np.ndarray  # (3,) m
    direction: np.ndarray  # (3,) unit, horizontal
    speed: float
    near_bag: bool = True
    towards_bag: bool = True

    def position(self, t: float) -> np.ndarray:
        return self.origin + self.direction * self.speed * t

    def positions(self, steps: int, time_step: float = TIME_STEP) -> np.ndarray:
        """float32 (steps + 1, 3): now and after each step."""
        return np.stack([self.position(k * time_step) for k in range(steps + 1)]).astype(np.float32)


def bag_footprint(keypoints: np.ndarray) -> tuple[np.ndarray, float]:
    """The bag's footprint as seen from above: its keypoints' xy centroid and their largest distance from it."""
    bag = np.asarray(keypoints, np.float64)[:, :2]
    centre = bag.mean(axis=0)
    return centre, float(np.linalg.norm(bag - centre, axis=1).max())


def aim_push(
    rng: np.random.Generator,
    spheres: list[tuple[np.ndarray, float]],
    radius: float,
    duration: float,
    shape: BagShape | None = None,
) -> Push:
    """A push of an effector of ``radius`` that reaches the bag (standing at the
    origin): towards the bag from near it or from beside a sphere, or towards a
    sphere from behind it, so that it drives the sphere into the bag.
    ``spheres``: the free spheres outside the bag, (xy position, radius). The
    speed is high enough to get there within 70% of ``duration`` seconds, since
    a push that ends short of the bag shows nothing."""
    shape = shape or BagShape()
    centre = np.zeros(2)
    spheres = [(np.asarray(p, np.float64)[:2], float(r)) for p, r in spheres]
    towards_bag = not spheres or bool(rng.integers(2))
    near_bag = towards_bag and (not spheres or bool(rng.integers(2)))
    if near_bag:
        for _ in range(100):
            angle = rng.uniform(0, 2 * math.pi)
            start = centre + rng.uniform(0.22, 0.30) * np.array([math.cos(angle), math.sin(angle)])
            if all(np.linalg.norm(start - p) > radius + r + 0.03 for p, r in spheres):
                break
        heading = start - centre
    else:
        # Behind a sphere, clear of the others: an effector placed inside a sphere throws it out of the scene.
        for _ in range(100):
            chosen = int(rng.integers(len(spheres)))
            position, r = spheres[chosen]
            outward = position / max(np.linalg.norm(position), 1e-9)
            turn = rng.uniform(-0.3, 0.3)
            c, s_ = math.cos(turn), math.sin(turn)
            outward = np.array([c * outward[0] - s_ * outward[1], s_ * outward[0] + c * outward[1]])
            start = position + outward * (r + radius + rng.uniform(0.02, 0.06))
            others = spheres[:chosen] + spheres[chosen + 1 :]
            if all(np.linalg.norm(start - p) > radius + q + CLEARANCE for p, q in others):
                break
        heading = start - (centre if towards_bag else position)
    angle = math.atan2(-heading[1], -heading[0]) + rng.uniform(-0.1, 0.1)
    direction = np.array([math.cos(angle), math.sin(angle), 0.0])
    # Distance to the bag's near wall along the push, roughly: its half-size is 0.06-0.15 m.
    reach = max(float(np.linalg.norm(start)) - min(shape.depth, shape.width) / 2, 0.05) + 0.03
    low = max(0.04, reach / (0.7 * duration))
    speed = float(rng.uniform(low, max(low, 0.12)))
    origin = np.array([start[0], start[1], radius + 0.002])
    return Push(origin, direction, speed, near_bag, towards_bag)


def continue_push(rng: np.random.Generator, push: Push, elapsed: float, n: int, turn: float = 0.3) -> list[Push]:
    """``n`` pushes from where ``push`` has brought the effector after ``elapsed``
    seconds: the push itself continued first, then headings within ``turn``
    radians of its own at speeds around its own (receding-horizon candidates)."""
    here = push.position(elapsed)
    pushes = [Push(here, push.direction, push.speed, push.near_bag, push.towards_bag)]
    heading = math.atan2(push.direction[1], push.direction[0])
    for _ in range(n - 1):
        angle = heading + rng.uniform(-turn, turn)
        speed = float(np.clip(push.speed * rng.uniform(0.5, 1.5), 0.02, 0.2))
        pushes.append(Push(here, np.array([math.cos(angle), math.sin(angle), 0.0]), speed, push.near_bag,
                           push.towards_bag))  # fmt: skip
    return pushes[:n]
