"""Benchmarks that print figures (never timed assertions): ``bagdyn benchmark``."""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from torch.utils.data import DataLoader


def run(what: str, args: argparse.Namespace) -> None:
    {"reader": reader}[what](args)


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
