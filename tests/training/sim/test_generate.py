"""The generation tool: published layout, files beside the data, parallel
workers, resume after a kill (equal to an uninterrupted run)."""

import os
import sys
from pathlib import Path

import h5py
import numpy as np
from bag_dynamics_training.bags.convert import convert_task_file
from bag_dynamics_training.bags.read import read_bag
from bag_dynamics_training.hdf5_layout import GENERATED_ONLY, LAYOUT, TaskFile
from bag_dynamics_training.keypoints import KeypointSpec
from bag_dynamics_training.sim.generate import SHARDS, generate
from bag_dynamics_training.tasks import task
from bag_dynamics_training.topology import bag_faces
from support import kill_once

from .conftest import FAST


def test_generated_files_have_the_published_layout(tmp_path):
    report = generate([2, 12], ["train", "valid"], {"train": 2, "valid": 1}, tmp_path, settings=FAST, workers=2,
                      progress=False)  # fmt: skip
    assert [p.name for p in report.files] == [task(i).file_name(s) for i in (2, 12) for s in ("train", "valid")]
    assert report.trajectories == 6 and not (tmp_path / SHARDS).exists()
    spec = KeypointSpec.load(tmp_path / "keypoint_spec.json")
    path = tmp_path / task(12).file_name("train")
    with h5py.File(path) as f:
        assert set(f) == set(LAYOUT) | set(GENERATED_ONLY)
        assert f.attrs["frame"] == "rep103" and f.attrs["resampled_failures"] >= 0
        v = spec.mesh_vertices
        assert f["posCloth"].shape == (2, FAST.frames, v, 3) and f["posCloth"].dtype == np.float32
        assert f["veloCloth"].shape == (2, FAST.frames, v, 3)
        assert f["posRigid"].shape == (2, FAST.frames, 10, 4) and f["posEffector"].shape == (2, FAST.frames, 1, 4)
        assert f["graspind_l"].shape == (2, FAST.frames, 20) and (f["graspnum_l"][()] == 8).all()
        assert (f["clothmaterial_bend"][()] == 0.01).all()  # stiff, in Obi's terms
        assert (f["numRigid"][()] >= 1).all() and (f["initPosEffector"][:, 0, 3] > 0).all()
        assert list(f["trajectory_index"][()]) == [0, 1]
        # The recordings start at rest, and the file says how still frame 0 is.
        assert f.attrs["frame0_mean_speed_mm_s"] < FAST.rest_speed * 1000
        assert f.attrs["frame0_max_speed_mm_s"] < FAST.rest_peak_speed * 1000
        assert 0.0 <= f.attrs["bag_moved_share"] <= 1.0 and f.attrs["first_step_keypoint_mm"] >= 0
    assert bag_faces(tmp_path / "topo_train.pkl", spec.mesh_vertices).shape[1] == 3
    summary = report.summary()
    assert "frame 0 mean speed" in summary and task(12).file_name("train") in summary
    with TaskFile(path) as tf:
        assert tf.generated and tf.frame == "rep103"
    # The data path takes generated files as they are.
    episodes = read_bag(convert_task_file(path, tmp_path / "bags", progress=False)).episodes
    assert len(episodes) == 2 and episodes[0].keypoints.shape == (FAST.frames, 31, 3)


RUN = """
import sys
from bag_dynamics_training.sim.generate import generate
sys.path[:0] = [{here!r}, {tests!r}]
from conftest import FAST
generate([1], ["train"], {{"train": 3}}, {out!r}, seed=3, settings=FAST, workers=1, progress=False)
"""


