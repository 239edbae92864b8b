# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""One simulated trajectory of a task: sample its parameters, run, record.

The actions, randomised as the paper describes:

* pushing: a kinematic sphere effector of random radius is created near the
  bag or near another sphere (``sampleflag``) and moves at a random speed in a
  planar direction towards the bag or another sphere (``towardsflag``);
* circle: the left hand moves along a circle of random radius and direction
  in the x-z, x-y or z-y plane (``circletype``);
* opening: the left hand moves horizontally away from the fixed right hand,
  turned by a small random deflection angle;
* lifting: the right handle is released and the left one lifted (with
  ``drop_s`` > 0 the bag is first dropped on the table and grasped again
  where it lies; a dropped bag with a sphere in it does not come to rest).

Every recording starts at rest: the pre-roll runs until the bag and the
spheres stand still (``SimSettings.rest_speed``), so the motion recorded is
what the action causes.

Every (task, split, trajectory index, seed) has its own random stream, and
attempt k after k physics failures another, so results do not depend on
which worker ran what, or in which order.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from bag_dynamics_training.errors import BagDynamicsError, ConfigError
from bag_dynamics_training.hdf5_layout import MAX_GRASP, Trajectory
from bag_dynamics_training.sim.bag_mesh import BagMesh, BagShape, build_bag
from bag_dynamics_training.sim.openings import Opening, draw_opening, handle_line
from bag_dynamics_training.sim.pushes import Push, aim_push
from bag_dynamics_training.sim.world import MATERIALS, TABLE_CLEARANCE, BagWorld, PhysicsConfig, SceneSpec, SphereSpec
from bag_dynamics_training.tasks import FRAMES_PER_TRAJECTORY, SPLITS, TIME_STEP, Action, Handle, Task

# Obi's bending parameter in the published files, recorded for compatibility.
OBI_BEND = {"soft": 0.1, "stiff": 0.01}
# The cached pre-action rest state may take this many times ``max_rest_s``.
REST_STATE_CAP_FACTOR = 4


class PhysicsError(BagDynamicsError):
    """The simulation went unstable, exploded or let the bag through the table."""


@dataclass(frozen=True)
class SimSettings:
    shape: BagShape = field(default_factory=BagShape)
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    frames: int = FRAMES_PER_TRAJECTORY
    settle_s: float = 1.0  # standing bag, both handles held: once per stiffness
    preroll_s: float = 0.3  # at least this long after the spheres are placed, before recording
    # Lifting tasks: seconds the released bag falls onto the table before the
    # left handle is grasped again. 0 (the default) lifts the standing bag by
    # its left handle with the right one released: a bag dropped in a heap
    # with a sphere in it keeps creeping at ~5 mm/s for seconds (measured),
    # so it never starts a recording at rest.
    drop_s: float = 0.0
    # Recording starts at rest: the pre-roll runs until the mean speed of the
    # bag's vertices and spheres is under ``rest_speed`` and none is faster
    # than ``rest_peak_speed`` (a released handle's tip creeps at a few mm/s
    # for seconds), checked every ``rest_check_s``; the trajectory fails when
    # that takes longer than ``max_rest_s``.
    rest_speed: float = 0.001  # m/s
    rest_peak_speed: float = 0.006  # m/s
    rest_check_s: float = 0.1
    max_rest_s: float = 6.0
    # The sphere inside the bag takes seconds to come to rest (the bag creeps
    # under it), so the bag with it is settled once per radius and reused.
    inside_radii: tuple[float, ...] = (0.03, 0.035, 0.04, 0.045)
    max_attempts: int = 5
    max_speed: float = 8.0  # m/s: faster vertices mean the simulation exploded
    floor: float = -0.02  # m: a vertex or sphere below this went through the table

    def __post_init__(self) -> None:
        if not (0 < self.rest_speed <= self.rest_peak_speed and 0 < self.rest_check_s <= self.max_rest_s):
            raise ConfigError(f"bad rest settings: speed {self.rest_speed}, check {self.rest_check_s}, "
                              f"max {self.max_rest_s}")  # fmt: skip
        if not self.inside_radii or min(self.inside_radii) <= 0:
            raise ConfigError(f"inside_radii must be positive radii, got {self.inside_radii}")
        object.__setattr__(self, "inside_radii", tuple(float(r) for r in self.inside_radii))

    @property
    def substeps(self) -> int:
        return round(TIME_STEP / self.physics.timestep)


