"""The MuJoCo scene on a coarse mesh: grasping, releasing, stiffness."""

import numpy as np
from bag_dynamics_training.sim.bag_mesh import BagShape, build_bag
from bag_dynamics_training.sim.world import MATERIALS, BagWorld, SceneSpec, SphereSpec

MESH = build_bag(BagShape(spacing=0.03))


def _world(material="soft", **kw):
    return BagWorld(SceneSpec(MESH, MATERIALS[material], **kw))


def test_grasped_vertices_track_a_moving_hand():
    world = _world()
    world.step(40)
    start = world.vertices[MESH.grasp_left].copy()
    steps = 80  # 0.5 s, 8 cm along x and 4 cm up
    for k in range(1, steps + 1):
        world.set_hand("left", np.array([0.08, 0.0, 0.04]) * k / steps)
        world.step()
        assert world.hand_target_error("left") < 0.006
    moved = world.vertices[MESH.grasp_left] - start
    np.testing.assert_allclose(moved.mean(0), [0.08, 0.0, 0.04], atol=0.006)
    assert world.hand_target_error("right") < 0.004 and not world.unstable()


def test_released_handle_falls_and_regrasp_holds_it_there():
    world = _world()
    world.step(40)
    top = world.vertices[MESH.grasp_right, 2].mean()
    world.release("right")
    world.step(120)
    fallen = world.vertices[MESH.grasp_right, 2].mean()
    assert fallen < top - 0.02
    world.grasp("right")
    held = world.vertices[MESH.grasp_right].copy()
    world.step(80)
    assert np.linalg.norm(world.vertices[MESH.grasp_right] - held, axis=1).max() < 0.006


def test_stiff_bends_less_than_soft():
    sag = {}
    for material in ("soft", "stiff"):
        world = _world(material)
        rest = world.vertices.copy()
        world.step(160)  # 1 s held by both handles
        sag[material] = np.linalg.norm(world.vertices - rest, axis=1).mean()
        assert not world.unstable()
    assert sag["soft"] > 2 * sag["stiff"], sag


def test_effector_pushes_a_sphere():
    world = _world(spheres=[SphereSpec((0.3, 0.3, 0.03), 0.03)], effector_radius=0.03)
    start = np.array([0.3, 0.18, 0.032])
    for k in range(160):
        world.set_effector(start + np.array([0.0, 0.15, 0.0]) * k / 160)
        world.step()
    sphere = world.spheres()[0]
    assert sphere[1] > 0.33 and sphere[2] > 0.02  # pushed along +y, still on the table
