"""The data-scaling summary: points in order of training trajectories, the model beside the linear
baselines fitted on the same data, the falls in words, the figure, and refusals that name the file."""

from __future__ import annotations

import json

import pytest
from bag_dynamics_training.cli import main
from bag_dynamics_training.errors import ConfigError
from bag_dynamics_training.model.scaling import summarize_scaling


def _folder(tmp_path, name, single, rollout, linear_single, linear_rollout):
    folder = tmp_path / name
    folder.mkdir()
    row = {"variant": "base", "test_error_m": single, "linear_dynamics_m": linear_single, "zero_motion_m": 0.0025,
           "rollout_error_m": rollout, "rollout_linear_dynamics_m": linear_rollout, "rollout_linear_follow_m": 0.023,
           "rollout_beats_linear": 5, "episodes": 16}  # fmt: skip
    (folder / "ablation.json").write_text(json.dumps({"rows": [row, {**row, "variant": "other"}]}))
    (folder / "ablation.md").write_text(f"# {name}\n")
    return folder


def test_the_curve_is_ordered_and_says_how_much_each_falls(tmp_path):
    points = {64: [_folder(tmp_path, "n64", 0.0017, 0.020, 0.00168, 0.0225)],
              16: [_folder(tmp_path, "n16", 0.0020, 0.030, 0.0018, 0.0250)]}  # fmt: skip
    text = summarize_scaling(points, tmp_path / "out", title="Task 1").read_text()
    assert text.startswith("# Task 1\n")
    table = [line for line in text.splitlines() if line.startswith("| 16 |") or line.startswith("| 64 |")]
    assert [line.split(" | ")[0] for line in table] == ["| 16", "| 64"]  # ascending, whatever the order given
    assert "| 16 | 1 | 2.000 | 1.800 | 1.11 | 30.00 | 30.00 | 25.00 | 23.00 | 1.20 | 5/16 |" in text
    assert "rollout error falls by 33% and the linear dynamics rollout's falls by 10%" in text
    assert "the single-step error falls by 15% and linear dynamics' falls by 7%" in text
    assert (tmp_path / "out" / "scaling.png").stat().st_size > 10_000
    assert (tmp_path / "out" / "n16" / "ablation.json").read_text() == (points[16][0] / "ablation.json").read_text()
    worse = {16: points[64], 64: points[16]}  # a curve that goes up says so
    assert "rollout error rises by 50%" in summarize_scaling(worse, tmp_path / "worse").read_text()


def test_runs_of_several_seeds_are_averaged_and_each_is_shown(tmp_path):
    a = _folder(tmp_path, "s0", 0.0020, 0.030, 0.0018, 0.0250)
    b = _folder(tmp_path, "s1", 0.0018, 0.020, 0.0018, 0.0250)
    c = _folder(tmp_path, "n64", 0.0017, 0.020, 0.00168, 0.0225)
    text = summarize_scaling({16: [a, b], 64: [c]}, tmp_path / "out").read_text()
    assert "| 16 | 2 | 1.900 | 1.800 | 1.06 | 25.00 | 30.00, 20.00 | 25.00 | 23.00 | 1.00 | 5/16 |" in text
    assert (tmp_path / "out" / "n16" / "run1" / "ablation.md").read_text() == "# s1\n"


def test_missing_points_and_rows_are_refused(tmp_path):
    one = _folder(tmp_path, "n16", 0.002, 0.03, 0.0018, 0.025)
    with pytest.raises(ConfigError, match="at least 2 points"):
        summarize_scaling({16: [one]}, tmp_path / "out")
    with pytest.raises(ConfigError, match=r"nowhere/ablation.json: missing"):
        summarize_scaling({16: [one], 32: [tmp_path / "nowhere"]}, tmp_path / "out")
    with pytest.raises(ConfigError, match="no row of variant 'wide'"):
        summarize_scaling({16: [one], 32: [one]}, tmp_path / "out", variant="wide")


def test_the_command_takes_points_and_refuses_a_malformed_one(tmp_path, capsys):
    a = _folder(tmp_path, "a", 0.002, 0.03, 0.0018, 0.025)
    b = _folder(tmp_path, "b", 0.0017, 0.02, 0.00168, 0.0225)
    assert main(["scaling-summary", "--point", f"16={a}", "--point", f"32={b}", "--out", str(tmp_path / "o")]) == 0
    assert "| 32 | 1 | 1.700 |" in capsys.readouterr().out
    assert main(["scaling-summary", "--point", f"x={a}", "--point", f"32={b}", "--out", str(tmp_path / "o")]) == 2
    assert "--point must be TRAJECTORIES=FOLDER[,FOLDER...], got 'x=" in capsys.readouterr().err
