import h5py
import numpy as np
import pytest
from bag_dynamics_training.errors import DatasetError
from bag_dynamics_training.frames import REP103, UNITY, UNITY_TO_REP103
from bag_dynamics_training.hdf5_layout import LAYOUT, TaskFile


def test_published_layout_round_trip(published_file):
    path, trajectories = published_file
    with h5py.File(path) as f:
        assert "frame" not in f.attrs  # as the published files
        assert set(f) == set(LAYOUT)
        assert f["posCloth"].shape == (3, 12, 1277, 3) and f["posCloth"].dtype == np.float32
        assert f["posRigid"].shape == (3, 12, 10, 4) and f["graspind_l"].shape == (3, 12, 20)
        stored = f["posCloth"][1]
    # Stored in Unity's frame: REP 103 (x, y, z) = Unity (z, -x, y).
    np.testing.assert_allclose(stored[..., 2], trajectories[1].cloth[..., 0], atol=1e-6)
    np.testing.assert_allclose(-stored[..., 0], trajectories[1].cloth[..., 1], atol=1e-6)
    np.testing.assert_allclose(stored[..., 1], trajectories[1].cloth[..., 2], atol=1e-6)
    with TaskFile(path) as tf:
        assert (len(tf), tf.num_frames, tf.num_vertices, tf.frame, tf.generated) == (
            3,
            12,
            1277,
            UNITY,
            False,
        )
        back = tf.trajectory(2)
    original = trajectories[2]
    np.testing.assert_allclose(back.cloth, original.cloth, atol=1e-6)
    np.testing.assert_allclose(back.rigid, original.rigid, atol=1e-6)
    assert back.rigid.shape == (12, 3, 4)  # numRigid = 3 of the 10 slots
    np.testing.assert_array_equal(back.grasp_left, original.grasp_left)
    assert back.index == 2 and back.seed == 0


def test_generated_layout_round_trip(generated_file):
    path, trajectories = generated_file
    with TaskFile(path) as tf:
        assert tf.frame == REP103 and tf.generated
        back = tf.trajectory(3)
    np.testing.assert_array_equal(back.cloth, trajectories[3].cloth)
    np.testing.assert_array_equal(back.effector, trajectories[3].effector)
    assert (back.seed, back.index) == (trajectories[3].seed, 3)


def test_unity_matrix_is_the_one_used(published_file):
    path, trajectories = published_file
    with h5py.File(path) as f:
        stored = f["posCloth"][0, 0, 0]
    np.testing.assert_allclose(UNITY_TO_REP103 @ stored, trajectories[0].cloth[0, 0], atol=1e-6)


def _rewrite(path, key, value=None, delete=False):
    with h5py.File(path, "a") as f:
        del f[key]
        if not delete:
            f[key] = value


def test_missing_key_is_named(generated_file):
    path, _ = generated_file
    _rewrite(path, "veloRigid", delete=True)
    with pytest.raises(DatasetError, match=rf"{path.name}: key 'veloRigid' is missing"):
        TaskFile(path).__enter__()


def test_wrong_shape_is_named(generated_file):
    path, _ = generated_file
    _rewrite(path, "posRigid", np.zeros((4, 10, 9, 4), np.float32))
    with pytest.raises(DatasetError, match=r"key 'posRigid' has shape \(4, 10, 9, 4\), expected \(4, 10, 10, 4\)"):
        with TaskFile(path):
            pass


def test_wrong_dtype_is_named(generated_file):
    path, _ = generated_file
    _rewrite(path, "graspind_l", np.zeros((4, 10, 20), np.float32))
    with pytest.raises(DatasetError, match="key 'graspind_l' has dtype float32, expected kind 'i'"):
        with TaskFile(path):
            pass


def test_bad_values_are_named(generated_file):
    path, _ = generated_file
    _rewrite(path, "numRigid", np.full(4, 11))
    with pytest.raises(DatasetError, match="'numRigid' has values outside 0..10"):
        with TaskFile(path):
            pass


def test_grasp_index_outside_the_mesh(generated_file):
    path, _ = generated_file
    with h5py.File(path, "a") as f:
        f["graspind_r"][1, 0, 0] = 400
    with TaskFile(path) as tf:
        tf.trajectory(0)
        with pytest.raises(DatasetError, match="trajectory 1: 'graspind_r' names a vertex outside the mesh"):
            tf.trajectory(1)


def test_truncated_file_is_refused(published_file):
    path, _ = published_file
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError, match=rf"{path.name}: (not a readable HDF5 file|key .* cannot be read)"):
        with TaskFile(path) as tf:
            for i in range(len(tf)):
                tf.trajectory(i)


def test_missing_file(tmp_path):
    with pytest.raises(DatasetError, match="nope.h5: no such file"):
        TaskFile(tmp_path / "nope.h5").__enter__()


def test_published_pushing_file_converts_the_effector_start(tmp_path):
    """A published pushing file (Unity frame) with a known effector start: it
    reads back in REP 103, like every other position, and is stored in Unity."""
    from bag_dynamics_training.hdf5_layout import write_task_file
    from bag_dynamics_training.keypoints import published_spec
    from bag_dynamics_training.synthetic import random_trajectory
    from bag_dynamics_training.tasks import task

    rng = np.random.default_rng(4)
    trajectory = random_trajectory(rng, task(1), published_spec(), frames=6, num_spheres=1)
    trajectory.effector_start = np.array([0.25, -0.1, 0.03, 0.02], np.float32)  # REP 103: x forward, z up
    trajectory.effector[0] = trajectory.effector_start
    path = write_task_file(tmp_path / task(1).file_name("test"), [trajectory], frame=UNITY, mark_frame=False,
                           generated=False)  # fmt: skip
    with h5py.File(path) as f:
        stored = f["initPosEffector"][0, 0]
        first = f["posEffector"][0, 0, 0]
    # Unity (x, y, z) = REP 103 (-y, z, x): the start is stored like the effector's positions.
    np.testing.assert_allclose(stored, [0.1, 0.03, 0.25, 0.02], atol=1e-7)
    np.testing.assert_allclose(stored, first, atol=1e-7)
    with TaskFile(path) as tf:
        back = tf.trajectory(0)
    np.testing.assert_allclose(back.effector_start, [0.25, -0.1, 0.03, 0.02], atol=1e-7)
    np.testing.assert_allclose(back.effector_start, back.effector[0], atol=1e-7)


def test_hand_position_is_the_sixth_grasped_vertex_or_the_last_of_fewer(generated_file):
    _, trajectories = generated_file
    t = trajectories[0]
    t.grasp_left[0, :8] = np.arange(10, 18)
    t.grasp_left_count[0] = 8
    np.testing.assert_array_equal(t.hand_position(0), t.cloth[0, 15])  # graspind[5]
    t.grasp_left_count[0] = 3
    np.testing.assert_array_equal(t.hand_position(0), t.cloth[0, 12])  # the last of three
    t.grasp_right_count[0] = 0
    with pytest.raises(DatasetError, match="the right handle holds no vertex at frame 0"):
        t.hand_position(0, left=False)
