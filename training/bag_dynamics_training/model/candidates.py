# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""One scene rolled out under N candidate action trajectories as one batch:
what a planner asks of a bundle's predictor (the node's predict_rollouts
service and :mod:`bag_dynamics_training.planning` both call this)."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import torch

from bag_dynamics_training.scene import SceneState


def rollout_candidates(
    predictor: torch.jit.ScriptModule,
    connectivity: torch.Tensor,
    mode: int,
    steps: int,
    state: SceneState,
    trajectories: np.ndarray,
    action_radii: np.ndarray,
    device: str | torch.device = "cpu",
    *,
    chunk: int | None = None,
    check: Callable[[], None] | None = None,
    chunk_seconds: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """``state``: the scene's K keypoints and M spheres; ``trajectories`` (N, steps + 1, 3) and
    ``action_radii`` (N,). Returns (keypoints (N, T, K, 3), spheres (N, T, M, 3)) as float32 arrays.

    With ``chunk``, the candidates are rolled out ``chunk`` at a time and ``check`` is called before
    each chunk (it raises to stop: a node leaving the active state); the outputs equal one batch's.
    With ``chunk_seconds`` too, ``chunk`` is the largest chunk: the first is one candidate, and each next
    one as many as the last one's pace fits in ``chunk_seconds``, so that a stop waits about that long
    however loaded the machine is."""
    n = trajectories.shape[0]
    largest = n if chunk is None else max(1, int(chunk))
    adaptive = chunk_seconds is not None and chunk is not None
    size = 1 if adaptive else largest

    kps, sps = [], []
    start = 0
    while start < n:
        if check is not None:
            check()
        stop = min(start + size, n)
        part, b = slice(start, stop), stop - start
        began = time.perf_counter()
        s = state.repeated(b, device)
        with torch.inference_mode():
            kp, sp = predictor.rollout(
                mode,
                steps,
                s["keypoints"],
                s["grasped"],
                connectivity.to(device),
                s["spheres"],
                s["sphere_radii"],
                s["sphere_mask"],
                torch.from_numpy(np.ascontiguousarray(trajectories[part], dtype=np.float32)).to(device),
                torch.from_numpy(np.asarray(action_radii[part], dtype=np.float32)).to(device),
                s["previous_keypoints"],
                s["previous_spheres"],
            )
        kps.append(kp.cpu().numpy())
        sps.append(sp.cpu().numpy())
        start = stop
        if adaptive:
            per_candidate = max(time.perf_counter() - began, 1e-9) / b
            size = int(min(max(1, chunk_seconds // per_candidate), largest))
    return np.concatenate(kps), np.concatenate(sps)
