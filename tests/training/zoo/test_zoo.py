"""The zoo with 2 CPUs: a tiny zoo (2 tasks, short coarse trajectories, a few
training steps) run straight through on the local engine (no Ray), and run
again on a two-node Ray cluster on this machine (the README's cluster path,
`--address`) with one Ray worker killed mid-stage and then the whole run
stopped (Ctrl-C); the resumed run must give the same data, weights and
evaluation as the straight one, use both nodes, redo nothing that was
finished, and publish every task with a summary."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from bag_dynamics_training.bags.read import read_bag
from bag_dynamics_training.errors import ConfigError
from bag_dynamics_training.model.bundle import load_bundle
from bag_dynamics_training.model.config import BUNDLE_MODULES, load_train_config
from bag_dynamics_training.zoo.config import ZooConfig, parse_tasks
from bag_dynamics_training.zoo.engine import Zoo
from bag_dynamics_training.zoo.publish import README_MARK, bundle_dir, models_dir, publish
from bag_dynamics_training.zoo.stages import TaskFolder
from support import FAST_SIM, ROOT

TASKS = (1, 7)
COUNTS = {"train": 2, "valid": 1, "test": 1}
TINY_MODEL = {
    "learning_rate": 1e-3,
    "batch_size": 8,
    "noise_std": 0.0,
    "noise_units": "step",
    "model": {
        "encoder_node": [8],
        "encoder_edge": [8],
        "encoder_global": [8],
        "core_node": [8],
        "core_edge": [8],
        "core_global": [8],
        "processing_steps": 1,
        "predict_displacement": True,
        "motion_history": True,
    },
}

RUN = """
import signal, sys
# Ctrl-C as in a terminal: a background parent (nohup, a CI runner) may start this with SIGINT ignored.
signal.signal(signal.SIGINT, signal.default_int_handler)
sys.path.insert(0, {tests!r})
from pathlib import Path
from bag_dynamics_training.model.config import load_train_config
from bag_dynamics_training.zoo.config import ZooConfig
from bag_dynamics_training.zoo.engine import Zoo
from support import FAST_SIM
tiny = load_train_config(Path({tiny!r}))
config = ZooConfig(counts=(2, 1, 1), ppm=tiny, apm=tiny, ppm_epochs=2, apm_epochs=2, batches=2, steps=5,
                   sim=FAST_SIM)
publish = Path({publish!r}) if {publish!r} else None
result = Zoo(config, {out!r}, {tasks!r}, publish_root=publish).run(engine={engine!r}, address={address!r},
                                                                    cpus=2, progress=False)
print("RESULT", result.done, result.failed, result.skipped, flush=True)
sys.exit(1 if result.failed else 0)
"""


def _command(
    out: Path,
    tiny: Path,
    publish: Path | None = None,
    engine: str = "ray",
    address: str | None = None,
) -> list[str]:
    script = RUN.format(
        tests=str(ROOT / "tests"), tiny=str(tiny), out=str(out), tasks=list(TASKS), publish=str(publish or ""),
        engine=engine, address=address,
    )  # fmt: skip
    return [sys.executable, "-c", script]


def _run(command: list[str]) -> str:
    done = subprocess.run(command, capture_output=True, text=True, timeout=600, start_new_session=True)
    assert done.returncode == 0, done.stdout + done.stderr
    return done.stdout


def _kill_group(process: subprocess.Popen) -> None:
    try:
        os.killpg(process.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    process.wait(timeout=30)


def _wait(condition, process: subprocess.Popen, what: str, timeout: float = 300.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if process.poll() is not None:
            raise AssertionError(f"the zoo ended ({process.returncode}) before {what}:\n{process.stdout.read()}")
        assert time.monotonic() < deadline, f"no {what} within {timeout} s"
        time.sleep(0.05)


def _nodes(log: Path) -> set[str]:
    return set(re.findall(r"^--- \S+, pid \d+, [^,]+, node (\S+)$", log.read_text(), re.M)) if log.is_file() else set()


@pytest.fixture(scope="module")
def ray_cluster():
    """Two Ray nodes of one CPU each on this machine, as `ray start --head` and `ray start --address`
    make them on a cluster (README); the zoo connects with --address."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    from ray.cluster_utils import Cluster

    memory = 100 * 1024**2
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "object_store_memory": memory,
                                                           "include_dashboard": False})  # fmt: skip
    cluster.add_node(num_cpus=1, object_store_memory=memory)
    cluster.wait_for_nodes()
    try:
        yield cluster.address
    finally:
        cluster.shutdown()


