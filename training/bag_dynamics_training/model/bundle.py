# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Model bundles: one task's exported models, with a manifest that checks them.

A bundle is a folder::

    manifest.json     task and its parameters, keypoint spec, horizons, configs,
                      training data and metrics, versions, sha256 of each file
    predictor.pt      TorchScript Predictor (step, rollout, forward), holding
                      the four modules (APM and PPM at h=1 and h=5) once each

:func:`export_bundle` writes it into a staging folder and renames it when
complete; :func:`load_bundle` refuses a bundle whose manifest is malformed or
whose files are missing or do not match their hashes, with a
:class:`BundleError` that names the file.
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import json
import math
import platform
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

import bag_dynamics_training
from bag_dynamics_training.atomic import staged
from bag_dynamics_training.bags.schema import DATA_FRAME
from bag_dynamics_training.errors import BagDynamicsError
from bag_dynamics_training.keypoints import KeypointSpec
from bag_dynamics_training.model.config import BUNDLE_MODULES, TrainConfig, from_dict, to_dict
from bag_dynamics_training.model.linear import LinearBaselines
from bag_dynamics_training.model.modules import ActivityModel, PositionModel
from bag_dynamics_training.model.paired import unalias
from bag_dynamics_training.model.predictor import Predictor
from bag_dynamics_training.tasks import TIME_STEP, Task

BUNDLE_FORMAT = 3  # 2: previous state inputs, normalization, APM thresholds; 3: one file, no module copies
MANIFEST = "manifest.json"
# The predictor's attribute holding each module (scripted submodules stay reachable after loading).
MODULE_ATTRIBUTES = {("apm", 1): "apm1", ("ppm", 1): "ppm1", ("apm", 5): "apm5", ("ppm", 5): "ppm5"}
PREDICTOR_FILE = "predictor.pt"
PREDICTOR_METHODS = ["step", "rollout"]


class BundleError(BagDynamicsError):
    """A model bundle is missing, malformed or does not match its manifest."""


# Scenes per model pass: a full graph's edge tensors stay in cache at 4 scenes (1.7x cheaper per scene than
# 32 here); a radius graph's are a quarter as large, and its passes are cheapest per scene from about 16 up.
FULL_GRAPH_CHUNK = 4
RADIUS_GRAPH_CHUNK = 32


def make_predictor(modules: dict, spec: KeypointSpec, thresholds: dict[int, float]) -> Predictor:
    """The :class:`Predictor` (in eval mode) around copies of the four modules, with the APM thresholds per
    horizon; each horizon's APM and PPM paired where they can be (:meth:`Predictor.pair`)."""
    # Modules scripted by versions before radius graphs have no radius_edges: they are full graphs.
    radius = all(bool(getattr(module, "radius_edges", False)) for module in modules.values())
    # Copies: pairing makes the parameters views of its stacks, and the caller's modules stay theirs.
    own = {key: copy.deepcopy(module).eval() for key, module in modules.items()}
    return Predictor(
        own[("apm", 1)], own[("ppm", 1)], own[("apm", 5)], own[("ppm", 5)],
        torch.from_numpy(spec.connectivity()), moving_threshold=thresholds[1], moving_threshold_h5=thresholds[5],
        chunk=RADIUS_GRAPH_CHUNK if radius else FULL_GRAPH_CHUNK,
    ).eval().pair()  # fmt: skip


