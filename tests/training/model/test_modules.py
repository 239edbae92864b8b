"""Feature construction against hand-computed cases, and batching equivalence."""

import dataclasses

import pytest
import torch
from bag_dynamics_training.errors import ConfigError
from bag_dynamics_training.model.modules import ActivityModel, PositionModel
from bag_dynamics_training.scene import SceneBatch

from .conftest import SMALL, SMALL_HISTORY, make_scene

# Radius edges at 0.15 m: make_scene's nodes are about 0.1 m apart, so some pairs are edges and some not.
SMALL_RADIUS = dataclasses.replace(SMALL_HISTORY, edges="radius", edge_radius=0.15)


def test_graph_features_by_hand():
    scene = SceneBatch(
        keypoints=torch.tensor([[[1.0, 0.0, 0.0], [1.0, 2.0, 0.0]]]),
        grasped=torch.tensor([[True, False]]),
        connectivity=torch.tensor([[False, True], [True, False]]),
        spheres=torch.tensor([[[0.0, 0.0, 3.0], [9.0, 9.0, 9.0]]]),
        sphere_radii=torch.tensor([[0.05, 1.0]]),
        sphere_mask=torch.tensor([[True, False]]),
        action_start=torch.tensor([[1.0, 1.0, 1.0]]),
        action_end=torch.tensor([[1.5, 1.0, 0.0]]),
        action_radius=torch.tensor([0.04]),
        previous_keypoints=torch.tensor([[[1.0, 0.0, 0.5], [0.0, 2.0, 0.0]]]),
        previous_spheres=torch.tensor([[[0.0, 0.1, 3.0], [9.0, 9.0, 9.0]]]),
    )
    nodes, edges, globals_, mask, receivers, senders = PositionModel(SMALL).graph(scene.tensors())
    # Nodes: keypoints then spheres, positions relative to action_start; radius; flag 1 free / 0 grasped.
    expected_nodes = torch.tensor([
        [0.0, -1.0, -1.0, 1e-5, 0.0],
        [0.0, 1.0, -1.0, 1e-5, 1.0],
        [-1.0, -1.0, 2.0, 0.05, 1.0],
        [8.0, 8.0, 8.0, 1.0, 1.0],
    ])  # fmt: skip
    torch.testing.assert_close(nodes[0], expected_nodes)
    assert edges.shape == (1, 4, 4, 4)
    # Edge [receiver, sender]: receiver minus sender, and the connection flag.
    torch.testing.assert_close(edges[0, 1, 0], torch.tensor([0.0, 2.0, 0.0, 1.0]))
    torch.testing.assert_close(edges[0, 0, 1], torch.tensor([0.0, -2.0, 0.0, 1.0]))
    torch.testing.assert_close(edges[0, 2, 0], torch.tensor([-1.0, 0.0, 3.0, 0.0]))  # sphere <- keypoint
    for i in range(4):  # self edges: no difference, not a connection
        torch.testing.assert_close(edges[0, i, i], torch.zeros(4))
    torch.testing.assert_close(globals_[0], torch.tensor([0.5, 0.0, -1.0, 0.04]))
    assert mask.tolist() == [[True, True, True, False]]
    assert receivers.numel() == senders.numel() == 0  # the full graph needs no edge list
    # With motion history, each node also carries its displacement over the previous step.
    history_nodes, *_ = PositionModel(SMALL_HISTORY).graph(scene.tensors())
    torch.testing.assert_close(history_nodes[0, :, :5], expected_nodes)
    torch.testing.assert_close(history_nodes[0, :, 5:], torch.tensor([
        [0.0, 0.0, -0.5], [1.0, 0.0, 0.0], [0.0, -0.1, 0.0], [0.0, 0.0, 0.0]]))  # fmt: skip


