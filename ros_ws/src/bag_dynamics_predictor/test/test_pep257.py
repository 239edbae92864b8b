# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""ament_pep257 over the package, as ``colcon test`` runs it."""

from pathlib import Path

import pytest
from ament_pep257.main import main

HERE = Path(__file__).resolve().parent


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257() -> None:
    rc = main(argv=[str(HERE.parent)])
    assert rc == 0, "Found code style errors / warnings"
