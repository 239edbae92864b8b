# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""
Bounds on every value a message or request may carry.

A finite value can still be absurd (keypoints 1e30 m away, a time step of
1e300 s whose stamp arithmetic overflows): the node refuses, with the field
and the value named, anything outside these bounds instead of predicting on
it. The defaults fit a tabletop bag scene; the node's parameters of the same
names change them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bag_dynamics_predictor.errors import BagDynamicsError


class RequestError(BagDynamicsError, ValueError):
    """A request, cloud or action the predictor cannot take; the message says why."""


# Two clouds of one instant, and a previous state one time step back, agree within this share of a time step.
STEP_TOLERANCE = 0.5


@dataclass(frozen=True)
class Limits:
    """
    Bounds on a scene and an action.

    workspace_limit: largest |coordinate| in metres of any position (clouds
    and action); max_radius: largest sphere or action radius in metres;
    max_spheres: most free spheres in a scene; min_time_step / max_time_step:
    the range of an action's time_step in seconds; max_action_positions: most
    positions one action may carry; max_request_positions: most positions of
    all the actions of one request together (candidates x positions), the
    bound on the work and memory of one call.
    """

    workspace_limit: float = 10.0
    max_radius: float = 1.0
    max_spheres: int = 64
    min_time_step: float = 1e-3
    max_time_step: float = 10.0
    max_action_positions: int = 2001
    max_request_positions: int = 65536

    def __post_init__(self) -> None:
        for name in ("workspace_limit", "max_radius", "min_time_step", "max_time_step"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise BagDynamicsError(f"limit {name} must be finite and > 0, got {value}")
        if self.min_time_step > self.max_time_step:
            raise BagDynamicsError(f"limit min_time_step {self.min_time_step} > max_time_step {self.max_time_step}")
        if self.max_spheres < 0:
            raise BagDynamicsError(f"limit max_spheres must be >= 0, got {self.max_spheres}")
        for name in ("max_action_positions", "max_request_positions"):
            if getattr(self, name) < 2:
                raise BagDynamicsError(f"limit {name} must be >= 2, got {getattr(self, name)}")

    def action_sizes(self, sizes: list[int], what: str = "action") -> None:
        """
        Refuse actions that are too long, or too many positions in all.

        The bounds are max_action_positions and max_request_positions; the
        sizes are checked before any position is read.
        """
        for i, size in enumerate(sizes):
            if size > self.max_action_positions:
                name = f"actions[{i}]" if len(sizes) > 1 or what != "action" else "action"
                raise RequestError(f"{name} has {size} positions, more than max_action_positions "
                                   f"({self.max_action_positions})")  # fmt: skip
        total = sum(sizes)
        if total > self.max_request_positions:
            raise RequestError(f"the {what} carries {total} positions in all, more than max_request_positions "
                               f"({self.max_request_positions}): send fewer candidates or shorter plans")  # fmt: skip

    def positions(self, points: np.ndarray, field: str) -> None:
        """Refuse NaN, infinities and coordinates beyond the workspace."""
        if not np.isfinite(points).all():
            raise RequestError(f"{field} contain NaN or infinite values")
        magnitude = np.abs(points)
        if points.size and float(magnitude.max()) > self.workspace_limit:
            index = np.unravel_index(int(magnitude.argmax()), points.shape)
            raise RequestError(
                f"{field}[{index[0]}] is {points[index[0]].tolist()}: beyond the workspace limit of "
                f"{self.workspace_limit} m per coordinate (parameter workspace_limit)"
            )

    def radii(self, radii: np.ndarray, field: str) -> None:
        if radii.size and float(radii.max()) > self.max_radius:
            index = int(radii.argmax())
            raise RequestError(
                f"{field}[{index}] is {float(radii[index])} m: larger than max_radius {self.max_radius} m"
            )

    def sphere_count(self, count: int, field: str) -> None:
        if count > self.max_spheres:
            raise RequestError(f"{field} has {count} spheres: more than max_spheres {self.max_spheres}")

    def time_step(self, time_step: float) -> None:
        if not (math.isfinite(time_step) and self.min_time_step <= time_step <= self.max_time_step):
            raise RequestError(
                f"action time_step must be in [{self.min_time_step}, {self.max_time_step}] seconds, got {time_step}"
            )

    def radius(self, radius: float) -> None:
        if not (math.isfinite(radius) and 0 <= radius <= self.max_radius):
            raise RequestError(f"action radius must be in [0, {self.max_radius}] metres, got {radius}")