def _pids(log: Path) -> list[int]:
    return [int(p) for p in re.findall(r"^--- \S+, pid (\d+),", log.read_text(), re.M)] if log.is_file() else []


def _assert_same_task(a: TaskFolder, b: TaskFolder) -> None:
    for h5 in sorted(a.data.glob("*.h5")):
        with h5py.File(h5) as fa, h5py.File(b.data / h5.name) as fb:
            assert set(fa) == set(fb)
            for key in fa:
                np.testing.assert_array_equal(fa[key][()], fb[key][()], err_msg=f"{h5.name}:{key}")
    for split in COUNTS:
        ea, eb = read_bag(a.bag(split)).episodes, read_bag(b.bag(split)).episodes
        assert len(ea) == len(eb) == COUNTS[split]
        for x, y in zip(ea, eb, strict=True):
            np.testing.assert_array_equal(x.keypoints, y.keypoints)
            np.testing.assert_array_equal(x.spheres, y.spheres)
    for module, horizon in BUNDLE_MODULES:
        wa = torch.load(a.run(module, horizon) / "best.pt", weights_only=True)
        wb = torch.load(b.run(module, horizon) / "best.pt", weights_only=True)
        assert wa.keys() == wb.keys()
        for key in wa:
            assert torch.equal(wa[key], wb[key]), f"{module} h={horizon} {key}"
    ra, rb = (json.loads((f.report / "results.json").read_text()) for f in (a, b))
    for key in ("single_step", "long_horizon", "single_step_paired", "long_horizon_paired"):
        assert ra[key] == rb[key], key


