# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""ament_flake8 over the package, as ``colcon test`` runs it."""

from pathlib import Path

import pytest
from ament_flake8.main import main_with_errors

HERE = Path(__file__).resolve().parent


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8() -> None:
    rc, errors = main_with_errors(argv=["--config", str(HERE / "flake8.ini"), str(HERE.parent)])
    assert rc == 0, f"Found {len(errors)} code style errors / warnings:\n" + "\n".join(errors)
