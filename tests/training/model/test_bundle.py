"""Bundles: export, load in a fresh process with outputs equal to the eager
model's, a committed golden output, and refusal of any mismatch."""

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from bag_dynamics_training.model.bundle import (
    FULL_GRAPH_CHUNK,
    MANIFEST,
    RADIUS_GRAPH_CHUNK,
    BundleError,
    export_bundle,
    load_bundle,
    make_predictor,
    read_manifest,
)
from bag_dynamics_training.model.config import TrainConfig
from bag_dynamics_training.model.modules import ActivityModel, PositionModel
from bag_dynamics_training.model.predictor import Predictor
from bag_dynamics_training.tasks import task
from support import SMALL_SPEC

from .conftest import SMALL, SMALL_HISTORY, make_scene

GOLDEN = Path(__file__).with_name("golden") / "small_bundle_rollouts.npz"
# make_scene's nodes are about 0.1 m apart: at 0.12 m some pairs are edges and some not.
SMALL_RADIUS = dataclasses.replace(SMALL, edges="radius", edge_radius=0.12)


def _modules(seed: int = 0, config=SMALL):
    torch.manual_seed(seed)
    return {(m, h): (ActivityModel if m == "apm" else PositionModel)(config).eval() for m in ("apm", "ppm")
            for h in (1, 5)}  # fmt: skip


def _export(path: Path, seed: int = 0, config=SMALL) -> tuple[Path, dict]:
    modules = _modules(seed, config)
    configs = {k: TrainConfig(module=k[0], horizon=k[1], model=config) for k in modules}
    return export_bundle(path, task(3), SMALL_SPEC, modules, configs, {"note": "untrained"}), modules


def _inputs():
    scene = make_scene(2, 2, keypoints=SMALL_SPEC.num_keypoints, seed=3, valid=[2, 1])
    scene_inputs = [t.numpy() for t in scene.tensors()[:6]]
    scene_inputs[2] = SMALL_SPEC.connectivity()
    trajectory = np.cumsum(np.full((2, 13, 3), 0.004, np.float32), axis=1)
    previous = [t.numpy() for t in scene.tensors()[9:]]
    return scene_inputs, trajectory, scene.action_radius.numpy(), previous


def _eager_rollouts(modules) -> dict[str, np.ndarray]:
    connectivity = torch.from_numpy(SMALL_SPEC.connectivity())
    predictor = Predictor(modules["apm", 1], modules["ppm", 1], modules["apm", 5], modules["ppm", 5], connectivity)
    scene_inputs, trajectory, radius, previous = _inputs()
    out = {}
    with torch.no_grad():
        for mode in (1, 2, 3):
            kp, sp = predictor(*map(torch.from_numpy, scene_inputs), torch.from_numpy(trajectory),
                               torch.from_numpy(radius), *map(torch.from_numpy, previous), 12, mode)  # fmt: skip
            out[f"keypoints_{mode}"], out[f"spheres_{mode}"] = kp.numpy(), sp.numpy()
    return out


FRESH_PROCESS = """
import sys, numpy as np, torch
from bag_dynamics_training.model.bundle import load_bundle
data = np.load(sys.argv[2])
bundle = load_bundle(sys.argv[1])
inputs = [torch.from_numpy(data[f"in{i}"]) for i in range(6)]
out = {}
with torch.inference_mode():
    for mode in (1, 2, 3):
        kp, sp = bundle.predictor.rollout(mode, 12, *inputs, torch.from_numpy(data["trajectory"]),
                                          torch.from_numpy(data["radius"]), torch.from_numpy(data["previous0"]),
                                          torch.from_numpy(data["previous1"]))
        out[f"keypoints_{mode}"], out[f"spheres_{mode}"] = kp.numpy(), sp.numpy()
np.savez(sys.argv[3], **out)
"""


