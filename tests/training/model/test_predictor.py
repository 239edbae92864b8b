"""Rollout modes chain the right models the right number of times, and the
two-stage step applies PPM only where APM says a node moves."""

from collections import Counter

import pytest
import torch
from bag_dynamics_training.model.modules import ActivityModel, PositionModel
from bag_dynamics_training.model.predictor import MIXED_HORIZON, ONE_STAGE, TWO_STAGE, Predictor

from .conftest import SMALL, make_scene


def _predictor(chunk: int = 4, count: bool = True) -> tuple[Predictor, Counter]:
    torch.manual_seed(0)
    modules = [ActivityModel(SMALL), PositionModel(SMALL), ActivityModel(SMALL), PositionModel(SMALL)]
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
        kp, sp = predictor(*scene.inputs()[:6], trajectory, scene.action_radius, steps, mode)
    assert dict(calls) == expected
    assert kp.shape == (1, steps, 4, 3) and sp.shape == (1, steps, 2, 3)


def test_mixed_horizon_frames_come_from_anchors():
    predictor, _ = _predictor()
    scene = make_scene(1, 1)
    inputs = scene.inputs()[:6]
    trajectory = torch.cumsum(torch.full((1, 11, 3), 0.01), dim=1)
    r = scene.action_radius
    with torch.no_grad():
        kp, _ = predictor.rollout(MIXED_HORIZON, 10, *inputs, trajectory, r)
        anchor5 = predictor.step(TWO_STAGE, 5, *inputs, trajectory[:, 0], trajectory[:, 5], r)
        _, g, c, _, sr, sm = inputs
        frame6 = predictor.step(
            TWO_STAGE, 1, anchor5[0], g, c, anchor5[1], sr, sm, trajectory[:, 5], trajectory[:, 6], r
        )
        anchor10 = predictor.step(TWO_STAGE, 5, anchor5[0], g, c, anchor5[1], sr, sm, trajectory[:, 5],
                                  trajectory[:, 10], r)  # fmt: skip
    torch.testing.assert_close(kp[:, 4], anchor5[0])
    torch.testing.assert_close(kp[:, 5], frame6[0])
    torch.testing.assert_close(kp[:, 9], anchor10[0])


@pytest.mark.parametrize(("moving", "expect_ppm"), [(True, True), (False, False)])
def test_two_stage_applies_ppm_only_where_apm_says_moving(moving, expect_ppm):
    predictor, _ = _predictor()
    with torch.no_grad():  # make APM h=1 certain: its head's bias decides the class
        head = predictor.apm1.net.head
        head.weight.zero_()
        head.bias.copy_(torch.tensor([-10.0, 10.0]) if moving else torch.tensor([10.0, -10.0]))
    scene = make_scene(2, 2)
    with torch.no_grad():
        two = predictor.step(TWO_STAGE, 1, *scene.inputs())
        one = predictor.step(ONE_STAGE, 1, *scene.inputs())
    expected = one if expect_ppm else (scene.keypoints, scene.spheres)
    torch.testing.assert_close(two[0], expected[0])
    torch.testing.assert_close(two[1], expected[1])


def test_chunked_batches_equal_whole_batches():
    whole, _ = _predictor(chunk=64)
    chunked, _ = _predictor(chunk=2)
    scene = make_scene(5, 3, valid=[3, 1, 2, 0, 3])
    trajectory = torch.cumsum(torch.full((5, 8, 3), 0.01), dim=1)
    with torch.no_grad():
        a = whole.rollout(MIXED_HORIZON, 7, *scene.inputs()[:6], trajectory, scene.action_radius)
        b = chunked.rollout(MIXED_HORIZON, 7, *scene.inputs()[:6], trajectory, scene.action_radius)
    torch.testing.assert_close(a[0], b[0], atol=1e-5, rtol=1e-5)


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
        predictor.rollout(mode, steps, *scene.inputs()[:6], torch.zeros(1, points, 3), scene.action_radius)
