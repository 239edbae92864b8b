"""The README's main job runs: the node with the committed bundle, the
committed sample test bag replayed through it, the report written."""

from __future__ import annotations

import os
import subprocess

import pytest
from support import ROOT


@pytest.mark.dds
@pytest.mark.slow
def test_main_job_runs(ros_domain, tmp_path):
    out = tmp_path / "main_job"
    result = subprocess.run(
        ["bash", str(ROOT / "scripts" / "main.sh"), "--steps", "10", "--latency-repeats", "2"],
        env={**os.environ, "OUT": str(out)},
        capture_output=True,
        text=True,
        timeout=900,
        start_new_session=True,
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert "## Single step" in result.stdout and "| test | " in result.stdout
    assert "Service round trip of a 60-step mixed-horizon rollout" in result.stdout
    for name in ("report.md", "results.json", "single_step_per_split.png", "replay/metadata.yaml"):
        assert (out / name).is_file(), name
    log = (out / "predictor_node.log").read_text()
    assert "loaded bundle" in log and "bundles/task1" in log
