# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Pictures of a trajectory: the mesh, keypoints, spheres and effector at a
few frames, drawn with matplotlib (works without a GPU or display)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from bag_dynamics_training.bags.convert import spec_for
from bag_dynamics_training.hdf5_layout import TaskFile
from bag_dynamics_training.tasks import parse_file_name
from bag_dynamics_training.topology import bag_faces


def render_trajectory(h5_path: Path | str, trajectory: int, frames: Sequence[int], out: Path | str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    h5_path, out = Path(h5_path), Path(out)
    task, split = parse_file_name(h5_path.name)
    with TaskFile(h5_path) as task_file:
        spec = spec_for(h5_path, task_file, None)
        t = task_file.trajectory(trajectory)
        faces = bag_faces(h5_path.parent / f"topo_{split}.pkl", task_file.num_vertices)
    frames = [f for f in frames if 0 <= f < t.num_frames] or [0, t.num_frames - 1]
    keypoints = list(spec.keypoint_indices)
    everything = np.concatenate([t.cloth.reshape(-1, 3), t.rigid[..., :3].reshape(-1, 3)])
    low, high = everything.min(0), everything.max(0)
    centre, half = (low + high) / 2, (high - low).max() / 2 + 0.02

    fig = plt.figure(figsize=(4 * len(frames), 4.4))
    for column, frame in enumerate(frames, start=1):
        ax = fig.add_subplot(1, len(frames), column, projection="3d")
        v = t.cloth[frame]
        ax.plot_trisurf(v[:, 0], v[:, 1], v[:, 2], triangles=faces, color=(0.35, 0.55, 0.85, 0.35),
                        edgecolor=(0.2, 0.3, 0.5, 0.25), linewidth=0.2)  # fmt: skip
        kp = v[keypoints]
        ax.scatter(kp[:, 0], kp[:, 1], kp[:, 2], color="crimson", s=10, depthshade=False, label="keypoints")
        for sphere in t.rigid[frame]:
            _sphere(ax, sphere[:3], sphere[3], "darkorange")
        if t.effector[frame, 3] > 0:
            _sphere(ax, t.effector[frame, :3], t.effector[frame, 3], "forestgreen")
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] - half, centre[1] + half)
        ax.set_zlim(max(0.0, centre[2] - half), max(0.0, centre[2] - half) + 2 * half)
        ax.set_box_aspect((1, 1, 1))
        ax.set_title(f"t = {frame * 0.1:.1f} s")
        ax.set_xlabel("x")
        ax.set_ylabel("y")
    fig.suptitle(f"{task.describe()} — {split} trajectory {trajectory}")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def _sphere(ax: object, centre: np.ndarray, radius: float, color: str) -> None:
    u, w = np.meshgrid(np.linspace(0, 2 * np.pi, 16), np.linspace(0, np.pi, 9))
    ax.plot_surface(centre[0] + radius * np.cos(u) * np.sin(w), centre[1] + radius * np.sin(u) * np.sin(w),
                    centre[2] + radius * np.cos(w), color=color, alpha=0.8, linewidth=0)  # fmt: skip
