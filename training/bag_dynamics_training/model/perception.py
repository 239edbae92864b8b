# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""What a perception stack must send a bundle: its keypoints, in order.

The node takes a keypoint cloud of exactly K points in the bundle's keypoint
order, each with its grasp flag, in the bundle's z-up frame. This module
reads that contract out of a bundle: per keypoint its position in the order,
its mesh vertex, its group (part of the bag) and whether it is on a handle,
its position in the rest template (the mean rest shape about its centroid,
for bundles with mesh-space inputs), and the keypoint connectivity, so that
a perception engineer can match detections to keypoints (``bagdyn
keypoints BUNDLE``).
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from bag_dynamics_training.model.bundle import Bundle


def keypoint_table(bundle: Bundle) -> dict[str, Any]:
    """The bundle's keypoint contract as plain data (JSON-ready)."""
    spec = bundle.spec
    group_of = {vertex: name for name, members in spec.groups.items() for vertex in members}
    handles = set(spec.handle_keypoint_indices)
    template = bundle.module("ppm", 1).template.numpy()
    has_template = template.shape == (spec.num_keypoints, 3)
    keypoints = []
    for k, vertex in enumerate(spec.keypoint_indices):
        row: dict[str, Any] = {"index": k, "vertex": int(vertex), "group": group_of.get(vertex, ""),
                               "handle": vertex in handles}  # fmt: skip
        if has_template:
            row["rest_m"] = [round(float(v), 5) for v in template[k]]
        keypoints.append(row)
    edges = sorted({tuple(sorted((int(a), int(b)))) for a, b in np.argwhere(spec.connectivity())})
    return {
        "task": bundle.task_index,
        "frame": bundle.frame,
        "time_step_s": bundle.time_step,
        "inputs": bundle.manifest.get("inputs", "single-frame"),
        "num_keypoints": spec.num_keypoints,
        "keypoints": keypoints,
        "edges": [list(e) for e in edges],
    }


def text(table: dict[str, Any]) -> str:
    """The table for a terminal."""
    history = table["inputs"] == "history"
    lines = [
        f"task {table['task']}: {table['num_keypoints']} keypoints per cloud, in this order, in frame "
        f"'{table['frame']}' (z up), one cloud every {table['time_step_s']:g} s"
        + ("; the previous clouds too (motion history)" if history else ""),
        "",
        f"{'index':>5}  {'vertex':>6}  {'group':<14} {'handle':<6}  rest position (m, about the centroid)",
    ]
    for row in table["keypoints"]:
        rest = " ".join(f"{v:+.3f}" for v in row["rest_m"]) if "rest_m" in row else "(not in this bundle)"
        lines.append(f"{row['index']:>5}  {row['vertex']:>6}  {row['group'] or '-':<14} "
                     f"{'yes' if row['handle'] else '':<6}  {rest}")  # fmt: skip
    lines += ["", "connected keypoints (index pairs): " + ", ".join(f"{a}-{b}" for a, b in table["edges"])]
    return "\n".join(lines)


def as_json(table: dict[str, Any]) -> str:
    return json.dumps(table, indent=1)