@pytest.mark.parametrize("config", [SMALL, SMALL_RADIUS], ids=["full-graph", "radius-graph"])
def test_exported_bundle_in_a_fresh_process_matches_the_eager_model(tmp_path, config):
    bundle, modules = _export(tmp_path / "bundle", config=config)
    scene_inputs, trajectory, radius, previous = _inputs()
    np.savez(tmp_path / "in.npz", **{f"in{i}": x for i, x in enumerate(scene_inputs)}, trajectory=trajectory,
             radius=radius, previous0=previous[0], previous1=previous[1])  # fmt: skip
    subprocess.run([sys.executable, "-c", FRESH_PROCESS, str(bundle), str(tmp_path / "in.npz"),
                    str(tmp_path / "out.npz")], check=True)  # fmt: skip
    exported = np.load(tmp_path / "out.npz")
    eager = _eager_rollouts(modules)
    for key, value in eager.items():
        np.testing.assert_allclose(_valid(key, exported[key]), _valid(key, value), atol=2e-5, err_msg=key)


def _valid(key: str, value: np.ndarray) -> np.ndarray:
    mask = np.ones_like(value, bool)
    if key.startswith("spheres"):
        mask[1, :, 1] = False  # the second scene's second sphere slot is padding
    return value[mask]


@pytest.mark.parametrize(("config", "name"), [(SMALL, "small_bundle_rollouts.npz"),
                                              (SMALL_RADIUS, "small_radius_bundle_rollouts.npz")],
                         ids=["full-graph", "radius-graph"])  # fmt: skip
def test_bundle_matches_the_committed_golden_outputs(tmp_path, config, name):
    """Every mode's keypoints and spheres, eager and exported, against outputs committed when the
    architecture was last changed on purpose (BAG_DYNAMICS_UPDATE_GOLDEN=1 writes them again)."""
    golden_path = GOLDEN.with_name(name)
    bundle_path, modules = _export(tmp_path / "bundle", config=config)
    outputs = _eager_rollouts(modules)
    if os.environ.get("BAG_DYNAMICS_UPDATE_GOLDEN"):
        golden_path.parent.mkdir(exist_ok=True)
        np.savez(golden_path, **outputs)
    golden = np.load(golden_path)
    assert set(golden) == set(outputs) == {f"{part}_{mode}" for part in ("keypoints", "spheres") for mode in (1, 2, 3)}
    bundle = load_bundle(bundle_path)
    scene_inputs, trajectory, radius, previous = _inputs()
    for mode in (1, 2, 3):
        with torch.inference_mode():
            kp, sp = bundle.predictor.rollout(mode, 12, *map(torch.from_numpy, scene_inputs),
                                              torch.from_numpy(trajectory), torch.from_numpy(radius),
                                              *map(torch.from_numpy, previous))  # fmt: skip
        exported = {f"keypoints_{mode}": kp.numpy(), f"spheres_{mode}": sp.numpy()}
        # Same seed, same architecture and features -> same numbers (up to CPU kernels).
        for key, value in exported.items():
            np.testing.assert_allclose(_valid(key, value), _valid(key, golden[key]), atol=1e-4, err_msg=key)
            np.testing.assert_allclose(_valid(key, outputs[key]), _valid(key, golden[key]), atol=1e-4, err_msg=key)
    # Mixed-horizon differs from one-stage here, so its comparison checks the h=5 modules too. (The untrained
    # APM gates every node as moving at the default threshold, so two-stage equals one-stage on these inputs:
    # test_predictor checks the gate node by node.)
    assert not np.allclose(golden["keypoints_1"], golden["keypoints_3"], atol=1e-4)


def test_radius_graph_predictors_run_larger_chunks():
    thresholds = {1: 0.5, 5: 0.5}
    assert make_predictor(_modules(), SMALL_SPEC, thresholds).chunk == FULL_GRAPH_CHUNK
    assert make_predictor(_modules(config=SMALL_RADIUS), SMALL_SPEC, thresholds).chunk == RADIUS_GRAPH_CHUNK