@pytest.mark.slow
@pytest.mark.serial
@pytest.mark.timeout(1200)
def test_a_zoo_resumed_after_a_killed_worker_and_an_interrupted_run_equals_a_straight_one(tmp_path, ray_cluster):
    tiny = tmp_path / "tiny.json"
    tiny.write_text(json.dumps(TINY_MODEL))
    straight, resumed, repo = tmp_path / "straight", tmp_path / "resumed", tmp_path / "repo"
    _run(_command(straight, tiny, engine="local"))  # the same zoo without Ray: compared with the Ray run below

    process = subprocess.Popen(
        _command(resumed, tiny, repo, address=ray_cluster),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    try:
        # A Ray worker killed mid-trajectory: Ray runs the stage again on another worker.
        first = TaskFolder.of(resumed, TASKS[0])
        _wait(lambda: bool(_pids(first.log("simulate"))), process, "a simulation started")
        os.kill(_pids(first.log("simulate"))[0], signal.SIGKILL)
        # Then the whole run stopped with Ctrl-C (SIGINT to its process group) once the first task trains.
        _wait(lambda: (first.run("ppm", 1) / "checkpoint.pt").is_file(), process, "a training checkpoint")
        os.killpg(process.pid, signal.SIGINT)
        output, _ = process.communicate(timeout=60)
        assert process.returncode == 1 and "ZooInterruptedError: interrupted; what finished is kept" in output, output
    finally:
        _kill_group(process)
    assert not first.done()
    simulated_before = len(_pids(first.log("simulate")))
    output = _run(_command(resumed, tiny, repo, address=ray_cluster))
    assert f"RESULT {list(TASKS)} {{}} []" in output

    trajectories = sum(COUNTS.values())
    for index in TASKS:
        a, b = TaskFolder.of(straight, index), TaskFolder.of(resumed, index)
        _assert_same_task(a, b)
        budget = json.loads((b.root / "budget.json").read_text())
        assert budget["trajectories"] == COUNTS and budget["epochs"] == {f"{m}_h{h}": 2 for m, h in BUNDLE_MODULES}
        assert budget["seconds"]["simulate"] > 0 and budget["core_seconds"] > 0 and "cpu_seconds" not in budget
        assert "evaluate finished" in (b.root / "zoo.log").read_text()
        # Published: the bundle where the node installs bundles from, the report and test bag under models/.
        assert load_bundle(bundle_dir(repo, index)).task_index == index
        assert (models_dir(repo, index) / "report" / "report.md").is_file()
        assert len(read_bag(models_dir(repo, index) / "test_bag").episodes) == COUNTS["test"]
        readme = (models_dir(repo, index) / "README.md").read_text()
        assert readme.startswith(README_MARK) and f"# Task {index} (" in readme
        assert "train 2 trajectories" in readme and "## What the numbers say" in readme
    # Nothing finished was simulated again: the resumed run simulated no trajectory of the first task
    # (the killed one was retried within the first run: its worker's header, then the retry's).
    assert len(_pids(first.log("simulate"))) == simulated_before
    assert trajectories <= simulated_before <= trajectories + 1
    # The cluster's two nodes both ran stages; the local engine ran none on Ray.
    assert len(set().union(*(_nodes(TaskFolder.of(resumed, i).log("simulate")) for i in TASKS)) - {"local"}) == 2
    assert _nodes(TaskFolder.of(straight, TASKS[0]).log("simulate")) == {"local"}
    summary = (repo / "models" / "README.md").read_text()
    for index in TASKS:
        assert re.search(rf"^\| {index} \| ", summary, re.M), summary
    assert "two-stage is better on" in summary
    assert (repo / "models" / "zoo_long_horizon_per_action.png").stat().st_size > 0

    # What follows needs no cluster: the local engine, in this process (a launch costs a Python start-up and
    # a Ray connection each). Run again: every task is published with these settings, so none is made again.
    tiny_config = load_train_config(tiny)  # the zoo RUN makes
    config = ZooConfig(counts=(2, 1, 1), ppm=tiny_config, apm=tiny_config, ppm_epochs=2, apm_epochs=2, batches=2,
                       steps=5, sim=FAST_SIM)  # fmt: skip
    again = Zoo(config, resumed, list(TASKS), publish_root=repo).run(engine="local", cpus=2, progress=False)
    assert (again.done, again.failed, again.skipped) == ([], {}, list(TASKS))
    # Publishing again replaces the zoo's own files, never a README written by hand.
    (models_dir(repo, TASKS[0]) / "README.md").write_text("# by hand\n")
    publish(TaskFolder.of(resumed, TASKS[0]), repo)
    assert (models_dir(repo, TASKS[0]) / "README.md").read_text() == "# by hand\n"

    # Other training settings with --retrain: the task is trained again on its data, kept aside, published again
    # (one task: each does the same).
    index = TASKS[1]
    folder = TaskFolder.of(resumed, index)
    simulated = len(_pids(folder.log("simulate")))
    before = json.loads((folder.root / "budget.json").read_text())
    longer = dataclasses.replace(config, ppm_epochs=3)
    result = Zoo(longer, resumed, [index], publish_root=repo).run(engine="local", cpus=2, progress=False, retrain=True)
    assert (result.done, result.failed, result.skipped) == ([index], {}, [])
    assert len(_pids(folder.log("simulate"))) == simulated  # the data was not made again
    (previous,) = (folder.root / "previous").iterdir()
    assert json.loads((previous / "runs" / "ppm_h1" / "summary.json").read_text())["epochs"] == 2
    assert json.loads((folder.run("ppm", 1) / "summary.json").read_text())["epochs"] == 3
    budget = json.loads((folder.root / "budget.json").read_text())
    assert budget["seconds"]["simulate"] == before["seconds"]["simulate"]
    assert budget["epochs"] == {"apm_h1": 2, "ppm_h1": 3, "apm_h5": 2, "ppm_h5": 3}
    manifest = json.loads((bundle_dir(repo, index) / "manifest.json").read_text())
    assert manifest["modules"]["ppm_h5"]["config"]["max_epochs"] == 3
    again = Zoo(longer, resumed, [index], publish_root=repo).run(engine="local", cpus=2, progress=False)
    assert (again.done, again.failed, again.skipped) == ([], {}, [index])


SIGTERM_CHILD = """
import os, signal, time
from bag_dynamics_training.zoo.engine import terminate_as_interrupt
before = signal.getsignal(signal.SIGTERM)
try:
    with terminate_as_interrupt():
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(30)  # never finished: the handler raises at the next bytecode
except KeyboardInterrupt:
    print("interrupted")
print("restored" if signal.getsignal(signal.SIGTERM) is before else "not restored")
"""


def test_sigterm_stops_a_zoo_run_like_ctrl_c_and_the_handler_is_restored_after():
    # In a child process: without the handler SIGTERM would end the test session itself.
    child = subprocess.run([sys.executable, "-c", SIGTERM_CHILD], capture_output=True, text=True, timeout=60)
    assert child.returncode == 0, child.stderr
    assert child.stdout.split() == ["interrupted", "restored"]


def test_tasks_parse_as_ranges_and_lists():
    assert parse_tasks(["1-3", "7", "9,11"]) == [1, 2, 3, 7, 9, 11]
    assert parse_tasks(["11", "13", "1-3", "2,13"]) == [11, 13, 1, 2, 3]  # the order given: the order of work
    assert parse_tasks(["1-20"]) == list(range(1, 21))
    for bad, message in (
        (["0-2"], r"\[0\] are not tasks"),
        (["3-1"], "empty range"),
        (["x"], "is not N or N-M"),
        (["21"], r"\[21\] are not tasks"),
    ):
        with pytest.raises(ConfigError, match=message):
            parse_tasks(bad)


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_an_ablating_zoo_trains_its_ppms_with_the_variant_its_validation_split_chose(tmp_path):
    tiny = tmp_path / "tiny.json"
    tiny.write_text(json.dumps(TINY_MODEL))
    tiny_config = load_train_config(tiny)  # the zoo RUN makes
    config = ZooConfig(counts=(2, 1, 1), ppm=tiny_config, apm=tiny_config, ppm_epochs=2, apm_epochs=2, batches=2,
                       steps=5, sim=FAST_SIM, ablate=("base", "half-latent"))  # fmt: skip
    out, repo = tmp_path / "zoo", tmp_path / "repo"
    result = Zoo(config, out, [7], publish_root=repo).run(engine="local", cpus=2, progress=False)
    assert result.done == [7] and not result.failed, result
    folder = TaskFolder.of(out, 7)
    ablation = json.loads((folder.ablation / "ablation.json").read_text())
    assert ablation["scored_on"] == "validation" and ablation["rollout_steps"] == 5
    assert "counts the validation episodes whose rollout error" in (folder.ablation / "ablation.md").read_text()
    assert sorted(r["variant"] for r in ablation["rows"]) == ["base", "half-latent"]
    chosen = next(r for r in ablation["rows"] if r["variant"] == ablation["chosen"])
    # Both PPMs were trained with the chosen variant's model; the APMs with the zoo's own.
    for horizon in (1, 5):
        ppm = json.loads((folder.run("ppm", horizon) / "config.json").read_text())
        apm = json.loads((folder.run("apm", horizon) / "config.json").read_text())
        assert ppm["model"] == chosen["config"]["model"] and ppm["max_epochs"] == 2
        assert apm["model"]["encoder_node"] == TINY_MODEL["model"]["encoder_node"]
    manifest = json.loads((bundle_dir(repo, 7) / "manifest.json").read_text())
    assert manifest["modules"]["ppm_h1"]["config"]["model"] == chosen["config"]["model"]
    # Published with the table it was chosen from, and the README says which variant and why.
    published = models_dir(repo, 7)
    assert json.loads((published / "zoo_ablation" / "ablation.json").read_text())["chosen"] == ablation["chosen"]
    assert (f"PPMs: the variant `{ablation['chosen']}`, chosen on the validation split among base, half-latent"
            in (published / "README.md").read_text())  # fmt: skip
    assert json.loads((out / "zoo.json").read_text())["ablate"] == ["base", "half-latent"]
    # Done and published with these settings: nothing runs again; without --ablate it is not the same zoo.
    again = Zoo(config, out, [7], publish_root=repo).run(engine="local", cpus=2, progress=False)
    assert again.skipped == [7] and not again.done
    with pytest.raises(ConfigError, match=r"\(ablate differ\); use --retrain"):
        Zoo(dataclasses.replace(config, ablate=()), out, [7]).run(engine="local", cpus=2, progress=False)


def test_ablate_names_variants():
    with pytest.raises(ConfigError, match="ablate must name two or more different variants"):
        ZooConfig(ablate=("base",))
    with pytest.raises(ConfigError, match=r"ablate must name .* got \['base', 'sideways'\]"):
        ZooConfig(ablate=("base", "sideways"))


def test_a_zoo_refuses_to_resume_with_other_settings(tmp_path):
    ZooConfig(sim=FAST_SIM, steps=5).save_or_check(tmp_path)
    ZooConfig(sim=FAST_SIM, steps=5).save_or_check(tmp_path)  # the same settings resume
    with pytest.raises(ConfigError, match=r"zoo.json: the zoo was started with other settings \(counts, runs differ"):
        ZooConfig(sim=FAST_SIM, steps=5, counts=(4, 1, 1), ppm_epochs=3).save_or_check(tmp_path, retrain=True)
    with pytest.raises(ConfigError, match=r"\(runs differ\); use --retrain to train its tasks again"):
        ZooConfig(sim=FAST_SIM, steps=5, ppm_epochs=3).save_or_check(tmp_path)
    ZooConfig(sim=FAST_SIM, steps=5, ppm_epochs=3).save_or_check(tmp_path, retrain=True)  # taken and recorded
    ZooConfig(sim=FAST_SIM, steps=5, ppm_epochs=3).save_or_check(tmp_path)


def test_a_zoo_recorded_before_a_training_field_existed_resumes_but_not_with_another_value(tmp_path):
    ZooConfig(sim=FAST_SIM, steps=5).save_or_check(tmp_path)
    path = tmp_path / "zoo.json"
    record = json.loads(path.read_text())
    for name, run in record["runs"].items():
        del run["final_lr_factor"]  # a zoo.json written before it was added
        if name.startswith("apm"):
            assert run.pop("lr_schedule") == "constant"
    path.write_text(json.dumps(record))
    ZooConfig(sim=FAST_SIM, steps=5).save_or_check(tmp_path)  # their defaults are what it was made with
    constant = dataclasses.replace(ZooConfig().ppm, lr_schedule="constant")
    with pytest.raises(ConfigError, match=r"other settings \(runs differ"):
        ZooConfig(sim=FAST_SIM, steps=5, ppm=constant).save_or_check(tmp_path)


def test_a_run_record_matches_the_zoo_run_it_was_made_as_and_nothing_else():
    config = ZooConfig(sim=FAST_SIM, steps=5)
    record = json.loads(json.dumps(config.record()["runs"]))
    assert all(config.trains_run_as(m, h, record[f"{m}_h{h}"]) for m, h in BUNDLE_MODULES)
    assert not config.trains_run_as("ppm", 5, record["ppm_h1"])  # another horizon
    older = dict(record["apm_h1"])
    del older["final_lr_factor"], older["lr_schedule"]  # written before they existed: their defaults
    assert config.trains_run_as("apm", 1, older)
    older_ppm = dict(record["ppm_h1"])
    del older_ppm["lr_schedule"]  # the default (constant) is not the zoo's cosine
    assert not config.trains_run_as("ppm", 1, older_ppm)
    for bad in ({**record["apm_h1"], "no_such_field": 1}, {**record["apm_h1"], "max_epochs": -1}, "a string", {}):
        assert not config.trains_run_as("apm", 1, bad)


def test_zoo_settings_are_checked():
    with pytest.raises(ConfigError, match="counts must be 3 numbers >= 1"):
        ZooConfig(counts=(2, 0, 1))
    with pytest.raises(ConfigError, match="steps 60 exceeds the trajectories' 10 steps"):
        ZooConfig(sim=FAST_SIM)
    with pytest.raises(ConfigError, match="not readable JSON"):
        bad = ROOT / "pyproject.toml"
        load_train_config(bad)


def test_the_command_refuses_bad_tasks_and_settings_naming_them(tmp_path, capsys):
    from bag_dynamics_training.cli import main

    assert main(["zoo", "--tasks", "3-25", "--out", str(tmp_path / "zoo")]) == 2
    assert "bagdyn zoo: tasks: [21, 22, 23, 24, 25] are not tasks of the dataset (1..20)" in capsys.readouterr().err
    assert main(["zoo", "--tasks", "1", "--counts", "4", "0", "1", "--out", str(tmp_path / "zoo")]) == 2
    assert "counts must be 3 numbers >= 1" in capsys.readouterr().err
    ZooConfig(counts=(4, 1, 1)).save_or_check(tmp_path / "zoo")
    assert main(["zoo", "--tasks", "1", "--out", str(tmp_path / "zoo")]) == 2  # the defaults are 64 8 16
    assert "the zoo was started with other settings (counts differ)" in capsys.readouterr().err
    assert not (tmp_path / "zoo" / "task1").exists()  # nothing was started
