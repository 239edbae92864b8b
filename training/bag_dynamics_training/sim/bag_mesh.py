# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""A procedurally generated tote bag: triangle mesh, keypoints, grasp regions.

REP 103 (metres, z up); the bag stands on z = 0, its opening faces up, its
front panel faces +x. Four walls (front x = +depth/2, back, left y =
+width/2, right) form one grid around the bag, the bottom is a grid sharing
the walls' lowest ring, the top is open with the walls' highest ring as its
rim, and each of the front and back rims carries a handle: a semicircular
strip in the panel's plane whose two ends are rim vertices. The *left* handle
is the front one, the *right* handle the back one.

``spacing`` sets the resolution: 0.02 m gives about 650 vertices, 0.0125 m
about the published mesh's 1277.

The 31 keypoints follow the published layout: 12 on the front (a 3 x 3 grid
on the panel and 3 on its handle), 12 on the back, 3 on each side wall (a
column), 1 at the bottom centre, with 52 physical-connection edges between
neighbours.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bag_dynamics_training.errors import ConfigError
from bag_dynamics_training.keypoints import KeypointSpec

GRASP_VERTICES = 8  # per handle: the reference takes the hand at graspind[5]


@dataclass(frozen=True)
class BagShape:
    width: float = 0.30  # along y (between the side walls)
    depth: float = 0.12  # along x (between front and back)
    height: float = 0.24
    handle_radius: float = 0.07  # inner radius of the handle arch
    spacing: float = 0.02  # target edge length: the resolution

    def __post_init__(self) -> None:
        if min(self.width, self.depth, self.height, self.handle_radius, self.spacing) <= 0:
            raise ConfigError(f"bag dimensions must be positive: {self}")
        if self.spacing > min(self.depth, self.height) / 3:
            raise ConfigError(f"spacing {self.spacing} is too coarse for a {self.depth} x {self.height} bag")
        if self.handle_radius + 2 * self.spacing > self.width / 2:
            raise ConfigError(f"handle radius {self.handle_radius} does not fit on a {self.width} m wide panel")


@dataclass(frozen=True)
class BagMesh:
    shape: BagShape
    vertices: np.ndarray  # float64 (V, 3)
    faces: np.ndarray  # int64 (F, 3)
    grasp_left: np.ndarray  # int64 (GRASP_VERTICES,) front handle top; [5] is the hand vertex
    grasp_right: np.ndarray  # int64 (GRASP_VERTICES,) back handle top
    spec: KeypointSpec

    @property
    def num_vertices(self) -> int:
        return len(self.vertices)