@dataclass(frozen=True)
class RestState:
    """A scene at rest before the action: the bag's vertex joints and the
    inside sphere's free joint (empty without one)."""

    bag_qpos: np.ndarray
    bag_qvel: np.ndarray
    sphere_qpos: np.ndarray
    sphere_qvel: np.ndarray


@dataclass(frozen=True)
class PushingStart:
    """A pushing task's scene at rest, before the push: ``frame`` holds frame 0 only."""

    task: Task
    seed: int
    frame: Trajectory
    radius: float  # the effector's
    outside: list[SphereSpec]  # the free spheres outside the bag


@dataclass(frozen=True)
class OpeningStart:
    """An opening task's scene at rest, before the opening: ``frame`` holds frame 0 only."""

    task: Task
    seed: int
    frame: Trajectory
    base: np.ndarray  # (3,) the unit horizontal line from the right handle to the left one


# Settled and rest states per settings: a deterministic function of them, computed once per process.
_STATES: dict[SimSettings, tuple[dict[str, tuple[np.ndarray, ...]], dict[tuple, RestState]]] = {}


def _read_only(*arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    """Cached states are shared: nobody may change them in place."""
    for array in arrays:
        array.flags.writeable = False
    return arrays


class Simulator:
    """Runs trajectories of one mesh; settled bag states are computed once."""

    def __init__(self, settings: SimSettings | None = None) -> None:
        self.settings = settings or SimSettings()
        self.mesh: BagMesh = build_bag(self.settings.shape)
        # Shared by every Simulator of equal settings in the process (a planning run, its closed loop,
        # rescoring, a goal each made one and settled the bag again: about 11 s at the default settings).
        self._settled, self._rest = _STATES.setdefault(self.settings, ({}, {}))

    def settled(self, stiffness: str) -> tuple[np.ndarray, np.ndarray]:
        """The standing bag, both handles held, after ``settle_s``: whether it
        stands or sags depends sharply on bending stiffness, so this is done
        once per stiffness and reused by every trajectory."""
        if stiffness not in self._settled:
            world = BagWorld(SceneSpec(self.mesh, MATERIALS[stiffness], physics=self.settings.physics))
            world.step(round(self.settings.settle_s / world.model.opt.timestep))
            if world.unstable():
                raise PhysicsError(f"the {stiffness} bag is unstable while settling")
            self._settled[stiffness] = _read_only(*world.bag_state())
        return self._settled[stiffness]

    def rest_state(self, task: Task, inside_radius: float | None) -> RestState:
        """The bag (and the sphere inside, if any) at rest with the task's
        handles held or released as before its action; cached per
        (stiffness, inside radius, released handles)."""
        lifting = task.action == Action.LIFTING and self.settings.drop_s > 0
        right_released = task.right == Handle.RELEASED
        key = (task.stiffness, inside_radius, lifting, right_released)
        if key not in self._rest:
            spheres = [] if inside_radius is None else [self._inside_sphere(inside_radius)]
            world = BagWorld(SceneSpec(self.mesh, MATERIALS[task.stiffness], spheres, physics=self.settings.physics))
            world.set_bag_state(*self.settled(task.stiffness))
            if lifting:
                world.release("left")
                world.release("right")
                self._advance(world, self.settings.drop_s)
            elif right_released:
                world.release("right")
            # Computed once and reused by every trajectory of the key, so it may take
            # longer than a trajectory's pre-roll: a soft bag with a released handle
            # and a sphere inside stick-slips for 6-7 s (measured on task 5), and a
            # cap of max_rest_s failed every trajectory that drew such a radius.
            self._until_rest(world, 0.0, cap=REST_STATE_CAP_FACTOR * self.settings.max_rest_s)
            qpos, qvel = world.sphere_state(0) if spheres else (np.zeros(0), np.zeros(0))
            self._rest[key] = RestState(*_read_only(*world.bag_state(), qpos, qvel))
        return self._rest[key]

    def trajectory(self, task: Task, split: str, index: int, seed: int) -> tuple[Trajectory, int]:
        """A recorded trajectory and the number of failed attempts before it."""
        for attempt in range(self.settings.max_attempts):
            rng = np.random.default_rng([seed, task.index, SPLITS.index(split), index, attempt])
            try:
                trajectory = self._run(task, rng)
            except PhysicsError:
                continue
            trajectory.name = f"{task.stem()}_{split}_{index:05d}"
            trajectory.seed, trajectory.index = seed, index
            return trajectory, attempt
        raise PhysicsError(
            f"task {task.index} {split} trajectory {index}: {self.settings.max_attempts} attempts all failed"
        )

    # ------------------------------------------------------------------------------------------
    def _spheres(self, task: Task, rng: np.random.Generator) -> list[SphereSpec]:
        shape = self.settings.shape
        spheres = []
        if task.sphere_inside:
            radii = self.settings.inside_radii
            spheres.append(self._inside_sphere(radii[int(rng.integers(len(radii)))]))
        outside = int(rng.integers(1, 3)) if task.action == Action.PUSHING else int(rng.integers(0, 2))
        for _ in range(outside):
            for _ in range(100):
                r = float(rng.uniform(0.025, 0.05))
                distance, angle = rng.uniform(0.2, 0.32), rng.uniform(0, 2 * math.pi)
                x, y = distance * math.cos(angle), distance * math.sin(angle)
                clear_of_bag = abs(x) > shape.depth / 2 + r + 0.03 or abs(y) > shape.width / 2 + r + 0.03
                clear_of_spheres = all(math.dist((x, y), s.position[:2]) > r + s.radius + 0.01 for s in spheres)
                if clear_of_bag and clear_of_spheres:
                    spheres.append(SphereSpec((x, y, r + 0.001), r))
                    break
        return spheres

    @staticmethod
    def _inside_sphere(radius: float) -> SphereSpec:
        return SphereSpec((0.0, 0.0, TABLE_CLEARANCE + radius + 0.01), radius)

    def _run(self, task: Task, rng: np.random.Generator) -> Trajectory:
        world, outside, effector_radius, record = self._start(task, rng)
        return self._record(task, world, self._plan(task, world, rng, outside, effector_radius, record), record)

    def _start(self, task: Task, rng: np.random.Generator) -> tuple[BagWorld, list[SphereSpec], float | None, _Record]:
        """The scene at rest before the action: (world, free spheres, effector radius or None, record)."""
        s = self.settings
        spheres = self._spheres(task, rng)
        outside = spheres[int(task.sphere_inside) :]
        record = _Record(s.frames, len(spheres))
        effector_radius = float(rng.uniform(0.02, 0.04)) if task.action == Action.PUSHING else None
        world = BagWorld(SceneSpec(self.mesh, MATERIALS[task.stiffness], spheres, effector_radius, s.physics))
        rest = self.rest_state(task, spheres[0].radius if task.sphere_inside else None)
        world.set_bag_state(rest.bag_qpos, rest.bag_qvel)
        if task.sphere_inside:
            world.set_sphere_state(0, rest.sphere_qpos, rest.sphere_qvel)
        if effector_radius is not None:
            world.set_effector(np.array([0.0, 0.0, -1.0]))  # out of the way until the push starts
        dropped = task.action == Action.LIFTING and s.drop_s > 0
        if dropped:
            world.release("left")
        if task.right == Handle.RELEASED:
            world.release("right")
        self._until_rest(world, s.preroll_s)
        if dropped:
            world.grasp("left")  # where the dropped bag lies: holding it adds no motion
        return world, outside, effector_radius, record

    def _record(self, task: Task, world: BagWorld, motion: Callable[[float], None], record: _Record) -> Trajectory:
        s = self.settings
        duration = (s.frames - 1) * TIME_STEP
        dt = world.model.opt.timestep
        start = world.time
        for frame in range(s.frames):
            if frame:
                for substep in range(s.substeps):
                    motion(min(world.time - start + dt, duration))
                    # Positions are read once per frame: syncing them after every substep cost a fifth of it.
                    world.step(sync=substep == s.substeps - 1)
            self._check(world)
            record.frame(frame, world)
        return record.trajectory(task)

    # --- planning: one start scene, pushes chosen outside -------------------------------------
    def pushing_start(self, task: Task, seed: int) -> PushingStart:
        """The rest scene of a pushing task drawn from ``seed`` (frame 0 of
        every :meth:`execute_push` of the same seed) and the effector's radius."""
        if task.action != Action.PUSHING:
            raise ConfigError(f"task {task.index} is not a pushing task")
        world, outside, radius, record = self._start(task, self._planning_rng(task, seed))
        assert radius is not None
        record.frame(0, world)
        return PushingStart(task, seed, record.trajectory(task), radius, outside)

    def sample_pushes(self, start: PushingStart, rng: np.random.Generator, n: int) -> list[Push]:
        """``n`` pushes aimed as the dataset's are (at the bag, or a sphere into it)."""
        duration = (self.settings.frames - 1) * TIME_STEP
        return [Push(*self._aim_push(rng, start.outside, start.radius, duration)) for _ in range(n)]

    def execute_push(self, start: PushingStart, push: Push) -> Trajectory:
        """Simulate ``push`` from the start scene; raises PhysicsError if the simulation fails."""
        task = start.task
        world, _, radius, record = self._start(task, self._planning_rng(task, start.seed))
        assert radius is not None
        record.pushing(push.origin, radius, push.speed, push.near_bag, push.towards_bag)
        world.set_effector(push.origin)
        trajectory = self._record(task, world, lambda t: world.set_effector(push.position(t)), record)
        trajectory.name, trajectory.seed = f"{task.stem()}_plan_{start.seed:05d}", start.seed
        return trajectory

    def opening_start(self, task: Task, seed: int) -> OpeningStart:
        """The rest scene of an opening task drawn from ``seed`` (frame 0 of every
        :meth:`execute_opening` of the same seed) and the right-to-left handle line."""
        if task.action != Action.OPENING:
            raise ConfigError(f"task {task.index} is not an opening task")
        world, _, _, record = self._start(task, self._planning_rng(task, seed))
        record.frame(0, world)
        return OpeningStart(task, seed, record.trajectory(task), self._handle_line(world))

    def sample_openings(
        self, start: OpeningStart, origin: np.ndarray, rng: np.random.Generator, n: int
    ) -> list[Opening]:
        """``n`` openings drawn as the dataset's, of the controlled handle at ``origin``."""
        duration = (self.settings.frames - 1) * TIME_STEP
        return [draw_opening(rng, origin, start.base, duration) for _ in range(n)]

    def execute_opening(self, start: OpeningStart, opening: Opening) -> Trajectory:
        """Simulate ``opening`` from the start scene; raises PhysicsError if the simulation fails."""
        task = start.task
        world, _, _, record = self._start(task, self._planning_rng(task, start.seed))
        hand = opening.moved(world.hand("left"))  # the hand holds the handle's vertices at an offset
        trajectory = self._record(task, world, lambda t: world.set_hand("left", hand.position(t)), record)
        trajectory.name, trajectory.seed = f"{task.stem()}_plan_{start.seed:05d}", start.seed
        return trajectory

    @staticmethod
    def _handle_line(world: BagWorld) -> np.ndarray:
        # Hands hold their vertices at an offset: the handles' positions are the vertices'.
        vertices = world.vertices
        return handle_line(vertices[world.grasp_vertices("left")[5]], vertices[world.grasp_vertices("right")[5]])

    def planning_scene(self, task: Task, seed: int) -> tuple[BagWorld, float | None]:
        """The scene at rest of ``seed``'s planning stream, any action: the world and the pushing
        effector's radius (None for the handle actions); :meth:`pushing_start`'s scene for pushes."""
        world, _, radius, _ = self._start(task, self._planning_rng(task, seed))
        return world, radius

    def check(self, world: BagWorld) -> None:
        """Raise :class:`PhysicsError` when the simulation failed (bad accelerations, an explosion,
        something through the table or out of the scene)."""
        self._check(world)

    @staticmethod
    def _planning_rng(task: Task, seed: int) -> np.random.Generator:
        # Streams of their own: no planning start is a dataset trajectory.
        return np.random.default_rng([seed, task.index, len(SPLITS)])

    def _advance(self, world: BagWorld, seconds: float) -> None:
        world.step(round(seconds / world.model.opt.timestep))
        self._check(world)

    def _until_rest(self, world: BagWorld, at_least: float, cap: float | None = None) -> float:
        """Step until nothing moves faster than ``rest_speed`` (and at least
        ``at_least`` seconds; at most ``cap``, by default ``max_rest_s``);
        returns the seconds it took."""
        s = self.settings
        cap = s.max_rest_s if cap is None else cap
        step = max(1, round(s.rest_check_s / world.model.opt.timestep))
        start = world.time
        while True:
            self._advance(world, step * world.model.opt.timestep)
            elapsed = world.time - start
            mean, peak = world.speeds()
            if elapsed >= at_least - 1e-9 and mean < s.rest_speed and peak < s.rest_peak_speed:
                return elapsed
            if elapsed > cap:
                raise PhysicsError(f"the scene did not come to rest within {cap} s "
                                   f"(mean speed {mean * 1000:.2f} mm/s, fastest {peak * 1000:.1f} mm/s)")  # fmt: skip

    def _check(self, world: BagWorld) -> None:
        s = self.settings
        if world.unstable():
            raise PhysicsError("MuJoCo reported bad accelerations")
        vertices = world.vertices
        if not np.isfinite(vertices).all() or np.abs(world.vertex_velocities).max() > s.max_speed:
            raise PhysicsError("the bag exploded")
        if vertices[:, 2].min() < s.floor:
            raise PhysicsError("the bag went through the table")
        spheres = world.spheres()
        if len(spheres) and (spheres[:, 2].min() < s.floor or np.abs(spheres[:, :3]).max() > 3.0):
            raise PhysicsError("a sphere left the scene")

    def _aim_push(
        self, rng: np.random.Generator, outside: list[SphereSpec], radius: float, duration: float
    ) -> tuple[np.ndarray, np.ndarray, float, bool, bool]:
        """(start, unit direction, speed, near_bag, towards_bag) of a push that reaches the bag (sim/pushes.py)."""
        push = aim_push(rng, [(sp.position[:2], sp.radius) for sp in outside], radius, duration, self.settings.shape)
        return push.origin, push.direction, push.speed, push.near_bag, push.towards_bag

    def _plan(
        self,
        task: Task,
        world: BagWorld,
        rng: np.random.Generator,
        outside: list[SphereSpec],
        effector_radius: float | None,
        record: _Record,
    ) -> Callable[[float], None]:
        """Choose the action's parameters; return a function that places the
        controlled object at time t (seconds since the first frame)."""
        duration = (self.settings.frames - 1) * TIME_STEP
        if task.action == Action.PUSHING:
            assert effector_radius is not None
            push = Push(*self._aim_push(rng, outside, effector_radius, duration))
            record.pushing(push.origin, effector_radius, push.speed, push.near_bag, push.towards_bag)
            world.set_effector(push.origin)
            return lambda t: world.set_effector(push.position(t))

        hand0 = world.hand("left")
        if task.action == Action.CIRCLE:
            plane = int(rng.integers(3))  # 0 x-z, 1 x-y, 2 z-y
            axes = {0: (0, 2), 1: (0, 1), 2: (2, 1)}[plane]
            radius = float(rng.uniform(0.03, 0.07))
            sign = 1.0 if rng.integers(2) else -1.0
            phase = rng.uniform(0, 2 * math.pi)
            omega = sign * 2 * math.pi * rng.uniform(0.5, 1.0) / duration
            centre = hand0.copy()
            centre[axes[0]] -= radius * math.cos(phase)
            centre[axes[1]] -= radius * math.sin(phase)
            record.circle_type = plane

            def circle(t: float) -> None:
                p = centre.copy()
                p[axes[0]] += radius * math.cos(phase + omega * t)
                p[axes[1]] += radius * math.sin(phase + omega * t)
                world.set_hand("left", p)

            return circle
        if task.action == Action.OPENING:
            opening = draw_opening(rng, hand0, self._handle_line(world), duration)
            return lambda t: world.set_hand("left", opening.position(t))
        height = float(rng.uniform(0.15, 0.3))
        return lambda t: world.set_hand("left", hand0 + np.array([0.0, 0.0, height * t / duration]))


class _Record:
    """Frames of one trajectory in the published layout's terms."""

    def __init__(self, frames: int, spheres: int) -> None:
        self.cloth: list[np.ndarray] = []
        self.cloth_velocity: list[np.ndarray] = []
        self.rigid: list[np.ndarray] = []
        self.rigid_velocity: list[np.ndarray] = []
        self.effector = np.zeros((frames, 4), np.float32)
        self.grasp_left = np.zeros((frames, MAX_GRASP), np.int64)
        self.grasp_right = np.zeros((frames, MAX_GRASP), np.int64)
        self.grasp_left_count = np.zeros(frames, np.int64)
        self.grasp_right_count = np.zeros(frames, np.int64)
        self.circle_type = 0
        self.effector_start = np.zeros(4, np.float32)
        self.effector_speed = 0.0
        self.sample_flag = self.towards_flag = 0
        self._spheres = spheres

    def pushing(self, origin: np.ndarray, radius: float, speed: float, near_bag: bool, towards_bag: bool) -> None:
        self.effector_start = np.array([*origin, radius], np.float32)
        self.effector_speed = speed
        self.sample_flag, self.towards_flag = int(near_bag), int(towards_bag)

    def frame(self, k: int, world: BagWorld) -> None:
        self.cloth.append(world.vertices.astype(np.float32))
        self.cloth_velocity.append(world.vertex_velocities.astype(np.float32))
        spheres = world.spheres()
        self.rigid.append(spheres.astype(np.float32).reshape(self._spheres, 4))
        self.rigid_velocity.append(world.sphere_velocities().astype(np.float32).reshape(self._spheres, 3))
        if world.spec.effector_radius is not None:
            self.effector[k] = [*world.effector(), world.spec.effector_radius]
        for side, indices, counts in (("left", self.grasp_left, self.grasp_left_count),
                                      ("right", self.grasp_right, self.grasp_right_count)):  # fmt: skip
            if world.grasped[side]:
                held = world.grasp_vertices(side)
                indices[k, : len(held)] = held
                counts[k] = len(held)

    def trajectory(self, task: Task) -> Trajectory:
        return Trajectory(
            name="",
            cloth=np.stack(self.cloth),
            cloth_velocity=np.stack(self.cloth_velocity),
            rigid=np.stack(self.rigid),
            rigid_velocity=np.stack(self.rigid_velocity),
            effector=self.effector,
            grasp_left=self.grasp_left,
            grasp_left_count=self.grasp_left_count,
            grasp_right=self.grasp_right,
            grasp_right_count=self.grasp_right_count,
            bend=OBI_BEND[task.stiffness],
            dist=1.0,
            ball_inside=int(task.sphere_inside),
            circle_type=self.circle_type,
            effector_speed=self.effector_speed,
            effector_start=self.effector_start,
            sample_flag=self.sample_flag,
            towards_flag=self.towards_flag,
        )
