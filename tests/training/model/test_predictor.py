"""Rollout modes chain the right models the right number of times, and the
two-stage step applies PPM only where APM says a node moves."""

import dataclasses
from collections import Counter

import pytest
import torch
from bag_dynamics_training.model.config import ModelConfig
from bag_dynamics_training.model.modules import ActivityModel, PositionModel
from bag_dynamics_training.model.predictor import MIXED_HORIZON, ONE_STAGE, TWO_STAGE, Predictor
from bag_dynamics_training.scene import SceneTensors

from .conftest import SMALL, SMALL_HISTORY, make_scene


def _predictor(chunk: int = 4, count: bool = True, config: ModelConfig = SMALL) -> tuple[Predictor, Counter]:
    torch.manual_seed(0)
    modules = [ActivityModel(config), PositionModel(config), ActivityModel(config), PositionModel(config)]
    calls: Counter = Counter()
    for name, module in zip(("apm1", "ppm1", "apm5", "ppm5"), modules, strict=True):
        if count:
            module.register_forward_hook(lambda *_, name=name: calls.update([name]))
    scene = make_scene(1, 1)
    return Predictor(*modules, scene.connectivity, chunk=chunk).eval(), calls


@pytest.mark.parametrize(
    ("mode", "steps", "expected"),
    [
        (ONE_STAGE, 60, {"ppm1": 60}),
        (TWO_STAGE, 60, {"ppm1": 60, "apm1": 60}),
        (MIXED_HORIZON, 60, {"ppm5": 12, "apm5": 12, "ppm1": 48, "apm1": 48}),
        (MIXED_HORIZON, 7, {"ppm5": 1, "apm5": 1, "ppm1": 6, "apm1": 6}),
        (MIXED_HORIZON, 4, {"ppm1": 4, "apm1": 4}),
    ],
)
def test_rollout_chains_the_right_models(mode, steps, expected):
    predictor, calls = _predictor()
    scene = make_scene(1, 2)
    trajectory = torch.cumsum(torch.full((1, steps + 1, 3), 0.01), dim=1)
    with torch.no_grad():
        kp, sp = predictor(*scene.tensors()[:6], trajectory, scene.action_radius, *scene.tensors()[9:], steps, mode)
    assert dict(calls) == expected
    assert kp.shape == (1, steps, 4, 3) and sp.shape == (1, steps, 2, 3)


@pytest.mark.parametrize("config", [SMALL, SMALL_HISTORY], ids=["single-frame", "history"])
def test_mixed_horizon_frames_come_from_anchors_with_their_history(config):
    predictor, _ = _predictor(config=config)
    scene = make_scene(1, 1)
    inputs = scene.tensors()[:6]
    previous = scene.tensors()[9:]
    trajectory = torch.cumsum(torch.full((1, 11, 3), 0.01), dim=1)
    r = scene.action_radius
    _, g, c, _, sr, sm = inputs
    with torch.no_grad():
        kp, sp = predictor.rollout(MIXED_HORIZON, 10, *inputs, trajectory, r, *previous)
        anchor5 = predictor.step(TWO_STAGE, 5, *inputs, trajectory[:, 0], trajectory[:, 5], r, *previous)
        # The anchor at frame 5 takes the h=1 chain's last step (frame 3 -> 4) as its history, moved to it.
        history5 = (anchor5[0] - (kp[:, 3] - kp[:, 2]), anchor5[1] - (sp[:, 3] - sp[:, 2]))
        frame6 = predictor.step(TWO_STAGE, 1, anchor5[0], g, c, anchor5[1], sr, sm, trajectory[:, 5],
                                trajectory[:, 6], r, *history5)  # fmt: skip
        anchor10 = predictor.step(TWO_STAGE, 5, anchor5[0], g, c, anchor5[1], sr, sm, trajectory[:, 5],
                                  trajectory[:, 10], r, *history5)  # fmt: skip
        frame2 = predictor.step(TWO_STAGE, 1, kp[:, 0], g, c, sp[:, 0], sr, sm, trajectory[:, 1], trajectory[:, 2],
                                r, *inputs[:1], inputs[3])  # fmt: skip
    torch.testing.assert_close(kp[:, 4], anchor5[0])
    torch.testing.assert_close(kp[:, 5], frame6[0])
    torch.testing.assert_close(kp[:, 9], anchor10[0])
    torch.testing.assert_close(kp[:, 1], frame2[0])  # step 2 sees step 1's prediction and frame 0 as history


