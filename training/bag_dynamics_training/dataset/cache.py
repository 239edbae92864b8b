# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Decoded episodes cached beside their bag, keyed by the bag's content.

Decoding CDR is the slow part of reading a bag; :func:`load_episodes` does it
once and keeps the arrays in ``<bag>.episodes-<key>.npz`` next to the bag
folder, where ``key`` hashes the bag's files and the cache format. A changed
bag gets a new key, so a stale cache is never read (and is removed).
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from pathlib import Path

import numpy as np

from bag_dynamics_training.atomic import staged
from bag_dynamics_training.bags.read import BagContents, EpisodeArrays, read_bag
from bag_dynamics_training.errors import DatasetError
from bag_dynamics_training.keypoints import KeypointSpec

CACHE_FORMAT = "episodes-v1"
_ARRAYS = ("keypoints", "grasped", "spheres", "sphere_radii", "controlled")


def content_key(bag: Path) -> str:
    """sha256 over the cache format and every file of the bag folder."""
    digest = hashlib.sha256(CACHE_FORMAT.encode())
    files = sorted(p for p in bag.iterdir() if p.is_file())
    if not files:
        raise DatasetError(f"{bag}: empty bag folder")
    for path in files:
        digest.update(path.name.encode() + b"\0")
        with path.open("rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                digest.update(block)
    return digest.hexdigest()


def cache_path(bag: Path, key: str) -> Path:
    return bag.parent / f"{bag.name}.episodes-{key[:16]}.npz"


def load_episodes(bag: Path | str, *, use_cache: bool = True) -> BagContents:
    """The bag's decoded episodes, from the cache when it matches the bag."""
    bag = Path(bag)
    if not bag.is_dir():
        raise DatasetError(f"{bag}: no such bag folder")
    if not use_cache:
        return read_bag(bag)
    key = content_key(bag)
    path = cache_path(bag, key)
    if path.is_file():
        try:
            contents = _load(path, bag)
            contents.content_key = key
            return contents
        except (OSError, ValueError, KeyError, zipfile.BadZipFile):
            path.unlink(missing_ok=True)  # a damaged cache is rebuilt, never trusted
    contents = read_bag(bag)
    contents.content_key = key
    _save(path, contents)
    for stale in bag.parent.glob(f"{bag.name}.episodes-*.npz"):
        if stale != path:
            stale.unlink(missing_ok=True)
    return contents


def _save(path: Path, contents: BagContents) -> None:
    arrays: dict[str, np.ndarray] = {}
    header = {"custom": contents.custom, "spec": contents.spec.to_json(indent=None), "episodes": []}
    for i, episode in enumerate(contents.episodes):
        header["episodes"].append(
            {
                "meta": episode.meta,
                "controlled_radius": episode.controlled_radius,
                "controlled_object": episode.controlled_object,
            }
        )
        for name in _ARRAYS:
            arrays[f"e{i}_{name}"] = getattr(episode, name)
    arrays["header"] = np.array(json.dumps(header))
    with staged(path) as tmp, tmp.open("wb") as f:
        np.savez(f, **arrays)


def _load(path: Path, bag: Path) -> BagContents:
    with np.load(path, allow_pickle=False) as data:
        header = json.loads(str(data["header"]))
        contents = BagContents(
            path=bag,
            custom=header["custom"],
            spec=KeypointSpec.from_json(header["spec"], str(path)),
        )
        for i, info in enumerate(header["episodes"]):
            contents.episodes.append(
                EpisodeArrays(
                    meta=info["meta"],
                    controlled_radius=float(info["controlled_radius"]),
                    controlled_object=int(info["controlled_object"]),
                    **{name: data[f"e{i}_{name}"] for name in _ARRAYS},
                )
            )
    return contents
