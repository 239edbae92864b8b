"""The training package installs where Jazzy runs: Python 3.11 (this venv) and
3.12 (Ubuntu 24.04's), with the repository's pins, torch as ``torch==2.13.0``."""

from __future__ import annotations

import glob
import json
import shutil
import subprocess
import tomllib

import pytest
from packaging.specifiers import SpecifierSet
from support import ROOT


def _python312() -> str | None:
    found = shutil.which("python3.12")
    if found and subprocess.run([found, "--version"], capture_output=True).returncode == 0:
        return found
    pyenv = sorted(glob.glob("/root/.pyenv/versions/3.12*/bin/python3.12")) + sorted(
        glob.glob("/usr/bin/python3.12")
    )  # a shim on PATH may refuse; the interpreter behind it does not
    return pyenv[-1] if pyenv else None


def test_training_declares_python_3_11_and_3_12():
    project = tomllib.loads((ROOT / "training" / "pyproject.toml").read_text())["project"]
    spec = SpecifierSet(project["requires-python"])
    assert "3.11" in spec and "3.12" in spec, project["requires-python"]


def test_torch_is_pinned_as_published_on_pypi():
    pins = [line for line in (ROOT / "constraints.txt").read_text().splitlines() if line.startswith("torch==")]
    assert pins == ["torch==2.13.0"], pins  # no local "+cpu": pip matches the CPU build here and PyPI's elsewhere
    assert "torch==2.13.0" in (ROOT / "requirements.txt").read_text().splitlines()


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_training_resolves_for_python_3_12(tmp_path):
    python = _python312()
    if python is None:
        pytest.skip("no Python 3.12 interpreter on this machine")
    report = tmp_path / "report.json"
    result = subprocess.run(
        [python, "-m", "pip", "install", "--dry-run", "--ignore-installed", "--quiet", "--no-input",
         "--disable-pip-version-check", "--report", str(report), "-c", str(ROOT / "constraints.txt"),
         str(ROOT / "training")],
        capture_output=True, text=True, timeout=540,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    resolved = {
        i["metadata"]["name"].lower(): i["metadata"]["version"] for i in json.loads(report.read_text())["install"]
    }
    assert resolved["bag-dynamics-training"] == "0.1.0"
    assert resolved["torch"].startswith("2.13.0") and resolved["mujoco"] == "4.0.1", resolved
