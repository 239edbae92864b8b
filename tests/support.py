"""Helpers shared by the tests: child processes that are always cleaned up,
and reading a child's output until a line appears."""

from __future__ import annotations

import contextlib
import os
import selectors
import signal
import subprocess
import sys
import time
from pathlib import Path

from bag_dynamics_training.keypoints import KeypointSpec
from bag_dynamics_training.sim.bag_mesh import BagShape
from bag_dynamics_training.sim.episode import SimSettings

ROOT = Path(__file__).resolve().parents[1]

# A small generated-style mesh: 40 vertices, 6 keypoints.
SMALL_SPEC = KeypointSpec(
    mesh_vertices=40,
    keypoint_indices=(3, 7, 11, 20, 25, 33),
    edges=((3, 7), (7, 11), (11, 20), (20, 25), (25, 33)),
    groups={"front": (3, 7), "back": (11, 20), "left": (25,), "right": (33,)},
    handle_keypoint_indices=(3, 11),
)


# The coarse mesh creeps longer than the default one: a standing bag with its
# right handle released still moves at 1.2 mm/s on average after 6 s (measured),
# so its rest thresholds are twice the default ones.
FAST_SIM = SimSettings(
    shape=BagShape(spacing=0.03),
    frames=11,
    settle_s=0.5,
    preroll_s=0.1,
    inside_radii=(0.04,),
    rest_speed=0.002,
    rest_peak_speed=0.012,
)


def make_bundle(path: Path, history: bool = False, serving_mode: str | None = None) -> Path:
    """A small untrained task-1 bundle of SMALL_SPEC whose APM thresholds split the nodes
    (``serving_mode``: the mode its manifest says to serve by default; none: a bundle from before that choice)."""
    import torch
    from bag_dynamics_training.model.bundle import export_bundle
    from bag_dynamics_training.model.config import ModelConfig, TrainConfig
    from bag_dynamics_training.model.modules import ActivityModel, PositionModel
    from bag_dynamics_training.scene import SceneBatch
    from bag_dynamics_training.tasks import task

    torch.manual_seed(0)
    config = ModelConfig(processing_steps=2, predict_displacement=True, motion_history=history)
    modules = {(m, h): (ActivityModel if m == "apm" else PositionModel)(config) for m in ("apm", "ppm") for h in (1, 5)}
    configs = {k: TrainConfig(module=k[0], horizon=k[1], model=config) for k in modules}
    # An untrained APM says about the same for every node: a threshold at the
    # median of its answers on scenes like the tests' splits the nodes, so
    # one-stage, two-stage and mixed-horizon outputs differ.
    g = torch.Generator().manual_seed(5)
    b, k, m = 16, SMALL_SPEC.num_keypoints, 2
    kp, sp = 0.1 * torch.randn(b, k, 3, generator=g), 0.2 * torch.randn(b, m, 3, generator=g)
    scene = SceneBatch(kp, torch.zeros(b, k, dtype=torch.bool), torch.from_numpy(SMALL_SPEC.connectivity()), sp,
                       torch.full((b, m), 0.03), torch.ones(b, m, dtype=torch.bool),
                       0.1 * torch.randn(b, 3, generator=g), 0.1 * torch.randn(b, 3, generator=g),
                       torch.full((b,), 0.03), kp, sp).tensors()  # fmt: skip
    thresholds = {}
    with torch.no_grad():
        for h in (1, 5):
            p_kp, p_sp = modules[("apm", h)].eval()(scene)
            thresholds[h] = float(torch.cat([p_kp, p_sp], dim=1).median())
    serving = {"mode": serving_mode, "chosen_on": "the test"} if serving_mode else None
    return export_bundle(path, task(1), SMALL_SPEC, modules, configs, thresholds=thresholds, serving=serving)