@pytest.mark.parametrize("config", [SMALL, SMALL_RADIUS], ids=["full-graph", "radius-graph"])
def test_frame_shift_does_not_change_predictions(config):
    scene = make_scene(2, 2)
    model = PositionModel(config).eval()
    shift = torch.tensor([0.3, -0.2, 0.5])
    moved = SceneBatch(
        scene.keypoints + shift, scene.grasped, scene.connectivity, scene.spheres + shift, scene.sphere_radii,
        scene.sphere_mask, scene.action_start + shift, scene.action_end + shift, scene.action_radius,
        scene.previous_keypoints + shift, scene.previous_spheres + shift,
    )  # fmt: skip
    with torch.no_grad():
        kp, sp = model(scene.tensors())
        kp2, sp2 = model(moved.tensors())
    torch.testing.assert_close(kp2, kp + shift, atol=1e-5, rtol=0)
    torch.testing.assert_close(sp2, sp + shift, atol=1e-5, rtol=0)


@pytest.mark.parametrize("config", [SMALL, SMALL_HISTORY, SMALL_RADIUS], ids=["single-frame", "history", "radius"])
@pytest.mark.parametrize("model_type", [PositionModel, ActivityModel])
def test_batch_with_padding_equals_scenes_one_at_a_time(model_type, config):
    torch.manual_seed(0)
    model = model_type(config).eval()
    batch = make_scene(3, 3, valid=[1, 3, 0], seed=4)
    with torch.no_grad():
        kp, sp = model(batch.tensors())
        if config.edges == "radius":
            assert 0 < model.graph(batch.tensors())[4].numel() < 3 * 7 * 6  # some pairs, not all
        for b, n in enumerate([1, 3, 0]):
            single = SceneBatch(
                batch.keypoints[b : b + 1], batch.grasped[b : b + 1], batch.connectivity,
                batch.spheres[b : b + 1, :n], batch.sphere_radii[b : b + 1, :n], batch.sphere_mask[b : b + 1, :n],
                batch.action_start[b : b + 1], batch.action_end[b : b + 1], batch.action_radius[b : b + 1],
                batch.previous_keypoints[b : b + 1], batch.previous_spheres[b : b + 1, :n],
            )  # fmt: skip
            kp1, sp1 = model(single.tensors())
            torch.testing.assert_close(kp[b : b + 1], kp1, atol=1e-5, rtol=1e-5)
            torch.testing.assert_close(sp[b : b + 1, :n], sp1, atol=1e-5, rtol=1e-5)


def test_padding_values_never_reach_valid_nodes():
    torch.manual_seed(1)
    model = PositionModel(SMALL_HISTORY).eval()
    batch = make_scene(2, 3, valid=[2, 1])
    garbage = batch.spheres.clone()
    garbage[0, 2] = 1e3
    garbage[1, 1:] = -50.0
    previous = batch.previous_spheres.clone()
    previous[~batch.sphere_mask] = 7.0
    other = batch.replace(spheres=garbage, previous_spheres=previous)
    with torch.no_grad():
        kp, sp = model(batch.tensors())
        kp2, sp2 = model(other.tensors())
    torch.testing.assert_close(kp, kp2)
    torch.testing.assert_close(sp[batch.sphere_mask], sp2[batch.sphere_mask])


def test_default_architecture_is_the_references():
    from bag_dynamics_training.model.config import ModelConfig

    model = PositionModel(ModelConfig())
    net = model.net
    assert [m.out_features for m in net.node_encoder.net if isinstance(m, torch.nn.Linear)] == [64, 64]
    assert [m.out_features for m in net.global_encoder.net if isinstance(m, torch.nn.Linear)] == [128]
    assert net.core.edge_model.edge.out_features == 128 and net.core.edge_model.out_features == 64
    assert [m.out_features for m in net.core.node_model.net if isinstance(m, torch.nn.Linear)] == [128, 64]
    assert net.steps == 5 and net.head.out_features == 3
    for mlp in (net.node_encoder, net.edge_encoder, net.global_encoder, net.core.node_model, net.core.global_model,
                net.node_decoder):  # fmt: skip
        assert isinstance(mlp.net[-1], torch.nn.LayerNorm)
    assert isinstance(net.core.edge_model.rest[-1], torch.nn.LayerNorm)
    assert ActivityModel(ModelConfig()).net.head.out_features == 2