def test_a_killed_run_resumes_to_the_same_data(tmp_path):
    here = os.path.dirname(__file__)
    killed, straight = tmp_path / "killed", tmp_path / "straight"
    shards = killed / SHARDS / task(1).file_name("train").removesuffix(".h5")
    command = [sys.executable, "-c", RUN.format(here=here, tests=str(Path(here).parents[1]), out=str(killed))]
    kill_once(command, lambda: bool(list(shards.glob("0*.npz"))), "generation")
    final = killed / task(1).file_name("train")
    assert not final.exists()
    done = sorted(p.name for p in shards.glob("0*.npz"))
    assert 1 <= len(done) < 3
    report = generate([1], ["train"], {"train": 3}, killed, seed=3, settings=FAST, workers=1, progress=False)
    assert report.trajectories == 3 - len(done)  # only the missing ones are simulated again
    generate([1], ["train"], {"train": 3}, straight, seed=3, settings=FAST, workers=1, progress=False)
    with h5py.File(final) as a, h5py.File(straight / final.name) as b:
        np.testing.assert_array_equal(a["posCloth"][()], b["posCloth"][()])
        np.testing.assert_array_equal(a["posRigid"][()], b["posRigid"][()])


def test_one_worker_and_two_workers_write_identical_files(tmp_path):
    generate([3], ["train"], {"train": 2}, tmp_path / "one", settings=FAST, workers=1, progress=False)
    generate([3], ["train"], {"train": 2}, tmp_path / "two", settings=FAST, workers=2, progress=False)
    name = task(3).file_name("train")
    with h5py.File(tmp_path / "one" / name) as a, h5py.File(tmp_path / "two" / name) as b:
        assert set(a) == set(b)
        for key in a:
            np.testing.assert_array_equal(a[key][()], b[key][()], err_msg=key)
        assert dict(a.attrs) == dict(b.attrs)


def test_resuming_with_other_settings_or_seed_is_refused(tmp_path):
    import dataclasses
    import json

    import pytest
    from bag_dynamics_training.errors import ConfigError
    from bag_dynamics_training.sim.generate import SETTINGS_FILE, settings_record

    shards = tmp_path / SHARDS
    shards.mkdir(parents=True)
    (shards / SETTINGS_FILE).write_text(json.dumps({"seed": 3, "settings": settings_record(FAST)}))
    for seed, settings in ((4, FAST), (3, dataclasses.replace(FAST, rest_speed=0.0005))):
        with pytest.raises(ConfigError, match="unfinished shards were made with other settings or seed"):
            generate([1], ["train"], {"train": 1}, tmp_path, seed=seed, settings=settings, progress=False)
    assert not list(shards.glob("*/*.npz"))  # nothing was simulated


def test_a_larger_count_grows_a_file_to_what_a_fresh_run_writes(tmp_path):
    import pytest
    from bag_dynamics_training.errors import ConfigError
    from bag_dynamics_training.sim.generate import RECORD_ATTR

    grown, fresh = tmp_path / "grown", tmp_path / "fresh"
    generate([2], ["train"], {"train": 1}, grown, seed=5, settings=FAST, progress=False)
    report = generate([2], ["train"], {"train": 2}, grown, seed=5, settings=FAST, progress=False)
    assert report.trajectories == 1  # only the new trajectory is simulated
    generate([2], ["train"], {"train": 2}, fresh, seed=5, settings=FAST, progress=False)
    name = task(2).file_name("train")
    with h5py.File(grown / name) as a, h5py.File(fresh / name) as b:
        assert set(a) == set(b)
        for key in a:
            np.testing.assert_array_equal(a[key][()], b[key][()], err_msg=key)
        assert dict(a.attrs) == dict(b.attrs)
    assert not (grown / SHARDS).exists()
    with pytest.raises(ConfigError, match=f"{name}: holds 2 trajectories, 1 were asked for"):
        generate([2], ["train"], {"train": 1}, grown, seed=5, settings=FAST, progress=False)
    assert not (grown / SHARDS).exists()  # a refused run writes nothing
    with pytest.raises(ConfigError, match=f"{name}: holds 2 trajectories made with other settings or seed"):
        generate([2], ["train"], {"train": 3}, grown, seed=6, settings=FAST, progress=False)
    with h5py.File(grown / name, "a") as f:  # a file from before files recorded their settings
        del f.attrs[RECORD_ATTR]
    with pytest.raises(ConfigError, match="or does not record them"):
        generate([2], ["train"], {"train": 3}, grown, seed=5, settings=FAST, progress=False)
    with h5py.File(grown / name) as f:
        assert len(f["posCloth"]) == 2  # refused growth left the file as it was
