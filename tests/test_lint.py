"""The whole repository is ruff clean (lint and format), and its package sources carry the license header."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from support import ROOT

RUFF = Path(sys.prefix) / "bin" / "ruff"


def test_ruff_check():
    result = subprocess.run([str(RUFF), "check", "--no-cache", str(ROOT)], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr


def test_ruff_format():
    result = subprocess.run([str(RUFF), "format", "--check", "--no-cache", str(ROOT)], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr


def test_every_package_source_file_carries_the_license_header():
    """What ament_copyright would check (it has no Jazzy wheel on this index)."""
    listed = subprocess.run(["git", "ls-files", "ros_ws/src/*.py", "training/*.py"], cwd=ROOT, capture_output=True,
                            text=True, check=True).stdout.split()  # fmt: skip
    assert listed
    missing = [f for f in listed if "SPDX-License-Identifier: Apache-2.0" not in (ROOT / f).read_text()[:200]]
    assert not missing, missing
