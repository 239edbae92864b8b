import json

import numpy as np
import pytest
from bag_dynamics_training.errors import DatasetError
from bag_dynamics_training.keypoints import KeypointSpec, published_spec
from support import ROOT


def test_published_spec_matches_the_reference_file():
    spec = published_spec()
    assert spec.mesh_vertices == 1277 and spec.num_keypoints == 31
    assert {g: len(v) for g, v in spec.groups.items()} == {
        "front": 12,
        "back": 12,
        "left": 3,
        "right": 3,
        "bottom": 1,
    }
    assert len(spec.edges) == 52 and len(spec.handle_keypoint_indices) == 6
    shared = ROOT.parent / "shared" / "reference" / "original-keypoints.json"
    if not shared.is_file():  # a clone without the project's shared/ folder beside it
        pytest.skip(f"{shared} is not here to compare the packaged copy with")
    # The copy in the package must stay the reference's, field by field.
    assert spec == KeypointSpec.from_json(shared.read_text(), str(shared))
    reference = json.loads(shared.read_text())
    assert spec.mesh_vertices == reference["mesh_vertices"]
    assert {g: list(v) for g, v in spec.groups.items()} == reference["groups"]
    assert list(spec.handle_keypoint_indices) == reference["handle_keypoint_indices"]


def test_the_simulator_keypoints_are_those_of_the_committed_bundles():
    """One keypoint spec per mesh resolution, stable across code changes: a
    bundle trained on generated data must see the keypoints it was trained on."""
    from bag_dynamics_training.sim.bag_mesh import BagShape, build_bag

    manifests = sorted((ROOT / "ros_ws" / "src" / "bag_dynamics_predictor" / "bundles").glob("*/manifest.json"))
    assert manifests, "no committed bundle"
    meshes: dict[int, KeypointSpec] = {}
    for path in manifests:
        bundle_spec = KeypointSpec.from_dict(json.loads(path.read_text())["keypoint_spec"], str(path))
        if bundle_spec.mesh_vertices == published_spec().mesh_vertices:
            continue  # trained on the published files
        if not meshes:
            for spacing in (0.03, 0.02, 0.0145):
                mesh = build_bag(BagShape(spacing=spacing))
                meshes[mesh.num_vertices] = mesh.spec
        assert bundle_spec.mesh_vertices in meshes, f"{path}: no mesh resolution of the simulator has its vertices"
        difference = meshes[bundle_spec.mesh_vertices].difference(bundle_spec)
        assert difference is None, f"{path}: the simulator's {difference}"


def test_spec_difference_names_the_first_differing_keypoint():
    spec = published_spec()
    indices = list(spec.keypoint_indices)
    indices[4], indices[9] = 1, 2
    other = KeypointSpec(mesh_vertices=1277, keypoint_indices=tuple(indices), edges=())
    assert spec.difference(spec) is None
    assert spec.difference(other) == f"keypoint 4 is mesh vertex {spec.keypoint_indices[4]}, the other's vertex 1"


def test_connectivity_is_symmetric_and_matches_edges():
    spec = published_spec()
    c = spec.connectivity()
    assert c.shape == (31, 31) and (c == c.T).all() and not c.diagonal().any()
    assert c.sum() == 2 * len(spec.edges)
    a, b = spec.edges[0]
    i, j = spec.keypoint_indices.index(a), spec.keypoint_indices.index(b)
    assert c[i, j] and c[j, i]
    np.testing.assert_array_equal(spec.edge_array()[0], [i, j])


def test_json_round_trip():
    spec = published_spec()
    assert KeypointSpec.from_json(spec.to_json()) == spec
    assert KeypointSpec.from_json(spec.to_json(indent=None)) == spec


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"keypoint_indices": (1, 1)}, "repeats a vertex"),
        ({"keypoint_indices": (1, 99)}, r"vertices \[99\] are outside"),
        ({"edges": ((1, 1),)}, "does not join two different keypoints"),
        ({"edges": ((1, 5),)}, "does not join"),
        ({"groups": {"front": (1,)}}, "do not partition"),
        ({"handle_keypoint_indices": (7,)}, r"handle keypoints \[7\]"),
    ],
)
def test_bad_specs_are_refused(changes, message):
    base = {"mesh_vertices": 10, "keypoint_indices": (1, 2), "edges": ((1, 2),)}
    with pytest.raises(DatasetError, match=message):
        KeypointSpec(**{**base, **changes})


def test_not_json_is_refused(tmp_path):
    path = tmp_path / "spec.json"
    path.write_text("{not json")
    with pytest.raises(DatasetError, match="spec.json: not JSON"):
        KeypointSpec.load(path)
    with pytest.raises(DatasetError, match="not a keypoint spec"):
        KeypointSpec.from_json('{"edges": []}')
