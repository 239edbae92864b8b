"""The planner node refuses what it cannot plan with: one short process each, so not in the serial group
the closed loops run in (test_closed_loop.py)."""

from __future__ import annotations

import numpy as np
import pytest
from support import ROOT, wait_for_line

BIN = ROOT / "ros_ws" / "install" / "bag_dynamics_predictor" / "lib" / "bag_dynamics_predictor"


@pytest.mark.parametrize(("goal", "extra", "message"), [
    ("missing.npy", (), "is not a readable .npy file"),
    ("flat.npy", (), "holds shape (4,), expected (K, 3)"),
    ("flat.npy", ("cem_iterations:=3", "candidates:=2"), "CEM (> 1) needs candidates >= 3"),
    ("flat.npy", ("call_timeout:=0.0",), "call_timeout must be > 0 s, got 0.0"),
    ("flat.npy", ("task:=3",), "task 3 (circle): the planner plans pushes and openings"),
    ("flat.npy", ("task:=21",), "task must be one of 1..20, got 21"),
])  # fmt: skip
def test_the_planner_refuses_a_goal_or_settings_it_cannot_use(goal, extra, message, tmp_path, processes, ros_domain):
    np.save(tmp_path / "flat.npy", np.zeros(4, np.float32))
    args = [str(BIN / "planner_node"), "--ros-args", "-p", f"goal_path:={tmp_path / goal}"]
    planner = processes.start(args + [a for e in extra for a in ("-p", e)])
    lines = wait_for_line(planner, "cannot start", timeout=60)
    assert message in lines[-1] and planner.wait(timeout=30) == 1
