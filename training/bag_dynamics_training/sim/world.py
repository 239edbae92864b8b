# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""The MuJoCo scene: a table, the bag as a 2D flex, free spheres, a kinematic
sphere effector and two kinematic hands that grasp handle vertices.

Settings measured to work with MuJoCo 4.0.1 flex here: the ``discrete``
integrator with the CG solver at 300 iterations (the implicit integrators and
PGS refuse flex elasticity; fewer CG iterations let a sphere push the cloth
into the table), ``elastic2d="both"`` shell elasticity, no self collision.
Soft and stiff bags differ in shell thickness: bending stiffness grows with
its cube (27x for 3x), stretching only linearly.

A hand grasps with one ``connect`` equality per grasped vertex; grasping at
run time rewrites the equality's anchor in the hand's frame so the vertices
are held where they are, and releasing deactivates them. Instability is read
from MuJoCo's warning counters (it resets itself on NaN, so NaN is never seen).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from bag_dynamics_training.errors import ConfigError
from bag_dynamics_training.sim.bag_mesh import BagMesh

TABLE_CLEARANCE = 0.003  # the bag's bottom starts this far above the table


@dataclass(frozen=True)
class Material:
    young: float
    thickness: float
    poisson: float = 0.3
    damping: float = 0.002

    def __post_init__(self) -> None:
        if self.young <= 0 or self.thickness <= 0 or not 0 <= self.poisson < 0.5 or self.damping < 0:
            raise ConfigError(f"bad material {self}")


MATERIALS = {"soft": Material(young=2e5, thickness=0.0015), "stiff": Material(young=2e5, thickness=0.0045)}


@dataclass(frozen=True)
class PhysicsConfig:
    timestep: float = 0.00625  # 16 steps per 0.1 s frame
    iterations: int = 300
    tolerance: float = 1e-8  # the solver's (MuJoCo's default): it stops early below this
    ls_iterations: int = 50  # line-search iterations per solver iteration (MuJoCo's default)
    vertex_radius: float = 0.003
    bag_mass: float = 0.15
    sphere_density: float = 300.0  # kg/m^3: light foam-like spheres the bag can hold
    grasp_solref: tuple[float, float] = (0.003, 1.0)
    friction: float = 0.8

    def __post_init__(self) -> None:
        if (self.timestep <= 0 or self.iterations < 1 or self.vertex_radius <= 0 or self.bag_mass <= 0
                or self.tolerance < 0 or self.ls_iterations < 1):  # fmt: skip
            raise ConfigError(f"bad physics config {self}")


@dataclass(frozen=True)
class SphereSpec:
    position: tuple[float, float, float]
    radius: float


@dataclass
class SceneSpec:
    mesh: BagMesh
    material: Material
    spheres: list[SphereSpec] = field(default_factory=list)
    effector_radius: float | None = None  # a pushing effector when set
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)


