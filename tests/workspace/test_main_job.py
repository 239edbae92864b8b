"""The README's main job runs: the node with the committed bundle, the
committed sample test bag replayed through it, the report written."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from support import ROOT

EPISODES = 1  # of the committed test bag's 16: the whole bag takes minutes through the service


@pytest.mark.dds
@pytest.mark.slow
@pytest.mark.timeout(900)
def test_main_job_runs(ros_domain, processes, tmp_path):
    out = tmp_path / "main_job"
    # In the pool: its whole process group (main.sh, the node, replay) is killed however the test ends.
    process = processes.start(
        ["bash", str(ROOT / "scripts" / "main.sh"), "--episodes", str(EPISODES), "--latency-repeats", "2"],
        env={**os.environ, "OUT": str(out)},
    )
    stdout, _ = process.communicate(timeout=850)
    assert process.returncode == 0, stdout[-6000:]
    assert "## Single step" in stdout and "| test | " in stdout
    assert "Service round trip of a 60-step mixed-horizon rollout" in stdout
    for name in ("report.md", "results.json", "single_step_per_split.png", "replay/metadata.yaml"):
        assert (out / name).is_file(), name
    log = (out / "predictor_node.log").read_text()
    assert "loaded bundle" in log and "bundles/task1" in log
    # Through the node, the committed bundle on its committed test bag gives the committed report's
    # figures, episode by episode (the baselines too: replay takes the bundle's damping factors).
    replayed = json.loads((out / "results.json").read_text())
    committed = json.loads((ROOT / "models" / "task1" / "report" / "results.json").read_text())
    for model, values in committed["single_step_episodes"]["test"].items():
        got = replayed["single_step_episodes"]["test"][model]
        np.testing.assert_allclose(got, values[:EPISODES], atol=1e-5, err_msg=model)
    for model, figures in committed["long_horizon"]["pushing"].items():
        got = replayed["long_horizon"]["pushing"][model]["episode_means"]
        np.testing.assert_allclose(got, figures["episode_means"][:EPISODES], atol=1e-5, err_msg=model)