def test_history_changes_predictions_only_for_history_models():
    scene = make_scene(2, 2)
    still = scene.replace(previous_keypoints=scene.keypoints, previous_spheres=scene.spheres)
    for config, changes in ((SMALL, False), (SMALL_HISTORY, True)):
        torch.manual_seed(0)
        model = PositionModel(config).eval()
        with torch.no_grad():
            moving_kp, _ = model(scene.tensors())
            still_kp, _ = model(still.tensors())
        assert (not torch.allclose(moving_kp, still_kp)) == changes


class FixedActivity(torch.nn.Module):
    """An APM that answers fixed per-node probabilities (keypoints, spheres)."""

    def __init__(self, keypoints: torch.Tensor, spheres: torch.Tensor) -> None:
        super().__init__()
        self.keypoints, self.spheres = keypoints, spheres

    def forward(self, scene: SceneTensors, graph: tuple | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        b = scene.keypoints.shape[0]
        return self.keypoints.expand(b, -1), self.spheres.expand(b, -1)


@pytest.mark.parametrize("horizon", [1, 5])
def test_two_stage_applies_ppm_per_node_where_apm_says_moving(horizon):
    predictor, _ = _predictor()
    kp_moving = torch.tensor([[0.9, 0.1, 0.7, 0.3]])
    sp_moving = torch.tensor([[0.2, 0.8]])
    fixed = FixedActivity(kp_moving, sp_moving)
    if horizon == 1:
        predictor.apm1 = fixed
    else:
        predictor.apm5 = fixed
    predictor.moving_threshold = predictor.moving_threshold_h5 = 0.5
    scene = make_scene(2, 2)
    with torch.no_grad():
        two = predictor.step(TWO_STAGE, horizon, *scene.tensors())
        one = predictor.step(ONE_STAGE, horizon, *scene.tensors())
    for got, ppm, current, moving in ((two[0], one[0], scene.keypoints, kp_moving), (two[1], one[1], scene.spheres,
                                                                                     sp_moving)):  # fmt: skip
        chosen = (moving > 0.5)[0]
        torch.testing.assert_close(got[:, chosen], ppm[:, chosen])
        torch.testing.assert_close(got[:, ~chosen], current[:, ~chosen])
        assert not torch.allclose(ppm[:, ~chosen], current[:, ~chosen])  # the mask made a difference


def test_two_stage_thresholds_are_per_horizon():
    predictor, _ = _predictor()
    predictor.apm1 = predictor.apm5 = FixedActivity(torch.full((1, 4), 0.6), torch.full((1, 2), 0.6))
    predictor.moving_threshold, predictor.moving_threshold_h5 = 0.5, 0.7
    scene = make_scene(1, 2)
    with torch.no_grad():
        h1 = predictor.step(TWO_STAGE, 1, *scene.tensors())
        h5 = predictor.step(TWO_STAGE, 5, *scene.tensors())
        one1 = predictor.step(ONE_STAGE, 1, *scene.tensors())
    torch.testing.assert_close(h1[0], one1[0])  # 0.6 > 0.5: every node moves at h=1
    torch.testing.assert_close(h5[0], scene.keypoints)  # 0.6 < 0.7: none at h=5


def test_chunked_batches_equal_whole_batches():
    whole, _ = _predictor(chunk=64)
    chunked, _ = _predictor(chunk=2)
    scene = make_scene(5, 3, valid=[3, 1, 2, 0, 3])
    trajectory = torch.cumsum(torch.full((5, 8, 3), 0.01), dim=1)
    with torch.no_grad():
        t = scene.tensors()
        a = whole.rollout(MIXED_HORIZON, 7, *t[:6], trajectory, t.action_radius, *t[9:])
        b = chunked.rollout(MIXED_HORIZON, 7, *t[:6], trajectory, t.action_radius, *t[9:])
    torch.testing.assert_close(a[0], b[0], atol=1e-5, rtol=1e-5)
    valid = scene.sphere_mask[:, None, :].expand(-1, 7, -1)
    torch.testing.assert_close(a[1][valid], b[1][valid], atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize(
    ("mode", "steps", "points", "message"),
    [
        (9, 3, 4, "mode must be 1"),
        (ONE_STAGE, 0, 4, "steps must be >= 1"),
        (TWO_STAGE, 5, 4, "needs 6 trajectory points, got 4"),
    ],
)
def test_bad_rollout_requests(mode, steps, points, message):
    from bag_dynamics_training.model.bundle import script

    predictor = script(_predictor(count=False)[0])
    scene = make_scene(1, 1)
    with pytest.raises(torch.jit.Error, match=message):
        predictor.rollout(
            mode, steps, *scene.tensors()[:6], torch.zeros(1, points, 3), scene.action_radius, *scene.tensors()[9:]
        )


class DampedPosition(PositionModel):
    """A PPM with a known answer: each node keeps ``factor`` times its last step (its graph is built and
    ignored)."""

    def __init__(self, factor: float) -> None:
        super().__init__(SMALL_HISTORY)
        self.factor = factor

    def forward(self, scene: SceneTensors, graph: tuple | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        kp, sp = scene.keypoints, scene.spheres
        return kp + self.factor * (kp - scene.previous_keypoints), sp + self.factor * (sp - scene.previous_spheres)


def test_rollouts_carry_their_own_history_forward():
    predictor, _ = _predictor(config=SMALL_HISTORY)
    predictor.ppm1, predictor.ppm5 = DampedPosition(0.5), DampedPosition(1.5)
    predictor.apm1 = predictor.apm5 = FixedActivity(torch.ones(1, 4), torch.ones(1, 1))
    predictor.shared_graph_h1 = predictor.shared_graph_h5 = False  # the stand-ins build no graph
    scene = make_scene(1, 1)
    x0, p0 = scene.keypoints, scene.previous_keypoints
    v0 = x0 - p0
    trajectory = torch.cumsum(torch.full((1, 8, 3), 0.01), dim=1)
    with torch.no_grad():
        one, _ = predictor.rollout(ONE_STAGE, 7, *scene.tensors()[:6], trajectory, scene.action_radius,
                                   *scene.tensors()[9:])  # fmt: skip
        mixed, _ = predictor.rollout(MIXED_HORIZON, 7, *scene.tensors()[:6], trajectory, scene.action_radius,
                                     *scene.tensors()[9:])  # fmt: skip
    chain = [x0 + v0 * sum(0.5**k for k in range(1, t + 1)) for t in range(1, 8)]  # x1 .. x7, one-stage
    for t in range(7):
        torch.testing.assert_close(one[:, t], chain[t])
    # Mixed: x1..x4 from the h=1 chain, x5 = x0 + 1.5 v0 (h=5 anchor), then h=1 from x5 with the chain's last
    # step (x3 -> x4) as its velocity: the anchor's history is x5 - (x4 - x3), not x4.
    x5 = x0 + 1.5 * v0
    x6 = x5 + 0.5 * (chain[3] - chain[2])
    x7 = x6 + 0.5 * (x6 - x5)
    for t, expected in enumerate([*chain[:4], x5, x6, x7]):
        torch.testing.assert_close(mixed[:, t], expected)


def test_two_stage_builds_one_graph_for_an_apm_and_ppm_of_the_same_graph_settings():
    """The shared graph is the one each module would build: the same rollouts with sharing on and off, and
    sharing off where the settings differ."""
    shared, _ = _predictor(config=SMALL_HISTORY)
    assert shared.shared_graph_h1 and shared.shared_graph_h5
    separate, _ = _predictor(config=SMALL_HISTORY)
    separate.shared_graph_h1 = separate.shared_graph_h5 = False
    scene = make_scene(3, 2, valid=[2, 0, 1])
    trajectory = torch.cumsum(torch.full((3, 8, 3), 0.01), dim=1)
    with torch.no_grad():
        t = scene.tensors()
        # Thresholds at the APMs' median, so the gate keeps some nodes and moves others.
        for predictor in (shared, separate):
            predictor.moving_threshold = float(shared.apm1(scene)[0].median())
            predictor.moving_threshold_h5 = float(shared.apm5(scene)[0].median())
        one = shared.rollout(ONE_STAGE, 7, *t[:6], trajectory, t.action_radius, *t[9:])
        for mode in (TWO_STAGE, MIXED_HORIZON):
            a = shared.rollout(mode, 7, *t[:6], trajectory, t.action_radius, *t[9:])
            b = separate.rollout(mode, 7, *t[:6], trajectory, t.action_radius, *t[9:])
            torch.testing.assert_close(a[0], b[0], atol=1e-6, rtol=0)
            assert not torch.allclose(a[0], one[0], atol=1e-4)
    torch.manual_seed(0)
    other = dataclasses.replace(SMALL_HISTORY, motion_history=False)
    mixed = Predictor(ActivityModel(other), PositionModel(SMALL_HISTORY), ActivityModel(SMALL_HISTORY),
                      PositionModel(SMALL_HISTORY), scene.connectivity)  # fmt: skip
    assert not mixed.shared_graph_h1 and mixed.shared_graph_h5
