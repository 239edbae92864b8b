"""An APM and a PPM as one stacked pass (paired.py), and a mixed-horizon anchor's four nets as one or two: the
same outputs as the models apart, each weight stored once, and stacking only where the nets are sparse nets of
one architecture."""

from __future__ import annotations

import copy
import dataclasses
import io

import pytest
import torch
from bag_dynamics_training.model.ablation import DOUBLE, HALF
from bag_dynamics_training.model.bundle import script
from bag_dynamics_training.model.modules import ActivityModel, PositionModel
from bag_dynamics_training.model.paired import can_pair, pair
from bag_dynamics_training.model.predictor import (
    ANCHOR_BY_MODULE,
    ANCHOR_QUAD,
    MIXED_HORIZON,
    NO_ANCHOR_STACK,
    TWO_STAGE,
    Predictor,
)

from .conftest import SMALL_HISTORY, make_scene

RADIUS = dataclasses.replace(SMALL_HISTORY, edges="radius", edge_radius=0.15, mesh_space=True)


def _models(config=RADIUS, seed: int = 0, apm_config=None) -> list:
    """APM and PPM at h=1 and h=5 with random weights and normalizers of their own (as trained ones have);
    ``apm_config``: the APMs' own (default ``config``)."""
    torch.manual_seed(seed)
    apm_config = apm_config or config
    models = [ActivityModel(apm_config), PositionModel(config), ActivityModel(apm_config), PositionModel(config)]
    for model in models:
        model.template = 0.05 * torch.randn(4, 3)
        for norm in (model.node_norm, model.edge_norm, model.global_norm):
            norm.mean.copy_(0.1 * torch.randn_like(norm.mean))
            norm.std.copy_(0.5 + torch.rand_like(norm.std))
        if isinstance(model, PositionModel):
            model.target_norm.std.fill_(0.01)
    models[2].template = models[3].template = models[0].template = models[1].template
    return [m.eval() for m in models]


def _predictor(models: list) -> Predictor:
    return Predictor(*models, make_scene(1, 2).connectivity).eval()


def _between(p: torch.Tensor) -> float:
    """A gate between two of the probabilities near their median: it keeps some nodes and moves others."""
    values = p.flatten().sort().values
    middle = len(values) // 2
    return float(values[middle - 1 : middle + 1].mean())


@pytest.mark.parametrize("scenes", [1, 2, 3])  # 3: more than PAIRED_SCENES, the nets apart on the stacks' views
def test_a_paired_predictor_rolls_out_as_the_two_models_apart(scenes):
    models = _models()
    apart = _predictor(copy.deepcopy(models))
    paired = _predictor(copy.deepcopy(models)).pair()
    assert paired.pair1.paired and paired.pair5.paired and not apart.pair1.paired
    assert paired.anchor_kind == ANCHOR_QUAD and apart.anchor_kind == NO_ANCHOR_STACK
    scene = make_scene(scenes, 2, valid=[2, 1, 2][:scenes])
    t = scene.tensors()
    trajectory = torch.cumsum(torch.full((scenes, 11, 3), 0.01), dim=1)
    with torch.no_grad():
        graph = apart.ppm1.graph(scene)
        out = paired.pair1(*graph)
        torch.testing.assert_close(out[0, ..., :2], apart.apm1.outputs(graph, True)[-1], atol=1e-5, rtol=0)
        torch.testing.assert_close(out[1], apart.ppm1.outputs(graph, True)[-1], atol=1e-5, rtol=0)
        for predictor in (apart, paired):
            predictor.moving_threshold = _between(apart.apm1(scene)[0])
            predictor.moving_threshold_h5 = _between(apart.apm5(scene)[0])
        scripted = script(paired)
        for mode in (TWO_STAGE, MIXED_HORIZON):
            want = apart.rollout(mode, 10, *t[:6], trajectory, t.action_radius, *t[9:])
            for got in (paired.rollout(mode, 10, *t[:6], trajectory, t.action_radius, *t[9:]),
                        scripted.rollout(mode, 10, *t[:6], trajectory, t.action_radius, *t[9:])):  # fmt: skip
                torch.testing.assert_close(got[0], want[0], atol=1e-5, rtol=0)
                torch.testing.assert_close(got[1], want[1], atol=1e-5, rtol=0)


@pytest.mark.parametrize("scenes", [1, 2, 3])
def test_apms_and_ppms_of_two_widths_stack_by_module_at_the_anchors_and_roll_out_as_apart(scenes):
    # Task 1's bundle: base-width APMs beside double-width PPMs, which do not pair within a horizon.
    models = _models(config=dataclasses.replace(RADIUS, **DOUBLE), apm_config=dataclasses.replace(RADIUS, **HALF))
    apart = _predictor(copy.deepcopy(models))
    stacked = _predictor(copy.deepcopy(models)).pair()
    assert stacked.anchor_kind == ANCHOR_BY_MODULE and not stacked.pair1.paired and not stacked.pair5.paired
    assert stacked.anchor_a.members == 2 and stacked.anchor_b.members == 2
    scene = make_scene(scenes, 2, valid=[2, 1, 2][:scenes])
    t = scene.tensors()
    trajectory = torch.cumsum(torch.full((scenes, 11, 3), 0.01), dim=1)
    with torch.no_grad():
        for predictor in (apart, stacked):
            predictor.moving_threshold = _between(apart.apm1(scene)[0])
            predictor.moving_threshold_h5 = _between(apart.apm5(scene)[0])
        want = apart.rollout(MIXED_HORIZON, 10, *t[:6], trajectory, t.action_radius, *t[9:])
        for predictor in (stacked, script(stacked)):
            got = predictor.rollout(MIXED_HORIZON, 10, *t[:6], trajectory, t.action_radius, *t[9:])
            torch.testing.assert_close(got[0], want[0], atol=1e-5, rtol=0)
            torch.testing.assert_close(got[1], want[1], atol=1e-5, rtol=0)


