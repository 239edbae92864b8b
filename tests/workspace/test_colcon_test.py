"""`colcon test` runs the ROS package's own tests (ament_flake8, ament_pep257) and they pass."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from support import ROOT

VENV = Path(sys.prefix)


def _repo_logs() -> list[str]:
    return sorted(p.name for p in (ROOT / "log").glob("*"))


@pytest.mark.slow
def test_colcon_test_runs_the_linters(tmp_path):
    before = _repo_logs()
    env = {**os.environ, "PATH": f"{VENV / 'bin'}:{os.environ['PATH']}"}
    build = tmp_path / "build"
    common = ["--log-base", str(tmp_path / "log")]
    # A build of its own: the test must not write into the workspace's build/.
    subprocess.run([str(VENV / "bin" / "colcon"), *common, "build", "--base-paths", "src", "--build-base", str(build),
                    "--install-base", str(tmp_path / "install"), "--packages-select", "bag_dynamics_predictor"],
                   cwd=ROOT / "ros_ws", env=env, check=True, capture_output=True, text=True)  # fmt: skip
    tested = subprocess.run([str(VENV / "bin" / "colcon"), *common, "test", "--base-paths", "src", "--build-base",
                             str(build), "--install-base", str(tmp_path / "install"), "--packages-select",
                             "bag_dynamics_predictor"], cwd=ROOT / "ros_ws", env=env, capture_output=True,
                            text=True)  # fmt: skip
    assert tested.returncode == 0, tested.stdout[-3000:] + tested.stderr[-3000:]
    # Its log in tmp_path too: colcon writes log/ into the working directory otherwise.
    result = subprocess.run([str(VENV / "bin" / "colcon"), *common, "test-result", "--test-result-base",
                             str(build / "bag_dynamics_predictor"), "--verbose"], env=env, capture_output=True,
                            text=True, cwd=tmp_path)  # fmt: skip
    assert "0 errors, 0 failures" in result.stdout and "1 skipped" not in result.stdout, result.stdout
    count = int(result.stdout.split(" tests,")[0].split()[-1])
    assert count >= 4, result.stdout  # flake8, pep257 and the unit tests of limits and concurrency
    assert _repo_logs() == before, "colcon wrote into the repository's log/"