def test_manifest_describes_the_bundle(tmp_path):
    bundle, _ = _export(tmp_path / "bundle")
    manifest = read_manifest(bundle)
    assert manifest["task"]["index"] == 3 and manifest["task"]["action"] == "circle"
    assert manifest["horizons"] == [1, 5] and manifest["modes"]["mixed-horizon"] == 3
    assert manifest["modules"]["apm_h5"]["config"]["horizon"] == 5
    assert manifest["keypoint_spec"]["keypoint_indices"] == list(SMALL_SPEC.keypoint_indices)
    assert manifest["versions"]["torch"] == torch.__version__
    # One file holds every module once: no per-module copies of the weights.
    assert set(manifest["files"]) == {"predictor.pt"} and sorted(p.name for p in bundle.iterdir()) == [
        "manifest.json",
        "predictor.pt",
    ]
    assert manifest["modules"]["ppm_h5"]["attribute"] == "ppm5"
    loaded = load_bundle(bundle)
    assert loaded.task_index == 3 and loaded.spec == SMALL_SPEC
    assert torch.equal(loaded.connectivity, torch.from_numpy(SMALL_SPEC.connectivity()))
    assert manifest["frame"] == loaded.frame == "world"  # the z-up frame of the training data
    # A bundle from before the manifest named its frame was trained in the dataset's frame.
    del manifest["frame"]
    (bundle / MANIFEST).write_text(json.dumps(manifest))
    assert load_bundle(bundle).frame == "world"


def _tamper(bundle: Path, change: str) -> None:
    manifest_path = bundle / MANIFEST
    manifest = json.loads(manifest_path.read_text())
    if change == "file":
        with (bundle / "predictor.pt").open("ab") as f:
            f.write(b"\0")
    elif change == "missing":
        (bundle / "predictor.pt").unlink()
    elif change == "format":
        manifest["format"] = 99
    elif change == "field":
        del manifest["keypoint_spec"]
    elif change == "files":
        del manifest["files"]["predictor.pt"]
    elif change == "time_step":
        manifest["time_step"] = -0.1
    elif change == "frame":
        manifest["frame"] = ""
    elif change == "json":
        manifest_path.write_text("{")
        return
    manifest_path.write_text(json.dumps(manifest))


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ("file", r"predictor.pt: sha256 is .*, the manifest says"),
        ("missing", r"predictor.pt: missing \(listed in the manifest\)"),
        ("format", "field 'format' is 99, expected 3"),
        ("field", "field 'keypoint_spec' is missing"),
        ("files", "field 'files' must list exactly"),
        ("json", "manifest.json: not readable JSON"),
        ("time_step", "field 'time_step' is -0.1, expected a positive number of seconds"),
        ("frame", "field 'frame' is '', expected a frame name"),
    ],
)
def test_mismatched_bundles_are_refused(tmp_path, change, message):
    bundle, _ = _export(tmp_path / "bundle")
    _tamper(bundle, change)
    with pytest.raises(BundleError, match=message):
        load_bundle(bundle)


def test_missing_bundle_and_incomplete_export(tmp_path):
    with pytest.raises(BundleError, match="no such bundle folder"):
        load_bundle(tmp_path / "nope")
    modules = _modules()
    del modules[("apm", 5)]
    with pytest.raises(BundleError, match=r"modules \[\('apm', 5\)\] are missing"):
        export_bundle(tmp_path / "b", task(1), SMALL_SPEC, modules, {})
    assert not any(tmp_path.iterdir())


def test_single_frame_apm_beside_history_ppms_makes_a_history_bundle(tmp_path):
    torch.manual_seed(0)
    models = {"apm": SMALL, "ppm": SMALL_HISTORY}
    modules = {(m, h): (ActivityModel if m == "apm" else PositionModel)(models[m]).eval() for m in models
               for h in (1, 5)}  # fmt: skip
    configs = {k: TrainConfig(module=k[0], horizon=k[1], model=models[k[0]]) for k in modules}
    bundle = load_bundle(export_bundle(tmp_path / "bundle", task(1), SMALL_SPEC, modules, configs))
    assert bundle.needs_history and bundle.manifest["inputs"] == "history"
    scene_inputs, trajectory, radius, previous = _inputs()
    args = [*map(torch.from_numpy, scene_inputs), torch.from_numpy(trajectory), torch.from_numpy(radius)]
    prev = [torch.from_numpy(p) for p in previous]
    at_rest = [torch.from_numpy(scene_inputs[0]), torch.from_numpy(scene_inputs[3])]
    scene = make_scene(3, 2)
    still = scene.replace(previous_keypoints=scene.keypoints, previous_spheres=scene.spheres)
    with torch.no_grad():
        one_stage = [bundle.predictor.rollout(1, 3, *args, *p)[0] for p in (prev, at_rest)]
        apm = [modules[("apm", 1)](s.tensors())[0] for s in (scene, still)]
    # The PPMs read the previous state, the APM does not.
    assert not torch.allclose(one_stage[0], one_stage[1])
    assert torch.equal(apm[0], apm[1])


