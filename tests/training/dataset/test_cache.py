import numpy as np
from bag_dynamics_training.bags import read as read_module
from bag_dynamics_training.bags.convert import convert_task_file
from bag_dynamics_training.dataset import cache
from bag_dynamics_training.dataset.cache import load_episodes
from bag_dynamics_training.hdf5_layout import write_task_file
from support import SMALL_SPEC


def _count_decodes(monkeypatch):
    calls = []
    real = read_module.read_bag

    def counting(path):
        calls.append(path)
        return real(path)

    monkeypatch.setattr(cache, "read_bag", counting)
    return calls


def test_second_load_comes_from_the_cache(generated_file, tmp_path, monkeypatch):
    bag = convert_task_file(generated_file[0], tmp_path / "bags", progress=False)
    calls = _count_decodes(monkeypatch)
    first = load_episodes(bag)
    second = load_episodes(bag)
    assert len(calls) == 1
    caches = list(bag.parent.glob(f"{bag.name}.episodes-*.npz"))
    assert len(caches) == 1
    assert second.spec == first.spec and second.custom == first.custom
    assert first.content_key == second.content_key == cache.content_key(bag)
    for a, b in zip(first.episodes, second.episodes, strict=True):
        assert a.meta == b.meta and a.controlled_radius == b.controlled_radius
        for name in ("keypoints", "grasped", "spheres", "sphere_radii", "controlled"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_changed_bag_invalidates_the_cache(generated_file, tmp_path, monkeypatch):
    path, trajectories = generated_file
    out = tmp_path / "bags"
    bag = convert_task_file(path, out, progress=False)
    old = load_episodes(bag)
    old_cache = next(out.glob("*.npz"))

    # Same name, new content: the bag is converted again from moved trajectories.
    for t in trajectories:
        t.cloth += 0.5
    write_task_file(path, trajectories)
    for p in bag.iterdir():
        p.unlink()
    bag.rmdir()
    convert_task_file(path, out, progress=False)
    calls = _count_decodes(monkeypatch)
    new = load_episodes(bag)
    assert len(calls) == 1
    assert not old_cache.exists() and len(list(out.glob("*.npz"))) == 1
    indices = list(SMALL_SPEC.keypoint_indices)
    np.testing.assert_allclose(new.episodes[0].keypoints, old.episodes[0].keypoints + 0.5, atol=1e-6)
    np.testing.assert_array_equal(new.episodes[0].keypoints, trajectories[0].cloth[:, indices])


def test_damaged_cache_is_rebuilt(generated_file, tmp_path, monkeypatch):
    bag = convert_task_file(generated_file[0], tmp_path / "bags", progress=False)
    load_episodes(bag)
    damaged = next(bag.parent.glob("*.npz"))
    damaged.write_bytes(b"garbage")
    calls = _count_decodes(monkeypatch)
    assert len(load_episodes(bag).episodes) == 4
    assert len(calls) == 1
    # Rewritten, not only worked around: the next load is served from the cache again.
    (rewritten,) = bag.parent.glob("*.npz")
    assert rewritten.read_bytes()[:7] != b"garbage"
    assert len(load_episodes(bag).episodes) == 4
    assert len(calls) == 1
