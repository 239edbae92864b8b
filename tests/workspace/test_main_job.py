"""The README's main job runs: the node with the committed bundle, the
committed sample test bag replayed through it, the report written."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from support import ROOT

# Several busy processes, or answers timed under load: one such module's tests at a time (tests/conftest.py).
pytestmark = pytest.mark.serial

EPISODES = 1  # of the committed test bag's 16: the whole bag takes minutes through the service


def run_main_job(processes, out, *args: str, env: dict[str, str] | None = None) -> tuple[int, str]:
    # In the pool: its whole process group (main.sh, the node, replay) is killed however the test ends.
    process = processes.start(["bash", str(ROOT / "scripts" / "main.sh"), *args],
                              env={**os.environ, "OUT": str(out), **(env or {})})  # fmt: skip
    stdout, _ = process.communicate(timeout=850)
    return process.returncode, stdout


def assert_committed_figures(out, task: int, action: str) -> None:
    # Through the node, the committed bundle on its committed test bag gives the committed report's
    # figures, episode by episode (the baselines too: replay takes the bundle's damping factors).
    replayed = json.loads((out / "results.json").read_text())
    committed = json.loads((ROOT / "models" / f"task{task}" / "report" / "results.json").read_text())
    for model, values in committed["single_step_episodes"]["test"].items():
        got = replayed["single_step_episodes"]["test"][model]
        np.testing.assert_allclose(got, values[:EPISODES], atol=1e-5, err_msg=model)
    for model, figures in committed["long_horizon"][action].items():
        got = replayed["long_horizon"][action][model]["episode_means"]
        np.testing.assert_allclose(got, figures["episode_means"][:EPISODES], atol=1e-5, err_msg=model)


@pytest.mark.dds
@pytest.mark.slow
@pytest.mark.timeout(900)
def test_main_job_runs(ros_domain, processes, tmp_path):
    out = tmp_path / "main_job"
    code, stdout = run_main_job(processes, out, "--episodes", str(EPISODES), "--latency-repeats", "2")
    assert code == 0, stdout[-6000:]
    assert "## Single step" in stdout and "| test | " in stdout
    assert "Service round trip of a 60-step mixed-horizon rollout" in stdout
    for name in ("report.md", "results.json", "single_step_per_split.png", "replay/metadata.yaml"):
        assert (out / name).is_file(), name
    log = (out / "predictor_node.log").read_text()
    assert "loaded bundle" in log and "bundles/task1" in log
    assert_committed_figures(out, 1, "pushing")


@pytest.mark.dds
@pytest.mark.slow
@pytest.mark.timeout(900)
def test_main_job_runs_another_task_of_the_zoo(ros_domain, processes, tmp_path):
    # TASK reaches both the node (its installed bundle) and replay (that task's test bag and baselines).
    out = tmp_path / "main_job"
    code, stdout = run_main_job(processes, out, "--episodes", str(EPISODES), "--latency-repeats", "1",
                                env={"TASK": "20"})  # fmt: skip
    assert code == 0, stdout[-6000:]
    log = (out / "predictor_node.log").read_text()
    assert "loaded bundle" in log and "bundles/task20: task 20" in log
    assert_committed_figures(out, 20, "lifting")


@pytest.mark.dds
def test_main_job_refuses_a_task_outside_the_zoo(ros_domain, processes, tmp_path):
    # The node refuses a task outside 1..20 and main.sh shows why instead of waiting for it.
    code, stdout = run_main_job(processes, tmp_path / "main_job", env={"TASK": "21"})
    assert code == 1, stdout[-3000:]
    assert "cannot start: " in stdout and "Parameter task out of range. Min: 1, Max: 20, value: 21" in stdout
