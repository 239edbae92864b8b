"""`bagdyn export`: four finished runs become a bundle with the APM thresholds
and the damped-velocity baseline of their training data; unfinished or
mismatched runs are refused with the run named."""

import dataclasses
import json
import shutil

import numpy as np
import pytest
from bag_dynamics_training.cli import main
from bag_dynamics_training.model.bundle import BundleError, load_bundle
from bag_dynamics_training.model.config import TrainConfig
from bag_dynamics_training.model.export import export_runs
from bag_dynamics_training.model.train import SPEC_FILE, SUMMARY_FILE, train
from support import SMALL_SPEC, synthetic_bags

from .conftest import SMALL_HISTORY


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("export")
    bags = synthetic_bags(tmp, {"train": 2, "valid": 1}, frames=9, seed=9)
    for module in ("apm", "ppm"):
        for horizon in (1, 5):
            config = TrainConfig(module=module, horizon=horizon, batch_size=8, max_epochs=1, model=SMALL_HISTORY)
            train(config, [bags[0]], [bags[1]], tmp / "runs" / f"{module}_h{horizon}", progress=False)
    return tmp / "runs"


def test_export_writes_a_bundle_with_thresholds_and_baselines(runs, tmp_path, capsys):
    assert main(["export", "--runs", str(runs), "--out", str(tmp_path / "bundle")]) == 0
    assert str(tmp_path / "bundle") in capsys.readouterr().out
    bundle = load_bundle(tmp_path / "bundle")
    manifest = bundle.manifest
    assert manifest["inputs"] == "history" and bundle.needs_history
    # The gates are chosen on the validation bag for positions and recorded with what they were chosen on.
    for h in (1, 5):
        gate = manifest["apm_gates"][f"h{h}"]
        best = min(gate["errors_m"].values())
        expected = max(float(t) for t, e in gate["errors_m"].items() if e == best)
        assert manifest["apm_thresholds"][f"h{h}"] == gate["threshold"] == expected
        assert gate["keypoint_error_m"] == best and len(gate["errors_m"]) == 19
        assert gate["fitted_on"] == json.loads((runs / "ppm_h1" / SUMMARY_FILE).read_text())["bags"]["valid"]
    factors, where = bundle.damping
    assert len(factors) == 121 and factors[0] == 0.0 and "training data" in where
    assert set(manifest["normalization"]["ppm_h1"]) == {"node", "edge", "global", "target"}
    # The time step of the training data's frames is a contract of the bundle.
    assert manifest["time_step"] == bundle.time_step == pytest.approx(0.1)
    # The linear baselines of the same training data travel in the bundle.
    from bag_dynamics_training.dataset.cache import load_episodes
    from bag_dynamics_training.model.linear import LinearBaselines

    train_bags = json.loads((runs / "ppm_h1" / SUMMARY_FILE).read_text())["bags"]["train"]
    fitted = LinearBaselines.fit([e for bag in train_bags for e in load_episodes(bag).episodes])
    linear, where = bundle.linear
    np.testing.assert_allclose(linear.dynamics.keypoint_maps, fitted.dynamics.keypoint_maps)
    assert linear.dynamics.keypoint_maps.shape == (SMALL_SPEC.num_keypoints, 10, 3) and "training data" in where
    # The served mode is the one with the smallest validation rollout error.
    serving = manifest["serving"]
    errors = serving["validation_mean_error_m"]
    assert set(errors) >= {"one-stage", "two-stage", "mixed-horizon", "linear-dynamics"}
    assert serving["mode"] == bundle.serving_mode == min(("one-stage", "two-stage", "mixed-horizon"), key=errors.get)


def _copy(runs, tmp_path):
    copy = tmp_path / "runs"
    shutil.copytree(runs, copy)
    return copy


def test_an_unfinished_run_is_refused(runs, tmp_path):
    copy = _copy(runs, tmp_path)
    (copy / "ppm_h5" / SUMMARY_FILE).unlink()
    with pytest.raises(BundleError, match=r"ppm_h5/summary.json: missing; the run has not finished"):
        export_runs(copy, tmp_path / "bundle")
    shutil.rmtree(copy / "apm_h1")
    assert main(["export", "--runs", str(copy), "--out", str(tmp_path / "b2")]) == 2
    assert not (tmp_path / "bundle").exists() and not (tmp_path / "b2").exists()


def test_runs_of_another_keypoint_spec_are_refused(runs, tmp_path):
    copy = _copy(runs, tmp_path)
    other = dataclasses.replace(SMALL_SPEC, keypoint_indices=(3, 7, 11, 20, 25, 34),
                                edges=((3, 7), (7, 11), (11, 20), (20, 25), (25, 34)),
                                groups={"front": (3, 7), "back": (11, 20), "left": (25,), "right": (34,)})  # fmt: skip
    (copy / "apm_h5" / SPEC_FILE).write_text(other.to_json())
    with pytest.raises(BundleError, match=r"apm_h5: trained on another keypoint spec than .*apm_h1 \(keypoint 5 is"):
        export_runs(copy, tmp_path / "bundle")


def test_an_existing_bundle_is_not_overwritten(runs, tmp_path):
    (tmp_path / "bundle").mkdir()
    with pytest.raises(BundleError, match="already exists"):
        export_runs(runs, tmp_path / "bundle")
