# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""
A predicted rollout as a ``visualization_msgs/MarkerArray`` for RViz and Foxglove.

Each step is a LINE_LIST of the bag's keypoint edges (namespace
``keypoints``) and a SPHERE per free sphere (namespace ``spheres``), with ids
by step and a colour that fades from the first predicted step to the last, so
one array shows the whole future. A DELETEALL first clears the previous
rollout's markers, which may have had more steps.
"""

from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Duration
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

EDGE_WIDTH = 0.003  # m
FIRST = (0.1, 0.5, 1.0)  # colour of the first predicted step (blue) ...
LAST = (1.0, 0.3, 0.1)  # ... fading to the last (orange)


def edges(connectivity: np.ndarray) -> np.ndarray:
    """(E, 2) index pairs i < j of a symmetric (K, K) connectivity."""
    i, j = np.nonzero(np.triu(np.asarray(connectivity, dtype=bool), k=1))
    return np.stack([i, j], axis=1)


def _colour(step: int, steps: int, alpha: float, fixed: tuple[float, float, float] | None = None) -> ColorRGBA:
    if fixed is not None:
        r, g, b = (float(c) for c in fixed)
        return ColorRGBA(r=r, g=g, b=b, a=float(alpha))
    f = step / max(steps - 1, 1)
    r, g, b = (float(a + f * (z - a)) for a, z in zip(FIRST, LAST, strict=True))
    return ColorRGBA(r=r, g=g, b=b, a=float(alpha))


def rollout_markers(
    header: Header,
    keypoints: np.ndarray,
    spheres: np.ndarray,
    radii: np.ndarray,
    pairs: np.ndarray,
    lifetime_s: float = 0.0,
    colour: tuple[float, float, float] | None = None,
) -> MarkerArray:
    """
    Build the markers of a rollout.

    keypoints (T, K, 3), spheres (T, M, 3), radii (M,), pairs (E, 2) -> markers;
    ``colour``: one colour for all steps instead of the fading one.
    """
    out = MarkerArray()
    out.markers.append(Marker(header=header, action=Marker.DELETEALL))
    steps = keypoints.shape[0]
    lifetime = Duration(sec=int(lifetime_s), nanosec=int((lifetime_s % 1) * 1e9))
    for t in range(steps):
        alpha = 1.0 if t == steps - 1 else 0.35
        line = Marker(header=header, ns="keypoints", id=t, type=Marker.LINE_LIST, action=Marker.ADD, lifetime=lifetime)
        line.pose.orientation.w = 1.0
        line.scale.x = EDGE_WIDTH
        line.color = _colour(t, steps, alpha, colour)
        # tolist(): plain floats (a numpy float32 in a float64 field serialises as garbage).
        for a, b in keypoints[t][pairs.reshape(-1)].reshape(-1, 2, 3).tolist():
            line.points += [Point(x=a[0], y=a[1], z=a[2]), Point(x=b[0], y=b[1], z=b[2])]
        out.markers.append(line)
        for i, (centre, radius) in enumerate(zip(spheres[t].tolist(), radii.tolist(), strict=True)):
            ball = Marker(header=header, ns="spheres", id=t * len(radii) + i, type=Marker.SPHERE, action=Marker.ADD,
                          lifetime=lifetime)  # fmt: skip
            ball.pose.position = Point(x=centre[0], y=centre[1], z=centre[2])
            ball.pose.orientation.w = 1.0
            ball.scale.x = ball.scale.y = ball.scale.z = 2.0 * radius
            ball.color = _colour(t, steps, alpha, colour)
            out.markers.append(ball)
    return out
