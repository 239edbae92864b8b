import os
import pickle

import numpy as np
import pytest
from bag_dynamics_training.errors import DatasetError, UnsafePickleError
from bag_dynamics_training.topology import bag_faces, load_topology, safe_load, save_topology


def test_published_style_topology_loads(tmp_path):
    faces = np.array([[0, 1, 2], [2, 3, 0]], dtype=np.int32)
    path = tmp_path / "topo_train.pkl"
    path.write_bytes(pickle.dumps({20: faces, 3: faces[:1]}, protocol=2))
    topology = load_topology(path)
    assert set(topology) == {20, 3}
    np.testing.assert_array_equal(bag_faces(path, num_vertices=4), faces)
    with pytest.raises(DatasetError, match="outside 0..2"):
        bag_faces(path, num_vertices=3)


def test_save_and_load(tmp_path):
    faces = np.arange(12).reshape(4, 3)
    np.testing.assert_array_equal(bag_faces(save_topology(tmp_path / "t.pkl", faces)), faces)


class _Exploit:
    def __init__(self, target):
        self.target = target

    def __reduce__(self):
        return (os.system, (f"touch {self.target}",))


def test_malicious_pickle_is_refused_and_does_nothing(tmp_path):
    target = tmp_path / "pwned"
    path = tmp_path / "topo_test.pkl"
    path.write_bytes(pickle.dumps({20: _Exploit(target)}))
    with pytest.raises(UnsafePickleError, match=r"topo_test.pkl: refused to load (posix|os)\.system"):
        load_topology(path)
    assert not target.exists()


def test_other_globals_are_refused():
    with pytest.raises(UnsafePickleError, match="refused to load collections.OrderedDict"):
        safe_load(pickle.dumps(__import__("collections").OrderedDict(a=1)), "x.pkl")


@pytest.mark.parametrize(
    ("payload", "message"),
    [
        (pickle.dumps([1, 2]), "topology is a list"),
        (pickle.dumps({20: np.zeros((3, 4), np.int64)}), r"shape \(3, 4\)"),
        (b"not a pickle", "not a readable pickle"),
    ],
)
def test_malformed_topologies(tmp_path, payload, message):
    path = tmp_path / "topo.pkl"
    path.write_bytes(payload)
    with pytest.raises(DatasetError, match=message):
        load_topology(path)