class ProcessPool:
    """Child processes started by a test; each is stopped (SIGINT, then SIGKILL
    to its whole process group) when the test ends."""

    def __init__(self) -> None:
        self.processes: list[subprocess.Popen] = []

    def start(self, args: list[str], **kwargs: object) -> subprocess.Popen:
        process = subprocess.Popen(
            args,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
            **kwargs,
        )
        self.processes.append(process)
        return process

    def python(self, script: Path, *args: str, **kwargs: object) -> subprocess.Popen:
        return self.start([sys.executable, str(script), *args], **kwargs)

    def stop_all(self) -> None:
        for process in self.processes:
            if process.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(process.pid, signal.SIGINT)
        for process in self.processes:
            try:
                process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(process.pid, signal.SIGKILL)
                process.wait(timeout=10)
            # The group may hold grandchildren that outlived their parent.
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(process.pid, signal.SIGKILL)
            if process.stdout:
                process.stdout.close()


def wait_for_line(process: subprocess.Popen, text: str, timeout: float = 30.0) -> list[str]:
    """Read the process's output until a line contains ``text``; return the lines.

    Reads the pipe's file descriptor itself (the rest of a read stays on the
    process for the next call): a buffered ``readline`` may pull several
    lines into Python's buffer, where ``select`` no longer sees them."""
    pending: bytearray = process.__dict__.setdefault("_pending_output", bytearray())
    lines: list[str] = []
    deadline = time.monotonic() + timeout
    fd = process.stdout.fileno()
    with selectors.DefaultSelector() as selector:
        selector.register(fd, selectors.EVENT_READ)
        while True:
            while b"\n" in pending:
                raw, _, rest = bytes(pending).partition(b"\n")
                pending[:] = rest
                lines.append(raw.decode(errors="replace") + "\n")
                if text in lines[-1]:
                    return lines
            left = deadline - time.monotonic()
            if left <= 0:
                break
            if not selector.select(timeout=left):
                continue
            chunk = os.read(fd, 65536)
            if not chunk:
                raise AssertionError(f"process exited ({process.wait()}) before printing {text!r}:\n" + "".join(lines))
            pending += chunk
    raise AssertionError(f"no line with {text!r} within {timeout} s:\n" + "".join(lines))


def kill_once(args: list[str], ready: object, what: str, timeout: float = 120.0) -> None:
    """Start ``args`` in its own process group and SIGKILL the group as soon as
    ``ready()`` is true (the test's sign that work is under way)."""
    process = subprocess.Popen(args, start_new_session=True)
    try:
        deadline = time.monotonic() + timeout
        while not ready() and time.monotonic() < deadline:
            assert process.poll() is None, f"{what} ended before it could be killed"
            time.sleep(0.01)
        os.killpg(process.pid, signal.SIGKILL)
        process.wait(timeout=10)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)


def synthetic_bags(folder: Path, counts: dict[str, int], frames: int, seed: int) -> list[Path]:
    """Small random-walk bags of task 1 on SMALL_SPEC, one per split, in ``counts`` order."""
    import numpy as np
    from bag_dynamics_training.bags.convert import convert_task_file
    from bag_dynamics_training.hdf5_layout import write_task_file
    from bag_dynamics_training.synthetic import random_trajectory
    from bag_dynamics_training.tasks import task

    rng = np.random.default_rng(seed)
    generated = folder / "gen"
    for split, n in counts.items():
        trajectories = [random_trajectory(rng, task(1), SMALL_SPEC, index=i, frames=frames) for i in range(n)]
        write_task_file(generated / task(1).file_name(split), trajectories)
    (generated / "keypoint_spec.json").write_text(SMALL_SPEC.to_json())
    return [convert_task_file(generated / task(1).file_name(s), folder / "bags", progress=False) for s in counts]


def mesh_bundle(path: Path, spec: object, task_index: int = 1) -> Path:
    """A tiny untrained bundle of a simulated mesh's keypoints (``spec``), for tests that run the simulator."""
    import torch
    from bag_dynamics_training.model.bundle import export_bundle
    from bag_dynamics_training.model.config import ModelConfig, TrainConfig
    from bag_dynamics_training.model.modules import ActivityModel, PositionModel
    from bag_dynamics_training.tasks import task

    torch.manual_seed(0)
    config = ModelConfig(processing_steps=1, predict_displacement=True)
    modules = {(m, h): (ActivityModel if m == "apm" else PositionModel)(config) for m in ("apm", "ppm") for h in (1, 5)}
    configs = {k: TrainConfig(module=k[0], horizon=k[1], model=config) for k in modules}
    return export_bundle(path, task(task_index), spec, modules, configs)
