# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""What dataset bags hold: tasks, episodes per split, frames, topics, frame
convention and source, as text."""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

from rosbags.rosbag2 import Reader

from bag_dynamics_training.bags import schema
from bag_dynamics_training.bags.read import read_custom_data
from bag_dynamics_training.errors import DatasetError


@dataclass(frozen=True)
class BagSummary:
    path: Path
    task: str
    split: str
    source: str
    frame: str
    episodes: int
    frames: int
    duration_s: float
    topics: dict[str, tuple[str, int]]  # topic -> (type, message count)
    size_bytes: int


def find_bags(paths: list[Path]) -> list[Path]:
    """Bag folders among ``paths`` (a bag folder, or a folder of them)."""
    bags = []
    for path in paths:
        if (path / "metadata.yaml").is_file():
            bags.append(path)
        elif path.is_dir():
            bags.extend(sorted(p.parent for p in path.glob("*/metadata.yaml") if not p.parent.name.startswith(".")))
        else:
            raise DatasetError(f"{path}: no such bag folder")
    if not bags:
        raise DatasetError(f"no bags under {', '.join(map(str, paths))}")
    return bags


def summarize(bag: Path) -> BagSummary:
    custom = read_custom_data(bag)
    try:
        with Reader(bag) as reader:
            topics = {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}
            duration = reader.duration / 1e9
    except Exception as error:
        raise DatasetError(f"{bag}: cannot read the bag: {type(error).__name__}: {error}") from error
    episodes = topics.get(schema.EPISODE_TOPIC, ("", 0))[1]
    frames = topics.get(schema.KEYPOINTS_TOPIC, ("", 0))[1]
    return BagSummary(
        path=bag,
        task=custom.get(schema.META_TASK, "?"),
        split=custom.get(schema.META_SPLIT, "?"),
        source=custom.get(schema.META_SOURCE, "?"),
        frame=custom.get(schema.META_FRAME, "?"),
        episodes=episodes,
        frames=frames,
        duration_s=duration,
        topics=topics,
        size_bytes=sum(p.stat().st_size for p in bag.iterdir() if p.is_file()),
    )


def report(paths: list[Path]) -> str:
    summaries = [summarize(bag) for bag in find_bags(paths)]
    lines = []
    per_split: dict[str, int] = defaultdict(int)
    for s in summaries:
        per_split[s.split] += s.episodes
        lines.append(f"{s.path}")
        lines.append(f"  task {s.task}, split {s.split}, source {s.source}")
        lines.append(f"  frame {s.frame}")
        lines.append(
            f"  {s.episodes} episodes, {s.frames} frames, {s.duration_s:.1f} s of bag time, "
            f"{s.size_bytes / 1e6:.2f} MB ({s.size_bytes / max(s.episodes, 1) / 1e3:.1f} kB per episode)"
        )
        for topic, (msgtype, count) in sorted(s.topics.items()):
            lines.append(f"    {topic:<28} {msgtype:<34} {count:>8}")
    tasks = sorted({s.task for s in summaries})
    lines.append(
        f"{len(summaries)} bags, {len(tasks)} tasks; episodes per split: "
        + ", ".join(f"{k} {v}" for k, v in sorted(per_split.items()))
    )
    return "\n".join(lines)
