"""scripts/make_bundle.sh is `bagdyn zoo --engine local` for one task: its arguments and ZOO reach the zoo."""

from __future__ import annotations

import os
import subprocess

from support import ROOT


def _make_bundle(tmp_path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "ZOO": str(tmp_path / "zoo"), "TASK": "7"}
    return subprocess.run(["bash", str(ROOT / "scripts" / "make_bundle.sh"), *args], env=env, capture_output=True,
                          text=True, timeout=300)  # fmt: skip


def test_its_arguments_reach_the_zoo_and_the_zoo_runs_locally(tmp_path):
    # A Ray address is refused because make_bundle.sh runs the local engine: nothing is simulated.
    done = _make_bundle(tmp_path, "--address", "auto")
    assert done.returncode == 2, done.stdout + done.stderr
    assert "--address auto names a Ray cluster: it needs --engine ray" in done.stderr
    assert not (tmp_path / "zoo").exists()  # refused before anything is written
