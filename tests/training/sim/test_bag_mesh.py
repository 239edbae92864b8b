from collections import Counter

import numpy as np
import pytest
from bag_dynamics_training.errors import ConfigError
from bag_dynamics_training.sim.bag_mesh import GRASP_VERTICES, BagShape, build_bag


@pytest.mark.parametrize("spacing", [0.03, 0.02, 0.0145])
def test_mesh_is_clean(spacing):
    mesh = build_bag(BagShape(spacing=spacing))
    v, f = mesh.vertices, mesh.faces
    assert len(np.unique(np.round(v, 6), axis=0)) == len(v)  # no duplicated vertices
    assert set(np.unique(f)) == set(range(len(v)))  # every vertex in a face
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    assert area.min() > 1e-5
    edges = Counter(tuple(sorted(e)) for t in f for e in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0])))
    assert max(edges.values()) <= 2
    assert v[:, 2].min() == 0.0 and v[:, 2].max() > mesh.shape.height  # handles rise above the rim


def test_resolution_sets_the_vertex_count():
    counts = [build_bag(BagShape(spacing=s)).num_vertices for s in (0.03, 0.02, 0.0145)]
    assert counts[0] < counts[1] < counts[2]
    assert 600 <= counts[1] <= 700  # the default, for speed
    assert abs(counts[2] - 1277) < 100  # about the paper's mesh


def test_keypoints_follow_the_published_layout():
    mesh = build_bag()
    spec = mesh.spec
    assert {g: len(v) for g, v in spec.groups.items()} == {"front": 12, "back": 12, "left": 3, "right": 3, "bottom": 1}
    assert spec.num_keypoints == 31 and len(spec.edges) == 52 and len(spec.handle_keypoint_indices) == 6
    v = mesh.vertices
    assert (v[list(spec.groups["front"][:9]), 0] > 0).all() and (v[list(spec.groups["back"][:9]), 0] < 0).all()
    assert (v[list(spec.groups["left"]), 1] > 0).all() and (v[list(spec.groups["right"]), 1] < 0).all()
    assert (v[list(spec.handle_keypoint_indices), 2] > mesh.shape.height).all()
    # Every keypoint has a neighbour: the graph of physical connections is connected.
    c = spec.connectivity()
    reached, frontier = {0}, [0]
    while frontier:
        i = frontier.pop()
        for j in np.flatnonzero(c[i]):
            if int(j) not in reached:
                reached.add(int(j))
                frontier.append(int(j))
    assert len(reached) == 31


def test_grasp_regions_are_the_handle_tops():
    mesh = build_bag()
    for grasp, x in ((mesh.grasp_left, mesh.shape.depth / 2), (mesh.grasp_right, -mesh.shape.depth / 2)):
        assert len(grasp) == GRASP_VERTICES
        top = mesh.vertices[grasp]
        np.testing.assert_allclose(top[:, 0], x)
        assert (top[:, 2] > mesh.shape.height + 0.05).all()
        # The hand vertex (the reference's graspind[5]) is the one nearest the top of the arch.
        assert abs(top[5, 1]) == np.abs(top[:, 1]).min()


def test_bad_shapes_are_refused():
    with pytest.raises(ConfigError, match="too coarse"):
        BagShape(spacing=0.08)
    with pytest.raises(ConfigError, match="does not fit"):
        BagShape(handle_radius=0.2)


def test_keypoints_among_equally_near_vertices_are_chosen_the_same_way_everywhere():
    """numpy's argsort is free to order exact ties differently on different CPUs (it did: AVX-512 and AVX2
    machines picked neighbouring vertices); the choice is the lowest index, or a committed spec's vertex."""
    import numpy as np
    from bag_dynamics_training.sim.bag_mesh import _nearest

    points = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 2.0]])
    assert _nearest(points, (0.0, 0.0, 0.0), set(), set()) == 0
    assert _nearest(points, (0.0, 0.0, 0.0), {0}, set()) == 1
    assert _nearest(points, (0.0, 0.0, 0.0), set(), {2}) == 2
    assert _nearest(points, (0.0, 0.0, 0.0), set(), {3}) == 0  # preferred, but not among the nearest


def test_a_mesh_that_no_longer_fits_its_committed_spec_is_refused(monkeypatch):
    import dataclasses

    import pytest
    from bag_dynamics_training.errors import ConfigError
    from bag_dynamics_training.sim import bag_mesh

    committed = bag_mesh.committed_spec(664)
    assert committed is not None and bag_mesh.build_bag().spec == committed

    # Keypoint 2 committed at a vertex far from its target (a changed generator would look like this).
    def move(v: int) -> int:
        return {86: 0}.get(v, v)

    moved = dataclasses.replace(
        committed,
        keypoint_indices=tuple(map(move, committed.keypoint_indices)),
        edges=tuple((move(a), move(b)) for a, b in committed.edges),
        groups={k: tuple(map(move, v)) for k, v in committed.groups.items()},
    )
    monkeypatch.setattr(bag_mesh, "committed_spec", lambda vertices: moved)
    with pytest.raises(ConfigError, match=r"664-vertex mesh no longer fits its committed keypoint spec \(keypoint 2"):
        bag_mesh.build_bag()