def scene_xml(spec: SceneSpec) -> str:
    p = spec.physics
    points = spec.mesh.vertices + np.array([0.0, 0.0, TABLE_CLEARANCE])
    point = " ".join(f"{x:.6f}" for x in points.ravel())
    element = " ".join(str(int(i)) for i in spec.mesh.faces.ravel())
    solref = f"{p.grasp_solref[0]} {p.grasp_solref[1]}"
    connects = "".join(
        f'<connect name="{side}_{k}" body1="bag_{int(v)}" body2="hand_{side}" anchor="0 0 0" solref="{solref}"/>'
        for side, vertices in (("left", spec.mesh.grasp_left), ("right", spec.mesh.grasp_right))
        for k, v in enumerate(vertices)
    )
    spheres = "".join(
        f'<body name="sphere_{i}" pos="{s.position[0]} {s.position[1]} {s.position[2]}"><freejoint/>'
        f'<geom type="sphere" size="{s.radius}" density="{p.sphere_density}" friction="{p.friction}"/></body>'
        for i, s in enumerate(spec.spheres)
    )
    effector = ""
    if spec.effector_radius is not None:
        effector = (f'<body name="effector" mocap="true" pos="0 0 -1"><geom type="sphere" size="{spec.effector_radius}"'
                    f' rgba="0.9 0.3 0.2 1"/></body>')  # fmt: skip
    m = spec.material
    return f"""<mujoco model="bag_world">
  <option timestep="{p.timestep}" integrator="discrete" solver="CG" iterations="{p.iterations}"
          tolerance="{p.tolerance}" ls_iterations="{p.ls_iterations}"/>
  <worldbody>
    <geom name="table" type="plane" size="2 2 0.01" friction="{p.friction}"/>
    <body name="hand_left" mocap="true" pos="0 0 0"/>
    <body name="hand_right" mocap="true" pos="0 0 0"/>
    {effector}{spheres}
    <flexcomp name="bag" type="direct" dim="2" point="{point}" element="{element}" radius="{p.vertex_radius}"
              mass="{p.bag_mass}" rgba="0.3 0.5 0.8 1">
      <elasticity young="{m.young}" poisson="{m.poisson}" thickness="{m.thickness}" damping="{m.damping}"
                  elastic2d="both"/>
      <contact selfcollide="none" condim="3" friction="{p.friction}"/>
    </flexcomp>
  </worldbody>
  <equality>{connects}</equality>
</mujoco>"""


