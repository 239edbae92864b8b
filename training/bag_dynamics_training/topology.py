# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""The published topology pickles (``topo_{split}.pkl``), loaded safely.

Each maps a cloth id (the bag is 20) to its triangle faces, int (F, 3). Pickle
runs code when loaded, so :func:`load_topology` uses an unpickler that only
rebuilds plain containers and numpy arrays, and refuses any other global.
"""

from __future__ import annotations

import io
import pickle
from pathlib import Path
from typing import Any

import numpy as np

from bag_dynamics_training.atomic import staged
from bag_dynamics_training.errors import DatasetError, UnsafePickleError

BAG_CLOTH_ID = 20

# Everything a pickle of dicts, lists, tuples, scalars and numpy arrays needs.
_ALLOWED = (
    {("builtins", name) for name in ("dict", "list", "tuple", "set", "frozenset", "int", "float", "str", "bytes")}
    | {
        (module, name)
        for module in ("numpy.core.multiarray", "numpy._core.multiarray")
        for name in ("_reconstruct", "scalar")
    }
    | {(module, "_frombuffer") for module in ("numpy.core.numeric", "numpy._core.numeric")}
    | {("numpy", "ndarray"), ("numpy", "dtype")}
    | {
        # Protocol 2 rebuilds an array's bytes with codecs.encode(text, "latin1"): no code runs.
        ("_codecs", "encode"),
        ("codecs", "encode"),
    }
)


class _RestrictedUnpickler(pickle.Unpickler):
    def __init__(self, file: io.BufferedIOBase, source: str) -> None:
        # latin1 also reads pickles of numpy arrays written by Python 2.
        super().__init__(file, encoding="latin1")
        self.source = source

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) not in _ALLOWED:
            raise UnsafePickleError(
                f"{self.source}: refused to load {module}.{name}: a topology pickle may only hold "
                "plain containers and numpy arrays"
            )
        return super().find_class(module, name)


def safe_load(data: bytes, source: str) -> Any:
    """Unpickle ``data`` allowing only plain containers and numpy arrays."""
    try:
        return _RestrictedUnpickler(io.BytesIO(data), source).load()
    except UnsafePickleError:
        raise
    except Exception as error:  # pickle raises many kinds on corrupt input
        raise DatasetError(f"{source}: not a readable pickle ({type(error).__name__}: {error})") from error


def load_topology(path: Path | str) -> dict[int, np.ndarray]:
    """A topology pickle -> {cloth id: int64 faces (F, 3)}."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as error:
        raise DatasetError(f"{path}: cannot read topology ({error.strerror})") from error
    loaded = safe_load(data, str(path))
    if not isinstance(loaded, dict):
        raise DatasetError(f"{path}: topology is a {type(loaded).__name__}, expected a dict of cloth id -> faces")
    topology = {}
    for key, faces in loaded.items():
        faces = np.asarray(faces)
        if faces.ndim != 2 or faces.shape[1] != 3 or faces.dtype.kind not in "iu":
            raise DatasetError(
                f"{path}: faces of cloth {key!r} have shape {faces.shape} and dtype {faces.dtype}, "
                "expected integer (F, 3)"
            )
        topology[int(key)] = faces.astype(np.int64)
    return topology


def bag_faces(path: Path | str, num_vertices: int | None = None) -> np.ndarray:
    """The bag's faces from a topology pickle, checked against the vertex count."""
    topology = load_topology(path)
    if BAG_CLOTH_ID not in topology:
        raise DatasetError(f"{path}: no faces for the bag (cloth id {BAG_CLOTH_ID}); ids {sorted(topology)}")
    faces = topology[BAG_CLOTH_ID]
    if num_vertices is not None and (faces.min() < 0 or faces.max() >= num_vertices):
        raise DatasetError(f"{path}: bag faces name vertices outside 0..{num_vertices - 1}")
    return faces


def save_topology(path: Path | str, faces: np.ndarray) -> Path:
    """Write a topology pickle like the published ones ({20: faces}), atomically."""
    path = Path(path)
    with staged(path) as tmp:
        tmp.write_bytes(pickle.dumps({BAG_CLOTH_ID: np.asarray(faces, dtype=np.int64)}, protocol=2))
    return path
