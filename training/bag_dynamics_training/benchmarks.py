# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Benchmarks that print figures (never timed assertions): ``bagdyn benchmark``."""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from torch.utils.data import DataLoader


def run(what: str, args: argparse.Namespace) -> None:
    {"reader": reader, "model": model, "simulator": simulator}[what](args)


def reader(args: argparse.Namespace) -> None:
    """Samples per second of the bag reader: decoding, cached load, batching."""
    from bag_dynamics_training.bags.convert import convert_task_file
    from bag_dynamics_training.dataset.cache import load_episodes
    from bag_dynamics_training.dataset.samples import HorizonSamples
    from bag_dynamics_training.frames import UNITY
    from bag_dynamics_training.hdf5_layout import write_task_file
    from bag_dynamics_training.keypoints import published_spec
    from bag_dynamics_training.synthetic import random_trajectory
    from bag_dynamics_training.tasks import task

    spec, t = published_spec(), task(1)
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        trajectories = [random_trajectory(rng, t, spec, index=i) for i in range(args.episodes)]
        h5 = write_task_file(
            folder / t.file_name("train"), trajectories, frame=UNITY, mark_frame=False, generated=False
        )
        start = time.perf_counter()
        bag = convert_task_file(h5, folder / "bags", progress=False)
        convert_s = time.perf_counter() - start
        size = sum(p.stat().st_size for p in bag.iterdir())

        start = time.perf_counter()
        contents = load_episodes(bag)  # decodes and writes the cache
        decode_s = time.perf_counter() - start
        start = time.perf_counter()
        contents = load_episodes(bag)
        cached_s = time.perf_counter() - start

        for horizon in (1, 5):
            samples = HorizonSamples(contents.episodes, contents.spec, horizon)
            loader = DataLoader(samples, batch_size=32, shuffle=True, collate_fn=samples.collate)
            start = time.perf_counter()
            count = sum(batch.batch_size for batch, _ in loader)
            batch_s = time.perf_counter() - start
            print(f"h={horizon}: {count} samples batched (32) at {count / batch_s:,.0f} samples/s")
        frames = sum(e.num_frames for e in contents.episodes)
        print(
            f"{args.episodes} episodes, {frames} frames; bag {size / 1e6:.2f} MB, "
            f"{size / args.episodes / 1e3:.1f} kB per episode"
        )
        print(f"convert: {args.episodes / convert_s:,.1f} episodes/s ({frames / convert_s:,.0f} frames/s)")
        print(
            f"decode (first read): {frames / decode_s:,.0f} frames/s; cached read: {frames / cached_s:,.0f} frames/s "
            f"({decode_s / cached_s:,.0f}x faster)"
        )