def test_a_module_of_the_bundle_equals_the_exported_one(tmp_path):
    bundle_path, modules = _export(tmp_path / "bundle")
    bundle = load_bundle(bundle_path)
    scene = make_scene(3, 2)
    with torch.no_grad():
        for key in (("apm", 5), ("ppm", 1)):
            loaded = bundle.module(*key)(scene.tensors())
            eager = modules[key](scene.tensors())
            for a, b in zip(loaded, eager, strict=True):
                torch.testing.assert_close(a, b)


def test_a_rebuilt_bundle_keeps_its_modules_and_takes_the_current_rollout(tmp_path):
    """rebuild_bundle wraps an old bundle's four modules in this version's Predictor: same weights,
    normalization and thresholds, so one- and two-stage rollouts are unchanged, and the mixed-horizon one is
    what an eager Predictor of the same modules computes now."""
    from bag_dynamics_training.model.bundle import rebuild_bundle

    torch.manual_seed(0)
    modules = {(m, h): (ActivityModel if m == "apm" else PositionModel)(SMALL_HISTORY).eval() for m in ("apm", "ppm")
               for h in (1, 5)}  # fmt: skip
    configs = {k: TrainConfig(module=k[0], horizon=k[1], model=SMALL_HISTORY) for k in modules}
    old = export_bundle(tmp_path / "old", task(1), SMALL_SPEC, modules, configs, thresholds={1: 0.4, 5: 0.6})
    new = load_bundle(rebuild_bundle(old, tmp_path / "new"))
    manifest = read_manifest(new.path)
    assert manifest["apm_thresholds"] == {"h1": 0.4, "h5": 0.6} and "rebuilt_from" in manifest
    scene_inputs, trajectory, radius, previous = _inputs()
    args = [*map(torch.from_numpy, scene_inputs), torch.from_numpy(trajectory), torch.from_numpy(radius),
            *map(torch.from_numpy, previous)]  # fmt: skip
    connectivity = torch.from_numpy(SMALL_SPEC.connectivity())
    eager = Predictor(modules["apm", 1], modules["ppm", 1], modules["apm", 5], modules["ppm", 5], connectivity,
                      moving_threshold=0.4, moving_threshold_h5=0.6)  # fmt: skip
    with torch.inference_mode():
        for mode in (1, 2, 3):
            rebuilt = new.predictor.rollout(mode, 12, *args)[0]
            torch.testing.assert_close(rebuilt, load_bundle(old).predictor.rollout(mode, 12, *args)[0])
            torch.testing.assert_close(rebuilt, eager.rollout(mode, 12, *args)[0], atol=2e-5, rtol=0)
    with pytest.raises(BundleError, match="already exists"):
        rebuild_bundle(old, tmp_path / "new")


def test_eager_modules_of_a_bundle_compute_what_it_exported(tmp_path):
    """The benchmark and rebuild_bundle take a bundle's modules back as eager ones: each one's outputs and
    config are the exported module's; a manifest config that is not a training config is named."""
    from bag_dynamics_training.model.bundle import eager_modules

    bundle_path, modules = _export(tmp_path / "bundle", config=SMALL_RADIUS)
    eager, configs = eager_modules(bundle_path)
    assert set(eager) == set(modules) and all(configs[k].model == SMALL_RADIUS for k in configs)
    scene = make_scene(3, 2)
    with torch.no_grad():
        for key, module in modules.items():
            assert not eager[key].training
            for a, b in zip(eager[key](scene.tensors()), module(scene.tensors()), strict=True):
                torch.testing.assert_close(a, b, atol=0, rtol=0)
    manifest = json.loads((bundle_path / MANIFEST).read_text())
    manifest["modules"]["ppm_h5"]["config"] = {"model": {"edges": "every"}}
    (bundle_path / MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(BundleError, match=r"manifest.json: modules.ppm_h5.config: not a training config"):
        eager_modules(bundle_path)
