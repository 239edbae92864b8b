"""The keypoint contract read out of a bundle: order, groups, handles, rest template and connectivity
are the bundle's own, and the command prints them."""

from __future__ import annotations

import json

import numpy as np
from bag_dynamics_training.cli import main
from bag_dynamics_training.model.bundle import load_bundle
from bag_dynamics_training.model.perception import keypoint_table, text
from support import ROOT, make_bundle

COMMITTED = ROOT / "ros_ws" / "src" / "bag_dynamics_predictor" / "bundles" / "task3"


def test_a_committed_bundles_keypoints_are_its_spec_and_template():
    bundle = load_bundle(COMMITTED)
    table = keypoint_table(bundle)
    spec = bundle.spec
    assert table["num_keypoints"] == spec.num_keypoints == len(table["keypoints"])
    assert [r["vertex"] for r in table["keypoints"]] == list(spec.keypoint_indices)
    assert [r["index"] for r in table["keypoints"]] == list(range(spec.num_keypoints))
    handles = {r["vertex"] for r in table["keypoints"] if r["handle"]}
    assert handles == set(spec.handle_keypoint_indices) and handles  # a handle task's grasp keypoints
    for name, members in spec.groups.items():
        assert {r["vertex"] for r in table["keypoints"] if r["group"] == name} == set(members)
    template = bundle.module("ppm", 1).template.numpy()
    np.testing.assert_allclose([r["rest_m"] for r in table["keypoints"]], template, atol=1e-5)
    connectivity = np.zeros((spec.num_keypoints,) * 2, bool)
    for a, b in table["edges"]:
        assert a < b
        connectivity[a, b] = connectivity[b, a] = True
    np.testing.assert_array_equal(connectivity, spec.connectivity())
    assert (table["frame"], table["time_step_s"], table["inputs"]) == ("world", 0.1, "history")
    printed = text(table)
    assert f"task 3: {spec.num_keypoints} keypoints per cloud, in this order, in frame 'world'" in printed
    assert printed.count("\n") >= spec.num_keypoints + 3


def test_a_bundle_without_mesh_space_has_no_rest_positions_and_the_command_prints_json(tmp_path, capsys):
    bundle = make_bundle(tmp_path / "b")
    assert all("rest_m" not in r for r in keypoint_table(load_bundle(bundle))["keypoints"])
    assert main(["keypoints", str(bundle), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["task"] == 1 and printed["inputs"] == "single-frame"
    assert main(["keypoints", str(bundle)]) == 0 and "(not in this bundle)" in capsys.readouterr().out
