# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""The first N episodes of a dataset bag as a bag of their own: smaller training sets of the same data.

A data-scaling curve trains on nested subsets of one training split (the first 16, 32, 64
trajectories: generated trajectories are seeded by their index, so a smaller set is what a
smaller simulation run gives), with validation and test splits unchanged. The subset is
written through the same writer as a conversion, staged and renamed when complete.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

from bag_dynamics_training.atomic import clear_stale, staged
from bag_dynamics_training.bags import schema
from bag_dynamics_training.bags.convert import EpisodeFrames, EpisodeRecord, write_dataset_bag
from bag_dynamics_training.bags.read import read_bag
from bag_dynamics_training.errors import DatasetError
from bag_dynamics_training.tasks import task as task_of

META_SUBSET = schema.META_PREFIX + "subset_of"  # "<source bag>: the first N of M episodes"
# Written by write_dataset_bag itself from its arguments.
_OWN = (schema.META_FORMAT, schema.META_TASK, schema.META_SPLIT, schema.META_KEYPOINT_SPEC)


def subset_bag(source: Path | str, out: Path | str, episodes: int) -> Path:
    """Write the first ``episodes`` episodes of the dataset bag ``source`` to the bag folder ``out``."""
    source, out = Path(source), Path(out)
    if out.exists():
        raise DatasetError(f"{out}: already exists; remove it to write the subset again")
    contents = read_bag(source)
    total = len(contents.episodes)
    if not 1 <= episodes <= total:
        raise DatasetError(f"{source}: holds {total} episodes, so its first {episodes} cannot be taken")
    kept = contents.episodes[:episodes]
    first = kept[0].meta
    task, split = task_of(int(first["task_index"])), contents.custom[schema.META_SPLIT]
    custom = {k: v for k, v in contents.custom.items() if k not in _OWN}
    custom[META_SUBSET] = f"{source.name}: the first {episodes} of {total} episodes"

    def records() -> Iterator[tuple[EpisodeRecord, EpisodeFrames, None]]:
        for e in kept:
            m = e.meta
            record = EpisodeRecord(str(m["name"]), int(m["trajectory_index"]), int(m["seed"]), int(m["source"]))
            frames = EpisodeFrames(e.keypoints, e.grasped, e.spheres, e.sphere_radii, e.controlled,
                                   e.controlled_radius)  # fmt: skip
            yield record, frames, None

    clear_stale(out)
    with staged(out, nest=True, replace=False) as bag:
        write_dataset_bag(bag, task, split, contents.spec, custom, records())
    return out
