"""The training package installs where Jazzy runs: Python 3.11 (this venv) and
3.12 (Ubuntu 24.04's), with the repository's pins, torch as ``torch==2.13.0``."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from packaging.specifiers import SpecifierSet
from support import ROOT


def test_training_declares_python_3_11_and_3_12():
    project = tomllib.loads((ROOT / "training" / "pyproject.toml").read_text())["project"]
    spec = SpecifierSet(project["requires-python"])
    assert "3.11" in spec and "3.12" in spec, project["requires-python"]


def test_torch_is_pinned_as_published_on_pypi():
    pins = [line for line in (ROOT / "constraints.txt").read_text().splitlines() if line.startswith("torch==")]
    assert pins == ["torch==2.13.0"], pins  # no local "+cpu": pip matches the CPU build here and PyPI's elsewhere
    assert "torch==2.13.0" in (ROOT / "requirements.txt").read_text().splitlines()


@pytest.mark.timeout(300)
def test_training_resolves_for_python_3_12(tmp_path):
    """uv resolves for a target Python without its interpreter (pip needs one, and took minutes here)."""
    uv = Path(sys.prefix) / "bin" / "uv"
    assert uv.is_file(), "scripts/setup.sh installs uv into the venv"
    result = subprocess.run(
        [str(uv), "pip", "compile", "--python-version", "3.12", "--python-platform", "x86_64-manylinux_2_28",
         "--no-header", "--no-annotate", "--quiet", "-c", str(ROOT / "constraints.txt"), "--all-extras",
         str(ROOT / "training" / "pyproject.toml")],
        capture_output=True, text=True, timeout=240, cwd=tmp_path,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    resolved = dict(line.split("==", 1) for line in result.stdout.splitlines() if "==" in line)
    assert resolved["torch"] == "2.13.0" and resolved["mujoco"] == "4.0.1", resolved
    assert {"rosbags", "h5py", "numpy", "matplotlib"} <= set(resolved), sorted(resolved)
    assert resolved["ray"] == "2.61.0", resolved