def build_bag(shape: BagShape = BagShape()) -> BagMesh:
    w, d, h, s = shape.width, shape.depth, shape.height, shape.spacing
    nw, nd, nz = max(2, round(w / s)), max(2, round(d / s)), max(3, round(h / s))
    vertices: list[tuple[float, float, float]] = []

    # The wall loop, counter-clockwise seen from above, starting at the front-right corner.
    loop: list[tuple[float, float]] = []
    loop += [(d / 2, -w / 2 + w * k / nw) for k in range(nw)]  # front, y increasing
    loop += [(d / 2 - d * k / nd, w / 2) for k in range(nd)]  # left, x decreasing
    loop += [(-d / 2, w / 2 - w * k / nw) for k in range(nw)]  # back, y decreasing
    loop += [(-d / 2 + d * k / nd, -w / 2) for k in range(nd)]  # right, x increasing
    p = len(loop)
    for row in range(nz + 1):
        z = h * row / nz
        vertices += [(x, y, z) for x, y in loop]

    def wall(row: int, col: int) -> int:
        return row * p + col % p

    faces = []
    for row in range(nz):
        for col in range(p):
            a, b, c, e = wall(row, col), wall(row, col + 1), wall(row + 1, col + 1), wall(row + 1, col)
            faces += [(a, b, c), (a, c, e)]

    # Bottom: a grid whose border is the walls' lowest ring.
    def border_col(i: int, j: int) -> int | None:  # i along x (0 = back), j along y (0 = right)
        if i == nd:  # front
            return j
        if j == nw:  # left
            return nw + (nd - i)
        if i == 0:  # back
            return nw + nd + (nw - j)
        if j == 0:  # right
            return (2 * nw + nd + i) % p
        return None

    bottom = np.zeros((nd + 1, nw + 1), dtype=np.int64)
    for i in range(nd + 1):
        for j in range(nw + 1):
            col = border_col(i, j)
            if col is None:
                bottom[i, j] = len(vertices)
                vertices.append((-d / 2 + d * i / nd, -w / 2 + w * j / nw, 0.0))
            else:
                bottom[i, j] = wall(0, col)
    for i in range(nd):
        for j in range(nw):
            a, b, c, e = bottom[i, j], bottom[i + 1, j], bottom[i + 1, j + 1], bottom[i, j + 1]
            faces += [(a, c, b), (a, e, c)]

    # Handles: a semicircular strip on each of the front and back rims.
    rim = nz
    k_inner = min(range(1, nw // 2), key=lambda k: abs(abs(-w / 2 + w * k / nw) - shape.handle_radius))
    r_in = abs(-w / 2 + w * k_inner / nw)
    r_out = abs(-w / 2 + w * (k_inner - 1) / nw)
    arcs = max(4, round(math.pi * (r_in + r_out) / 2 / s))
    grasps = []
    handle_keypoints = []
    for side, x, first in (("front", d / 2, 0), ("back", -d / 2, nw + nd)):
        sign = 1.0 if side == "front" else -1.0  # the loop runs +y on the front, -y on the back

        def rim_vertex(y: float, first: int = first, sign: float = sign) -> int:
            k = round((sign * y + w / 2) / w * nw)
            return wall(rim, first + k)

        rails: dict[str, list[int]] = {"in": [], "out": []}
        angles = [math.pi * j / arcs for j in range(arcs + 1)]
        for rail, radius in (("in", r_in), ("out", r_out)):
            for j, theta in enumerate(angles):
                y, z = radius * math.cos(theta), h + radius * math.sin(theta)
                if j in (0, arcs):
                    rails[rail].append(rim_vertex(y))
                else:
                    rails[rail].append(len(vertices))
                    vertices.append((x, y, z))
        for j in range(arcs):
            a, b, c, e = rails["in"][j], rails["in"][j + 1], rails["out"][j + 1], rails["out"][j]
            faces += [(a, b, c), (a, c, e)] if side == "front" else [(a, c, b), (a, e, c)]
        # Grasp region: the vertices nearest the arch's top, the nearest first.
        top = np.array([x, 0.0, h + (r_in + r_out) / 2])
        arch = np.array(rails["in"][1:-1] + rails["out"][1:-1])
        order = np.argsort(np.linalg.norm(np.asarray(vertices)[arch] - top, axis=1), kind="stable")
        grasp = arch[order[:GRASP_VERTICES]]
        grasps.append(np.roll(grasp, 5))  # put the top vertex at [5], where the reference reads the hand
        handle_keypoints.append([rails["in"][round(arcs * f)] for f in (0.25, 0.5, 0.75)])

    points = np.asarray(vertices, dtype=np.float64)
    committed = committed_spec(len(points))
    spec = _keypoints(points, shape, handle_keypoints, set(committed.keypoint_indices) if committed else set())
    if committed is not None and spec != committed:
        raise ConfigError(f"the {len(points)}-vertex mesh no longer fits its committed keypoint spec "
                          f"({spec.difference(committed)}): the mesh generator changed")  # fmt: skip
    return BagMesh(shape, points, np.asarray(faces, np.int64), grasps[0], grasps[1], spec)


TIE = 1e-9  # m: vertices this much farther from a keypoint's target than the nearest are as near


def committed_spec(vertices: int) -> KeypointSpec | None:
    """The keypoint spec committed bundles of this mesh resolution were trained on, if any."""
    import json
    from importlib import resources

    text = resources.files("bag_dynamics_training.resources").joinpath("generated_keypoints.json").read_text()
    spec = json.loads(text).get(str(vertices))
    return None if spec is None else KeypointSpec.from_dict(spec, f"generated_keypoints.json: {vertices}")


def _nearest(points: np.ndarray, target: tuple[float, float, float], taken: set[int], prefer: set[int]) -> int:
    """The free vertex nearest ``target``; among equally near ones (a symmetric mesh has many) one in
    ``prefer``, else the lowest index, so the choice is the same on every CPU (an unstable sort's is not)."""
    distance = np.linalg.norm(points - np.asarray(target), axis=1)
    free = np.array([i for i in range(len(points)) if i not in taken])
    nearest = free[distance[free] <= distance[free].min() + TIE]
    preferred = [int(i) for i in nearest if int(i) in prefer]
    return preferred[0] if preferred else int(nearest.min())


def _keypoints(points: np.ndarray, shape: BagShape, handles: list[list[int]], prefer: set[int]) -> KeypointSpec:
    w, d, h = shape.width, shape.depth, shape.height
    taken: set[int] = set()

    def pick(target: tuple[float, float, float]) -> int:
        index = _nearest(points, target, taken, prefer)
        taken.add(index)
        return index

    rows = (0.2 * h, 0.55 * h, h)
    groups: dict[str, list[int]] = {}
    grids: dict[str, list[list[int]]] = {}
    for side, x, ys in (("front", d / 2, (w / 3, 0.0, -w / 3)), ("back", -d / 2, (w / 3, 0.0, -w / 3))):
        grid = [[pick((x, y, z)) for y in ys] for z in rows]  # grid[row][col], col 0 at +y (left)
        grids[side] = grid
        handle = handles[0 if side == "front" else 1]
        taken.update(handle)
        groups[side] = [v for row in grid for v in row] + list(handle)
    for side, y in (("left", w / 2), ("right", -w / 2)):
        groups[side] = [pick((0.0, y, z)) for z in rows]
    groups["bottom"] = [pick((0.0, 0.0, 0.0))]

    edges: list[tuple[int, int]] = []
    for side in ("front", "back"):
        grid = grids[side]
        for r in range(3):
            edges += [(grid[r][c], grid[r][c + 1]) for c in range(2)]
        for c in range(3):
            edges += [(grid[r][c], grid[r + 1][c]) for r in range(2)]
        a, top, b = groups[side][9:]
        # The arch's quarter point a (at +y) joins the rim keypoint of column 0 (+y), b that of column 2.
        edges += [(a, top), (top, b), (a, grid[2][0]), (b, grid[2][2])]
    for side, col in (("left", 0), ("right", 2)):
        column = groups[side]
        edges += [(column[0], column[1]), (column[1], column[2])]
        for panel in ("front", "back"):
            edges += [(column[r], grids[panel][r][col]) for r in range(3)]
    centre = groups["bottom"][0]
    edges += [(centre, grids["front"][0][1]), (centre, grids["back"][0][1]), (centre, groups["left"][0]),
              (centre, groups["right"][0])]  # fmt: skip
    order = [v for g in ("front", "back", "left", "right", "bottom") for v in groups[g]]
    return KeypointSpec(
        mesh_vertices=len(points),
        keypoint_indices=tuple(order),
        edges=tuple(edges),
        groups={g: tuple(v) for g, v in groups.items()},
        handle_keypoint_indices=tuple(handles[0] + handles[1]),
        description=f"Keypoints of the generated tote bag ({len(points)} vertices, spacing {shape.spacing} m).",
    )