@contextlib.contextmanager
def _torchscript() -> Iterator[None]:
    """torch 2.13 deprecates torch.jit (script, save, load, freeze) in favour
    of torch.export / torch.compile, but TorchScript is what a Python or C++
    ROS node loads with one call, without the model's source: the bundles
    stay TorchScript, and only that deprecation warning is silenced, here."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r".*torch\.jit\..*deprecated", category=DeprecationWarning)
        yield


def script(module: torch.nn.Module) -> torch.jit.ScriptModule:
    with _torchscript():
        return torch.jit.script(module)


def sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def task_record(task: Task) -> dict[str, Any]:
    return {
        "index": task.index,
        "stem": task.stem(),
        "stiffness": task.stiffness,
        "sphere_inside": task.sphere_inside,
        "left_handle": task.left.name.lower(),
        "right_handle": task.right.name.lower(),
        "action": task.action.name.lower(),
        "controlled": task.controlled.name.lower(),
    }


def export_bundle(
    out: Path | str,
    task: Task,
    spec: KeypointSpec,
    modules: dict[tuple[str, int], ActivityModel | PositionModel],
    configs: dict[tuple[str, int], TrainConfig],
    training: dict[str, Any] | None = None,
    *,
    thresholds: dict[int, float] | None = None,
    gates: dict[str, Any] | None = None,
    baselines: dict[str, Any] | None = None,
    serving: dict[str, Any] | None = None,
    time_step: float = TIME_STEP,
    frame: str = DATA_FRAME,
) -> Path:
    """Script the four modules and the predictor into a bundle at ``out``;
    ``thresholds`` are the APM decision thresholds per horizon (default 0.5),
    ``gates`` how they were chosen, ``serving`` the mode a node serves by
    default and how it was chosen, ``time_step`` the seconds one model step
    spans (the training data's frame period), ``frame`` the z-up frame the
    training data is in (all recorded in the manifest)."""
    out = Path(out)
    missing = sorted(set(BUNDLE_MODULES) - set(modules))
    if missing:
        raise BundleError(f"{out}: modules {missing} are missing; a bundle needs APM and PPM at h=1 and h=5")
    if out.exists():
        raise BundleError(f"{out}: already exists")
    if not (math.isfinite(time_step) and time_step > 0):
        raise BundleError(f"{out}: time_step must be a positive number of seconds, got {time_step!r}")
    if not (isinstance(frame, str) and frame):
        raise BundleError(f"{out}: frame must be a frame name, got {frame!r}")
    # Modules may differ (a single-frame APM beside history PPMs: from a scene at rest a history APM sees
    # no motion anywhere and never lets a rollout start); callers pass the previous state if any uses it.
    motion_history = any(bool(config.model.motion_history) for config in configs.values())
    thresholds = {1: 0.5, 5: 0.5, **(thresholds or {})}
    with staged(out, folder=True, replace=False) as staging:
        eval_modules = {key: module.eval() for key, module in modules.items()}
        predictor = make_predictor(eval_modules, spec, thresholds)
        with _torchscript():
            torch.jit.save(script(predictor), str(staging / PREDICTOR_FILE))
        files = [PREDICTOR_FILE]
        manifest = {
            "format": BUNDLE_FORMAT,
            "task": task_record(task),
            "keypoint_spec": json.loads(spec.to_json()),
            "horizons": [1, 5],
            # Seconds one model step spans: the frame period of the training data. Actions must have it.
            "time_step": float(time_step),
            # The z-up frame the training data is in: the models know gravity along its z only.
            "frame": frame,
            "modes": {"one-stage": 1, "two-stage": 2, "mixed-horizon": 3},
            # "history": callers must pass the state one step before the current one.
            "inputs": "history" if motion_history else "single-frame",
            "apm_thresholds": {f"h{h}": t for h, t in sorted(thresholds.items())},
            "apm_gates": gates or {},
            "normalization": {f"{m}_h{h}": module.normalization() for (m, h), module in modules.items()},
            # Fitted on the training data: the damped-velocity factor per horizon 0..H ("damping") and the
            # linear baselines ("linear": model/linear.py).
            "baselines": baselines or {},
            # The mode `mode: auto` serves ("mode") and each mode's validation figures it was chosen by.
            **({"serving": serving} if serving else {}),
            "modules": {
                f"{m}_h{h}": {
                    "attribute": MODULE_ATTRIBUTES[(m, h)],
                    "module": m,
                    "horizon": h,
                    "config": to_dict(configs[(m, h)]),
                }
                for m, h in BUNDLE_MODULES
            },
            "predictor": {"file": PREDICTOR_FILE, "methods": ["forward", *PREDICTOR_METHODS]},
            "training": training or {},
            "versions": {
                "bag_dynamics_training": bag_dynamics_training.__version__,
                "torch": torch.__version__,
                "python": platform.python_version(),
            },
            "files": {name: sha256(staging / name) for name in files},
        }
        (staging / MANIFEST).write_text(json.dumps(manifest, indent=1))
    return out


@dataclass
class Bundle:
    path: Path
    manifest: dict[str, Any]
    spec: KeypointSpec
    predictor: torch.jit.ScriptModule

    @property
    def task_index(self) -> int:
        return int(self.manifest["task"]["index"])

    @property
    def damping(self) -> tuple[list[float], str] | None:
        """The damped-velocity baseline's factors per horizon and where they were fitted."""
        baselines = self.manifest.get("baselines") or {}
        if "damping" not in baselines:
            return None
        return baselines["damping"], "the bundle's training data"

    @property
    def linear(self) -> tuple[LinearBaselines, str] | None:
        """The linear baselines fitted on the bundle's training data (None in bundles made before them)."""
        record = (self.manifest.get("baselines") or {}).get("linear")
        if record is None:
            return None
        try:
            return LinearBaselines.from_dict(record), "the bundle's training data"
        except BagDynamicsError as error:
            raise BundleError(f"{self.path / MANIFEST}: field 'baselines.linear': {error}") from error

    @property
    def time_step(self) -> float:
        """Seconds one model step spans. Bundles made before the manifest
        recorded it were all trained on 0.1 s frames (tasks.TIME_STEP)."""
        return float(self.manifest.get("time_step", TIME_STEP))

    @property
    def frame(self) -> str:
        """The z-up frame of the training data, the one the models predict in.
        Bundles made before the manifest recorded it were all trained in
        the dataset's frame (bags.schema.DATA_FRAME)."""
        return str(self.manifest.get("frame", DATA_FRAME))

    @property
    def serving_mode(self) -> str:
        """The mode served by default (``mode: auto``): chosen on the validation
        split at export; mixed-horizon for bundles made before that choice."""
        return str(self.manifest.get("serving", {}).get("mode", "mixed-horizon"))

    @property
    def needs_history(self) -> bool:
        """Whether the models read the previous state (motion history)."""
        return self.manifest.get("inputs", "single-frame") == "history"

    @property
    def connectivity(self) -> torch.Tensor:
        return torch.from_numpy(self.spec.connectivity())

    def module(self, module: str, horizon: int, device: str = "cpu") -> torch.jit.ScriptModule:
        """One of the predictor's four modules, as scripted (not frozen). Its
        ``forward`` takes one :class:`~bag_dynamics_training.scene.SceneTensors`
        (bundles exported before the scene contract took the 11 tensors
        positionally; the predictor's own methods take them so in both)."""
        with _torchscript():
            predictor = torch.jit.load(str(self.path / PREDICTOR_FILE), map_location=device)
        return getattr(predictor, MODULE_ATTRIBUTES[(module, horizon)])


def read_manifest(path: Path | str) -> dict[str, Any]:
    """The checked manifest of a bundle folder (every file's hash verified)."""
    path = Path(path)
    manifest_path = path / MANIFEST
    if not path.is_dir():
        raise BundleError(f"{path}: no such bundle folder")
    try:
        manifest = json.loads(manifest_path.read_text())
    except FileNotFoundError as error:
        raise BundleError(f"{manifest_path}: missing") from error
    except (OSError, json.JSONDecodeError) as error:
        raise BundleError(f"{manifest_path}: not readable JSON ({error})") from error
    if not isinstance(manifest, dict):
        raise BundleError(f"{manifest_path}: not a JSON object")
    if manifest.get("format") != BUNDLE_FORMAT:
        raise BundleError(f"{manifest_path}: field 'format' is {manifest.get('format')!r}, expected {BUNDLE_FORMAT}")
    for key in ("task", "keypoint_spec", "horizons", "modules", "files", "versions", "inputs"):
        if key not in manifest:
            raise BundleError(f"{manifest_path}: field '{key}' is missing")
    if "time_step" in manifest:
        step = manifest["time_step"]
        if isinstance(step, bool) or not isinstance(step, int | float) or not (math.isfinite(step) and step > 0):
            raise BundleError(f"{manifest_path}: field 'time_step' is {step!r}, expected a positive number of seconds")
    if "frame" in manifest and not (isinstance(manifest["frame"], str) and manifest["frame"]):
        raise BundleError(f"{manifest_path}: field 'frame' is {manifest['frame']!r}, expected a frame name")
    files = manifest["files"]
    expected = {PREDICTOR_FILE}
    if not isinstance(files, dict) or set(files) != expected:
        raise BundleError(f"{manifest_path}: field 'files' must list exactly {sorted(expected)}")
    for name, digest in files.items():
        file = path / name
        if not file.is_file():
            raise BundleError(f"{file}: missing (listed in the manifest)")
        actual = sha256(file)
        if actual != digest:
            raise BundleError(f"{file}: sha256 is {actual[:12]}..., the manifest says {str(digest)[:12]}...")
    return manifest


def _is_paired(predictor: torch.jit.ScriptModule) -> bool:
    """Whether a scripted predictor runs nets stacked (bundles before pairing have no pair1, before anchor stacks
    no anchor_a)."""
    names = ("pair1", "pair5", "anchor_a", "anchor_b")
    return any(predictor._c.hasattr(name) and getattr(predictor, name).paired for name in names)


def load_bundle(path: Path | str, device: str = "cpu", *, optimize: bool = True) -> Bundle:
    """Load and check a bundle. On the CPU the predictor is frozen (same outputs, less overhead per call).
    Not also ``torch.jit.optimize_for_inference``: it splits every ``addmm`` and ``linear`` into a matmul and
    a separate add of the bias, an extra pass over each edge tensor (measured 1.04x slower on 64 x 30
    one-stage rollouts of the default model, interleaved; the same on a single scene's)."""
    path = Path(path)
    manifest = read_manifest(path)
    try:
        spec = KeypointSpec.from_dict(manifest["keypoint_spec"], f"{path / MANIFEST}: keypoint_spec")
    except BagDynamicsError as error:
        raise BundleError(str(error)) from error
    with _torchscript():
        try:
            predictor = torch.jit.load(str(path / PREDICTOR_FILE), map_location=device)
        except RuntimeError as error:
            raise BundleError(f"{path / PREDICTOR_FILE}: not a loadable TorchScript module ({error})") from error
        predictor.eval()
        if optimize and device == "cpu":
            if _is_paired(predictor):
                unalias(predictor)
            predictor = torch.jit.freeze(predictor, preserved_attrs=PREDICTOR_METHODS)
    return Bundle(path=path, manifest=manifest, spec=spec, predictor=predictor)


def rebuild_bundle(source: Path | str, out: Path | str) -> Path:
    """A bundle at ``out`` whose predictor is this version's code, :class:`Predictor` and modules alike, with
    the weights, normalization and thresholds of ``source``: what an old bundle needs when the rollout logic
    or the modules' computation changed and its training runs are gone. Each module is made again from its
    config in the manifest and takes the scripted module's state. The manifest is ``source``'s, with the
    new hash and versions."""
    source, out = Path(source), Path(out)
    manifest = read_manifest(source)
    if out.exists():
        raise BundleError(f"{out}: already exists")
    source_digest = manifest["files"][PREDICTOR_FILE]
    modules, _ = eager_modules(source)
    thresholds = manifest.get("apm_thresholds", {})
    spec = KeypointSpec.from_dict(manifest["keypoint_spec"], f"{source / MANIFEST}: keypoint_spec")
    predictor = make_predictor(modules, spec, {h: float(thresholds.get(f"h{h}", 0.5)) for h in (1, 5)})
    with staged(out, folder=True, replace=False) as staging:
        with _torchscript():
            torch.jit.save(script(predictor), str(staging / PREDICTOR_FILE))
        manifest["files"] = {PREDICTOR_FILE: sha256(staging / PREDICTOR_FILE)}
        versions = {"bag_dynamics_training": bag_dynamics_training.__version__, "torch": torch.__version__,
                    "python": platform.python_version()}  # fmt: skip
        manifest["versions"] = {**manifest.get("versions", {}), **versions}
        manifest["rebuilt_from"] = {"sha256": source_digest}
        (staging / MANIFEST).write_text(json.dumps(manifest, indent=1))
    return out


def eager_modules(
    source: Path | str,
) -> tuple[dict[tuple[str, int], torch.nn.Module], dict[tuple[str, int], TrainConfig]]:
    """A bundle's four modules as this version's eager modules (in eval mode) with the bundle's weights and
    normalization, and their training configs, by (module, horizon): what training-side tools (a training
    step's timing, a rebuild) need of a bundle whose training runs are gone."""
    source = Path(source)
    manifest = read_manifest(source)
    with _torchscript():
        try:
            scripted = torch.jit.load(str(source / PREDICTOR_FILE), map_location="cpu")
        except RuntimeError as error:
            raise BundleError(f"{source / PREDICTOR_FILE}: not a loadable TorchScript module ({error})") from error
    modules: dict[tuple[str, int], torch.nn.Module] = {}
    configs: dict[tuple[str, int], TrainConfig] = {}
    for (m, h), attribute in MODULE_ATTRIBUTES.items():
        where = f"{source / MANIFEST}: modules.{m}_h{h}.config"
        try:
            config = from_dict(TrainConfig, manifest["modules"][f"{m}_h{h}"]["config"])
        except (KeyError, TypeError, ValueError) as error:
            raise BundleError(f"{where}: not a training config ({error})") from error
        module = (ActivityModel if m == "apm" else PositionModel)(config.model)
        try:
            module.load_state_dict(getattr(scripted, attribute).state_dict())
        except RuntimeError as error:
            raise BundleError(f"{where}: the scripted {attribute}'s weights do not fit it ({error})") from error
        modules[(m, h)], configs[(m, h)] = module.eval(), config
    return modules, configs