def test_normalization_is_fitted_from_data_and_applied_inside():
    torch.manual_seed(2)
    scene = make_scene(4, 2, valid=[2, 1, 0, 2])
    model = PositionModel(dataclasses.replace(SMALL_HISTORY, predict_displacement=True)).eval()
    target = torch.cat([scene.keypoints, scene.spheres], dim=1) + 0.003
    with torch.no_grad():
        before = model(scene.tensors())
        model.fit_normalization([(scene.tensors(), target)])
        after = model(scene.tensors())
    nodes, _, _, mask, _, _ = model.graph(scene.tensors())
    valid = nodes[mask]
    torch.testing.assert_close(model.node_norm.mean, valid.mean(0), atol=1e-6, rtol=0)
    torch.testing.assert_close(model.node_norm.std[:3], valid[:, :3].std(0, unbiased=False), atol=1e-6, rtol=1e-5)
    assert model.target_norm.mean.tolist() == pytest.approx([0.003] * 3, abs=1e-6)
    assert model.target_norm.std.tolist() == [1.0, 1.0, 1.0]  # a constant target is centred, not scaled
    assert bool(model.node_norm.fitted) and not torch.allclose(before[0], after[0])
    current = torch.cat([scene.keypoints, scene.spheres], dim=1)
    previous = torch.cat([scene.previous_keypoints, scene.previous_spheres], dim=1)
    normalized = model.normalized_target(target, current, previous, scene.action_start, scene.action_end)
    torch.testing.assert_close(normalized, torch.zeros_like(normalized), atol=1e-5, rtol=0)
    # The statistics are buffers: they travel in the state dict (checkpoints, bundles).
    state = model.state_dict()
    assert {"node_norm.mean", "node_norm.std", "target_norm.mean", "edge_norm.std"} <= set(state)


def test_velocity_residual_starts_from_the_damped_velocity_baseline():
    torch.manual_seed(3)
    scene = make_scene(8, 2)
    current = torch.cat([scene.keypoints, scene.spheres], dim=1)
    previous = torch.cat([scene.previous_keypoints, scene.previous_spheres], dim=1)
    target = current + 0.6 * (current - previous)  # every node keeps 60% of its last step
    config = dataclasses.replace(SMALL_HISTORY, predict_displacement=True, velocity_residual=True)
    model = PositionModel(config).eval()
    with torch.no_grad():
        model.fit_normalization([(scene.tensors(), target)])
    assert float(model.velocity_factor) == pytest.approx(0.6, abs=1e-5)
    zero = torch.zeros_like(current)
    with torch.no_grad():
        # A zero residual (after un-normalizing) is the fitted damped-velocity prediction.
        positions = model.to_positions(model.target_norm(zero), current, previous, scene.action_start, scene.action_end)
    torch.testing.assert_close(positions, target, atol=1e-5, rtol=0)

    with pytest.raises(ConfigError, match="velocity_residual needs motion_history and predict_displacement"):
        dataclasses.replace(SMALL, velocity_residual=True)


def _backward_nodes(loss: torch.Tensor) -> set[str]:
    seen, names, stack = set(), set(), [loss.grad_fn]
    while stack:
        node = stack.pop()
        if node is None or node in seen:
            continue
        seen.add(node)
        names.add(type(node).__name__)
        stack.extend(next_node for next_node, _ in node.next_functions)
    return names


@pytest.mark.parametrize("model_type", [PositionModel, ActivityModel])
def test_training_backward_never_clones_a_whole_tensor_for_an_in_place_op(model_type):
    # An in-place op on a view (a ReLU on the 4-D view of a GEMM's output) puts a
    # CopySlices node in the graph, which clones the whole edge tensor in backward:
    # measured as about 30% of a training step.
    model = model_type(SMALL_HISTORY).train()
    outputs = model.step_outputs(make_scene(2, 2).tensors())
    names = _backward_nodes(torch.stack(outputs).sum())
    assert "AddmmBackward0" in names
    assert "CopySlices" not in names


def _by_hand_scene() -> SceneBatch:
    return SceneBatch(
        keypoints=torch.tensor([[[1.0, 0.0, 0.0], [1.0, 2.0, 0.0]]]),
        grasped=torch.tensor([[True, False]]),
        connectivity=torch.tensor([[False, True], [True, False]]),
        spheres=torch.tensor([[[0.0, 0.0, 3.0]]]),
        sphere_radii=torch.tensor([[0.05]]),
        sphere_mask=torch.tensor([[True]]),
        action_start=torch.tensor([[1.0, 1.0, 1.0]]),
        action_end=torch.tensor([[1.5, 1.0, 0.0]]),
        action_radius=torch.tensor([0.04]),
        previous_keypoints=torch.tensor([[[1.0, 0.0, 0.5], [0.0, 2.0, 0.0]]]),
        previous_spheres=torch.tensor([[[0.0, 0.1, 3.0]]]),
    )


