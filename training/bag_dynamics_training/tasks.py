# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""The 20 tasks of the dataset (Table I of the paper) and their file names.

Tasks 1-10 use the soft bag, 11-20 the same rows with the stiff bag. A task
file is named ``s{index}_{soft|stiff}_{ballin|noballin}_{left}_{right}_{effector}_{split}.h5``
with handle states ``f`` (fixed), ``r`` (released), ``open``, ``circle``,
``lift`` and effector ``ballmove`` (pushing) or ``ballnomove_noeffector``.
"""

from __future__ import annotations

import enum
import re
from dataclasses import dataclass

from bag_dynamics_training.errors import DatasetError

SPLITS = ("train", "valid", "test")
FRAMES_PER_TRAJECTORY = 61
TIME_STEP = 0.1  # seconds between recorded frames (10 Hz)
TIME_STEP_NS = round(TIME_STEP * 1e9)  # the same in nanoseconds, the unit of message stamps


class Action(enum.IntEnum):
    """Values match bag_dynamics_msgs/Episode ACTION_*."""

    PUSHING = 0
    CIRCLE = 1
    OPENING = 2
    LIFTING = 3


class Handle(enum.IntEnum):
    """Values match bag_dynamics_msgs/Episode HANDLE_*."""

    FIXED = 0
    RELEASED = 1
    MOVING = 2


class Controlled(enum.IntEnum):
    """Values match bag_dynamics_msgs/Action CONTROLLED_*."""

    SPHERE_EFFECTOR = 0
    LEFT_HANDLE = 1
    RIGHT_HANDLE = 2


@dataclass(frozen=True)
class Task:
    """One task: a row of Table I with a stiffness."""

    index: int
    stiff: bool
    sphere_inside: bool
    left: Handle
    right: Handle
    action: Action

    @property
    def controlled(self) -> Controlled:
        return Controlled.SPHERE_EFFECTOR if self.action == Action.PUSHING else Controlled.LEFT_HANDLE

    @property
    def stiffness(self) -> str:
        return "stiff" if self.stiff else "soft"

    @property
    def left_code(self) -> str:
        if self.left != Handle.MOVING:
            return _HANDLE_CODE[self.left]
        return {Action.CIRCLE: "circle", Action.OPENING: "open", Action.LIFTING: "lift"}[self.action]

    @property
    def right_code(self) -> str:
        return _HANDLE_CODE[self.right]

    @property
    def effector_code(self) -> str:
        return "ballmove" if self.action == Action.PUSHING else "ballnomove_noeffector"

    def stem(self) -> str:
        """File name stem without the split, e.g. ``s1_soft_ballin_f_f_ballmove``."""
        content = "ballin" if self.sphere_inside else "noballin"
        return f"s{self.index}_{self.stiffness}_{content}_{self.left_code}_{self.right_code}_{self.effector_code}"

    def file_name(self, split: str) -> str:
        check_split(split)
        return f"{self.stem()}_{split}.h5"

    def describe(self) -> str:
        content = "sphere inside" if self.sphere_inside else "empty"
        return (
            f"task {self.index}: {self.stiffness}, {content}, left {self.left.name.lower()}, "
            f"right {self.right.name.lower()}, {self.action.name.lower()}"
        )


_HANDLE_CODE = {Handle.FIXED: "f", Handle.RELEASED: "r"}

# Table I rows: (sphere inside, left, right, action).
_ROWS = (
    (True, Handle.FIXED, Handle.FIXED, Action.PUSHING),
    (False, Handle.FIXED, Handle.FIXED, Action.PUSHING),
    (True, Handle.MOVING, Handle.FIXED, Action.CIRCLE),
    (False, Handle.MOVING, Handle.FIXED, Action.CIRCLE),
    (True, Handle.MOVING, Handle.RELEASED, Action.CIRCLE),
    (False, Handle.MOVING, Handle.RELEASED, Action.CIRCLE),
    (True, Handle.MOVING, Handle.FIXED, Action.OPENING),
    (False, Handle.MOVING, Handle.FIXED, Action.OPENING),
    (True, Handle.MOVING, Handle.RELEASED, Action.LIFTING),
    (False, Handle.MOVING, Handle.RELEASED, Action.LIFTING),
)

TASKS: dict[int, Task] = {index: Task(index, index > 10, *_ROWS[(index - 1) % 10]) for index in range(1, 21)}

_FILE_PATTERN = re.compile(
    r"^s(?P<index>\d+)_(?P<stiffness>soft|stiff)_(?P<content>ballin|noballin)_(?P<left>[a-z]+)_"
    r"(?P<right>[a-z]+)_(?P<effector>ballmove|ballnomove_noeffector)_(?P<split>train|valid|test)\.h5$"
)


def task(index: int) -> Task:
    if index not in TASKS:
        raise DatasetError(f"task {index} does not exist: tasks are 1 to 20")
    return TASKS[index]


def check_split(split: str) -> str:
    if split not in SPLITS:
        raise DatasetError(f"split {split!r} does not exist: splits are {', '.join(SPLITS)}")
    return split


def parse_file_name(name: str) -> tuple[Task, str]:
    """``s3_soft_ballin_circle_f_ballnomove_noeffector_test.h5`` -> (task 3, "test").

    The name must agree with Table I: a file that calls task 3 stiff is refused.
    """
    match = _FILE_PATTERN.match(name)
    if match is None:
        raise DatasetError(
            f"{name}: not a task file name "
            "(s<index>_<soft|stiff>_<ballin|noballin>_<left>_<right>_<effector>_<split>.h5)"
        )
    found = task(int(match["index"]))
    split = match["split"]
    if name != found.file_name(split):
        raise DatasetError(f"{name}: task {found.index} is {found.file_name(split)} in Table I")
    return found, split