class BagWorld:
    """A live simulation of one scene."""

    steps_taken = 0  # physics steps of every world in this process (for benchmarks)

    def __init__(self, spec: SceneSpec) -> None:
        self.spec = spec
        self.model = mujoco.MjModel.from_xml_string(scene_xml(spec))
        self.data = mujoco.MjData(self.model)
        body = self.model.body
        self._hand = {side: self.model.body_mocapid[body(f"hand_{side}").id] for side in ("left", "right")}
        self._effector = self.model.body_mocapid[body("effector").id] if spec.effector_radius is not None else None
        self._equalities = {
            side: np.array([self.model.equality(f"{side}_{k}").id for k in range(len(vertices))])
            for side, vertices in (("left", spec.mesh.grasp_left), ("right", spec.mesh.grasp_right))
        }
        self._sphere_qpos = [self.model.jnt_qposadr[self.model.body(f"sphere_{i}").jntadr[0]]
                             for i in range(len(spec.spheres))]  # fmt: skip
        self._sphere_dof = [self.model.jnt_dofadr[self.model.body(f"sphere_{i}").jntadr[0]]
                            for i in range(len(spec.spheres))]  # fmt: skip
        self.grasped = {"left": True, "right": True}
        self._bag_qpos, self._bag_dofs = self._bag_joints()
        mujoco.mj_forward(self.model, self.data)

    # --- state -----------------------------------------------------------------------------
    @property
    def time(self) -> float:
        return float(self.data.time)

    @property
    def vertices(self) -> np.ndarray:
        """Vertex positions (V, 3) now (call :meth:`sync` after stepping)."""
        return self.data.flexvert_xpos.reshape(-1, 3)

    @property
    def vertex_velocities(self) -> np.ndarray:
        # Each vertex body has slide joints along x, y, z, in vertex order.
        return self.data.qvel[self._bag_dofs].reshape(-1, 3)

    def sync(self) -> None:
        """Recompute positions from the integrated state: mj_step computes them
        before integrating, so after a step they lag by one timestep."""
        mujoco.mj_fwdPosition(self.model, self.data)

    def spheres(self) -> np.ndarray:
        """float (M, 4): centre and radius of each free sphere."""
        out = np.zeros((len(self._sphere_qpos), 4))
        for i, adr in enumerate(self._sphere_qpos):
            out[i, :3] = self.data.qpos[adr : adr + 3]
            out[i, 3] = self.spec.spheres[i].radius
        return out

    def sphere_velocities(self) -> np.ndarray:
        return np.array([self.data.qvel[adr : adr + 3] for adr in self._sphere_dof]).reshape(-1, 3)

    def speeds(self) -> tuple[float, float]:
        """(mean, max) speed in m/s over the bag's vertices and the sphere centres."""
        speeds = np.linalg.norm(self.vertex_velocities, axis=1)
        if self._sphere_dof:
            speeds = np.concatenate([speeds, np.linalg.norm(self.sphere_velocities(), axis=1)])
        return float(speeds.mean()), float(speeds.max())

    def sphere_state(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """(qpos (7,), qvel (6,)) of sphere i's free joint."""
        q, v = self._sphere_qpos[i], self._sphere_dof[i]
        return self.data.qpos[q : q + 7].copy(), self.data.qvel[v : v + 6].copy()

    def set_sphere_state(self, i: int, qpos: np.ndarray, qvel: np.ndarray) -> None:
        q, v = self._sphere_qpos[i], self._sphere_dof[i]
        self.data.qpos[q : q + 7] = qpos
        self.data.qvel[v : v + 6] = qvel
        mujoco.mj_forward(self.model, self.data)

    def hand(self, side: str) -> np.ndarray:
        return self.data.mocap_pos[self._hand[side]].copy()

    def effector(self) -> np.ndarray:
        if self._effector is None:
            return np.zeros(3)
        return self.data.mocap_pos[self._effector].copy()

    def grasp_vertices(self, side: str) -> np.ndarray:
        return self.spec.mesh.grasp_left if side == "left" else self.spec.mesh.grasp_right

    def hand_target_error(self, side: str) -> float:
        """Largest distance (m) between a grasped vertex and where its hand holds it."""
        ids = self._equalities[side]
        held = self.data.mocap_pos[self._hand[side]] + self.model.eq_data[ids, 3:6]
        return float(np.linalg.norm(self.vertices[self.grasp_vertices(side)] - held, axis=1).max())

    def unstable(self) -> bool:
        return self.data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number > 0

    # --- control ---------------------------------------------------------------------------
    def set_hand(self, side: str, position: np.ndarray) -> None:
        self.data.mocap_pos[self._hand[side]] = position

    def set_effector(self, position: np.ndarray) -> None:
        if self._effector is None:
            raise ConfigError("this scene has no effector")
        self.data.mocap_pos[self._effector] = position

    def release(self, side: str) -> None:
        self.data.eq_active[self._equalities[side]] = 0
        self.grasped[side] = False

    def grasp(self, side: str) -> None:
        """Hold the handle's grasp vertices where they are now; the hand moves
        to the reference's hand vertex (the 6th grasped one)."""
        vertices = self.vertices[self.grasp_vertices(side)]
        hand = vertices[5]
        self.data.mocap_pos[self._hand[side]] = hand
        ids = self._equalities[side]
        self.model.eq_data[ids, 0:3] = 0.0
        self.model.eq_data[ids, 3:6] = vertices - hand
        self.data.eq_active[ids] = 1
        self.grasped[side] = True

    def step(self, n: int = 1, *, sync: bool = True) -> None:
        """``n`` physics steps; ``sync=False`` leaves the positions one step
        behind (mj_step recomputes them itself), for steps nothing reads between."""
        for _ in range(n):
            mujoco.mj_step(self.model, self.data)
        BagWorld.steps_taken += n
        if sync:
            self.sync()

    def bag_state(self) -> tuple[np.ndarray, np.ndarray]:
        """(qpos, qvel) of the bag's vertex joints only (spheres excluded)."""
        return self.data.qpos[self._bag_qpos].copy(), self.data.qvel[self._bag_dofs].copy()

    def set_bag_state(self, qpos: np.ndarray, qvel: np.ndarray) -> None:
        self.data.qpos[self._bag_qpos] = qpos
        self.data.qvel[self._bag_dofs] = qvel
        mujoco.mj_forward(self.model, self.data)

    def _bag_joints(self) -> tuple[np.ndarray, np.ndarray]:
        # flexcomp vertex bodies carry slide joints; the spheres' free joints are the only others.
        joints = np.flatnonzero(self.model.jnt_type == mujoco.mjtJoint.mjJNT_SLIDE)
        return self.model.jnt_qposadr[joints], self.model.jnt_dofadr[joints]