def test_mesh_space_features_by_hand():
    scene = _by_hand_scene()
    model = PositionModel(dataclasses.replace(SMALL_HISTORY, mesh_space=True))
    # Frame-0 keypoints of two episodes: their mean shape about the centroid is the template.
    model.fit_template(torch.tensor([[[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]], [[1.0, 1.0, 0.0], [3.0, 1.0, 0.0]]]))
    torch.testing.assert_close(model.template, torch.tensor([[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]))
    nodes, edges, *_ = model.graph(scene.tensors())
    plain, plain_edges, *_ = PositionModel(SMALL_HISTORY).graph(scene.tensors())
    torch.testing.assert_close(nodes[..., :8], plain)
    # Template position and a keypoint flag; spheres have zeros and no flag.
    torch.testing.assert_close(nodes[0, :, 8:], torch.tensor([[-1.0, 0, 0, 1], [1.0, 0, 0, 1], [0.0, 0, 0, 0]]))
    torch.testing.assert_close(edges[..., :4], plain_edges)
    # [receiver, sender]: template offset, its norm, the world offset's norm; edges touching a sphere: no mesh part.
    torch.testing.assert_close(edges[0, 1, 0, 4:], torch.tensor([2.0, 0.0, 0.0, 2.0, 2.0]))
    torch.testing.assert_close(edges[0, 0, 1, 4:], torch.tensor([-2.0, 0.0, 0.0, 2.0, 2.0]))
    torch.testing.assert_close(edges[0, 2, 0, 4:], torch.tensor([0.0, 0.0, 0.0, 0.0, 10.0**0.5]))
    other = scene.replace(keypoints=scene.keypoints[:, :1], grasped=scene.grasped[:, :1],
                          connectivity=scene.connectivity[:1, :1],
                          previous_keypoints=scene.previous_keypoints[:, :1])  # fmt: skip
    with pytest.raises(ValueError, match="the rest template has 2 keypoints, the scene 1"):
        model.graph(other.tensors())
    # A rollout makes the static part once: its moved scenes take it, a scene of other nodes is refused.
    static = model.static_graph(scene.tensors())
    moved = scene.replace(keypoints=scene.keypoints + 0.5)
    for got, want in zip(model.graph_with(moved.tensors(), static), model.graph(moved.tensors()), strict=True):
        torch.testing.assert_close(got, want, atol=0, rtol=0)
    two = make_scene(1, 2, keypoints=2)
    with pytest.raises(ValueError, match="the static graph is of 1 scenes of 4 nodes, the scene of 1 of 3"):
        model.graph_with(scene.tensors(), model.static_graph(two.tensors()))


def test_mesh_space_tells_keypoints_apart():
    """Swapping two keypoints' positions changes what a mesh-space model
    predicts for them beyond the swap; a model without it only swaps."""
    torch.manual_seed(0)
    scene = make_scene(1, 1)
    order = [1, 0, 2, 3]
    swapped = scene.replace(keypoints=scene.keypoints[:, order], grasped=scene.grasped[:, order],
                            previous_keypoints=scene.previous_keypoints[:, order])  # fmt: skip
    for mesh_space, changes in ((False, False), (True, True)):
        config = dataclasses.replace(SMALL_HISTORY, mesh_space=mesh_space)
        model = PositionModel(config).eval()
        model.template = torch.randn(4, 3)
        # No connectivity: the only thing that tells keypoints 0 and 1 apart is the template.
        plain = scene.replace(connectivity=torch.zeros(4, 4, dtype=torch.bool))
        plain_swapped = swapped.replace(connectivity=torch.zeros(4, 4, dtype=torch.bool))
        with torch.no_grad():
            a, _ = model(plain.tensors())
            b, _ = model(plain_swapped.tensors())
        differs = not torch.allclose(a[:, order], b, atol=1e-6)
        assert differs == changes


def test_linear_prior_starts_from_the_linear_dynamics_baseline():
    """A zero residual is the least-squares linear step of model/linear.py, fitted on the same data."""
    import numpy as np
    from bag_dynamics_training.bags.read import EpisodeArrays
    from bag_dynamics_training.model.linear import LinearDynamics

    torch.manual_seed(4)
    config = dataclasses.replace(SMALL_HISTORY, predict_displacement=True, linear_prior=True)
    model = PositionModel(config).eval()
    scene = make_scene(64, 1, seed=4)
    target_k = scene.keypoints + 0.3 * torch.randn(64, 4, 3) * 0.01
    target_s = scene.spheres + 0.01 * torch.randn(64, 1, 3)
    target = torch.cat([target_k, target_s], dim=1)
    with torch.no_grad():
        model.fit_normalization([(scene.tensors(), target)])
    # The same samples as 64 three-frame episodes, fitted by the numpy baseline.
    episodes = []
    for b in range(64):
        kp = torch.stack([scene.previous_keypoints[b], scene.keypoints[b], target_k[b]]).numpy()
        sp = torch.stack([scene.previous_spheres[b], scene.spheres[b], target_s[b]]).numpy()
        controlled = np.stack([scene.action_start[b].numpy()] * 2 + [scene.action_end[b].numpy()])
        episodes.append(EpisodeArrays(meta={"name": str(b)}, keypoints=kp, grasped=np.zeros((3, 4), bool),
                                      spheres=sp, sphere_radii=np.full((3, 1), 0.03, np.float32),
                                      controlled=controlled, controlled_radius=1e-5, controlled_object=1))  # fmt: skip
    linear = LinearDynamics.fit(episodes)
    current = torch.cat([scene.keypoints, scene.spheres], dim=1)
    previous = torch.cat([scene.previous_keypoints, scene.previous_spheres], dim=1)
    with torch.no_grad():
        zero = model.target_norm(torch.zeros_like(current))
        positions = model.to_positions(zero, current, previous, scene.action_start, scene.action_end)
    arrays = [t.numpy() for t in (scene.keypoints, scene.previous_keypoints, scene.spheres, scene.previous_spheres,
                                  scene.action_start, scene.action_end)]  # fmt: skip
    kp, sp = linear.step(*arrays)
    torch.testing.assert_close(positions[:, :4], torch.from_numpy(kp), atol=1e-6, rtol=0)
    torch.testing.assert_close(positions[:, 4:], torch.from_numpy(sp), atol=1e-6, rtol=0)
    # The target statistics are those of the linear residual, from the sums alone.
    with torch.no_grad():
        residual = target - current - model.prior_step(current, previous, scene.action_start, scene.action_end)
    torch.testing.assert_close(model.target_norm.mean, residual.reshape(-1, 3).mean(0), atol=1e-6, rtol=0)
    torch.testing.assert_close(model.target_norm.std, residual.reshape(-1, 3).std(0, unbiased=False), atol=1e-6,
                               rtol=1e-4)  # fmt: skip
    # The fitted maps are buffers sized by the keypoint count: a fresh model loads them from a state dict.
    fresh = PositionModel(config)
    fresh.load_state_dict(model.state_dict())
    torch.testing.assert_close(fresh.linear_keypoint, model.linear_keypoint)

    with pytest.raises(ConfigError, match="linear_prior and velocity_residual"):
        dataclasses.replace(config, velocity_residual=True)
    with pytest.raises(ConfigError, match="linear_prior needs motion_history"):
        dataclasses.replace(SMALL, linear_prior=True)


RADIUS = dataclasses.replace(SMALL_HISTORY, mesh_space=True, edges="radius", edge_radius=2.5)
TEMPLATE = torch.tensor([[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])  # the by-hand scene's rest template


def _with_padding(radius: float, padding_radius: float) -> SceneBatch:
    """The by-hand scene with its sphere of ``radius`` at (0, 0, 3) and a padding slot 0.1 m from keypoint 0."""
    return _by_hand_scene().replace(
        spheres=torch.tensor([[[0.0, 0.0, 3.0], [1.0, 0.0, 0.1]]]),
        sphere_radii=torch.tensor([[radius, padding_radius]]), sphere_mask=torch.tensor([[True, False]]),
        previous_spheres=torch.tensor([[[0.0, 0.1, 3.0], [1.0, 0.0, 0.1]]]),
    )  # fmt: skip


def test_radius_graph_edges_by_hand():
    """Mesh edges (the connectivity) plus pairs closer than the radius, no self
    edges, none touching padding; each edge's features are the full graph's."""
    pad = _with_padding(0.05, 0.05)
    model = PositionModel(RADIUS)
    full = PositionModel(dataclasses.replace(RADIUS, edges="full"))
    model.template = full.template = TEMPLATE
    nodes, edges, _, mask, receivers, senders = model.graph(pad.tensors())
    assert mask.tolist() == [[True, True, True, False]]
    full_nodes, full_edges, *_ = full.graph(pad.tensors())
    torch.testing.assert_close(nodes, full_nodes)
    # Keypoints 0 (1, 0, 0) and 1 (1, 2, 0): 2 m apart, and connected; sphere 2 (0, 0, 3): 3.16 m from 0,
    # 3.74 from 1, so outside 2.5 m; slot 3 is padding, 0.1 m from keypoint 0.
    pairs = [(int(r), int(s)) for r, s in zip(receivers.tolist(), senders.tolist(), strict=True)]
    assert pairs == [(0, 1), (1, 0)]
    torch.testing.assert_close(edges, full_edges[0, [0, 1], [1, 0]])
    # Without the connection the pair is still within 2.5 m; at 1.5 m it is gone.
    apart = pad.replace(connectivity=torch.zeros(2, 2, dtype=torch.bool))
    assert model.graph(apart.tensors())[4].numel() == 2
    near = PositionModel(dataclasses.replace(RADIUS, edge_radius=1.5))
    near.template = TEMPLATE
    assert near.graph(apart.tensors())[4].numel() == 0
    assert near.graph(pad.tensors())[4].numel() == 2  # mesh edges stay at any radius
    # Batched: indices count into the flattened nodes, scene by scene.
    two = SceneBatch(**{f.name: value if f.name == "connectivity" else torch.cat([value, value])
                        for f, value in zip(dataclasses.fields(pad), pad.tensors(), strict=True)})  # fmt: skip
    _, _, _, _, receivers2, senders2 = model.graph(two.tensors())
    assert receivers2.tolist() == [0, 1, 4, 5] and senders2.tolist() == [1, 0, 5, 4]


def test_surface_radius_links_a_large_sphere_by_its_gap():
    """With edge_distance surface the radius bounds the gap between surfaces:
    a 0.7 m sphere 3.16 m from keypoint 0 (gap 2.46 m) is linked to it at
    2.5 m, not to keypoint 1 (gap 3.04 m); by centres it is linked to neither.
    Padding stays unlinked whatever its radius."""
    big = _with_padding(0.7, 5.0)
    centre = PositionModel(RADIUS)
    surface = PositionModel(dataclasses.replace(RADIUS, edge_distance="surface"))
    centre.template = surface.template = TEMPLATE

    def pairs(model: PositionModel) -> list[tuple[int, int]]:
        _, _, _, _, receivers, senders = model.graph(big.tensors())
        return [(int(r), int(s)) for r, s in zip(receivers.tolist(), senders.tolist(), strict=True)]

    assert pairs(centre) == [(0, 1), (1, 0)]
    assert pairs(surface) == [(0, 1), (0, 2), (1, 0), (2, 0)]
    assert not surface.builds_the_graph_of(centre)
    with torch.no_grad():
        scripted = torch.jit.script(surface.eval())
        torch.testing.assert_close(scripted(big.tensors())[0], surface(big.tensors())[0])
    with pytest.raises(ConfigError, match="edge_distance must be one of"):
        dataclasses.replace(RADIUS, edge_distance="gap")


def test_radius_graph_trains_and_scripts():
    torch.manual_seed(2)
    model = PositionModel(SMALL_RADIUS)
    scene = make_scene(2, 2)
    outputs = model.step_outputs(scene.tensors())
    names = _backward_nodes(torch.stack(outputs).sum())
    assert "IndexAddBackward0" in names and "CopySlices" not in names
    model.eval()
    with torch.no_grad():
        torch.testing.assert_close(torch.jit.script(model)(scene.tensors())[0], model(scene.tensors())[0])
