"""Training: the modules can overfit a small batch; runs are deterministic,
checkpointed and resume to exactly what an uninterrupted run computes."""

import dataclasses
import itertools
import json

import pytest
import torch
from bag_dynamics_training.errors import ConfigError
from bag_dynamics_training.model import train as train_module
from bag_dynamics_training.model.config import TrainConfig
from bag_dynamics_training.model.train import loss_and_metric, make_model, train
from bag_dynamics_training.scene import SceneTargets
from support import SMALL_SPEC, synthetic_bags

from .conftest import SMALL, make_scene


@pytest.mark.parametrize("module", ["ppm", "apm"])
def test_overfits_a_small_batch(module):
    torch.manual_seed(0)
    config = TrainConfig(module=module, model=SMALL)
    model = make_model(config)
    batch = make_scene(4, 2)
    g = torch.Generator().manual_seed(1)
    # Half the nodes move 5 mm, half stay: something for both modules to learn.
    shift = 0.005 * (torch.rand(4, 6, 3, generator=g) > 0.5).float()
    targets = SceneTargets(batch.keypoints + shift[:, :4], batch.spheres + shift[:, 4:])
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    losses = []
    for _ in range(150):
        loss, _, _ = loss_and_metric(model, config, batch, targets, batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < losses[0] / 10, (losses[0], losses[-1])


@pytest.fixture
def bags(tmp_path):
    return synthetic_bags(tmp_path, {"train": 3, "valid": 1}, frames=9, seed=8)


def _config(**kw):
    return TrainConfig(
        **{"module": "ppm", "batch_size": 8, "max_epochs": 3, "model": SMALL, "learning_rate": 1e-3, **kw}
    )


def _weights(run):
    return torch.load(run / train_module.CHECKPOINT_FILE, weights_only=True)["model"]


def test_run_files_and_determinism(bags, tmp_path):
    train_bag, valid_bag = bags
    summary = train(_config(), [train_bag], [valid_bag], tmp_path / "a", progress=False)
    train(_config(), [train_bag], [valid_bag], tmp_path / "b", progress=False)
    a, b = _weights(tmp_path / "a"), _weights(tmp_path / "b")
    assert all(torch.equal(a[k], b[k]) for k in a)
    lines = [json.loads(x) for x in (tmp_path / "a" / "metrics.jsonl").read_text().splitlines()]
    assert [x["epoch"] for x in lines] == [0, 1, 2]
    assert {"train_loss", "valid_loss", "valid_keypoint_error_m", "best_valid_loss"} <= set(lines[0])
    saved = json.loads((tmp_path / "a" / "config.json").read_text())
    assert saved["module"] == "ppm" and saved["model"]["processing_steps"] == 2
    assert summary["task"] == "s1_soft_ballin_f_f_ballmove" and summary["train_samples"] == 3 * 7
    assert (tmp_path / "a" / "best.pt").is_file()
    other_seed = train(_config(seed=1), [train_bag], [valid_bag], tmp_path / "c", progress=False)
    assert other_seed["best_valid_loss"] != summary["best_valid_loss"]


@pytest.mark.parametrize("schedule", ["constant", "cosine"])
def test_interrupted_run_resumes_to_the_same_weights(bags, tmp_path, monkeypatch, schedule):
    # Cosine: the rate is a function of the batch count, so a resumed run follows the same curve.
    config = _config(lr_schedule=schedule)
    train_bag, valid_bag = bags
    train(config, [train_bag], [valid_bag], tmp_path / "straight", progress=False)

    real = train_module.evaluate_loss
    calls = []

    def interrupt_in_second_epoch(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(train_module, "evaluate_loss", interrupt_in_second_epoch)
    with pytest.raises(KeyboardInterrupt):
        train(config, [train_bag], [valid_bag], tmp_path / "resumed", progress=False)
    monkeypatch.setattr(train_module, "evaluate_loss", real)
    assert torch.load(tmp_path / "resumed" / "checkpoint.pt", weights_only=True)["epoch"] == 1
    train(config, [train_bag], [valid_bag], tmp_path / "resumed", progress=False)
    a, b = _weights(tmp_path / "straight"), _weights(tmp_path / "resumed")
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_cosine_schedule_decays_to_its_final_rate(bags, tmp_path):
    config = _config(lr_schedule="cosine", final_lr_factor=0.1)
    rates = [train_module.learning_rate(config, e / 4) for e in range(13)]
    assert rates[0] == pytest.approx(1e-3) and rates[-1] == pytest.approx(1e-4)
    assert all(a > b for a, b in itertools.pairwise(rates))
    assert train_module.learning_rate(_config(), 2.5) == 1e-3
    train_bag, valid_bag = bags
    train(config, [train_bag], [valid_bag], tmp_path / "cosine", progress=False)
    # The optimizer ran on the schedule: its last step was near the final rate.
    used = torch.load(tmp_path / "cosine" / "checkpoint.pt", weights_only=True)["optimizer"]["param_groups"][0]["lr"]
    assert 1e-4 <= used < 2e-4
    train(_config(), [train_bag], [valid_bag], tmp_path / "constant", progress=False)
    cosine, constant = _weights(tmp_path / "cosine"), _weights(tmp_path / "constant")
    assert any(not torch.equal(cosine[k], constant[k]) for k in cosine)


def test_resume_with_another_learning_config_is_refused(bags, tmp_path):
    train_bag, valid_bag = bags
    train(_config(), [train_bag], [valid_bag], tmp_path / "run", progress=False)
    with pytest.raises(ConfigError, match=r"started with other \['learning_rate'\]"):
        train(TrainConfig(module="ppm", batch_size=8, max_epochs=3, model=SMALL, learning_rate=1e-2),
              [train_bag], [valid_bag], tmp_path / "run", progress=False)  # fmt: skip
    # A larger budget is a resume, not a new run: the three epochs stay as they were, one is added.
    before = (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()
    summary = train(dataclasses.replace(_config(), max_epochs=4), [train_bag], [valid_bag], tmp_path / "run",
                    progress=False)  # fmt: skip
    after = (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()
    assert summary["epochs"] == 4
    assert after[:3] == before and [json.loads(x)["epoch"] for x in after] == [0, 1, 2, 3]


KILL_BETWEEN_METRICS_AND_CHECKPOINT = """
import os, signal, sys
from pathlib import Path
from bag_dynamics_training.model import train as t
from bag_dynamics_training.model.config import ModelConfig, TrainConfig
real = t._atomic_save
def save(obj, path):
    # Epoch 1's metrics line is written; die before its checkpoint is.
    if path.name == t.CHECKPOINT_FILE and obj["epoch"] == 2:
        os.kill(os.getpid(), signal.SIGKILL)
    real(obj, path)
t._atomic_save = save
config = TrainConfig(module="ppm", batch_size=8, max_epochs=3, model=ModelConfig(processing_steps=2),
                     learning_rate=1e-3)
t.train(config, [Path(sys.argv[1])], [Path(sys.argv[2])], Path(sys.argv[3]), progress=False)
"""


def test_sigkill_between_metrics_and_checkpoint_resumes_without_a_duplicate_epoch(bags, tmp_path):
    import signal
    import subprocess
    import sys

    train_bag, valid_bag = bags
    run = tmp_path / "killed"
    result = subprocess.run([sys.executable, "-c", KILL_BETWEEN_METRICS_AND_CHECKPOINT, str(train_bag),
                             str(valid_bag), str(run)])  # fmt: skip
    assert result.returncode == -signal.SIGKILL
    lines = (run / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(x)["epoch"] for x in lines] == [0, 1]  # epoch 1 logged, its checkpoint not saved
    train(_config(), [train_bag], [valid_bag], run, progress=False)
    assert [json.loads(x)["epoch"] for x in (run / "metrics.jsonl").read_text().splitlines()] == [0, 1, 2]
    train(_config(), [train_bag], [valid_bag], tmp_path / "straight", progress=False)
    a, b = _weights(tmp_path / "straight"), _weights(run)
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_normalization_noise_and_apm_report_land_in_the_summary(bags, tmp_path):
    train_bag, valid_bag = bags
    history = dataclasses.replace(SMALL, motion_history=True, predict_displacement=True)
    ppm = train(_config(noise_std=0.5, noise_units="step", model=history, max_epochs=1), [train_bag],
                [valid_bag], tmp_path / "ppm", progress=False)  # fmt: skip
    step = train_module.step_std(train_module.load_data(_config(), [train_bag], [valid_bag]).train)
    assert ppm["noise_std_m"] == pytest.approx(0.5 * step) and step > 0
    assert set(ppm["normalization"]) == {"node", "edge", "global", "target"}
    assert len(ppm["normalization"]["node"]["mean"]) == 8  # 5 features + the previous step's displacement
    weights = torch.load(tmp_path / "ppm" / "best.pt", weights_only=True)
    assert torch.allclose(weights["target_norm.std"], torch.tensor(ppm["normalization"]["target"]["std"]))
    apm = train(TrainConfig(module="apm", batch_size=8, max_epochs=1, model=SMALL), [train_bag], [valid_bag],
                tmp_path / "apm", progress=False)  # fmt: skip
    tuned = apm["classification"]["tuned"]
    assert 0 < tuned["threshold"] < 1 and tuned["balanced_accuracy"] >= apm["classification"]["at_0.5"][
        "balanced_accuracy"]  # fmt: skip
    assert {"moved_precision", "moved_recall", "still_precision", "still_recall"} <= set(tuned)


def test_a_run_refuses_bags_of_another_keypoint_spec(bags, tmp_path):
    from bag_dynamics_training.errors import DatasetError
    from bag_dynamics_training.keypoints import KeypointSpec

    train_bag, valid_bag = bags
    train(_config(max_epochs=1), [train_bag], [valid_bag], tmp_path / "run", progress=False)
    spec_file = tmp_path / "run" / train_module.SPEC_FILE
    other = dataclasses.replace(SMALL_SPEC, keypoint_indices=(3, 7, 12, 20, 25, 33),
                                edges=((3, 7), (7, 12), (12, 20), (20, 25), (25, 33)),
                                groups={"front": (3, 7), "back": (12, 20), "left": (25,), "right": (33,)},
                                handle_keypoint_indices=(3, 12))  # fmt: skip
    spec_file.write_text(other.to_json())
    assert KeypointSpec.load(spec_file) != SMALL_SPEC
    with pytest.raises(DatasetError, match="keypoint 2 is mesh vertex 11, the other's vertex 12"):
        train(_config(max_epochs=2), [train_bag], [valid_bag], tmp_path / "run", progress=False)


def test_cuda_without_a_gpu_is_refused(bags, tmp_path):
    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    with pytest.raises(ConfigError, match="no CUDA device"):
        train(_config(device="cuda"), [bags[0]], [bags[1]], tmp_path / "run", progress=False)


def test_a_one_step_window_has_the_one_step_loss(bags):
    """The rollout loss of a 1-step window is the one-step loss of its pair."""
    from bag_dynamics_training.dataset.cache import load_episodes
    from bag_dynamics_training.dataset.samples import HorizonSamples
    from bag_dynamics_training.dataset.windows import WindowSamples
    from bag_dynamics_training.model.train import rollout_loss_and_metric

    torch.manual_seed(0)
    config = _config(model=dataclasses.replace(SMALL, motion_history=True, predict_displacement=True))
    model = make_model(config)
    contents = load_episodes(bags[0])
    pairs = HorizonSamples(contents.episodes, contents.spec, 1)
    windows = WindowSamples(contents.episodes, contents.spec, 1, 1)
    # Window t (from 1 on, frame t - 1 its history) is pair t; pair indices start at t = 1.
    window = windows.collate([windows[1], windows[2]])
    batch, targets = pairs.collate([pairs[0], pairs[1]])
    with torch.no_grad():
        one, m1, _ = loss_and_metric(model, config, batch, targets, batch)
        rolled, m2, _ = rollout_loss_and_metric(model, config, window, window.scene)
    torch.testing.assert_close(rolled, one)
    torch.testing.assert_close(m2, m1)


def test_rollout_training_feeds_back_and_learns(bags, tmp_path):
    """An 8-step rollout loss goes down with training, and its gradient reaches
    the first step's output through the fed-back states."""
    from bag_dynamics_training.dataset.cache import load_episodes
    from bag_dynamics_training.dataset.windows import WindowSamples
    from bag_dynamics_training.model.train import fit_normalization, rollout_loss_and_metric

    torch.manual_seed(0)
    model_config = dataclasses.replace(SMALL, motion_history=True, predict_displacement=True, linear_prior=True,
                                       mesh_space=True)  # fmt: skip
    config = _config(rollout_steps=4, model=model_config)
    model = make_model(config)
    contents = load_episodes(bags[0])
    from bag_dynamics_training.dataset.samples import HorizonSamples

    fit_normalization(model, HorizonSamples(contents.episodes, contents.spec, 1), config)
    windows = WindowSamples(contents.episodes, contents.spec, 1, 4)
    window = windows.collate([windows[i] for i in range(len(windows))])
    # The loss of the last steps depends on the first step's prediction: a change of the head's bias moves it.
    loss, _, _ = rollout_loss_and_metric(model, config, window, window.scene)
    loss.backward()
    assert float(model.net.head.bias.grad.abs().sum()) > 0
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    losses = []
    for _ in range(60):
        loss, _, _ = rollout_loss_and_metric(model, config, window, window.scene)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.5 * losses[0], (losses[0], losses[-1])
    summary = train(dataclasses.replace(config, max_epochs=2), [bags[0]], [bags[1]], tmp_path / "run", progress=False)
    assert summary["epochs"] == 2 and summary["train_samples"] > 0


def test_the_first_step_weight_weighs_the_rollout_loss(bags):
    """With first_step_weight w, the loss of a K-step window is (w L1 + L2 + ... + LK) / (w + K - 1),
    L1 the one-step loss of its first step; w = 1 is the plain mean."""
    from bag_dynamics_training.dataset.cache import load_episodes
    from bag_dynamics_training.dataset.windows import WindowSamples
    from bag_dynamics_training.model.train import rollout_loss_and_metric

    torch.manual_seed(0)
    model_config = dataclasses.replace(SMALL, motion_history=True, predict_displacement=True, linear_prior=True)
    plain = _config(rollout_steps=4, model=model_config)
    weighted = dataclasses.replace(plain, first_step_weight=5.0)
    model = make_model(plain)
    contents = load_episodes(bags[0])
    four, one = (WindowSamples(contents.episodes, contents.spec, 1, steps) for steps in (4, 1))
    window4, window1 = four.collate([four[1], four[2]]), one.collate([one[1], one[2]])
    torch.testing.assert_close(window4.scene.keypoints, window1.scene.keypoints)  # the same first steps
    with torch.no_grad():
        mean, m_plain, _ = rollout_loss_and_metric(model, plain, window4, window4.scene)
        first, _, _ = rollout_loss_and_metric(model, plain, window1, window1.scene)
        loss, m_weighted, _ = rollout_loss_and_metric(model, weighted, window4, window4.scene)
    rest = 4 * mean - first
    assert abs(float(first) - float(rest) / 3) > 1e-3 * float(mean)  # the weight has something to change
    torch.testing.assert_close(loss, (5.0 * first + rest) / 8.0)
    torch.testing.assert_close(m_weighted, m_plain)  # the metric stays the last step's error


def test_rollout_and_label_options_are_checked():
    with pytest.raises(ConfigError, match="rollout_steps > 1 trains a PPM's rollouts; the apm takes 1"):
        TrainConfig(module="apm", rollout_steps=4)
    with pytest.raises(ConfigError, match="rollout_steps must be >= 1"):
        TrainConfig(rollout_steps=0)
    with pytest.raises(ConfigError, match="moved_threshold_units must be one of"):
        TrainConfig(moved_threshold_units="mm")
    with pytest.raises(ConfigError, match="first_step_weight weighs a rollout loss's first step"):
        TrainConfig(first_step_weight=4.0)
    with pytest.raises(ConfigError, match="first_step_weight is out of range: 0.0"):
        TrainConfig(rollout_steps=8, first_step_weight=0.0)


def test_moved_threshold_on_the_tasks_motion_scale(bags):
    from bag_dynamics_training.dataset.cache import load_episodes
    from bag_dynamics_training.dataset.samples import HorizonSamples
    from bag_dynamics_training.model.train import mean_keypoint_step, moved_threshold_metres

    contents = load_episodes(bags[0])
    samples = HorizonSamples(contents.episodes, contents.spec, 5)
    scale = mean_keypoint_step(contents.episodes)
    assert scale > 0
    config = TrainConfig(module="apm", horizon=5, moved_threshold=0.5, moved_threshold_units="step")
    assert moved_threshold_metres(config, samples) == pytest.approx(0.5 * scale * 5)
    assert moved_threshold_metres(TrainConfig(module="apm", moved_threshold=0.002), samples) == 0.002
