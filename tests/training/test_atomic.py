"""Staged writes: the target appears whole or not at all, and a failed write leaves no trace."""

import pytest
from bag_dynamics_training.atomic import clear_stale, staged, write_json, write_text


def _leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def test_a_file_appears_when_the_block_ends(tmp_path):
    target = tmp_path / "a.txt"
    with staged(target) as tmp:
        tmp.write_text("whole")
        assert not target.exists() and tmp.parent == tmp_path
    assert target.read_text() == "whole" and _leftovers(tmp_path) == []
    write_json(target, {"x": 1})
    assert target.read_text() == '{\n "x": 1\n}' and _leftovers(tmp_path) == []


def test_a_failed_write_leaves_the_old_target_and_no_staging(tmp_path):
    target = write_text(tmp_path / "summary.json", "old")
    with pytest.raises(RuntimeError), staged(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("killed")
    assert target.read_text() == "old" and _leftovers(tmp_path) == []
    folder = tmp_path / "report"
    folder.mkdir()
    (folder / "report.md").write_text("old report")
    with pytest.raises(RuntimeError), staged(folder, folder=True) as tmp:
        (tmp / "report.md").write_text("half a report")
        raise RuntimeError("killed")
    assert (folder / "report.md").read_text() == "old report" and _leftovers(tmp_path) == []


def test_a_folder_replaces_the_old_one_whole(tmp_path):
    folder = tmp_path / "bundle"
    folder.mkdir()
    (folder / "stale.pt").write_text("old")
    with staged(folder, folder=True) as tmp:
        (tmp / "predictor.pt").write_text("new")
    assert sorted(p.name for p in folder.iterdir()) == ["predictor.pt"] and _leftovers(tmp_path) == []
    with pytest.raises(FileExistsError, match="bundle: already exists"), staged(folder, replace=False):
        pass


def test_nested_staging_for_writers_that_name_files_after_their_folder(tmp_path):
    target = tmp_path / "bags" / "s1_train"
    with staged(target, nest=True) as tmp:
        assert tmp.name == "s1_train" and not tmp.exists() and tmp.parent.is_dir()
        tmp.mkdir()
        (tmp / "s1_train_0.mcap").write_text("bag")
    assert (target / "s1_train_0.mcap").read_text() == "bag" and _leftovers(target.parent) == []


def test_stale_staging_is_cleared(tmp_path):
    target = tmp_path / "report"
    (tmp_path / ".report.partial-1234abcd").mkdir()
    (tmp_path / ".report.partial-ffff0000").write_text("x")
    (tmp_path / ".other.partial-1").write_text("kept")
    clear_stale(target)
    assert _leftovers(tmp_path) == [".other.partial-1"]