def _median_ms(fn: object, repeats: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return sorted(times)[len(times) // 2] * 1000


def model(args: argparse.Namespace) -> None:
    """Model speed per thread count: forward of 1 and 32 scenes, the latency of
    a single-scene 60-step rollout, planner throughput (candidates x 30 and 60
    steps, one-stage and mixed-horizon), a training step, and achieved GFLOP/s
    against this machine's measured fp32 GEMM peak; for the paper-size model
    and the default one (random weights, the bag's statistics), and for each
    trained bundle of ``--bundle`` (its own weights and graph settings), in
    one run. The scenes are real frames (``--bag``): a radius graph's edges,
    hence its cost, depend on where the nodes are."""
    import json

    import torch

    from bag_dynamics_training.dataset.cache import load_episodes
    from bag_dynamics_training.dataset.samples import HorizonSamples
    from bag_dynamics_training.memory import keep_freed_memory
    from bag_dynamics_training.model.bundle import BundleError, eager_modules, export_bundle, load_bundle
    from bag_dynamics_training.model.config import ModelConfig, TrainConfig, from_dict
    from bag_dynamics_training.model.modules import ActivityModel, PositionModel
    from bag_dynamics_training.model.train import fit_normalization
    from bag_dynamics_training.tasks import task

    # As training does (model/train.py): for every figure below, forward passes included.
    print(f"allocator: freed memory kept in the process (glibc mallopt): {keep_freed_memory()}")
    contents = load_episodes(args.bag)
    spec = contents.spec
    samples = {h: HorizonSamples(contents.episodes, spec, h) for h in (1, 5)}
    print(f"scenes: frames of {args.bag} ({len(contents.episodes)} episodes)")
    default_path = Path(__file__).resolve().parents[1] / "configs" / "default.json"
    default = ModelConfig()  # an installed package has no configs/ beside it: the paper's sizes
    if default_path.is_file():
        default = from_dict(ModelConfig, json.loads(default_path.read_text()).get("model", {}))

    def scene(b: int) -> object:
        """``b`` frames spread over the episodes (SceneBatch)."""
        frames = samples[1]
        stride = max(1, len(frames) // b)
        batch, _ = frames.collate([frames[(i * stride) % len(frames)] for i in range(b)])
        return batch

    def untrained(model_config: ModelConfig) -> tuple[object, dict, dict]:
        torch.manual_seed(0)
        configs = {(m, h): TrainConfig(module=m, horizon=h, model=model_config) for m in ("apm", "ppm") for h in (1, 5)}
        modules = {}
        for key, config in configs.items():
            modules[key] = (ActivityModel if key[0] == "apm" else PositionModel)(model_config)
            fit_normalization(modules[key], samples[key[1]], config)  # real statistics, random weights
        with tempfile.TemporaryDirectory() as tmp:
            bundle = load_bundle(export_bundle(Path(tmp) / "bundle", task(1), spec, modules, configs))
        return bundle.predictor, modules, configs

    def trained(path: Path) -> tuple[object, dict, dict]:
        bundle = load_bundle(path)
        difference = bundle.spec.difference(spec)
        if difference is not None:
            raise BundleError(f"{path}: its keypoint spec is not that of the scenes in {args.bag} ({difference}): "
                              "pass its task's bag with --bag")  # fmt: skip
        modules, configs = eager_modules(path)
        return bundle.predictor, modules, configs

    # Bundles are loaded and checked first: a wrong one is refused before minutes of timing the others.
    bundles = {path: trained(path) for path in args.bundle or []}
    models: dict[str, Callable[[], tuple[object, dict, dict]]] = {
        "paper-size model (reference sizes)": lambda: untrained(ModelConfig()),
        f"default model ({default_path.name})": lambda: untrained(default),
    }
    for path in bundles:
        models[f"bundle {path} (trained)"] = lambda path=path: bundles[path]
    figures = {title: _time_model(title, *make(), scene, args) for title, make in models.items()}
    (paper, paper_figures), *others = figures.items()
    for title, times in others:
        print(f"\n== {title} against the {paper}, same run (speed-up, higher is faster)")
        for key in paper_figures:
            print(f"  {key[0]} thread(s), {key[1]}: {paper_figures[key] / times[key]:.2f}x")


def _time_model(
    title: str,
    predictor: object,
    modules: dict,
    configs: dict,
    scene: Callable[[int], object],
    args: argparse.Namespace,
) -> dict[tuple[int, str], float]:
    """One model's figures at each of ``args.threads`` (its graph and pass cost first), by (threads, name)."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    ppm = modules[("ppm", 1)].eval()
    config = configs[("ppm", 1)].model
    flop_batch = scene(64)
    with FlopCounterMode(display=False) as counter, torch.inference_mode():
        ppm(flop_batch.tensors())
    pass_flops = counter.get_total_flops() / flop_batch.batch_size
    with torch.inference_mode():
        edges = ppm.graph(flop_batch.tensors())[1]
    per_scene = edges.shape[0] / flop_batch.batch_size if ppm.radius_edges else edges.shape[1] * edges.shape[2]
    graph = f"radius graph ({config.edge_radius:g} m)" if ppm.radius_edges else f"{config.edges} graph"
    print(f"\n== {title}: {graph}, {per_scene:,.0f} edges per scene on average; one pass "
          f"{pass_flops / 1e9:.4f} GFLOP (matmuls)")  # fmt: skip
    figures = {}
    for threads in args.threads:
        for name, value in _model_figures(
            threads, args.repeats, predictor, ppm, configs[("ppm", 1)], scene, pass_flops, args.candidates
        ).items():
            figures[(threads, name)] = value
    return figures


PLANNER_STEPS = (30, 60)


def _model_figures(
    threads: int,
    repeats: int,
    predictor: object,
    ppm: object,
    config: object,
    scene: Callable[[int], object],
    pass_flops: float,
    candidates: list[int],
) -> dict[str, float]:
    """Print this model's figures at ``threads``; return the times (ms) by name."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    from bag_dynamics_training.model.predictor import MIXED_HORIZON, MODES, ONE_STAGE
    from bag_dynamics_training.model.train import loss_and_metric
    from bag_dynamics_training.scene import SceneTargets

    torch.set_num_threads(threads)
    a = torch.randn(1024, 1024)
    gemm_ms = _median_ms(lambda: a @ a, repeats)
    peak = 2 * 1024**3 / (gemm_ms / 1000) / 1e9
    print(f"\n{threads} thread(s): fp32 GEMM 1024^3 {peak:.1f} GFLOP/s")
    times: dict[str, float] = {}
    names = {value: name for name, value in MODES.items()}

    def rollout(s: object, mode: int, steps: int) -> Callable[[], object]:
        b = s.batch_size
        g = torch.Generator().manual_seed(b)
        paths = s.action_start.unsqueeze(1) + torch.cumsum(0.005 * torch.randn(b, steps + 1, 3, generator=g), dim=1)
        paths[:, 0] = s.action_start
        return lambda: predictor.rollout(mode, steps, *s.tensors()[:6], paths, s.action_radius, s.previous_keypoints,
                                         s.previous_spheres)  # fmt: skip

    with torch.inference_mode():
        for b in (1, 32):
            s = scene(b)
            ms = times[f"forward of {b} scene(s)"] = _median_ms(lambda s=s: predictor.step(1, 1, *s.tensors()), repeats)
            print(f"  forward (PPM) of {b:>2} scene(s): {ms:8.2f} ms, {b * pass_flops / ms / 1e6:6.1f} GFLOP/s "
                  f"({100 * b * pass_flops / ms / 1e6 / peak:.0f}% of GEMM peak)")  # fmt: skip
        ms = times["60-step mixed-horizon rollout"] = _median_ms(rollout(scene(1), MIXED_HORIZON, 60),
                                                                 max(3, repeats // 4))  # fmt: skip
        print(f"  60-step mixed-horizon rollout, 1 scene (120 net evaluations): {ms:8.1f} ms")
        for b in candidates:
            many = scene(b)
            for steps in PLANNER_STEPS:
                for mode in (ONE_STAGE, MIXED_HORIZON):
                    name = f"planner {b} x {steps} steps, {names[mode]}"
                    ms = times[name] = _median_ms(rollout(many, mode, steps), max(1, repeats // 8), warmup=1)
                    print(f"  planner: {b} candidate action sequences x {steps} steps, {names[mode]}: {ms:8.1f} ms, "
                          f"{b * steps / ms * 1000:,.0f} scene-steps/s")  # fmt: skip
    batch = scene(32)
    targets = SceneTargets(batch.keypoints + 0.001, batch.spheres)
    optimizer = torch.optim.Adam(ppm.parameters(), lr=1e-4)

    def train_step() -> None:
        loss, _, _ = loss_and_metric(ppm, config, batch, targets, batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    ppm.train()
    with FlopCounterMode(display=False) as counter:
        train_step()
    step_flops = counter.get_total_flops()
    ms = times["training step"] = _median_ms(train_step, max(3, repeats // 4))
    achieved = step_flops / ms / 1e6
    print(f"  training step (PPM, 32 scenes): {ms:8.1f} ms, {step_flops / 1e9:.2f} GFLOP, {achieved:.1f} GFLOP/s "
          f"({100 * achieved / peak:.0f}% of GEMM peak)")  # fmt: skip
    gemm, total = _gemm_share(train_step)
    print(f"    of which GEMMs {100 * gemm / total:.0f}% of the time, running at "
          f"{100 * step_flops / (gemm / 1000) / 1e9 / peak:.0f}% of the peak; the rest is memory-bound "
          "elementwise work (ReLU and LayerNorm backward, adds, sums)")  # fmt: skip
    ppm.eval()
    return times


def _gemm_share(fn: Callable[[], object], repeats: int = 3) -> tuple[float, float]:
    """(ms in matrix products, ms in all ops) per call of ``fn``, from torch.profiler's self times."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(repeats):
            fn()
    events = prof.key_averages()
    gemm = sum(e.self_cpu_time_total for e in events if e.key in ("aten::mm", "aten::addmm", "aten::bmm"))
    total = sum(e.self_cpu_time_total for e in events)
    return gemm / 1000 / repeats, total / 1000 / repeats


def _simulate_warm(spacing: float, trajectories: int, first: int, barrier: object | None) -> dict[str, float]:
    """Build and settle a simulator, wait for every process to be ready, then
    time ``trajectories`` pushing trajectories: start-up and settling are
    not part of the throughput."""
    from bag_dynamics_training.sim.bag_mesh import BagShape
    from bag_dynamics_training.sim.episode import SimSettings, Simulator
    from bag_dynamics_training.sim.world import BagWorld
    from bag_dynamics_training.tasks import task

    settings = SimSettings(shape=BagShape(spacing=spacing))
    simulator = Simulator(settings)
    simulator.trajectory(task(1), "train", 10_000 + first, 12345)  # settles and caches the rest states
    if barrier is not None:
        barrier.wait()
    steps, wall, cpu = BagWorld.steps_taken, time.perf_counter(), time.process_time()
    for j in range(trajectories):
        simulator.trajectory(task(1), "train", first + j, 12345)
    return {
        "wall": time.perf_counter() - wall,
        "cpu": time.process_time() - cpu,
        "simulated": (BagWorld.steps_taken - steps) * settings.physics.timestep,
        "recorded": trajectories * (settings.frames - 1) * 0.1,
        "vertices": simulator.mesh.num_vertices,
    }


def simulator(args: argparse.Namespace) -> None:
    """Real-time factor per process and throughput, 1 and 2 processes, warm
    (after each process has settled its bag): physics seconds (every step,
    the rest-finding pre-roll included) per wall second, and per CPU second;
    a CPU-bound process has the two equal, so where two processes fall short
    of twice one, the CPU figures say whether they waited for a core or ran
    slower side by side (caches and memory bandwidth shared)."""
    import multiprocessing

    n = args.trajectories
    if args.candidate:
        from bag_dynamics_training.sim.compare import compare, physics_candidate, table
        from bag_dynamics_training.sim.episode import SimSettings

        base = SimSettings()
        result = compare(base, physics_candidate(base, args.candidate), tasks=(1, 3, 7, 9), per_task=n)
        print(f"candidate {' '.join(args.candidate)} against the current settings, tasks 1 3 7 9, {n} test "
              "trajectories each (same seeds; one process, CPU seconds):")  # fmt: skip
        print(table(result))
        return
    for spacing in args.spacing:
        one = _simulate_warm(spacing, n, 0, None)
        print(f"spacing {spacing} m ({one['vertices']:.0f} vertices), 1 process: "
              f"{one['simulated'] / one['wall']:.2f}x real time ({one['simulated'] / one['cpu']:.2f}x per CPU "
              f"second), {3600 * n / one['wall']:.0f} trajectories/hour; recorded data "
              f"{one['recorded'] / one['wall']:.2f}x real time")  # fmt: skip
        context = multiprocessing.get_context("spawn")
        with context.Manager() as manager:
            barrier = manager.Barrier(2)
            with context.Pool(2) as pool:
                both = pool.starmap(_simulate_warm, [(spacing, n, 100 * (i + 1), barrier) for i in range(2)])
        wall = max(r["wall"] for r in both)
        rate = 2 * n / wall
        per_process = [r["simulated"] / r["wall"] for r in both]
        per_cpu = [r["simulated"] / r["cpu"] for r in both]
        print(f"  2 processes: {min(per_process):.2f}-{max(per_process):.2f}x real time per process "
              f"({min(per_cpu):.2f}-{max(per_cpu):.2f}x per CPU second), {3600 * rate:.0f} trajectories/hour "
              f"in all: {rate / (n / one['wall']):.2f}x one process (physics seconds: "
              f"{sum(r['simulated'] for r in both) / wall / (one['simulated'] / one['wall']):.2f}x)")  # fmt: skip