def test_a_stack_of_four_gives_each_net_the_globals_of_its_own_horizon():
    models = _models()
    apart = copy.deepcopy(models)
    quad = pair(*models)
    one = make_scene(1, 2, seed=1)
    five = dataclasses.replace(one, action_end=one.action_start + 5 * (one.action_end - one.action_start))
    with torch.no_grad():
        nodes, edges, globals1, mask, receivers, senders = apart[1].graph(one)
        globals5 = apart[3].graph(five)[2]
        out = quad(nodes, edges, torch.stack([globals1, globals1, globals5, globals5]), mask, receivers, senders)
        for i, (model, globals_) in enumerate(zip(apart, (globals1, globals1, globals5, globals5), strict=True)):
            want = model.outputs((nodes, edges, globals_, mask, receivers, senders), True)[-1]
            torch.testing.assert_close(out[i, ..., : want.shape[-1]], want, atol=1e-5, rtol=0)


def test_the_halves_of_an_anchor_stack_are_views_of_it():
    predictor = _predictor(_models()).pair()
    quad, pair1, pair5 = predictor.anchor_a, predictor.pair1, predictor.pair5
    assert quad.members == 4 and pair1.members == pair5.members == 2
    assert pair1.head_weight.data_ptr() == quad.head_weight.data_ptr()
    assert pair5.head_weight.data_ptr() == quad.head_weight[2].data_ptr()
    assert pair5.node_encoder.weights[0].data_ptr() == quad.node_encoder.weights[0][2].data_ptr()
    assert predictor.ppm5.net.head.weight.data_ptr() == quad.head_weight[3].data_ptr()
    with pytest.raises(ValueError, match="nets 2:5 of a stack of 4"):
        quad.sliced(2, 5)


def test_the_paired_nets_parameters_are_views_of_the_stacks_so_a_bundle_holds_each_once():
    models = _models()
    before = {name: p.clone() for name, p in models[0].named_parameters()}
    paired = pair(models[0], models[1])
    head = models[0].net.head.weight
    assert head.shape == before["net.head.weight"].shape  # the APM's 2 outputs, a view of the 3-row stack
    assert head.data_ptr() == paired.head_weight.data_ptr()
    assert models[1].net.head.weight.data_ptr() == paired.head_weight[1].data_ptr()
    assert models[0].node_norm.mean.data_ptr() == paired.norms[0].data_ptr()
    for name, p in models[0].named_parameters():
        torch.testing.assert_close(p, before[name], atol=0, rtol=0)
    sizes = []
    for predictor in (_predictor(_models()), _predictor(_models()).pair()):
        buffer = io.BytesIO()
        torch.jit.save(script(predictor), buffer)
        sizes.append(len(buffer.getvalue()))
    # Stacked copies would add the four models' weights again (some 40% of this file).
    assert sizes[1] < 1.1 * sizes[0], sizes


def test_only_sparse_nets_of_one_architecture_pair():
    radius = _models()
    assert can_pair(radius[0], radius[1])
    full = _models(config=dataclasses.replace(RADIUS, edges="full"))
    narrow = _models(config=dataclasses.replace(RADIUS, **HALF))
    wide = _models(config=dataclasses.replace(RADIUS, **DOUBLE))
    deeper = _models(config=dataclasses.replace(RADIUS, processing_steps=3))
    assert not can_pair(full[0], full[1])
    assert can_pair(narrow[0], narrow[1]) and can_pair(wide[0], wide[1])
    assert not can_pair(narrow[0], wide[1]) and not can_pair(radius[0], deeper[1])
    with pytest.raises(ValueError, match="only two or more sparse nets of one architecture pair"):
        pair(full[0], full[1])
    predictor = _predictor(full).pair()
    assert not predictor.pair1.paired and not predictor.pair5.paired and predictor.anchor_kind == NO_ANCHOR_STACK


@pytest.mark.parametrize("rows", [33, 2048])  # one scene's nodes; a batch's edges (the GEMM means)
def test_the_stacked_layer_norm_is_each_models_own(rows):
    from bag_dynamics_training.model.graph_net import GEMM_NORM_ROWS, LayerNorm
    from bag_dynamics_training.model.paired import stacked_layer_norm

    torch.manual_seed(0)
    norms = [LayerNorm(32).eval() for _ in range(2)]
    for norm in norms:
        norm.weight.data.uniform_(0.5, 1.5)
        norm.bias.data.normal_()
    x = torch.randn(2, rows, 32)
    with torch.no_grad():
        weight, bias = (torch.stack([getattr(n, name) for n in norms]).unsqueeze(1) for name in ("weight", "bias"))
        got = stacked_layer_norm(x, weight, bias,
                                 norms[0].eps, GEMM_NORM_ROWS)  # fmt: skip
        for i, norm in enumerate(norms):
            torch.testing.assert_close(got[i], norm(x[i]), atol=1e-5, rtol=0)


def test_a_paired_net_refuses_edges_not_ordered_by_receiver():
    models = _models()
    paired = pair(models[0], models[1])
    nodes, edges, globals_, mask, receivers, senders = models[1].graph(make_scene(1, 2))
    order = torch.arange(receivers.shape[0]).flip(0)
    with torch.no_grad(), pytest.raises(ValueError, match="ordered by receiver"):
        paired(nodes, edges[order], globals_, mask, receivers[order], senders[order])
