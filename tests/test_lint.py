"""The whole repository is ruff clean (lint and format)."""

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
